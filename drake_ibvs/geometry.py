"""Projection, image Jacobians, triangulation and pose integration.

Pure functions on numpy arrays, shared by the Drake systems, the tests and the analysis. Every
function here works on float arrays and on object arrays of ``AutoDiffXd`` (so the systems built on
them are scalar-convertible), except where a docstring says "float only".

Conventions (``../shared/MODEL_NOTES.md``, restated in the README):

- C is the stereo head frame: origin at the baseline's midpoint, +x along the baseline towards the
  right camera, +z along the parallel optical axes, +y completing a right-handed frame (down in the
  image). The left and right camera centres are at x = -d/2 and x = +d/2 in C.
- Image coordinates are metric, on the image plane at distance f (metres), origin on each camera's
  optical axis.
- Stereo features for n points: ``s = (Lx1, Rx1, Ly1, Ry1, ..., Lxn, Rxn, Lyn, Ryn)`` (paper eq. 2).
- Monocular features for n points (one camera centred at C): ``s = (x1, y1, ..., xn, yn)``.
- Twists are ``V = (v, w)``: the camera's body velocity expressed in C, translation first (the
  paper's order; Drake's ``SpatialVelocity`` is ``[w; v]``).
- Poses as 7-vectors use Drake's floating-body layout ``[qw, qx, qy, qz, px, py, pz]`` for X_WC.
"""

import math

import numpy as np
import pydrake.math as drake_math
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform
from scipy.linalg import lapack

# Below this squared rotation angle, the SE(3) exponential uses its Taylor series: the closed forms
# divide by the angle, and AutoDiffXd's sqrt has NaN derivatives at 0.
_SMALL_ANGLE_SQUARED = 1e-8


def _is_float_array(a):
    return a.dtype != object


def sqrt(x):
    """sqrt for a float or an AutoDiffXd scalar."""
    return math.sqrt(x) if isinstance(x, float) else drake_math.sqrt(x)


def _sin(x):
    return math.sin(x) if isinstance(x, float) else drake_math.sin(x)


def _cos(x):
    return math.cos(x) if isinstance(x, float) else drake_math.cos(x)


# --------------------------------------------------------------------------------------------------
# Rotations and poses
# --------------------------------------------------------------------------------------------------


def _rotation_rows(q):
    # Scalar arithmetic: on 3x3 problems it is several times faster than numpy's small-array calls,
    # and it works unchanged for AutoDiffXd scalars.
    w, x, y, z = q[0], q[1], q[2], q[3]
    s = 2.0 / (w * w + x * x + y * y + z * z)
    xs, ys, zs = x * s, y * s, z * s
    wx, wy, wz = w * xs, w * ys, w * zs
    xx, xy, xz = x * xs, x * ys, x * zs
    yy, yz, zz = y * ys, y * zs, z * zs
    return (
        (1.0 - (yy + zz), xy - wz, xz + wy),
        (xy + wz, 1.0 - (xx + zz), yz - wx),
        (xz - wy, yz + wx, 1.0 - (xx + yy)),
    )


def rotation_from_quaternion(q):
    """The rotation matrix of the quaternion ``q = (w, x, y, z)``, normalised first (3x3 array)."""
    return np.array(_rotation_rows(q))


