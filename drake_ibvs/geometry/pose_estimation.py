"""The pose of a known point set from one image: the monocular baseline's depth estimate.

One camera cannot measure depth, but a target of known geometry (``p_OP``, n x 3) fixes it: the
pose X_CO that reprojects the model onto the measured image points gives every point's depth.
Image points are the package's monocular convention (``image_model.mono_project``): metric
image-plane coordinates ``x = f X / Z``, ``y = f Y / Z`` of ``p_CoP_C = (X, Y, Z) = R_CO p_OP +
p_CoOo_C``, in the feature order ``s = (x1, y1, ..., xn, yn)``.

The estimate minimises the reprojection error ``sum_i |proj(p_CP_i) - s_i|^2`` (the maximum
likelihood estimate under independent isotropic Gaussian image noise) with scipy's
Levenberg-Marquardt (``least_squares(method="lm")``, MINPACK) and the analytic Jacobian. The
unknown is a correction ``xi = (delta, phi)`` at a seed pose X_CO^0::

    p_CP(xi) = exp([phi]x) p_CP^0 + delta,    i.e.  X_CO(xi) = (exp([phi]x), delta) X_CO^0,

a chart of SE(3) centred at the seed whose differential at 0 is the twist (v, w) = (delta, phi)
acting on the points in C; at xi = 0 the residual's Jacobian is ``-L(s, Z)``, minus the monocular
interaction matrix (a camera twist V moves the points by ``-v - w x p``). The rotation uses the
SE(3) exponential's coefficients of ``se3`` (exact, with their small-angle series).

Seeds. Tracking seeds each sample with the previous estimate. Without one (the first sample):
the desired pose X_CO* (known a priori, as ``mono_desired`` assumes) and, where the points allow
it, a linear estimate: a homography (DLT, Hartley-normalised) for >= 4 coplanar points, the
camera matrix's DLT for >= 6 non-coplanar ones; each is refined and the lowest residual wins.

Ambiguity. Three points (the paper's experiment) give six equations for six unknowns: up to four
poses (the P3P solutions) reproject them exactly, and the residual cannot tell them apart. The
refinement converges to the solution in whose basin the seed lies: tracking from the previous
estimate follows the solution it started on (the true one, when the first seed, X_CO*, is nearer
to it, as it is near the goal). Four or more coplanar points in general position, or six or more
points in general position, fix the pose uniquely (with a closed form); four or five non-coplanar
points generically do too, with no closed form here (the seed starts the refinement).

Noise. With independent image noise of standard deviation sigma per coordinate, the estimate's
error in the chart at the true pose has, to first order, the covariance ``sigma^2 (J^T J)^-1``
(J the residual's Jacobian, 2n x 6), and it scales linearly with sigma (tests/systems/
test_pose_estimation.py measures both). Float only.
"""

import dataclasses

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix
from scipy.optimize import least_squares

from drake_ibvs.geometry.se3 import _screw_coefficients

# Points are coplanar when their spread off their best-fit plane is below this fraction of their
# largest spread (the homography then applies; round-off of a planar target is ~1e-16).
COPLANAR_TOLERANCE = 1e-9
# Levenberg-Marquardt's tolerances: the refinement runs to round-off (an exact image gives the
# pose to ~1e-15), so finite differences of the loop through it stay accurate.
SOLVER_TOLERANCE = 1e-15
# The most residual evaluations of one refinement (a converging refinement from a previous
# sample's estimate needs fewer than ten).
MAX_EVALUATIONS = 100


