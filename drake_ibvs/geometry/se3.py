"""Rotations, poses and the exact SE(3) exponential of a held body twist.

Poses as 7-vectors use Drake's floating-body layout ``[qw, qx, qy, qz, px, py, pz]`` for X_WC;
twists are ``V = (v, w)``, translation first, the body velocity expressed in C (the paper's order;
Drake's ``SpatialVelocity`` is ``[w; v]``). Works on floats and ``AutoDiffXd`` (except where a
docstring says "float only").
"""

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform

from drake_ibvs.geometry.scalars import batch_rows, cos, scalar_value, sin, sqrt

# Below this squared rotation angle, the SE(3) exponential uses its Taylor series: the closed forms
# divide by the angle, and AutoDiffXd's sqrt has NaN derivatives at 0.
_SMALL_ANGLE_SQUARED = 1e-8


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
    the loop). ``integrate_body_twist_batch`` evaluates the same equations on a batch.
    """
    V = np.asarray(V_C).tolist()
    x = np.asarray(x_WC).tolist()
    return np.array(_integrate_components(x, V, dt, _screw_coefficients, sqrt))


def integrate_body_twist_batch(x_WC, V_C, dt):
    """``integrate_body_twist`` of B poses (B, 7) and twists (B, 6) at once: (B, 7). Float only.

    The same equations (``_integrate_components``) on numpy arrays of the B samples; the small-angle
    series is chosen per sample. The result is the transpose of a contiguous (7, B) array, and
    inputs laid out that way are read without a copy (see ``batch_rows``).
    """
    out = _integrate_components(
        batch_rows(x_WC), batch_rows(V_C), dt, _screw_coefficients_batch, np.sqrt
    )
    return np.stack(out).T


def _screw_coefficients(theta2):
    """``(cos(theta/2), sin(theta/2)/theta, (1-cos theta)/theta^2, (theta-sin theta)/theta^3)``."""
    if scalar_value(theta2) < _SMALL_ANGLE_SQUARED:
        return _screw_series(theta2)
    theta = sqrt(theta2)
    return _screw_closed_form(theta2, theta, cos, sin)


def _screw_coefficients_batch(theta2):
    """``_screw_coefficients`` of an array of squared angles (the series where they are small)."""
    small = theta2 < _SMALL_ANGLE_SQUARED
    series = _screw_series(theta2)
    if small.all():
        return series
    safe2 = np.where(small, 1.0, theta2)  # the closed forms divide by theta
    closed = _screw_closed_form(safe2, np.sqrt(safe2), np.cos, np.sin)
    return tuple(np.where(small, a, b) for a, b in zip(series, closed, strict=True))


def _screw_series(theta2):
    # Taylor series, exact to O(theta^6).
    half_cos = 1.0 - theta2 / 8.0 + theta2 * theta2 / 384.0  # cos(theta/2)
    half_sinc = 0.5 - theta2 / 48.0 + theta2 * theta2 / 3840.0  # sin(theta/2) / theta
    a = 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0  # (1 - cos theta) / theta^2
    b = 1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0  # (theta - sin theta) / theta^3
    return half_cos, half_sinc, a, b


def _screw_closed_form(theta2, theta, cos, sin):
    half_cos = cos(0.5 * theta)
    half_sinc = sin(0.5 * theta) / theta
    a = (1.0 - cos(theta)) / theta2
    b = (theta - sin(theta)) / (theta2 * theta)
    return half_cos, half_sinc, a, b


def _integrate_components(x, V, dt, screw_coefficients, sqrt):
    """The SE(3) exponential on the components of x (7) and V (6): Python scalars, AutoDiffXd or
    arrays of a batch alike (arithmetic only). Returns the 7 components of the new pose."""
    vx, vy, vz = V[0] * dt, V[1] * dt, V[2] * dt
    px, py, pz = V[3] * dt, V[4] * dt, V[5] * dt  # phi = w dt
    theta2 = px * px + py * py + pz * pz
    half_cos, half_sinc, a, b = screw_coefficients(theta2)
    # The screw's chord in the start frame: (I + a [phi]x + b [phi]x^2) v dt (SO(3)'s left Jacobian).
    cx, cy, cz = py * vz - pz * vy, pz * vx - px * vz, px * vy - py * vx  # phi x v dt
    ccx, ccy, ccz = py * cz - pz * cy, pz * cx - px * cz, px * cy - py * cx  # phi x (phi x v dt)
    dp = (vx + a * cx + b * ccx, vy + a * cy + b * ccy, vz + a * cz + b * ccz)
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
    return out


def points_in_camera(x_WC, p_WP):
    """Positions ``p_CoP_C`` (n x 3) of world points ``p_WP`` (n x 3) seen from the pose x_WC."""
    # p_CP = R_WC^T (p_WP - p_WC), in Python scalars (see rotation_from_quaternion).
    x_WC = np.asarray(x_WC)
    out = _points_in_camera_components(x_WC.tolist(), p_WP)
    return np.array(out, dtype=object if x_WC.dtype == object else float).reshape(-1, 3)


def points_in_camera_batch(x_WC, p_WP):
    """``points_in_camera`` from B poses (B, 7) at once: (B, n, 3), a view of a contiguous (n, 3, B)
    array (see ``batch_rows``). Float only."""
    x = batch_rows(x_WC)
    out = _points_in_camera_components(x, p_WP)
    return np.stack(out).reshape(-1, 3, len(x[0])).transpose(2, 0, 1)


def _points_in_camera_components(x, p_WP):
    """``R_WC^T (p_WP - p_WC)`` of every point, flat (X1, Y1, Z1, ...), from the pose's components
    (Python scalars, AutoDiffXd or arrays of a batch)."""
    R = _rotation_rows(x)
    px, py, pz = x[4], x[5], x[6]
    out = []
    for X, Y, Z in np.asarray(p_WP).tolist():
        dx, dy, dz = X - px, Y - py, Z - pz
        out += (
            R[0][0] * dx + R[1][0] * dy + R[2][0] * dz,
            R[0][1] * dx + R[1][1] * dy + R[2][1] * dz,
            R[0][2] * dx + R[1][2] * dy + R[2][2] * dz,
        )
    return out
