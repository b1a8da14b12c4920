"""The pose estimates of the target from images, the rule that refuses one, and pose vectors.

``PoseEstimate`` (one image) and ``PoseEstimates`` (B images, the same fields with a leading
batch axis) are what the refinement (``pose_refinement``) returns: X_CO, the points' depths, the
rms reprojection residual, whether the solver converged and its evaluations. ``failures`` is the
refusal rule of the ``mono_estimated`` loop (not converged, a point too near, a residual too large
for the image to be the target's). The pose 7-vectors ``[q; p]`` the estimator stores convert
from and to rotation matrices on a batch with Drake's formulas (its results to the last bit,
mostly). Float only.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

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