@dataclasses.dataclass(frozen=True)
class PoseEstimate:
    """The pose of the target in the camera frame from one image.

    Attributes:
        R_CO: (3, 3) the rotation of O in C.
        p_CO: (3,) ``p_CoOo_C`` (m).
        depths: (n,) the points' depths Z along the optical axis (m).
        rms_residual: sqrt(mean over the 2n coordinates of the squared reprojection residual) (m
            on the image plane).
        converged: the solver met its tolerance within its evaluation budget.
        evaluations: residual evaluations used.
    """

    R_CO: np.ndarray
    p_CO: np.ndarray
    depths: np.ndarray
    rms_residual: float
    converged: bool
    evaluations: int

    @property
    def X_CO(self) -> RigidTransform:
        return RigidTransform(RotationMatrix(self.R_CO), self.p_CO)

    @property
    def pose_vector(self) -> np.ndarray:
        """``[qw, qx, qy, qz, px, py, pz]`` of X_CO."""
        q = RotationMatrix(self.R_CO).ToQuaternion()
        return np.concatenate([[q.w(), q.x(), q.y(), q.z()], self.p_CO])

    def failure(self, min_depth: float, max_rms_residual: float) -> str | None:
        """Why this estimate cannot be used (a sentence), or None: the solver did not converge, a
        point is nearer than ``min_depth`` (m), or the rms residual is above ``max_rms_residual``
        (m on the image plane)."""
        if not self.converged:
            return (
                f"the pose estimate did not converge in {self.evaluations} evaluations "
                f"(rms reprojection residual {self.rms_residual:.3g} m)"
            )
        i = int(np.argmin(self.depths))
        if not self.depths[i] > min_depth:
            return (
                f"the pose estimate puts target point {i + 1} at depth Z = {self.depths[i]:.4g} m, "
                f"nearer than camera.min_depth = {min_depth:g} m"
            )
        if not self.rms_residual <= max_rms_residual:
            return (
                f"the pose estimate's rms reprojection residual {self.rms_residual:.3g} m is above "
                f"the bound {max_rms_residual:.3g} m (the image is not the target's)"
            )
        return None


def pose_from_vector(x) -> tuple:
    """``(R_CO, p_CO)`` of a pose 7-vector ``[q; p]`` (the quaternion is normalised)."""
    x = np.asarray(x, dtype=float)
    q = x[:4] / np.linalg.norm(x[:4])
    return RotationMatrix(Quaternion(q)).matrix(), x[4:].copy()


def project(p_OP, R_CO, p_CO, f) -> np.ndarray:
    """Monocular features ``(x1, y1, ...)`` (2n) of the model points seen from X_CO."""
    p_CP = np.asarray(p_OP, dtype=float) @ np.asarray(R_CO).T + p_CO
    return (f * p_CP[:, :2] / p_CP[:, 2:]).reshape(-1)


def _exp_and_left_jacobian(phi):
    """(exp([phi]x), SO(3)'s left Jacobian J_l(phi)), 3 x 3 each, with se3's screw coefficients
    (Python scalars: on 3 x 3 they are several times faster than numpy's small-array calls)."""
    wx, wy, wz = float(phi[0]), float(phi[1]), float(phi[2])
    half_cos, half_sinc, a, b = _screw_coefficients(wx * wx + wy * wy + wz * wz)
    c = 2.0 * half_cos * half_sinc  # sin(theta) / theta
    # [phi]x^2 = phi phi^T - theta^2 I.
    xx, yy, zz, xy, xz, yz = wx * wx, wy * wy, wz * wz, wx * wy, wx * wz, wy * wz
    K2 = ((-yy - zz, xy, xz), (xy, -xx - zz, yz), (xz, yz, -xx - yy))
    K = ((0.0, -wz, wy), (wz, 0.0, -wx), (-wy, wx, 0.0))

    def matrix(k1, k2):
        return np.array([
            [(i == j) + k1 * K[i][j] + k2 * K2[i][j] for j in range(3)] for i in range(3)
        ])  # fmt: skip

    return matrix(c, a), matrix(a, b)