def quaternion_product(a, b):
    """Hamilton product ``a * b`` of quaternions stored ``(w, x, y, z)``, as a list."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]


def pose_vector(X: RigidTransform) -> np.ndarray:
    """``[qw, qx, qy, qz, px, py, pz]`` of a RigidTransform (Drake's floating-body layout)."""
    q = X.rotation().ToQuaternion()
    return np.concatenate([[q.w(), q.x(), q.y(), q.z()], X.translation()])


def transform_from_pose_vector(x) -> RigidTransform:
    """The RigidTransform of a float 7-vector ``[q; p]`` (the quaternion is normalised). Float only."""
    x = np.asarray(x, dtype=float)
    q = x[:4] / np.linalg.norm(x[:4])
    return RigidTransform(Quaternion(q), x[4:])


def integrate_body_twist(x_WC, V_C, dt):
    """The pose after holding the body twist ``V_C = (v, w)`` for ``dt`` seconds (exact).

    ``X_WC(t + dt) = X_WC(t) exp(dt [V_C])``, with SE(3)'s closed-form exponential: the camera moves
    along a screw, as a camera given a constant velocity command does. Input and output are 7-vectors
    ``[q_WC; p_WC]``; the output quaternion is normalised (so the quaternion's norm is not a mode of
    the loop).
    """
    V = np.asarray(V_C).tolist()
    vx, vy, vz = V[0] * dt, V[1] * dt, V[2] * dt
    px, py, pz = V[3] * dt, V[4] * dt, V[5] * dt  # phi = w dt
    theta2 = px * px + py * py + pz * pz
    if scalar_value(theta2) < _SMALL_ANGLE_SQUARED:
        # Taylor series, exact to O(theta^6).
        half_cos = 1.0 - theta2 / 8.0 + theta2 * theta2 / 384.0  # cos(theta/2)
        half_sinc = 0.5 - theta2 / 48.0 + theta2 * theta2 / 3840.0  # sin(theta/2) / theta
        a = 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0  # (1 - cos theta) / theta^2
        b = 1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0  # (theta - sin theta) / theta^3
    else:
        theta = sqrt(theta2)
        half_cos = _cos(0.5 * theta)
        half_sinc = _sin(0.5 * theta) / theta
        a = (1.0 - _cos(theta)) / theta2
        b = (theta - _sin(theta)) / (theta2 * theta)
    # The screw's chord in the start frame: (I + a [phi]x + b [phi]x^2) v dt (SO(3)'s left Jacobian).
    cx, cy, cz = py * vz - pz * vy, pz * vx - px * vz, px * vy - py * vx  # phi x v dt
    ccx, ccy, ccz = py * cz - pz * cy, pz * cx - px * cz, px * cy - py * cx  # phi x (phi x v dt)
    dp = (vx + a * cx + b * ccx, vy + a * cy + b * ccy, vz + a * cz + b * ccz)
    x = np.asarray(x_WC).tolist()
    R = _rotation_rows(x)
    q = quaternion_product(x, (half_cos, half_sinc * px, half_sinc * py, half_sinc * pz))
    inv_norm = 1.0 / sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    out = [
        q[0] * inv_norm,
        q[1] * inv_norm,
        q[2] * inv_norm,
        q[3] * inv_norm,
    ]
    for i in range(3):
        out.append(x[4 + i] + R[i][0] * dp[0] + R[i][1] * dp[1] + R[i][2] * dp[2])
    return np.array(out)


def scalar_value(x) -> float:
    """The float value of a float or an AutoDiffXd scalar."""
    return x.value() if isinstance(x, AutoDiffXd) else float(x)


def values(a) -> np.ndarray:
    """The float values of a float array or of an object array of AutoDiffXd."""
    a = np.asarray(a)
    return a if a.dtype != object else np.vectorize(scalar_value, otypes=[float])(a)


def points_in_camera(x_WC, p_WP):
    """Positions ``p_CoP_C`` (n x 3) of world points ``p_WP`` (n x 3) seen from the pose x_WC."""
    # p_CP = R_WC^T (p_WP - p_WC), in Python scalars (see rotation_from_quaternion).
    x_WC = np.asarray(x_WC)
    x = x_WC.tolist()
    R = _rotation_rows(x)
    px, py, pz = x[4], x[5], x[6]
    out = []
    for X, Y, Z in p_WP.tolist():
        dx, dy, dz = X - px, Y - py, Z - pz
        out += (
            R[0][0] * dx + R[1][0] * dy + R[2][0] * dz,
            R[0][1] * dx + R[1][1] * dy + R[2][1] * dz,
            R[0][2] * dx + R[1][2] * dy + R[2][2] * dz,
        )
    return np.array(out, dtype=object if x_WC.dtype == object else float).reshape(-1, 3)


# --------------------------------------------------------------------------------------------------
# Projection and triangulation
# --------------------------------------------------------------------------------------------------


def stereo_project(p_CP, f, d):
    """Stereo features (4n) of points ``p_CoP_C`` (n x 3): paper eq. 1-2, order Lx, Rx, Ly, Ry."""
    half_d = 0.5 * d
    out = []
    for X, Y, Z in p_CP.tolist():
        f_inv_Z = f / Z
        Ly = Y * f_inv_Z
        out += ((X + half_d) * f_inv_Z, (X - half_d) * f_inv_Z, Ly, Ly)
    return np.array(out, dtype=p_CP.dtype)


def mono_project(p_CP, f):
    """Monocular features (2n) of points ``p_CoP_C`` (n x 3), one camera at Co: ``(x1, y1, ...)``."""
    Z = p_CP[:, 2]
    return (f * p_CP[:, :2] / Z[:, None]).reshape(-1)


def stereo_triangulate(s, f, d):
    """Points ``p_CoP_C`` (n x 3) from stereo features (paper eqs. 8-10).

    With disparity ``delta = Lx - Rx``: ``Z = f d / delta``, ``X = d (Lx + Rx) / (2 delta)`` and
    ``Y = d (Ly + Ry) / (2 delta)`` (the mean of eq. 9's two forms, the better estimate under noise).
    The caller checks that every disparity is positive (see ``disparities``).
    """
    Lx, Rx, Ly, Ry = (s.reshape(-1, 4)[:, i] for i in range(4))
    delta = Lx - Rx
    return np.stack(
        [d * (Lx + Rx) / (2.0 * delta), d * (Ly + Ry) / (2.0 * delta), f * d / delta], axis=1
    )


def image_points(s, stereo: bool):
    """Per-image coordinates of features: ``(x, y)``, each of shape (..., cameras, n).

    Stereo features ``(Lx, Rx, Ly, Ry)`` per point give two images (left, right); monocular
    ``(x, y)`` per point give one. Leading dimensions (e.g. one row per sample) are kept.
    """
    s = np.asarray(s)
    if stereo:
        s4 = s.reshape(*s.shape[:-1], -1, 4)
        return np.moveaxis(s4[..., :2], -1, -2), np.moveaxis(s4[..., 2:], -1, -2)
    s2 = s.reshape(*s.shape[:-1], -1, 2)
    return s2[..., None, :, 0], s2[..., None, :, 1]


def features_from_image_points(x, y, stereo: bool) -> np.ndarray:
    """The feature vector of per-image coordinates (cameras, n): the inverse of image_points."""
    if stereo:  # (Lx, Rx, Ly, Ry) per point
        return np.column_stack([x[0], x[1], y[0], y[1]]).reshape(-1)
    return np.column_stack([x[0], y[0]]).reshape(-1)


def disparities(s):
    """Disparities ``Lx - Rx`` (n) of stereo features."""
    s4 = s.reshape(-1, 4)
    return s4[:, 0] - s4[:, 1]


# --------------------------------------------------------------------------------------------------
# Image Jacobians (rows: features, columns: V = (vx, vy, vz, wx, wy, wz))
# --------------------------------------------------------------------------------------------------


def _zeros(shape, dtype):
    return np.full(shape, 0.0, dtype=object) if dtype is object else np.zeros(shape)


def stereo_image_jacobian(s, f, d):
    """The exact stereo image Jacobian ``J_im`` (4n x 6) from stereo features only (MODEL_NOTES).

    Depth comes from the disparity, ``Z = f d / (Lx - Rx)``, so every entry is a function of the
    current image measurements and the calibration (f, d): the paper's point.
    """
    # Python scalars (tolist) then one array: for 4n x 6 this is about twice as fast as numpy's
    # column-wise small-array operations, and it works for AutoDiffXd scalars unchanged.
    values = s.tolist()
    inv_f = 1.0 / f
    inv_fd = 1.0 / (f * d)
    entries = []
    for i in range(0, len(values), 4):
        Lx, Rx, Ly, Ry = values[i : i + 4]
        inv_Z = (Lx - Rx) * inv_fd
        m = 0.5 * (Lx + Rx)
        a = -f * inv_Z
        zero = 0.0 * a
        # Rows Lx, Rx, Ly, Ry of this point, flat.
        entries += (
            a, zero, Lx * inv_Z, Lx * Ly * inv_f, -f - Lx * m * inv_f, Ly,
            a, zero, Rx * inv_Z, Rx * Ly * inv_f, -f - Rx * m * inv_f, Ly,
            zero, a, Ly * inv_Z, f + Ly * Ly * inv_f, -Ly * m * inv_f, -m,
            zero, a, Ry * inv_Z, f + Ry * Ly * inv_f, -Ry * m * inv_f, -m,
        )  # fmt: skip
    return np.array(entries, dtype=s.dtype).reshape(len(values), 6)


def mono_interaction_matrix(s, Z, f):
    """The monocular interaction matrix (2n x 6) at features ``s`` (2n) and depths ``Z`` (n).

    Paper eqs. 13-15 as corrected in MODEL_NOTES; the depths are not measurable with one camera, so
    the caller decides where they come from (desired, true, ...).
    """
    x, y = s[0::2], s[1::2]
    inv_Z = 1.0 / np.asarray(Z)
    dtype = object if object in (s.dtype, inv_Z.dtype) else float  # numpy dtypes compare to object
    J = _zeros((len(s), 6), dtype)
    J[0::2, 0] = J[1::2, 1] = -f * inv_Z
    J[0::2, 2] = x * inv_Z
    J[1::2, 2] = y * inv_Z
    J[0::2, 3] = x * y / f
    J[1::2, 3] = (f * f + y * y) / f
    J[0::2, 4] = -(f * f + x * x) / f
    J[1::2, 4] = -x * y / f
    J[0::2, 5] = y
    J[1::2, 5] = -x
    return J


# --------------------------------------------------------------------------------------------------
# The pseudo-inverse law
# --------------------------------------------------------------------------------------------------


def singular_value_ratio(J):
    """``sigma_min / sigma_max`` of J's values (0 for a zero matrix). Float result."""
    values_J = values(J)
    sigma = np.linalg.svd(values_J, compute_uv=False)
    return float(sigma[-1] / sigma[0]) if sigma[0] > 0.0 else 0.0


def pseudo_inverse_apply(J, e, rank_tolerance):
    """``J^+ e``, or None when ``sigma_min / sigma_max`` of J is below ``rank_tolerance``.

    A rank-deficient Jacobian is refused, never silently inverted. Float arrays go through one SVD
    (Moore-Penrose; the singular values give the rank check); AutoDiffXd arrays through the normal
    equations ``(J^T J)^-1 J^T e``, which equal it for full column rank and are differentiable.
    """
    if _is_float_array(J) and _is_float_array(e):
        # LAPACK's divide-and-conquer SVD called directly: numpy's wrapper costs as much again.
        U, sigma, Vt, info = lapack.dgesdd(J, compute_uv=1, full_matrices=0)
        if info != 0 or not sigma[-1] >= rank_tolerance * sigma[0] or sigma[0] == 0.0:
            return None
        return Vt.T @ ((U.T @ e) / sigma)
    if singular_value_ratio(J) < rank_tolerance:
        return None
    JT = J.T
    return drake_math.inv(JT @ J) @ (JT @ e)
