"""The monocular baseline's depth estimate: the target's pose from each image, tracked.

``jacobian: mono_estimated`` uses the monocular interaction matrix at the current features with
depths that one camera can have: those of the pose X_CO that reprojects the target's known model
``p_OP`` onto the image (``geometry.pose_estimation``), instead of the true depths the
``mono_current`` oracle reads. The estimator sits between the feature extraction and the
controller::

    feature_extraction ──features───────> pose_estimator ──point_depths──> ibvs_controller
                       ──feature_status─>                ──status───────> (its feature_status)
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_ibvs.conventions import Status
from drake_ibvs.geometry import pose_estimates, pose_estimation, pose_refinement, pose_vector
from drake_ibvs.systems.cache import declare_cache_entry
from drake_ibvs.systems.ports import explained_sample, from_batch, to_batch

# An rms reprojection residual above this fraction of f (10 mrad: 16 px for f = 16 mm and 10 um
# pixels) means the image is not the target's model (a lost or swapped point): geometric features
# fit to round-off, rendered ones to about a tenth of a pixel, and a wrong f leaves a bias (case 1's
# square at its start: 0.0013 f for f + 5 %, 0.0055 f for + 30 %; two points swapped: 0.2 f).
MAX_RMS_RESIDUAL_ANGLE = 1e-2


@dataclasses.dataclass(frozen=True)
class EstimatorParameters:
    """When an estimate is refused (``PoseEstimate.failure``) and the solver's budget.

    Attributes:
        min_depth: a point nearer than this along the optical axis (m) refuses the estimate.
        max_rms_residual_angle: the largest rms reprojection residual accepted, as a fraction of
            the assumed f (rad).
        max_evaluations: residual evaluations per refinement.
    """

    min_depth: float = 1e-3
    max_rms_residual_angle: float = MAX_RMS_RESIDUAL_ANGLE
    max_evaluations: int = pose_refinement.MAX_EVALUATIONS


@dataclasses.dataclass(frozen=True)
class _Estimate:
    """One sample's outputs."""

    status: Status
    depths: np.ndarray
    pose: np.ndarray  # X_CO as [q; p]
    reason: str | None = None


@dataclasses.dataclass(frozen=True)
class _Estimates:
    """The outputs of B samples: ``status`` (B,) codes, ``depths`` (B, n), ``poses`` (B, 7) (X_CO
    as [q; p]) and per sample the reason of a refusal (or None)."""

    status: np.ndarray
    depths: np.ndarray
    poses: np.ndarray
    reasons: tuple

    def __len__(self) -> int:
        return len(self.status)

    def __getitem__(self, b) -> _Estimate:
        return _Estimate(
            Status(int(self.status[b])), self.depths[b], self.poses[b], self.reasons[b]
        )