class _Refinement:
    """The residual and its Jacobian in the chart at one seed (``fun`` and ``jac`` of
    ``least_squares``; the Jacobian reuses the residual's evaluation at the same point).

    The solver's coordinates are ``z = xi + 1``: MINPACK's step test is relative to ``|z|``, and a
    seed is often exact (xi = 0 when the loop has converged), where a relative test on xi never
    holds; offset by one it is an absolute test on the step (m and rad).
    """

    OFFSET = 1.0

    def __init__(self, p_CP_seed, s, f):
        self.p0 = p_CP_seed
        self.s = s
        self.f = f
        self._z = None

    def fun(self, z):
        x = z - self.OFFSET
        R, J_l = _exp_and_left_jacobian(x[3:])
        q = self.p0 @ R.T  # exp([phi]x) p0
        p = q + x[:3]
        inv_Z = 1.0 / p[:, 2]
        uv = p[:, :2] * inv_Z[:, None]  # (X/Z, Y/Z)
        self._z, self._state = z.copy(), (R, J_l, q, inv_Z, uv)
        return self.f * uv.reshape(-1) - self.s

    def jac(self, z):
        if self._z is None or not np.array_equal(z, self._z):
            self.fun(z)
        _, J_l, q, inv_Z, uv = self._state
        n = len(q)
        fz = self.f * inv_Z
        u, v = uv[:, 0], uv[:, 1]
        q1, q2, q3 = q[:, 0], q[:, 1], q[:, 2]
        # Rows per point: d_x = (f/Z)(1, 0, -u), d_y = (f/Z)(0, 1, -v) (d proj / d p); d p / d delta
        # = I and d p / d phi = -[q]x J_l(phi), where d^T [q]x = (d x q)^T.
        J = np.zeros((n, 2, 6))
        J[:, 0, 0] = J[:, 1, 1] = fz
        J[:, 0, 2] = -fz * u
        J[:, 1, 2] = -fz * v
        J[:, 0, 3] = -fz * u * q2
        J[:, 0, 4] = fz * (u * q1 + q3)
        J[:, 0, 5] = -fz * q2
        J[:, 1, 3] = -fz * (q3 + v * q2)
        J[:, 1, 4] = fz * v * q1
        J[:, 1, 5] = fz * q1
        J = J.reshape(2 * n, 6)
        J[:, 3:] = J[:, 3:] @ J_l
        return J

    def pose(self, z):
        """(exp([phi]x), delta) at the solver's z."""
        x = z - self.OFFSET
        return _exp_and_left_jacobian(x[3:])[0], x[:3]


def residual_jacobian(p_OP, R_CO, p_CO, f) -> np.ndarray:
    """The reprojection residual's Jacobian (2n x 6) in the chart at X_CO, at xi = 0 (equal to
    ``-mono_interaction_matrix`` at the projected features and true depths)."""
    p_CP = np.asarray(p_OP, dtype=float) @ np.asarray(R_CO).T + p_CO
    refinement = _Refinement(p_CP, np.zeros(2 * len(p_CP)), f)
    return refinement.jac(np.full(6, refinement.OFFSET))


def refine_pose(p_OP, s, f, R_seed, p_seed, max_evaluations: int = MAX_EVALUATIONS):
    """The pose minimising the reprojection error, by Levenberg-Marquardt from a seed X_CO^0.

    Args:
        p_OP: (n, 3) the model points in O (m), n >= 3.
        s: (2n,) the measured features ``(x1, y1, ...)`` (m on the image plane).
        f: the focal length (m).
        R_seed, p_seed: the seed's R_CO (3, 3) and p_CO (3,).
        max_evaluations: the solver's budget of residual evaluations.

    Returns:
        a ``PoseEstimate``.
    """
    p_OP = np.asarray(p_OP, dtype=float)
    s = np.asarray(s, dtype=float)
    R_seed = np.asarray(R_seed, dtype=float)
    p_CP_seed = p_OP @ R_seed.T + p_seed
    refinement = _Refinement(p_CP_seed, s, f)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        solution = least_squares(
            refinement.fun,
            np.full(6, refinement.OFFSET),
            jac=refinement.jac,
            method="lm",
            xtol=SOLVER_TOLERANCE,
            ftol=SOLVER_TOLERANCE,
            gtol=SOLVER_TOLERANCE,
            max_nfev=max_evaluations,
        )
    R_correction, delta = refinement.pose(solution.x)
    R = R_correction @ R_seed  # orthonormal to round-off (a tracker stores it as a quaternion)
    p = R_correction @ p_seed + delta
    p_CP = p_OP @ R.T + p
    residual = project(p_OP, R, p, f) - s
    finite = bool(np.all(np.isfinite(residual)))
    return PoseEstimate(
        R_CO=R,
        p_CO=p,
        depths=p_CP[:, 2],
        rms_residual=float(np.sqrt(np.mean(residual**2))) if finite else float("inf"),
        converged=bool(solution.status > 0) and finite,
        evaluations=int(solution.nfev),
    )


# ---- linear initialisation ------------------------------------------------------------------------


def is_coplanar(p_OP) -> bool:
    """Whether the points lie on one plane (always, for three)."""
    centred = np.asarray(p_OP, dtype=float) - np.mean(p_OP, axis=0)
    sigma = np.linalg.svd(centred, compute_uv=False)
    return len(sigma) < 3 or sigma[2] <= COPLANAR_TOLERANCE * sigma[0]


