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
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from drake_ibvs.conventions import Status
from drake_ibvs.geometry import pose_estimation, pose_vector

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
    max_evaluations: int = pose_estimation.MAX_EVALUATIONS


@dataclasses.dataclass(frozen=True)
class _Estimate:
    status: Status
    depths: np.ndarray
    pose: np.ndarray  # X_CO as [q; p]
    reason: str | None = None


class PoseEstimator(LeafSystem):
    """The target's pose in the camera frame, and its points' depths, from one image.

    .. pydrake_system::

        name: PoseEstimator
        input_ports:
        - features
        - feature_status
        output_ports:
        - point_depths
        - X_CO_estimate
        - status

    - ``features``: monocular ``(x1, y1, ..., xn, yn)`` (m on the image plane).
    - ``point_depths``: (n) the depths Z of the estimated pose (m).
    - ``X_CO_estimate``: the estimated pose of O in C, ``[qw, qx, qy, qz, px, py, pz]``.
    - ``status``: ``feature_status`` passed on when it is a failure; else ``RUNNING``, or
      ``POSE_ESTIMATION_FAILED`` when the estimate did not converge, puts a point nearer than
      ``min_depth``, or leaves an rms residual above ``max_rms_residual_angle`` f (see
      ``failure_reason``). The controller reads it as its ``feature_status``: a failure stops the
      loop with a zero twist. The depths are then the last good estimate's (finite).

    Timing: the previous estimate is discrete state, updated every ``period`` at t_k = k T; the
    outputs at t_k are the estimate from the image at t_k, refined from that state (a cache entry
    of the inputs and the state: one solve per sample), so no latency is added. The first sample
    (no previous estimate) refines from the prior X_CO* and, where the points allow it, from a
    closed-form pose (``pose_estimation.linear_pose``), and keeps the lower residual. Tracking
    picks the P3P solution nearest the previous one (three points; see
    ``geometry.pose_estimation``).

    Numeric parameter (index 0): the focal length f the estimator assumes (m), set with
    ``set_focal_length``. Float only (scipy's solver): a loop with it is not scalar-convertible.

    Args:
        p_OP: (n, 3) the target's model points in O (m), known exactly.
        focal_length: the f it assumes (m).
        X_CO_prior: the prior pose (the goal's X_CO*, known a priori).
        period: T (s).
        parameters: ``EstimatorParameters``.
    """

    def __init__(
        self,
        p_OP,
        focal_length: float,
        X_CO_prior: RigidTransform,
        period: float,
        parameters: EstimatorParameters | None = None,
    ):
        super().__init__()
        self.p_OP = np.array(p_OP, dtype=float)
        self.num_points = len(self.p_OP)
        self.period = float(period)
        self.parameters = parameters or EstimatorParameters()
        n = self.num_points
        self._features = self.DeclareVectorInputPort("features", 2 * n)
        self._feature_status = self.DeclareVectorInputPort("feature_status", 1)
        self._focal_length_index = self.DeclareNumericParameter(BasicVector([focal_length]))
        # [X_CO as q; p (7), whether it is an estimate (1; 0: the prior, at the first sample)].
        self._state_index = self.DeclareDiscreteState(
            np.concatenate([pose_vector(X_CO_prior), [0.0]])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self.period, offset_sec=0.0, update=self._update
        )
        self._estimate = self.DeclareCacheEntry(
            "estimate",
            ValueProducer(
                allocate=AbstractValue.Make(
                    _Estimate(Status.RUNNING, np.zeros(n), np.zeros(7))
                ).Clone,
                calc=self._calc_estimate,
            ),
            prerequisites_of_calc={
                self.all_input_ports_ticket(),
                self.discrete_state_ticket(self._state_index),
                self.all_parameters_ticket(),
            },
        )
        after = {self._estimate.ticket()}
        self.DeclareVectorOutputPort(
            "point_depths",
            n,
            lambda context, out: out.SetFromVector(self.evaluate(context).depths),
            prerequisites_of_calc=after,
        )
        self.DeclareVectorOutputPort(
            "X_CO_estimate",
            7,
            lambda context, out: out.SetFromVector(self.evaluate(context).pose),
            prerequisites_of_calc=after,
        )
        self.DeclareVectorOutputPort(
            "status",
            1,
            lambda context, out: out.SetAtIndex(0, float(self.evaluate(context).status)),
            prerequisites_of_calc=after,
        )

    def set_focal_length(self, context, focal_length: float) -> None:
        """Sets the f the estimator assumes (m) in this system's context."""
        context.get_mutable_numeric_parameter(self._focal_length_index).SetAtIndex(0, focal_length)

    def focal_length(self, context) -> float:
        return context.get_numeric_parameter(self._focal_length_index).GetAtIndex(0)

    def evaluate(self, context) -> _Estimate:
        """The estimate at this context (cached): ``status``, ``depths``, ``pose``, ``reason``."""
        return self._estimate.Eval(context)

    def failure_reason(self, context) -> str | None:
        """Why the estimate at this context is refused (a sentence), or None. Failures of the
        features themselves are explained by the camera and the extractor."""
        return self.evaluate(context).reason

    def _calc_estimate(self, context, value):
        state = context.get_discrete_state(self._state_index).CopyToVector()
        R_seed, p_seed = pose_estimation.pose_from_vector(state[:7])
        seed_depths = (self.p_OP @ R_seed.T + p_seed)[:, 2]
        upstream = Status.from_code(self._feature_status.Eval(context)[0])
        if upstream is not Status.RUNNING:
            value.set_value(_Estimate(upstream, seed_depths, state[:7].copy()))
            return
        f = self.focal_length(context)
        p = self.parameters
        estimate = pose_estimation.estimate_pose(
            self.p_OP,
            self._features.Eval(context),
            f,
            [(R_seed, p_seed)],
            linear=state[7] < 0.5,
            max_evaluations=p.max_evaluations,
        )
        reason = estimate.failure(p.min_depth, p.max_rms_residual_angle * f)
        if reason is not None:
            value.set_value(
                _Estimate(Status.POSE_ESTIMATION_FAILED, seed_depths, state[:7].copy(), reason)
            )
            return
        value.set_value(_Estimate(Status.RUNNING, estimate.depths, estimate.pose_vector))

    def _update(self, context, discrete_state):
        estimate = self.evaluate(context)
        if estimate.status is Status.RUNNING:
            discrete_state.get_mutable_vector(self._state_index).SetFromVector(
                np.concatenate([estimate.pose, [1.0]])
            )
