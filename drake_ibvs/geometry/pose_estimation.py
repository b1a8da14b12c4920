"""The pose of a known point set from one image: the monocular baseline's depth estimate.

One camera cannot measure depth, but a target of known geometry (``p_OP``, n x 3) fixes it: the
pose X_CO that reprojects the model onto the measured image points gives every point's depth.
Image points are the package's monocular convention (``image_model.mono_project``): metric
image-plane coordinates ``x = f X / Z``, ``y = f Y / Z`` of ``p_CoP_C = (X, Y, Z) = R_CO p_OP +
p_CoOo_C``, in the feature order ``s = (x1, y1, ..., xn, yn)``.

The estimate minimises the reprojection error ``sum_i |proj(p_CP_i) - s_i|^2`` (the maximum
likelihood estimate under independent isotropic Gaussian image noise) by Levenberg-Marquardt with
the analytic derivatives, on SE(3): the unknown is a correction ``h = (delta, phi)`` at the
current pose X_CO::

    p_CP(h) = exp([phi]x) p_CP + delta,    i.e.  X_CO(h) = (exp([phi]x), delta) X_CO,

a chart of SE(3) centred at X_CO whose differential at 0 is the twist (v, w) = (delta, phi)
acting on the points in C. The chart moves to every accepted pose (the correction is composed
into it), so the models are always taken at a chart's centre, where the residual's Jacobian is
``-L(s, Z)``, minus the monocular interaction matrix (a camera twist V moves the points by ``-v -
w x p``). The rotation uses the SE(3) exponential's coefficients of ``se3`` (exact, with their
small-angle series).

One solver for one image and for B images: ``refine_pose_batch`` runs the iteration on every
sample at once (numpy over the batch axis; per-sample damping, model, acceptance and convergence,
and a sample that has converged leaves the active set), and ``refine_pose`` is its B = 1 case.
Every operation acts on each sample's rows alone, so a sample's iterates do not depend on the
batch it is in. The iteration (Nielsen's damping schedule, Madsen, Nielsen & Tingleff, "Methods
for non-linear least squares problems", 2004, sec. 3.2): solve ``(H + mu I) h = -J^T r``, try
X_CO(h), keep it if the cost drops (then mu shrinks by up to 3, by the gain ratio), else grow mu.
H is Gauss-Newton's J^T J while the residual can still go to zero. Where it cannot (a noisy image:
2n > 6 coordinates, six parameters), Gauss-Newton converges only linearly, by the ratio of the
residuals' curvature to J^T J (about 1e-2 per step for 10 um of noise), and once an accepted,
barely damped step removes at most ``NEWTON_SWITCH`` of the cost, H is Newton's ``J^T J + S``,
``S = sum_k r_k Hess(r_k)`` (analytic), which converges quadratically: the book's hybrid of
Levenberg-Marquardt and quasi-Newton (sec. 3.4), with the exact S for the quasi-Newton update. A
Newton step that the cost rejects returns the sample to Gauss-Newton for good.

Convergence. An exact image gives the pose to round-off (~1e-15, which finite differences of the
loop rely on), a noisy one its least-squares minimiser to ~1e-11 of the noise's effect. A sample
has converged when its next step is below ``SOLVER_TOLERANCE`` in absolute terms (m and rad), or
would change the residual by at most ``ORTHOGONALITY_TOLERANCE`` of it (a nonzero residual
orthogonal to the Jacobian's range: the minimum of a noisy image; either step is not taken); when
an accepted step's successor, extrapolated from the last two steps' contraction, would meet the
latter; when a step is rejected and the cost cannot decrease further (the predicted decrease is
below ``SOLVER_TOLERANCE`` of the cost, or the residual is at round-off, eps (f + |s|) per
coordinate); or when a step is too small for the cost to judge (its predicted decrease, and its
actual change, below the cost's round-off, ``sum |r| eps (f + |s|)``) and not below a quarter of
the last one's (such steps are taken while they contract: they still converge). It gives up, not
converged, at its budget of residual evaluations. A trial step with a non-finite residual (a point
at Z = 0) is rejected like one that raises the cost; a seed whose residual is not finite is not
refined (not converged, rms inf).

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
# Levenberg-Marquardt's tolerance: on the step (m and rad, absolute: a seed is often exact, h = 0
# when the loop has converged, where a relative test never holds) and on a rejected step's
# predicted decrease relative to the cost. The refinement runs to round-off (an exact image gives
# the pose to ~1e-15), so finite differences of the loop through it stay accurate.
SOLVER_TOLERANCE = 1e-15
# The stopping rule of a nonzero residual r (a noisy image, where steps of ~1e-10 m are already
# below what the cost's round-off can judge): converged when the step's model decrease is at most
# tol^2 of the cost, |J h|^2 + 2 mu |h|^2 <= tol^2 |r|^2, i.e. the step would change the residual
# by at most tol of it, and r is orthogonal to the Jacobian's range to within tol. This is
# MINPACK's gtol (the cosine of r with each column of J) measured against the range instead: with
# J^T J's condition up to 1e10 a small cosine with every column does not bound the step. With the
# noise estimated from the residual, sigma^2 ~ |r|^2 / (2n - 6), the step left is at most
# tol sqrt(2n - 6) standard errors of the estimate: the estimate is the minimiser to ~tol of the
# noise's effect, above the step's round-off (|J h| ~ eps |s|, ~1e-14 |r| for 10 um of noise).
ORTHOGONALITY_TOLERANCE = 1e-11
# Newton's model replaces Gauss-Newton's after an accepted step, damped by at most half its
# Gauss-Newton decrease (mu |h|^2 <= |J h|^2 / 2), that removes at most this fraction of the cost:
# the iterate is near a minimum whose residual is not zero (a step far from one, or towards a
# zero residual, removes more). Tracking a noisy image switches after its second step.
NEWTON_SWITCH = 1e-2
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


def _exp_batch(phi) -> np.ndarray:
    """(B, 3, 3) ``exp([phi]x) = I + c [phi]x + a [phi]x^2`` of rotation vectors phi (B, 3), with
    se3's screw coefficients c = sin(theta) / theta and a = (1 - cos theta) / theta^2 (exact,
    with their small-angle series)."""
    wx, wy, wz = phi[:, 0], phi[:, 1], phi[:, 2]
    theta2 = wx * wx + wy * wy + wz * wz
    half_cos, half_sinc, a, _ = _screw_coefficients_batch(theta2)
    K = phi @ _SKEW
    # [phi]x^2 = phi phi^T - theta^2 I.
    K2 = (phi[:, :, None] * phi[:, None, :]).reshape(-1, 9) - theta2[:, None] * _IDENTITY
    c = (2.0 * half_cos * half_sinc)[:, None]
    return (_IDENTITY + c * K + a[:, None] * K2).reshape(-1, 3, 3)


class _Refinement:
    """The residuals of B images and their quadratic models in the charts at B poses.

    The chart at a pose with the model points at p_CP (in C): the correction h = (delta, phi)
    moves them to ``exp([phi]x) p_CP + delta``, i.e. ``X_CO(h) = (exp([phi]x), delta) X_CO``. The
    solver moves each chart to the pose it accepts (``p``), so the models are always taken at a
    chart's centre, h = 0, where the differential of the chart is the twist (v, w) = (delta, phi)
    acting on the points and the Jacobian is ``-L(s, Z)``.

    Args:
        p_CP: (B, n, 3) the model points seen from the charts' centres, ``p`` (m).
        s: (B, 2n) the measured features (m on the image plane).
        f: the focal length (m).
    """

    def __init__(self, p_CP, s, f):
        self.p = p_CP
        self.s = s
        self.f = f

    def take(self, index) -> "_Refinement":
        """The refinement of the samples at ``index``."""
        return _Refinement(self.p[index], self.s[index], self.f)

    def evaluate(self, h):
        """(residuals (B, 2n), the parts the models reuse, exp([phi]x) (B, 3, 3)) at the
        corrections h (B, 6); the parts are those of the chart centred at the corrected pose."""
        R = _exp_batch(h[:, 3:])
        return (*self._project(self.p @ R.transpose(0, 2, 1) + h[:, None, :3]), R)

    def evaluate_at_centres(self):
        """(residuals, parts) at h = 0."""
        return self._project(self.p)

    def residual(self, h) -> np.ndarray:
        """(B, 2n) the residuals at the corrections h (B, 6)."""
        return self.evaluate(h)[0]

    def _project(self, p):
        """(residuals, the models' parts) of the points p in C."""
        inv_Z = 1.0 / p[..., 2]
        uv = p[..., :2] * inv_Z[..., None]  # (X/Z, Y/Z)
        return self.f * uv.reshape(len(p), -1) - self.s, (p, inv_Z, uv)

    def jacobian_of(self, parts) -> np.ndarray:
        """(B, 2n, 6) the residuals' Jacobians at the centres of the charts of ``parts``."""
        p, inv_Z, uv = parts
        B, n = inv_Z.shape
        f = self.f
        fz = f * inv_Z
        u, v = uv[..., 0], uv[..., 1]
        fu, fv = f * u, f * v
        # Rows per point: d_x = (f/Z)(1, 0, -u), d_y = (f/Z)(0, 1, -v) (d proj / d p) times
        # d p / d delta = I and d p / d phi = -[p]x, where -d^T [p]x = (p x d)^T: with X = uZ,
        # Y = vZ, f (-uv, 1 + u^2, -v) and f (-(1 + v^2), uv, u).
        J = np.empty((B, n, 2, 6))
        J[..., 0, 0] = fz
        J[..., 0, 1] = 0.0
        J[..., 0, 2] = -fz * u
        J[..., 0, 3] = -fu * v
        J[..., 0, 4] = f + fu * u
        J[..., 0, 5] = -fv
        J[..., 1, 0] = 0.0
        J[..., 1, 1] = fz
        J[..., 1, 2] = -fz * v
        J[..., 1, 3] = -(f + fv * v)
        J[..., 1, 4] = fu * v
        J[..., 1, 5] = fu
        return J.reshape(B, 2 * n, 6)

    def normal_equations(self, residual, parts, second_order=None):
        """The quadratic model of the cost at the charts' centres.

        Args:
            residual, parts: ``evaluate``'s (or ``evaluate_at_centres``').
            second_order: (B,) bool, the samples that also need the residuals' curvature S, or
                None.

        Returns:
            (J^T J (B, 6, 6), J^T r (B, 6), S (B, 6, 6) or None): S is ``residual_curvature``
            where ``second_order`` holds and 0 elsewhere; None when no sample needs it.
        """
        J = self.jacobian_of(parts)
        # A copy: numpy's J^T J of a view (syrk, then a copy of its triangle) takes twice as long.
        Jt = np.ascontiguousarray(J.transpose(0, 2, 1))
        H, g = Jt @ J, (Jt @ residual[..., None])[..., 0]
        if second_order is None or not second_order.any():
            return H, g, None
        S = np.zeros_like(H)
        if second_order.all():
            S[:] = self.residual_curvature(residual, parts, J)
        else:  # the samples' own rows (a subset does not change a sample's arithmetic)
            parts = tuple(part[second_order] for part in parts)
            S[second_order] = self.residual_curvature(
                residual[second_order], parts, J[second_order]
            )
        return H, g, S

    def residual_curvature(self, residual, parts, J) -> np.ndarray:
        """(B, 6, 6) ``S = sum_k r_k Hess(r_k)``, the cost's Hessian minus J^T J, at the charts'
        centres (from ``evaluate``'s residual and parts and their Jacobian J).

        Per point, the projection's Hessian in p is ``(f / Z^2) [[0, 0, -1], [0, 0, 0], [-1, 0,
        2u]]`` for x (y alike). Contracted with the point's residuals and pulled back by dp = dv -
        [p]x dw, it is ``-(d g^T + g d^T)``, with g the point's J^T r and d = (0, 0, 1/Z, v, -u,
        0) the gradient of log Z; the rotation's own second order, ``1/2 w x (w x p)``, adds
        ``sym(G p^T) - (G . p) I`` to the w block, G the residual-weighted gradient of the
        projection in p, where G . p = 0 (moving a point along its ray leaves its image) and
        ``G p^T = f (r_x, r_y, -(u r_x + v r_y)) (u, v, 1)^T``.
        """
        _, inv_Z, uv = parts
        B, n = inv_Z.shape
        u, v = uv[..., 0], uv[..., 1]
        r = residual.reshape(B, n, 2)
        rx, ry = r[..., 0], r[..., 1]
        # Rows 2, 3, 4 of sum_points d g^T: each residual weighted by its point's d, then @ J.
        d = np.stack([inv_Z, v, -u], axis=1)  # (B, 3, n)
        A = np.zeros((B, 6, 6))
        A[:, 2:5] = (np.repeat(d, 2, axis=2) * residual[:, None, :]) @ J
        S = -(A + A.transpose(0, 2, 1))
        G = np.stack([rx, ry, -(u * rx + v * ry)], axis=1)  # (B, 3, n), over f
        M = G @ np.stack([u, v, np.ones_like(u)], axis=-1)
        S[:, 3:, 3:] += (0.5 * self.f) * (M + M.transpose(0, 2, 1))
        return S


def residual_jacobian(p_OP, R_CO, p_CO, f) -> np.ndarray:
    """The reprojection residual's Jacobian (2n x 6) in the chart at X_CO, at its centre (equal
    to ``-mono_interaction_matrix`` at the projected features and true depths)."""
    p_CP = np.asarray(p_OP, dtype=float) @ np.asarray(R_CO).T + p_CO
    refinement = _Refinement(p_CP[None], np.zeros((1, 2 * len(p_CP))), f)
    return refinement.jacobian_of(refinement.evaluate_at_centres()[1])[0]


def _row_dots(x, y):
    """(B,) the dot products of the rows of x and y (B, k) (numpy's reduction over a short last
    axis is several times slower; a row's sum does not depend on the others)."""
    return np.einsum("ij,ij->i", x, y)


def _row_max_abs(x):
    """(B,) the largest |entry| of each row of x (B, k) (NaN where one is NaN); by columns for a
    large batch, where numpy's reduction over a short last axis is slow (a maximum is exact: the
    order does not matter)."""
    a = np.abs(x)
    if len(a) < 64:
        return a.max(axis=1)
    m = np.maximum(a[:, 0], a[:, 1])
    for k in range(2, a.shape[1]):
        m = np.maximum(m, a[:, k])
    return m


def _cost(residual):
    """Half the squared norm of each row (inf or NaN where a residual is not finite)."""
    return 0.5 * _row_dots(residual, residual)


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


def _levenberg_marquardt(refinement: _Refinement, X, max_evaluations: int):
    """The poses minimising the residuals, from the refinement's charts' centres, the poses X =
    ``[R | t]`` (B, 3, 4) (the module's iteration and stopping rules; every array below is over
    the active samples, one row each).

    Returns:
        (X (B, 3, 4), cost (B,) (inf where the seed's is not finite), converged (B,) bool,
        evaluations (B,) int).
    """
    B = len(refinement.s)
    X_out = X.copy()
    cost_out = np.full(B, np.inf)
    converged = np.zeros(B, dtype=bool)
    evaluations = np.ones(B, dtype=np.int64)
    residual, parts = refinement.evaluate_at_centres()
    cost = _cost(residual)
    index = np.arange(B)  # the active samples
    finite = np.isfinite(cost)
    if not finite.all():  # a seed with a point at Z = 0: not refined (rms inf)
        rows = np.flatnonzero(finite)
        index, refinement, X, cost = rows, refinement.take(rows), X[rows], cost[rows]
        residual = residual[rows]
        parts = tuple(part[rows] for part in parts)
    # A residual's round-off: eps (f + |s|) per coordinate (the features' scale); the cost of a
    # residual at round-off, and (below) the round-off of the cost of a residual r, sum |r| delta.
    delta = _EPS * (refinement.f + np.abs(refinement.s))
    floor = 0.5 * _row_dots(delta, delta)
    H, g, S = refinement.normal_equations(residual, parts)  # S: None while every sample is GN
    mu = INITIAL_DAMPING * H.diagonal(axis1=1, axis2=2).max(axis=1)
    nu = np.full(len(index), 2.0)
    newton = np.zeros(len(index), dtype=bool)  # the model includes S
    settled = np.zeros(len(index), dtype=bool)  # a Newton step failed: Gauss-Newton to the end
    last = np.full(len(index), np.inf)  # the predicted decrease of the last accepted step
    used = 1

    def finish(done, ok):
        """Records the samples ``done`` (a mask over the active ones) and drops them; returns the
        rows kept."""
        nonlocal index, refinement, X, cost, delta, floor, H, g, S, mu, nu, newton, settled, last
        gone, rows = np.flatnonzero(done), np.flatnonzero(~done)
        X_out[index[gone]] = X[gone]
        cost_out[index[gone]] = cost[gone]
        converged[index[gone]] = ok
        evaluations[index[gone]] = used
        index, refinement, X, cost = index[rows], refinement.take(rows), X[rows], cost[rows]
        delta, floor, H, g = delta[rows], floor[rows], H[rows], g[rows]
        mu, nu, newton, settled, last = mu[rows], nu[rows], newton[rows], settled[rows], last[rows]
        S = S[rows] if S is not None and newton.any() else None
        return rows

    while len(index):
        A = H.copy() if S is None else H + S
        A.reshape(-1, 36)[:, ::7] += mu[:, None]  # + mu I
        h = _solve(A, -g)
        step = _row_max_abs(h)
        # The model's decrease, 1/2 h^T (mu h - g) = 1/2 h^T (H + S) h + mu |h|^2 (>= 0 for GN).
        predicted = 0.5 * _row_dots(h, mu[:, None] * h - g)
        # Converged: the step is at round-off (the pose is within it), or the residual is
        # orthogonal to the Jacobian's range to within ORTHOGONALITY_TOLERANCE (the step is not
        # taken). A NaN step has failed, and so has every sample at the end of the budget.
        done = ~(step > SOLVER_TOLERANCE) | (
            (predicted > 0.0) & (predicted <= ORTHOGONALITY_TOLERANCE**2 * cost)
        )
        stop = np.ones_like(done) if used >= max_evaluations else done
        if np.count_nonzero(stop):
            rows = finish(stop, done[stop])
            if not len(index):
                break
            h, predicted = h[rows], predicted[rows]
        residual, parts, R_h = refinement.evaluate(h)
        used += 1
        cost_trial = _cost(residual)
        decrease = cost - cost_trial
        accept = decrease > 0.0  # False for a non-finite trial
        if newton.any():  # a Newton model that is not convex along h is not trusted
            accept &= ~newton | (predicted > 0.0)
        # Nielsen's schedule: shrink mu by the gain ratio on success, grow it faster each failure.
        shrink = np.fmax(1.0 / 3.0, 1.0 - (2.0 * (decrease / predicted) - 1.0) ** 3)
        rejected = ~accept
        finished = revert = None  # the samples that have converged, those back to Gauss-Newton
        if np.count_nonzero(rejected):
            # A step the cost cannot judge (its predicted decrease is below the cost's round-off,
            # and so is its change): kept while such steps contract (the iteration still
            # converges; the gain ratio is taken as 1), else the pose is at round-off and the
            # sample has converged.
            roundoff = _row_dots(np.abs(residual), delta)
            blind = (
                rejected
                & (cost > floor)
                & (predicted > 0.0)
                & (predicted < roundoff)
                & (cost_trial <= cost + roundoff)
            )
            at_roundoff = blind & ~(predicted <= 0.25 * last)
            if np.count_nonzero(blind):
                blind &= ~at_roundoff
                accept = accept | blind
                rejected = ~accept
                shrink = np.where(blind, 1.0 / 3.0, shrink)
            # A Newton step the cost rejects returns the sample to Gauss-Newton for good; a
            # rejected Gauss-Newton step ends a sample whose cost cannot decrease further (the
            # predicted decrease is negligible, or the residual is already at round-off).
            revert = rejected & ~at_roundoff & newton
            stuck = (
                rejected
                & ~at_roundoff
                & ~newton
                & ((predicted <= SOLVER_TOLERANCE * cost) | (cost <= floor))
            )
            finished = stuck | at_roundoff
        # Newton from here: after an accepted Gauss-Newton step, damped by at most half its
        # decrease (mu |h|^2 <= |J h|^2 / 2, where -g.h = |J h|^2 + mu |h|^2 and predicted =
        # |J h|^2 / 2 + mu |h|^2), that removes at most NEWTON_SWITCH of the cost.
        candidates = accept & ~(newton | settled) & (predicted <= NEWTON_SWITCH * cost)
        if np.count_nonzero(candidates):
            gh = _row_dots(g, h)
            newton = newton | (candidates & (2.0 * predicted + gh <= -gh - predicted))
        if revert is not None and np.count_nonzero(revert):
            newton = newton & ~revert
            settled = settled | revert
        else:
            revert = None
        # Converged on arrival: an accepted step of a quarter or less of the last one's model
        # decrease d_{k-1} whose successor, extrapolated with the same contraction (d_k^2 /
        # d_{k-1}; Newton's contracts faster), would meet the orthogonality rule, the tail of such
        # steps (at most 4 times the first, in |J h|^2) included: the next solve would stop there.
        landed = accept & (4.0 * predicted <= last) & (last < np.inf)  # after a previous step
        if np.count_nonzero(landed):
            landed &= (predicted > 0.0) & (
                4.0 * predicted * predicted <= ORTHOGONALITY_TOLERANCE**2 * cost * last
            )
            finished = landed if finished is None else finished | landed
        # The accepted poses: the charts move to them.
        X_trial = R_h @ X
        X_trial[:, :, 3] += h[:, :3]
        accepted = np.count_nonzero(accept)
        if accepted == len(index):
            mu = mu * shrink
            nu = np.full_like(nu, 2.0)
            refinement.p, X, cost, last = parts[0], X_trial, cost_trial, predicted
        else:
            mu = np.where(accept, mu * shrink, mu * nu)
            nu = np.where(accept, 2.0, 2.0 * nu)
            if S is not None and revert is not None:
                S = np.where(revert[:, None, None], 0.0, S)
            if accepted:
                refinement.p = np.where(accept[:, None, None], parts[0], refinement.p)
                X = np.where(accept[:, None, None], X_trial, X)
                cost = np.where(accept, cost_trial, cost)
                last = np.where(accept, predicted, last)
        # The samples that have finished leave before their next model is computed.
        if finished is not None and np.count_nonzero(finished):
            rows = finish(finished, True)
            if not len(index):
                break
            residual, accept = residual[rows], accept[rows]
            parts = tuple(part[rows] for part in parts)
            accepted = np.count_nonzero(accept)
        if accepted == len(index):
            H, g, S = refinement.normal_equations(residual, parts, newton)
        elif accepted:
            H_trial, g_trial, S_trial = refinement.normal_equations(
                residual, parts, newton & accept
            )
            H = np.where(accept[:, None, None], H_trial, H)
            g = np.where(accept[:, None], g_trial, g)
            if S_trial is not None:
                S = S_trial if S is None else np.where(accept[:, None, None], S_trial, S)
        if S is not None and not newton.any():
            S = None
    return X_out, cost_out, converged, evaluations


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
        X, cost, converged, evaluations = _levenberg_marquardt(
            _Refinement(_points_in_camera(p_OP, R_seed, p_seed), s, f),
            np.concatenate([R_seed, p_seed[..., None]], axis=2),
            max_evaluations,
        )
    # R: orthonormal to round-off (a product of exponentials; a tracker stores it as a
    # quaternion).
    R, p = X[:, :, :3].copy(), X[:, :, 3].copy()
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


def _normalising_transforms(points):
    """Hartley's similarities (B, k+1, k+1) taking each of B point sets (B, n, k) to zero mean and
    mean norm sqrt(k)."""
    B, _, k = points.shape
    centre = points.mean(axis=1)
    scale = np.sqrt(k) / np.linalg.norm(points - centre[:, None], axis=2).mean(axis=1)
    T = np.zeros((B, k + 1, k + 1))
    T[:, :k, :k] = scale[:, None, None] * np.eye(k)
    T[:, :k, k] = -scale[:, None] * centre
    T[:, k, k] = 1.0
    return T


def _dlt(model, images):
    """The (B, 3, k+1) projective maps ``image ~ M model`` (homogeneous) of one model (n, k) and B
    images (B, n, 2), by normalised DLT."""
    B, n, _ = images.shape
    k = model.shape[1]
    T_model, T_image = _normalising_transforms(model[None])[0], _normalising_transforms(images)
    X = np.broadcast_to(np.hstack([model, np.ones((n, 1))]) @ T_model.T, (B, n, k + 1))
    u = np.concatenate([images, np.ones((B, n, 1))], axis=2) @ T_image.transpose(0, 2, 1)
    zeros = np.zeros_like(X)
    A = np.concatenate([
        np.concatenate([X, zeros, -u[..., :1] * X], axis=2),
        np.concatenate([zeros, X, -u[..., 1:2] * X], axis=2),
    ], axis=1)  # fmt: skip
    M = np.linalg.svd(A)[2][:, -1].reshape(B, 3, k + 1)
    return np.linalg.solve(T_image, M @ T_model)


def _nearest_rotations(M):
    """(B, 3, 3) the rotations nearest the matrices M (B, 3, 3) (Frobenius norm)."""
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    flip = np.linalg.det(R) < 0
    if flip.any():
        R[flip] = U[flip] @ np.diag([1.0, 1.0, -1.0]) @ Vt[flip]
    return R


def linear_poses(p_OP, s, f):
    """Closed-form poses ``(R_CO (B, 3, 3), p_CO (B, 3))`` of B images ``s`` (B, 2n) of exact or
    near-exact features, or None where the points allow none (``linear_pose`` of each image, at
    once: the DLT's and the rotations' SVDs are stacked)."""
    p_OP = np.asarray(p_OP, dtype=float)
    s = np.asarray(s, dtype=float)
    n = len(p_OP)
    images = s.reshape(len(s), n, 2) / f  # normalised image coordinates
    if is_coplanar(p_OP):
        if n < 4:
            return None
        centre = p_OP.mean(axis=0)
        axes = np.linalg.svd(p_OP - centre)[2]  # rows: the plane's x, y and its normal
        if np.linalg.det(axes) < 0:
            axes[2] = -axes[2]
        plane = (p_OP - centre) @ axes[:2].T
        H = _dlt(plane, images)
        H /= (
            0.5
            * (np.linalg.norm(H[:, :, 0], axis=1) + np.linalg.norm(H[:, :, 1], axis=1))[
                :, None, None
            ]
        )
        H = np.where(H[:, 2:, 2:] < 0, -H, H)  # the plane's centre in front of the camera
        h1, h2 = H[:, :, 0], H[:, :, 1]
        R = _nearest_rotations(np.stack([h1, h2, np.cross(h1, h2)], axis=2)) @ axes
        return R, H[:, :, 2] - R @ centre
    if n < 6:
        return None
    P = _dlt(p_OP, images)
    P = np.where((np.linalg.det(P[:, :, :3]) < 0)[:, None, None], -P, P)
    R = _nearest_rotations(P[:, :, :3])
    scale = np.mean(np.linalg.svd(P[:, :, :3], compute_uv=False), axis=1)
    return R, P[:, :, 3] / scale[:, None]


def linear_pose(p_OP, s, f):
    """A closed-form pose ``(R_CO, p_CO)`` from exact or near-exact features, or None.

    A homography for >= 4 coplanar points (``H ~ [r1 r2 t]`` in the plane's frame), the camera
    matrix's DLT for >= 6 non-coplanar points (``P ~ [R | t]``); None for fewer points, where a
    seed is needed. The result is exact for exact features, and a seed for ``refine_pose``
    otherwise (``linear_poses`` of one image).
    """
    poses = linear_poses(p_OP, np.asarray(s, dtype=float)[None], f)
    return None if poses is None else (poses[0][0], poses[1][0])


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
    owners = np.flatnonzero(np.broadcast_to(np.asarray(linear, dtype=bool), (B,)))
    closed_forms = linear_poses(p_OP, s[owners], f) if len(owners) else None
    if closed_forms is None:
        owners = owners[:0]
    else:
        s = np.concatenate([s, s[owners]])
        R_seeds = np.concatenate([R_seeds, closed_forms[0]])
        p_seeds = np.concatenate([p_seeds, closed_forms[1]])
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
