"""The pose of a known point set from one image: the monocular baseline's depth estimate.

One camera cannot measure depth, but a target of known geometry (``p_OP``, n x 3) fixes it: the
pose X_CO that reprojects the model onto the measured image points gives every point's depth.
Image points are the package's monocular convention (``image_model.mono_project``): metric
image-plane coordinates ``x = f X / Z``, ``y = f Y / Z`` of ``p_CoP_C = (X, Y, Z) = R_CO p_OP +
p_CoOo_C``, in the feature order ``s = (x1, y1, ..., xn, yn)``.

The estimate minimises the reprojection error ``sum_i |proj(p_CP_i) - s_i|^2`` (the maximum
likelihood estimate under independent isotropic Gaussian image noise) by Levenberg-Marquardt on
SE(3), from one or more seeds, and keeps the best refinement. The rooms:

- ``reprojection``: the residual, its Jacobian and its curvature in a chart of SE(3) at a pose.
- ``pose_refinement``: the Levenberg-Marquardt iteration and its stopping rules, on B images at
  once (``refine_pose_batch``; ``refine_pose`` is its B = 1 case).
- ``pose_initialisation``: the closed-form poses that seed it (``linear_pose``).
- ``pose_estimates``: the results (``PoseEstimate``, ``PoseEstimates``), the rule that refuses
  one (``PoseEstimates.failures``), and pose 7-vectors on a batch.
- here: the best of the refinements from the seeds (``estimate_pose``, ``estimate_pose_batch``).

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

import numpy as np

from drake_ibvs.geometry.pose_estimates import PoseEstimates
from drake_ibvs.geometry.pose_initialisation import linear_pose, linear_poses
from drake_ibvs.geometry.pose_refinement import MAX_EVALUATIONS, refine_pose_batch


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