class PoseEstimator(LeafSystem):
    """The target's pose in the camera frame, and its points' depths, from each of B images.

    .. pydrake_system::

        name: PoseEstimator
        input_ports:
        - features
        - feature_status
        output_ports:
        - point_depths
        - X_CO_estimate
        - status

    Per sample (B of them, ``batch_size``; every port carries the B samples component-major,
    ``systems.ports``; for B = 1, the single vectors):

    - ``features``: monocular ``(x1, y1, ..., xn, yn)`` (m on the image plane), 2n per sample.
    - ``feature_status``: the upstream status, 1 per sample.
    - ``point_depths``: (n) the depths Z of the estimated pose (m).
    - ``X_CO_estimate``: the estimated pose of O in C, ``[qw, qx, qy, qz, px, py, pz]``.
    - ``status``: ``feature_status`` passed on when it is a failure; else ``RUNNING``, or
      ``POSE_ESTIMATION_FAILED`` when the estimate did not converge, puts a point nearer than
      ``min_depth``, or leaves an rms residual above ``max_rms_residual_angle`` f (see
      ``failure_reason``). The controller reads it as its ``feature_status``: a failure stops the
      loop with a zero twist. The depths and pose are then those of the sample's seed (its last
      good estimate, or the prior: finite).

    Timing: each sample's previous estimate is discrete state, updated every ``period`` at t_k =
    k T; the outputs at t_k are the estimates from the images at t_k, refined from that state (a
    cache entry of the inputs and the state: one batched solve per sample time,
    ``pose_estimation.estimate_pose_batch``), so no latency is added. A sample's first estimate
    (no previous one) refines from the prior X_CO* and, where the points allow it, from a
    closed-form pose (``pose_initialisation.linear_pose``), and keeps the lower residual. Tracking
    picks the P3P solution nearest the previous one (three points; see
    ``geometry.pose_estimation``). The update stores accepted estimates only.

    State: one discrete group of 8 B values, component-major: per sample ``[X_CO as q; p (7),
    whether it is an estimate (1; 0: the prior, before the first accepted estimate)]``.

    Numeric parameter (index 0): the focal length f the estimator assumes (m), one for all
    samples, set with ``set_focal_length``. Float only (numpy's solver): a loop with it is not
    scalar-convertible.

    Args:
        p_OP: (n, 3) the target's model points in O (m), known exactly.
        focal_length: the f it assumes (m).
        X_CO_prior: the prior pose (the goal's X_CO*, known a priori), every sample's.
        period: T (s).
        parameters: ``EstimatorParameters``.
        batch_size: B, the number of samples.
    """

    def __init__(
        self,
        p_OP,
        focal_length: float,
        X_CO_prior: RigidTransform,
        period: float,
        parameters: EstimatorParameters | None = None,
        *,
        batch_size: int = 1,
    ):
        super().__init__()
        self.p_OP = np.array(p_OP, dtype=float)
        self.num_points = len(self.p_OP)
        self.period = float(period)
        self.parameters = parameters or EstimatorParameters()
        self.batch_size = int(batch_size)
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be at least 1, not {batch_size}")
        n, B = self.num_points, self.batch_size
        self._features = self.DeclareVectorInputPort("features", 2 * n * B)
        self._feature_status = self.DeclareVectorInputPort("feature_status", B)
        self._focal_length_index = self.DeclareNumericParameter(BasicVector([focal_length]))
        prior = np.concatenate([pose_vector(X_CO_prior), [0.0]])
        self._state_index = self.DeclareDiscreteState(from_batch(np.tile(prior, (B, 1))))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=0.0, update=self._update
        )
        empty = _Estimates(np.zeros(B), np.zeros((B, n)), np.zeros((B, 7)), (None,) * B)
        self._estimate = declare_cache_entry(
            self,
            "estimate",
            empty,
            self._calc_estimate,
            {
                self.all_input_ports_ticket(),
                self.discrete_state_ticket(self._state_index),
                self.all_parameters_ticket(),
            },
        )
        after = {self.cache_entry_ticket(self._estimate)}
        self.DeclareVectorOutputPort(
            "point_depths",
            n * B,
            lambda context, out: out.SetFromVector(from_batch(self.evaluate(context).depths)),
            prerequisites_of_calc=after,
        )
        self.DeclareVectorOutputPort(
            "X_CO_estimate",
            7 * B,
            lambda context, out: out.SetFromVector(from_batch(self.evaluate(context).poses)),
            prerequisites_of_calc=after,
        )
        self.DeclareVectorOutputPort(
            "status",
            B,
            lambda context, out: out.SetFromVector(self.evaluate(context).status),
            prerequisites_of_calc=after,
        )

    def set_focal_length(self, context, focal_length: float) -> None:
        """Sets the f the estimator assumes (m) in this system's context."""
        context.get_mutable_numeric_parameter(self._focal_length_index).SetAtIndex(0, focal_length)

    def focal_length(self, context) -> float:
        return context.get_numeric_parameter(self._focal_length_index).GetAtIndex(0)

    def evaluate(self, context) -> _Estimates:
        """The estimates at this context (cached): per sample ``status`` (codes), ``depths``,
        ``poses`` and ``reasons``; ``evaluate(context)[b]`` is sample b's ``_Estimate``."""
        return self.get_cache_entry(self._estimate).Eval(context)

    def failure_reason(self, context, sample: int | None = None) -> str | None:
        """Why sample ``sample``'s (default: the first sample's with a reason) estimate at this
        context is refused (a sentence), or None. Failures of the features themselves are
        explained by the camera and the extractor."""
        reasons = self.evaluate(context).reasons
        b = explained_sample([bool(reason) for reason in reasons], sample)
        return None if b is None else reasons[b]

    def _calc_estimate(self, context, value):
        state = to_batch(context.get_discrete_state(self._state_index).CopyToVector(), 8)
        poses = state[:, :7].copy()
        R_seed, p_seed = pose_estimates.poses_from_vectors(poses)
        depths = (self.p_OP @ R_seed.transpose(0, 2, 1))[..., 2] + p_seed[:, None, 2]
        status = np.round(self._feature_status.Eval(context)).astype(float)
        reasons = [None] * self.batch_size
        # Samples whose features failed pass that status on and keep their seed's outputs.
        running = np.flatnonzero(status == float(Status.RUNNING))
        if len(running):
            f = self.focal_length(context)
            p = self.parameters
            estimates = pose_estimation.estimate_pose_batch(
                self.p_OP,
                to_batch(self._features.Eval(context), 2 * self.num_points)[running],
                f,
                R_seed[running],
                p_seed[running],
                linear=state[running, 7] < 0.5,
                max_evaluations=p.max_evaluations,
            )
            ok, refusals = estimates.failures(p.min_depth, p.max_rms_residual_angle * f)
            good = running[ok]
            depths[good] = estimates.depths[ok]
            poses[good] = estimates.pose_vectors[ok]
            status[running[~ok]] = float(Status.POSE_ESTIMATION_FAILED)
            for b, reason in zip(running, refusals, strict=True):
                reasons[b] = reason
        value.set_value(_Estimates(status, depths, poses, tuple(reasons)))

    def _update(self, context, discrete_state):
        estimates = self.evaluate(context)
        state = to_batch(context.get_discrete_state(self._state_index).CopyToVector(), 8).copy()
        accepted = estimates.status == float(Status.RUNNING)
        state[accepted, :7] = estimates.poses[accepted]
        state[accepted, 7] = 1.0
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(from_batch(state))