def _normalising_transform(points):
    """Hartley's similarity (k+1 x k+1) taking points (n, k) to zero mean and mean norm sqrt(k)."""
    k = points.shape[1]
    centre = points.mean(axis=0)
    scale = np.sqrt(k) / np.mean(np.linalg.norm(points - centre, axis=1))
    T = np.eye(k + 1)
    T[:k, :k] *= scale
    T[:k, k] = -scale * centre
    return T


def _dlt(model, image):
    """The (3 x k+1) projective map ``image ~ M model`` (homogeneous) by normalised DLT."""
    n, k = model.shape
    T_model, T_image = _normalising_transform(model), _normalising_transform(image)
    X = np.hstack([model, np.ones((n, 1))]) @ T_model.T
    u = np.hstack([image, np.ones((n, 1))]) @ T_image.T
    zeros = np.zeros_like(X)
    A = np.vstack([
        np.hstack([X, zeros, -u[:, :1] * X]),
        np.hstack([zeros, X, -u[:, 1:2] * X]),
    ])  # fmt: skip
    M = np.linalg.svd(A)[2][-1].reshape(3, k + 1)
    return np.linalg.solve(T_image, M @ T_model)


def _nearest_rotation(M):
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1.0, 1.0, -1.0]) @ Vt
    return R


def linear_pose(p_OP, s, f):
    """A closed-form pose ``(R_CO, p_CO)`` from exact or near-exact features, or None.

    A homography for >= 4 coplanar points (``H ~ [r1 r2 t]`` in the plane's frame), the camera
    matrix's DLT for >= 6 non-coplanar points (``P ~ [R | t]``); None for fewer points, where a
    seed is needed. The result is exact for exact features, and a seed for ``refine_pose``
    otherwise.
    """
    p_OP = np.asarray(p_OP, dtype=float)
    n = len(p_OP)
    image = np.asarray(s, dtype=float).reshape(n, 2) / f  # normalised image coordinates
    if is_coplanar(p_OP):
        if n < 4:
            return None
        centre = p_OP.mean(axis=0)
        axes = np.linalg.svd(p_OP - centre)[2]  # rows: the plane's x, y and its normal
        if np.linalg.det(axes) < 0:
            axes[2] = -axes[2]
        plane = (p_OP - centre) @ axes[:2].T
        H = _dlt(plane, image)
        H /= 0.5 * (np.linalg.norm(H[:, 0]) + np.linalg.norm(H[:, 1]))
        if H[2, 2] < 0:  # the plane's centre in front of the camera
            H = -H
        R_CPi = _nearest_rotation(np.column_stack([H[:, 0], H[:, 1], np.cross(H[:, 0], H[:, 1])]))
        R = R_CPi @ axes
        return R, H[:, 2] - R @ centre
    if n < 6:
        return None
    P = _dlt(p_OP, image)
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    R = _nearest_rotation(P[:, :3])
    scale = np.mean(np.linalg.svd(P[:, :3], compute_uv=False))
    return R, P[:, 3] / scale


def estimate_pose(p_OP, s, f, seeds, *, linear: bool = True, max_evaluations=MAX_EVALUATIONS):
    """The best of the refinements from each seed (and, with ``linear``, from ``linear_pose``).

    Best: every depth positive first, then the lowest rms residual; ties keep the earlier seed.

    Args:
        seeds: a sequence of ``(R_CO, p_CO)`` (the previous estimate, the desired pose, ...).
        linear: also refine from the closed-form pose where the points allow one.

    Returns:
        a ``PoseEstimate``.
    """
    seeds = list(seeds)
    if linear:
        closed_form = linear_pose(p_OP, s, f)
        if closed_form is not None:
            seeds.append(closed_form)
    if not seeds:
        raise ValueError("estimate_pose needs a seed (or linear=True with enough points)")
    best = None
    for R, p in seeds:
        estimate = refine_pose(p_OP, s, f, R, p, max_evaluations)
        key = (not bool(np.all(estimate.depths > 0.0)), estimate.rms_residual)
        if best is None or key < best[0]:
            best = (key, estimate)
    return best[1]
