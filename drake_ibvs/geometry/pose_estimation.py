"""The pose of a known point set from one image: the monocular baseline's depth estimate.

One camera cannot measure depth, but a target of known geometry (``p_OP``, n x 3) fixes it: the
pose X_CO that reprojects the model onto the measured image points gives every point's depth.
Image points are the package's monocular convention (``image_model.mono_project``): metric
image-plane coordinates ``x = f X / Z``, ``y = f Y / Z`` of ``p_CoP_C = (X, Y, Z) = R_CO p_OP +
p_CoOo_C``, in the feature order ``s = (x1, y1, ..., xn, yn)``.

The estimate minimises the reprojection error ``sum_i |proj(p_CP_i) - s_i|^2`` (the maximum
likelihood estimate under independent isotropic Gaussian image noise) by Levenberg-Marquardt with
the analytic Jacobian. The unknown is a correction ``xi = (delta, phi)`` at a seed pose X_CO^0::

    p_CP(xi) = exp([phi]x) p_CP^0 + delta,    i.e.  X_CO(xi) = (exp([phi]x), delta) X_CO^0,

a chart of SE(3) centred at the seed whose differential at 0 is the twist (v, w) = (delta, phi)
acting on the points in C; at xi = 0 the residual's Jacobian is ``-L(s, Z)``, minus the monocular
interaction matrix (a camera twist V moves the points by ``-v - w x p``). The rotation uses the
SE(3) exponential's coefficients of ``se3`` (exact, with their small-angle series).

One solver for one image and for B images: ``refine_pose_batch`` runs the iteration on every
sample at once (numpy over the batch axis; per-sample damping, acceptance and convergence, and a
sample that has converged leaves the active set), and ``refine_pose`` is its B = 1 case. Every
operation acts on each sample's rows alone, so a sample's iterates do not depend on the batch it is
in. The iteration (Nielsen's damping schedule, Madsen, Nielsen & Tingleff, "Methods for non-linear
least squares problems", 2004, sec. 3.2): solve ``(J^T J + mu I) h = -J^T r``, try ``xi + h``,
keep it if the cost drops (then mu shrinks by up to 3, by the gain ratio), else grow mu. It runs
to round-off (an exact image gives the pose to ~1e-15, which finite differences of the loop rely
on): a sample has converged when its next step is below ``SOLVER_TOLERANCE`` in absolute terms (m
and rad; the step is not taken), or when a step is rejected and the cost cannot decrease further
(the predicted decrease is below ``SOLVER_TOLERANCE`` of the cost, or the residual is at
round-off, eps (f + |s|) per coordinate); it gives up, not converged, at its budget of residual
evaluations. A trial step with a non-finite residual (a point at Z = 0) is rejected like one that
raises the cost; a seed whose residual is not finite is not refined (not converged, rms inf).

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
from pydrake.math import RigidTransform, RotationMatrix

from drake_ibvs.geometry.se3 import _screw_coefficients_batch

# Points are coplanar when their spread off their best-fit plane is below this fraction of their
# largest spread (the homography then applies; round-off of a planar target is ~1e-16).
COPLANAR_TOLERANCE = 1e-9
# Levenberg-Marquardt's tolerance: on the step (m and rad, absolute: a seed is often exact, xi = 0
# when the loop has converged, where a relative test never holds) and on a rejected step's
# predicted decrease relative to the cost. The refinement runs to round-off (an exact image gives
# the pose to ~1e-15), so finite differences of the loop through it stay accurate.
SOLVER_TOLERANCE = 1e-15
# The most residual evaluations of one refinement (a converging refinement from a previous
# sample's estimate needs fewer than ten).
MAX_EVALUATIONS = 100
# The first damping as a fraction of the largest diagonal entry of J^T J: nearly Gauss-Newton (a
# seed from the previous sample is close, and the three points' J^T J can have a condition number
# of 1e10); a seed far off costs about ten rejected steps (mu grows by 2, 4, 8, ... on each).
INITIAL_DAMPING = 1e-12
_EPS = np.finfo(float).eps
_IDENTITY = np.eye(3).reshape(9)  # row-major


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
        """Why this estimate cannot be used (a sentence), or None: ``PoseEstimates.failures``'s
        rule (the solver did not converge, a point is nearer than ``min_depth`` (m), or the rms
        residual is above ``max_rms_residual`` (m on the image plane))."""
        return PoseEstimates.stack([self]).failures(min_depth, max_rms_residual)[1][0]


@dataclasses.dataclass(frozen=True)
class PoseEstimates:
    """The poses of the target in the camera frame from B images (``PoseEstimate``'s fields with
    a leading batch axis).

    Attributes:
        R_CO: (B, 3, 3).
        p_CO: (B, 3) (m).
        depths: (B, n) (m).
        rms_residual: (B,) (m on the image plane; inf where the residual is not finite).
        converged: (B,) bool.
        evaluations: (B,) int.
    """

    R_CO: np.ndarray
    p_CO: np.ndarray
    depths: np.ndarray
    rms_residual: np.ndarray
    converged: np.ndarray
    evaluations: np.ndarray

    def __len__(self) -> int:
        return len(self.rms_residual)

    def __getitem__(self, b) -> PoseEstimate:
        return PoseEstimate(
            R_CO=self.R_CO[b].copy(),
            p_CO=self.p_CO[b].copy(),
            depths=self.depths[b].copy(),
            rms_residual=float(self.rms_residual[b]),
            converged=bool(self.converged[b]),
            evaluations=int(self.evaluations[b]),
        )

    @staticmethod
    def stack(estimates) -> "PoseEstimates":
        """The batch of a sequence of ``PoseEstimate``."""
        fields = [f.name for f in dataclasses.fields(PoseEstimate)]
        return PoseEstimates(
            **{name: np.array([getattr(e, name) for e in estimates]) for name in fields}
        )

    def take(self, index) -> "PoseEstimates":
        """The estimates at ``index`` (an integer array or a mask over the batch)."""
        return PoseEstimates(
            **{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)}
        )

    @property
    def pose_vectors(self) -> np.ndarray:
        """(B, 7) ``[qw, qx, qy, qz, px, py, pz]`` of every X_CO (``PoseEstimate.pose_vector``)."""
        return np.concatenate([_quaternions(self.R_CO), self.p_CO], axis=1)

    def failures(self, min_depth: float, max_rms_residual: float) -> tuple:
        """Which estimates can be used, and why the others cannot.

        An estimate is refused when the solver did not converge, else when a point is nearer than
        ``min_depth`` (m), else when the rms residual is above ``max_rms_residual`` (m on the
        image plane).

        Returns:
            ``(ok, reasons)``: ok (B,) bool, and per sample a sentence (None where ok).
        """
        nearest_depth = self.depths.min(axis=1)  # NaN if any is
        not_converged = ~self.converged
        too_near = self.converged & ~(nearest_depth > min_depth)
        too_far_off = self.converged & ~too_near & ~(self.rms_residual <= max_rms_residual)
        ok = ~(not_converged | too_near | too_far_off)
        reasons = [None] * len(self)
        if ok.all():
            return ok, reasons
        nearest = np.argmin(self.depths, axis=1)  # the first NaN, if any
        for b in np.flatnonzero(not_converged):
            reasons[b] = (
                f"the pose estimate did not converge in {self.evaluations[b]} evaluations "
                f"(rms reprojection residual {self.rms_residual[b]:.3g} m)"
            )
        for b in np.flatnonzero(too_near):
            reasons[b] = (
                f"the pose estimate puts target point {nearest[b] + 1} at depth "
                f"Z = {self.depths[b, nearest[b]]:.4g} m, nearer than camera.min_depth = "
                f"{min_depth:g} m"
            )
        for b in np.flatnonzero(too_far_off):
            reasons[b] = (
                f"the pose estimate's rms reprojection residual {self.rms_residual[b]:.3g} m is "
                f"above the bound {max_rms_residual:.3g} m (the image is not the target's)"
            )
        return ok, reasons


def _quaternions(R):
    """(B, 4) ``[w, x, y, z]`` of rotation matrices (B, 3, 3): Drake's
    ``RotationMatrix.ToQuaternion`` (simbody's branches on the largest of the trace and the
    diagonal, then w >= 0 and unit norm), on the batch."""
    # The entries: M21 - M12, M02 - M20, M10 - M01 | M01 + M10, M02 + M20, M12 + M21 | M00, M11,
    # M22.
    M = R.reshape(-1, 9)[:, _QUATERNION_GATHER]
    diagonal = M[:, 12:]
    trace = diagonal[:, 0] + diagonal[:, 1] + diagonal[:, 2]
    entries = [
        (1.0 + trace)[:, None],
        M[:, :3] - M[:, 3:6],
        1.0 - (trace[:, None] - 2.0 * diagonal),
        M[:, 6:9] + M[:, 9:12],
    ]
    entries = np.concatenate(entries, axis=1)
    # The branch: 0 where the trace is the largest, else 1 + the index of the largest diagonal
    # (the first of equals, as Drake's comparisons pick).
    branch = np.argmax(np.concatenate([trace[:, None], diagonal], axis=1), axis=1)
    q = entries[np.arange(len(R))[:, None], _QUATERNION_ENTRIES[branch]]
    return q * (np.where(q[:, 0] < 0.0, -1.0, 1.0) / np.sqrt(_squared_norms(q)))[:, None]


_QUATERNION_GATHER = np.array([7, 2, 3, 5, 6, 1, 1, 2, 5, 3, 6, 7, 0, 4, 8])
# Per branch, the entries (1 + trace, the three differences, the three 1 - (trace - 2 Mii), the
# three sums) that are (w, x, y, z).
_QUATERNION_ENTRIES = np.array([[0, 1, 2, 3], [1, 4, 7, 8], [2, 7, 5, 9], [3, 8, 9, 6]])


def _squared_norms(q):
    """(B,) squared norms of quaternions (B, 4) ``[w, x, y, z]``, summed as Eigen's packets do
    (``(x^2 + z^2) + (y^2 + w^2)``: Drake's results to the last bit, mostly)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return (x * x + z * z) + (y * y + w * w)


def poses_from_vectors(x) -> tuple:
    """``(R_CO (B, 3, 3), p_CO (B, 3))`` of pose 7-vectors ``[q; p]`` (B, 7) (each quaternion is
    normalised; Drake's quaternion-to-matrix formula)."""
    x = np.asarray(x, dtype=float)
    q = x[:, :4] / np.sqrt(_squared_norms(x[:, :4]))[:, None]
    # Q[i, j] = (2 q_i / |q|^2) q_j; R's entries are (I + S1 Q[first]) + S2 Q[second].
    Q = ((2.0 / _squared_norms(q))[:, None] * q)[:, :, None] * q[:, None, :]
    Q = Q.reshape(-1, 16)
    R = (_IDENTITY + _ROTATION_S1 * Q[:, _ROTATION_FIRST]) + _ROTATION_S2 * Q[:, _ROTATION_SECOND]
    return R.reshape(-1, 3, 3), x[:, 4:].copy()


# Drake's QuaternionToRotationMatrix, row-major, with s = 2 / |q|^2 and q = (w, x, y, z) at flat
# indices Q[4 i + j] = (s q_i) q_j: m00 = 1 - syy - szz, m01 = sxy - swz, m02 = sxz + swy, m10 =
# sxy + swz, m11 = 1 - sxx - szz, m12 = syz - swx, m20 = sxz - swy, m21 = syz + swx, m22 = 1 - sxx
# - syy (the signs S1, S2 and the entries' indices of each term).
_ROTATION_S1 = np.array([-1.0, 1.0, 1.0, 1.0, -1.0, 1.0, 1.0, 1.0, -1.0])
_ROTATION_S2 = np.array([-1.0, -1.0, 1.0, 1.0, -1.0, -1.0, -1.0, 1.0, -1.0])
_ROTATION_FIRST = np.array([10, 9, 13, 9, 5, 14, 13, 14, 5])
_ROTATION_SECOND = np.array([15, 12, 8, 12, 15, 4, 8, 4, 10])


def pose_from_vector(x) -> tuple:
    """``(R_CO, p_CO)`` of a pose 7-vector ``[q; p]`` (the quaternion is normalised)."""
    R, p = poses_from_vectors(np.asarray(x, dtype=float)[None])
    return R[0], p[0]


def _points_in_camera(p_OP, R_CO, p_CO) -> np.ndarray:
    """(B, n, 3) ``p_CoP_C`` of the model points seen from B poses."""
    return np.asarray(p_OP, dtype=float) @ R_CO.transpose(0, 2, 1) + p_CO[:, None, :]


def _image(p_CP, f) -> np.ndarray:
    """(B, 2n) monocular features of points in C (B, n, 3)."""
    return (f * p_CP[..., :2] / p_CP[..., 2:]).reshape(len(p_CP), -1)


def project_batch(p_OP, R_CO, p_CO, f) -> np.ndarray:
    """Monocular features (B, 2n) of the model points seen from B poses (R_CO (B, 3, 3), p_CO
    (B, 3))."""
    return _image(_points_in_camera(p_OP, np.asarray(R_CO), np.asarray(p_CO)), f)


def project(p_OP, R_CO, p_CO, f) -> np.ndarray:
    """Monocular features ``(x1, y1, ...)`` (2n) of the model points seen from X_CO."""
    return project_batch(p_OP, np.asarray(R_CO)[None], np.asarray(p_CO)[None], f)[0]


# The skew matrix [phi]x, row-major, as phi @ _SKEW (each entry is +-1 times one component: exact).
_SKEW = np.zeros((3, 9))
_SKEW[2, 1] = _SKEW[1, 6] = _SKEW[0, 5] = -1.0
_SKEW[1, 2] = _SKEW[2, 3] = _SKEW[0, 7] = 1.0


def _so3_terms(phi):
    """The terms of exp([phi]x) and J_l(phi) for rotation vectors phi (B, 3): ``[phi]x`` and
    ``[phi]x^2`` row-major (B, 9), and se3's screw coefficients c = sin(theta) / theta, a, b
    (B, 1)."""
    wx, wy, wz = phi[:, 0], phi[:, 1], phi[:, 2]
    theta2 = wx * wx + wy * wy + wz * wz
    half_cos, half_sinc, a, b = _screw_coefficients_batch(theta2)
    K = phi @ _SKEW
    # [phi]x^2 = phi phi^T - theta^2 I.
    K2 = (phi[:, :, None] * phi[:, None, :]).reshape(-1, 9) - theta2[:, None] * _IDENTITY
    return K, K2, (2.0 * half_cos * half_sinc)[:, None], a[:, None], b[:, None]


def _exp_of(terms):
    """(B, 3, 3) ``exp([phi]x) = I + c [phi]x + a [phi]x^2``."""
    K, K2, c, a, _ = terms
    return (_IDENTITY + c * K + a * K2).reshape(-1, 3, 3)


def _left_jacobian_of(terms):
    """(B, 3, 3) SO(3)'s left Jacobian ``J_l(phi) = I + a [phi]x + b [phi]x^2``."""
    K, K2, _, a, b = terms
    return (_IDENTITY + a * K + b * K2).reshape(-1, 3, 3)


def _exp_and_left_jacobian_batch(phi):
    """(exp([phi]x), SO(3)'s left Jacobian J_l(phi)), (B, 3, 3) each, of rotation vectors phi
    (B, 3), with se3's screw coefficients (exact, with their small-angle series)."""
    terms = _so3_terms(phi)
    return _exp_of(terms), _left_jacobian_of(terms)


class _Refinement:
    """The residuals and their Jacobians in the charts at B seeds.

    Args:
        p_CP_seed: (B, n, 3) the model points seen from each seed, p_CP^0 (m).
        s: (B, 2n) the measured features (m on the image plane).
        f: the focal length (m).
    """

    def __init__(self, p_CP_seed, s, f):
        self.p0 = p_CP_seed
        self.s = s
        self.f = f

    def take(self, index) -> "_Refinement":
        """The refinement of the samples at ``index``."""
        return _Refinement(self.p0[index], self.s[index], self.f)

    def evaluate(self, xi):
        """(residuals (B, 2n), the parts the Jacobian reuses, exp([phi]x) (B, 3, 3)) at the
        corrections xi (B, 6)."""
        terms = _so3_terms(xi[:, 3:])
        R = _exp_of(terms)
        q = self.p0 @ R.transpose(0, 2, 1)  # exp([phi]x) p0
        return (*self._project(q, q + xi[:, None, :3], _left_jacobian_of(terms)), R)

    def evaluate_at_seeds(self):
        """``evaluate`` at xi = 0, where exp([phi]x) and J_l are the identity."""
        identity = np.broadcast_to(np.eye(3), (len(self.s), 3, 3))
        return (*self._project(self.p0, self.p0, identity), identity)

    def _project(self, q, p, J_l):
        """(residuals, the Jacobian's parts) of the points p = q + delta in C, q = exp([phi]x) p0."""
        inv_Z = 1.0 / p[..., 2]
        uv = p[..., :2] * inv_Z[..., None]  # (X/Z, Y/Z)
        return self.f * uv.reshape(len(p), -1) - self.s, (J_l, q, inv_Z, uv)

    def jacobian_of(self, parts) -> np.ndarray:
        """(B, 2n, 6) the residuals' Jacobians from ``evaluate``'s parts."""
        J_l, q, inv_Z, uv = parts
        B, n = inv_Z.shape
        fz = self.f * inv_Z
        minus_fz = -fz
        u, v = uv[..., 0], uv[..., 1]
        X, Y, Z = q[..., 0], q[..., 1], q[..., 2]
        # Rows per point: d_x = (f/Z)(1, 0, -u), d_y = (f/Z)(0, 1, -v) (d proj / d p); d p / d delta
        # = I and d p / d phi = -[q]x J_l(phi), where -d^T [q]x = (q x d)^T.
        J = np.zeros((B, n, 2, 6))
        J[..., 0, 0] = fz
        J[..., 1, 1] = fz
        J[..., 0, 2] = fz_u = minus_fz * u
        J[..., 1, 2] = fz_v = minus_fz * v
        J[..., 0, 3] = fz_u * Y
        J[..., 0, 4] = fz * (u * X + Z)
        J[..., 0, 5] = minus_fz * Y
        J[..., 1, 3] = minus_fz * (Z + v * Y)
        J[..., 1, 4] = -fz_v * X
        J[..., 1, 5] = fz * X
        J = J.reshape(B, 2 * n, 6)
        J[:, :, 3:] = J[:, :, 3:] @ J_l
        return J

    def normal_equations(self, residual, parts):
        """(J^T J (B, 6, 6), J^T r (B, 6)) at ``evaluate``'s point."""
        J = self.jacobian_of(parts)
        Jt = J.transpose(0, 2, 1)
        return Jt @ J, (Jt @ residual[..., None])[..., 0]

    def residual(self, xi) -> np.ndarray:
        """(B, 2n) the residuals at the corrections xi (B, 6)."""
        return self.evaluate(xi)[0]

    def jacobian(self, xi) -> np.ndarray:
        """(B, 2n, 6) the residuals' Jacobians at the corrections xi (B, 6)."""
        return self.jacobian_of(self.evaluate(xi)[1])


def residual_jacobian(p_OP, R_CO, p_CO, f) -> np.ndarray:
    """The reprojection residual's Jacobian (2n x 6) in the chart at X_CO, at xi = 0 (equal to
    ``-mono_interaction_matrix`` at the projected features and true depths)."""
    p_CP = np.asarray(p_OP, dtype=float) @ np.asarray(R_CO).T + p_CO
    refinement = _Refinement(p_CP[None], np.zeros((1, 2 * len(p_CP))), f)
    return refinement.jacobian(np.zeros((1, 6)))[0]


def _cost(residual):
    """Half the squared norm of each row (inf or NaN where a residual is not finite)."""
    return 0.5 * np.add.reduce(residual * residual, axis=1)


def _solve(A, b):
    """(B, 6) the solutions of A x = b (A (B, 6, 6), b (B, 6)); where a matrix is singular
    (degenerate points), the least-squares solution (the others' arithmetic unchanged)."""
    try:
        return np.linalg.solve(A, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        pass
    x = np.empty_like(b)
    for k in range(len(b)):
        try:
            x[k] = np.linalg.solve(A[k : k + 1], b[k : k + 1, :, None])[0, :, 0]
        except np.linalg.LinAlgError:
            x[k] = np.linalg.pinv(A[k]) @ b[k]
    return x


def _levenberg_marquardt(refinement: _Refinement, max_evaluations: int):
    """The corrections xi (B, 6) minimising the residuals, from xi = 0.

    Returns:
        (xi (B, 6), exp([phi]x) (B, 3, 3), cost (B,) (inf where the seed's is not finite),
        converged (B,) bool, evaluations (B,) int).
    """
    B = len(refinement.s)
    xi_out = np.zeros((B, 6))
    R_out = np.tile(np.eye(3), (B, 1, 1))
    cost_out = np.full(B, np.inf)
    converged = np.zeros(B, dtype=bool)
    evaluations = np.ones(B, dtype=np.int64)
    xi = np.zeros((B, 6))
    residual, parts, R = refinement.evaluate_at_seeds()
    cost = _cost(residual)
    index = np.arange(B)  # the active samples
    finite = np.isfinite(cost)
    if not finite.all():  # a seed with a point at Z = 0: not refined (rms inf)
        index, refinement, xi, cost, R = (
            index[finite],
            refinement.take(finite),
            xi[finite],
            cost[finite],
            R[finite],
        )
        residual = residual[finite]
        parts = tuple(part[finite] for part in parts)
    # The cost of a residual at round-off: eps (f + |s|) per coordinate (the features' scale).
    floor = 0.5 * np.add.reduce((_EPS * (refinement.f + np.abs(refinement.s))) ** 2, axis=1)
    H, g = refinement.normal_equations(residual, parts)
    mu = INITIAL_DAMPING * H.diagonal(axis1=1, axis2=2).max(axis=1)
    nu = np.full(len(index), 2.0)
    used = 1
    eye = np.eye(6)

    def finish(done, ok):
        """Records the samples ``done`` (a mask over the active ones) and drops them."""
        nonlocal index, refinement, xi, R, cost, floor, H, g, mu, nu
        done_index = index[done]
        xi_out[done_index] = xi[done]
        R_out[done_index] = R[done]
        cost_out[done_index] = cost[done]
        converged[done_index] = ok
        evaluations[done_index] = used
        keep = ~done
        index, refinement, xi, R, cost = (
            index[keep],
            refinement.take(keep),
            xi[keep],
            R[keep],
            cost[keep],
        )
        floor, H, g, mu, nu = floor[keep], H[keep], g[keep], mu[keep], nu[keep]
        return keep

    while len(index):
        h = _solve(H + mu[:, None, None] * eye, -g)
        step = np.abs(h).max(axis=1)
        # Converged: the step is at round-off (the pose is within it; it is not taken). A NaN
        # step has failed, and so has every sample at the end of the budget.
        stop = ~(step > SOLVER_TOLERANCE)
        if used >= max_evaluations:
            stop[:] = True
        if np.count_nonzero(stop):
            keep = finish(stop, step[stop] <= SOLVER_TOLERANCE)
            if not len(index):
                break
            h = h[keep]
        xi_trial = xi + h
        residual, parts, R_trial = refinement.evaluate(xi_trial)
        used += 1
        cost_trial = _cost(residual)
        decrease = cost - cost_trial
        predicted = 0.5 * np.add.reduce(h * (mu[:, None] * h - g), axis=1)
        accept = decrease > 0.0  # False for a non-finite trial
        accepted = np.count_nonzero(accept)
        # Nielsen's schedule: shrink mu by the gain ratio on success, grow it faster each failure.
        shrink = np.fmax(1.0 / 3.0, 1.0 - (2.0 * (decrease / predicted) - 1.0) ** 3)
        if accepted == len(index):
            mu = mu * shrink
            nu = np.full_like(nu, 2.0)
            xi, R, cost = xi_trial, R_trial, cost_trial
            H, g = refinement.normal_equations(residual, parts)
            continue
        mu = np.where(accept, mu * shrink, mu * nu)
        nu = np.where(accept, 2.0, 2.0 * nu)
        # A rejected step ends a sample whose cost cannot decrease further: the model's predicted
        # decrease is negligible, or the residual is already at round-off.
        stuck = ~accept & ((predicted <= SOLVER_TOLERANCE * cost) | (cost <= floor))
        if accepted:
            H_trial, g_trial = refinement.normal_equations(residual, parts)
            xi = np.where(accept[:, None], xi_trial, xi)
            R = np.where(accept[:, None, None], R_trial, R)
            cost = np.where(accept, cost_trial, cost)
            H = np.where(accept[:, None, None], H_trial, H)
            g = np.where(accept[:, None], g_trial, g)
        if np.count_nonzero(stuck):
            finish(stuck, True)
    return xi_out, R_out, cost_out, converged, evaluations


def refine_pose_batch(
    p_OP, s, f, R_seed, p_seed, max_evaluations: int = MAX_EVALUATIONS
) -> PoseEstimates:
    """The poses minimising the reprojection errors of B images, by Levenberg-Marquardt from one
    seed X_CO^0 each (every sample as ``refine_pose`` alone would give it).

    Args:
        p_OP: (n, 3) the model points in O (m), n >= 3.
        s: (B, 2n) the measured features ``(x1, y1, ...)`` of each image (m on the image plane).
        f: the focal length (m).
        R_seed, p_seed: the seeds' R_CO (B, 3, 3) and p_CO (B, 3).
        max_evaluations: each sample's budget of residual evaluations.

    Returns:
        ``PoseEstimates``.
    """
    p_OP = np.asarray(p_OP, dtype=float)
    s = np.asarray(s, dtype=float)
    R_seed = np.asarray(R_seed, dtype=float)
    p_seed = np.asarray(p_seed, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        xi, R_correction, cost, converged, evaluations = _levenberg_marquardt(
            _Refinement(_points_in_camera(p_OP, R_seed, p_seed), s, f), max_evaluations
        )
        R = R_correction @ R_seed  # orthonormal to round-off (a tracker stores it as a quaternion)
        p = (R_correction @ p_seed[..., None])[..., 0] + xi[:, :3]
    return PoseEstimates(
        R_CO=R,
        p_CO=p,
        depths=_points_in_camera(p_OP, R, p)[..., 2],
        rms_residual=np.sqrt(cost / len(p_OP)),  # cost = sum(r^2) / 2 over 2n coordinates
        converged=converged,
        evaluations=evaluations,
    )


def refine_pose(p_OP, s, f, R_seed, p_seed, max_evaluations: int = MAX_EVALUATIONS):
    """The pose minimising the reprojection error, by Levenberg-Marquardt from a seed X_CO^0
    (``refine_pose_batch`` of one image).

    Args:
        p_OP: (n, 3) the model points in O (m), n >= 3.
        s: (2n,) the measured features ``(x1, y1, ...)`` (m on the image plane).
        f: the focal length (m).
        R_seed, p_seed: the seed's R_CO (3, 3) and p_CO (3,).
        max_evaluations: the solver's budget of residual evaluations.

    Returns:
        a ``PoseEstimate``.
    """
    s = np.asarray(s, dtype=float)[None]
    R_seed = np.asarray(R_seed, dtype=float)[None]
    p_seed = np.asarray(p_seed, dtype=float)[None]
    return refine_pose_batch(p_OP, s, f, R_seed, p_seed, max_evaluations)[0]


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


def _keep_better(estimates: PoseEstimates, best, owners, candidates) -> None:
    """Moves ``best[owners]`` to ``candidates`` (indices into ``estimates``) where the candidate
    is better: every depth positive first, then the lower rms residual (a tie keeps the
    incumbent, the earlier seed)."""
    behind = ~np.all(estimates.depths > 0.0, axis=1)
    rms = estimates.rms_residual
    incumbents = best[owners]
    better = (behind[candidates] < behind[incumbents]) | (
        (behind[candidates] == behind[incumbents]) & (rms[candidates] < rms[incumbents])
    )
    best[owners[better]] = candidates[better]


def estimate_pose_batch(
    p_OP, s, f, R_seeds, p_seeds, linear=True, max_evaluations: int = MAX_EVALUATIONS
) -> PoseEstimates:
    """Per image, the better of the refinement from its seed and (where ``linear`` and the points
    allow one) the refinement from ``linear_pose``: every depth positive first, then the lowest
    rms residual; a tie keeps the seed's.

    Args:
        p_OP: (n, 3) the model points in O (m).
        s: (B, 2n) the measured features of each image (m on the image plane).
        f: the focal length (m).
        R_seeds, p_seeds: one seed per image (the previous estimate, the desired pose, ...):
            R_CO (B, 3, 3), p_CO (B, 3).
        linear: bool, or (B,) bool: which images also refine from the closed-form pose.
        max_evaluations: each refinement's budget of residual evaluations.

    Returns:
        ``PoseEstimates``, one per image.
    """
    s = np.asarray(s, dtype=float)
    R_seeds = np.asarray(R_seeds, dtype=float)
    p_seeds = np.asarray(p_seeds, dtype=float)
    B = len(s)
    owners, closed_forms = [], []
    for b in np.flatnonzero(np.broadcast_to(np.asarray(linear, dtype=bool), (B,))):
        closed_form = linear_pose(p_OP, s[b], f)  # per image: only a run's first sample has one
        if closed_form is not None:
            owners.append(b)
            closed_forms.append(closed_form)
    owners = np.array(owners, dtype=np.int64)
    if len(owners):
        s = np.concatenate([s, s[owners]])
        R_seeds = np.concatenate([R_seeds, [R for R, _ in closed_forms]])
        p_seeds = np.concatenate([p_seeds, [p for _, p in closed_forms]])
    estimates = refine_pose_batch(p_OP, s, f, R_seeds, p_seeds, max_evaluations)
    if not len(owners):
        return estimates
    best = np.arange(B)
    _keep_better(estimates, best, owners, B + np.arange(len(owners)))
    return estimates.take(best)


def estimate_pose(p_OP, s, f, seeds, *, linear: bool = True, max_evaluations=MAX_EVALUATIONS):
    """The best of the refinements from each seed (and, with ``linear``, from ``linear_pose``).

    Best: every depth positive first, then the lowest rms residual; ties keep the earlier seed.
    The refinements run as one batch (``refine_pose_batch``).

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
    s = np.asarray(s, dtype=float)
    estimates = refine_pose_batch(
        p_OP,
        np.tile(s, (len(seeds), 1)),
        f,
        np.array([R for R, _ in seeds], dtype=float),
        np.array([p for _, p in seeds], dtype=float),
        max_evaluations,
    )
    best = np.zeros(1, dtype=np.int64)
    for k in range(1, len(seeds)):
        _keep_better(estimates, best, np.zeros(1, dtype=np.int64), np.array([k]))
    return estimates[best[0]]
