"""The IBVS controller: ``V = -lambda J^+ (s - s_d)`` (paper eqs. 16-20).

The Jacobian choices follow ViSP's vocabulary (``vpServo``: current / desired / mean interaction
matrix) beside the paper's stereo method:

- ``stereo``: the exact stereo image Jacobian from the current disparities, recomputed every sample
  (the paper's method). Needs only the image and the calibration (f, d).
- ``mono_desired``: the monocular interaction matrix at the desired features and desired depths,
  fixed (the paper's "conventional" method: the goal's depths are known a priori).
- ``mono_current``: the monocular interaction matrix at the current features with the true current
  depths. A simulation-only oracle: one camera cannot measure depth.
- ``mono_mean``: the mean of the two above (ViSP's ``MEAN``; it uses the true current depths too).
"""

import dataclasses
import functools
import math

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector_, LeafSystem_, ValueProducer
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs import geometry
from drake_ibvs.conventions import JacobianKind, Status


@dataclasses.dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's ``vpAdaptiveGain``: ``lambda(x) = a exp(-b x) + c`` with ``a = lambda(0) -
    lambda(inf)``, ``b = lambda'(0) / a``, ``c = lambda(inf)`` (so lambda(0) = at_zero, lambda(x) ->
    at_infinity, and the slope at zero is -slope_at_zero), x the infinity norm of the error.

    As in ViSP, whose features are normalised image coordinates, x is ``||s - s*||_inf / f`` (the
    error in units of the focal length the law assumes), so ViSP's settings carry over: the issue's
    example ``(4.0, 0.4, 30.0)`` gives lambda = 4 at the goal and about 0.4 from errors of 0.1 f.

    Attributes:
        at_zero: lambda(0) (1/s).
        at_infinity: lambda(inf) (1/s), at most at_zero.
        slope_at_zero: -lambda'(0) (1/s per unit of x), >= 0.
    """

    at_zero: float
    at_infinity: float
    slope_at_zero: float

    def __call__(self, x):
        """lambda(x), for x a float, an AutoDiffXd or an array (the batched law)."""
        a = self.at_zero - self.at_infinity
        # ViSP: a constant gain when a is zero (b is then undefined).
        b = 0.0 if abs(a) <= np.finfo(float).eps else self.slope_at_zero / a
        return a * np.exp(-b * x) + self.at_infinity


def infinity_norm(e):
    """max_i |e_i| of a float or AutoDiffXd vector (the AutoDiffXd one keeps its derivatives)."""
    if e.dtype != object:
        return np.max(np.abs(e))
    return abs(e[int(np.argmax(np.abs(geometry.values(e))))])


@dataclasses.dataclass(frozen=True, kw_only=True)
class IbvsParameters:
    """What an ``IbvsController`` is built with (keyword-only, immutable).

    ``gain``, ``focal_length`` and ``baseline`` are only the defaults of the controller's numeric
    parameters: a context can change them without rebuilding the diagram (gain and calibration
    sweeps, as Drake's ``MonteCarloSimulation`` varies a context).

    Attributes:
        kind: a ``JacobianKind``.
        num_points: n.
        period: the control period T (s).
        gain: lambda (1/s).
        focal_length: the focal length f the law assumes (m).
        baseline: the baseline d it assumes (m); stereo only.
        desired_depths: the depths Z* of the points at the goal (m); monocular only.
        rank_tolerance: the smallest allowed ``sigma_min / sigma_max`` of the Jacobian.
        max_error_norm: ``||s - s_d||`` above which the loop is declared diverged (m).
        twist_selection: the twist components the robot can make (indices into
            ``(vx, vy, vz, wx, wy, wz)``; None: all six). The law then uses those columns of the
            Jacobian only, ``V_S = -lambda (J S)^+ e``, and outputs zero in the others (a 4-axis
            SCARA: ``(0, 1, 2, 5)``).
    """

    kind: JacobianKind
    num_points: int
    period: float
    focal_length: float
    gain: float = 1.0
    baseline: float | None = None
    desired_depths: tuple | None = None
    rank_tolerance: float = 1e-6
    max_error_norm: float = math.inf
    twist_selection: tuple | None = None
    hold_on_dropped_frames: bool = False
    adaptive_gain: AdaptiveGain | None = None

    def __post_init__(self):
        # Normalise the types once (a frozen dataclass sets its fields through object.__setattr__).
        set_field = functools.partial(object.__setattr__, self)
        set_field("kind", JacobianKind(self.kind))
        if self.desired_depths is not None:
            set_field("desired_depths", tuple(float(z) for z in self.desired_depths))
        if self.adaptive_gain is not None and not isinstance(self.adaptive_gain, AdaptiveGain):
            set_field("adaptive_gain", AdaptiveGain(*self.adaptive_gain))
        if self.twist_selection is not None:
            set_field("twist_selection", tuple(int(i) for i in self.twist_selection))
            if len(set(self.twist_selection)) != len(self.twist_selection) or not set(
                self.twist_selection
            ) <= set(range(6)):
                raise ValueError(
                    f"twist_selection must be distinct indices 0..5: {self.twist_selection}"
                )
        if self.kind.is_stereo and self.baseline is None:
            raise ValueError("the stereo Jacobian needs a baseline")
        if not self.kind.is_stereo and self.desired_depths is None:
            raise ValueError(f"the {self.kind.value} Jacobian needs the desired depths")

    @property
    def num_features(self) -> int:
        return (4 if self.kind.is_stereo else 2) * self.num_points


@TemplateSystem.define("IbvsController_", T_list=[float, AutoDiffXd])
def IbvsController_(T):
    class Impl(LeafSystem_[T]):
        """Image-based visual servo law with a choice of image Jacobian.

        .. pydrake_system::

            name: IbvsController
            input_ports:
            - features
            - desired_features
            - feature_status
            - point_depths (mono_current and mono_mean only)
            - frame_dropped (hold_on_dropped_frames only)
            output_ports:
            - camera_twist
            - status

        - ``camera_twist``: ``V = (vx, vy, vz, wx, wy, wz)`` in the head frame C (m/s, rad/s).
          It is computed from the features at the same instant (direct feedthrough): the robot
          applies the command from the image at t_k from t_k + latency (``loop``'s Timing).
        - ``frame_dropped`` (with ``hold_on_dropped_frames``): 1 when this sample's frame was lost;
          the twist is then the previous sample's (a discrete state, updated every ``period``)
          and the status ``RUNNING``: nothing new was measured.
        - ``status``: ``Status.RUNNING`` (0) or the reason the law cannot be applied to the current
          features: the extractor's ``feature_status``, ``INVALID_DISPARITY`` (a stereo disparity
          at or below zero), ``SINGULAR_JACOBIAN`` (``sigma_min / sigma_max`` below
          ``rank_tolerance``), ``DIVERGED`` (error norm above ``max_error_norm``). The twist is zero
          then; it is never computed from a rank-deficient Jacobian.

        With ``adaptive_gain`` (an ``AdaptiveGain``), lambda is that function of the error's
        infinity norm over the assumed f, recomputed every sample; the ``gain`` parameter is then
        unused.

        Numeric parameters (change them in a context, not in the diagram): ``gain`` (index 0,
        lambda in 1/s) and ``calibration`` (index 1, ``[f, d]`` the law assumes, m; d is unused by
        the monocular laws). See ``set_gain`` and ``set_calibration``.

        Args:
            parameters: an ``IbvsParameters``.
        """

        def _construct(self, parameters: IbvsParameters, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.parameters = parameters
            self.kind = parameters.kind
            self.period = parameters.period
            self.num_points = parameters.num_points
            self.num_features = parameters.num_features
            self.twist_selection = parameters.twist_selection
            self.rank_tolerance = parameters.rank_tolerance
            self._desired_depths = (
                None
                if parameters.desired_depths is None
                else np.array(parameters.desired_depths, dtype=float)
            )
            self._max_error_norm_squared = parameters.max_error_norm**2
            self._is_stereo = self.kind.is_stereo
            self._desired_cache = None
            nf = self.num_features
            self._features = self.DeclareVectorInputPort("features", nf)
            self._desired_features = self.DeclareVectorInputPort("desired_features", nf)
            self._feature_status = self.DeclareVectorInputPort("feature_status", 1)
            self._point_depths = (
                self.DeclareVectorInputPort("point_depths", self.num_points)
                if self.kind.needs_depths
                else None
            )
            self._gain_index = self.DeclareNumericParameter(BasicVector_[T]([parameters.gain]))
            baseline = 0.0 if parameters.baseline is None else parameters.baseline
            self._calibration_index = self.DeclareNumericParameter(
                BasicVector_[T]([parameters.focal_length, baseline])
            )
            # The command and status at the current features, computed once per context change.
            self._command = self.DeclareCacheEntry(
                "command",
                ValueProducer(
                    allocate=AbstractValue.Make(np.zeros(7)).Clone, calc=self._calc_command
                ),
                prerequisites_of_calc={
                    self.all_input_ports_ticket(),
                    self.all_parameters_ticket(),
                },
            ).cache_index()
            output_prerequisites = {self.cache_entry_ticket(self._command)}
            self._frame_dropped = None
            if parameters.hold_on_dropped_frames:
                self._frame_dropped = self.DeclareVectorInputPort("frame_dropped", 1)
                self._previous_twist = self.DeclareDiscreteState(6)
                self.DeclarePeriodicDiscreteUpdateEvent(
                    period_sec=self.period, offset_sec=0.0, update=self._remember_twist
                )
                output_prerequisites |= {
                    self.input_port_ticket(self._frame_dropped.get_index()),
                    self.discrete_state_ticket(self._previous_twist),
                }
            self.DeclareVectorOutputPort(
                "status",
                1,
                lambda context, out: out.SetAtIndex(0, self.applied_command(context)[6]),
                prerequisites_of_calc=output_prerequisites,
            )
            self.DeclareVectorOutputPort(
                "camera_twist",
                6,
                lambda context, out: out.SetFromVector(self.applied_command(context)[:6]),
                prerequisites_of_calc=output_prerequisites,
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.parameters, converter=converter)

        # ---- numeric parameters ----------------------------------------------------------------

        def set_gain(self, context, gain: float) -> None:
            """Sets lambda (1/s) in this system's context."""
            context.get_mutable_numeric_parameter(self._gain_index).SetAtIndex(0, gain)

        def set_calibration(self, context, focal_length: float, baseline: float | None = None):
            """Sets the f (and, for the stereo law, d) the law assumes (m) in this system's
            context."""
            calibration = context.get_mutable_numeric_parameter(self._calibration_index)
            calibration.SetAtIndex(0, focal_length)
            if baseline is not None:
                calibration.SetAtIndex(1, baseline)

        def gain(self, context):
            return context.get_numeric_parameter(self._gain_index).GetAtIndex(0)

        def calibration(self, context):
            """``(f, d)`` the law assumes in this context."""
            calibration = context.get_numeric_parameter(self._calibration_index)
            # GetAtIndex gives Python scalars: numpy scalars would slow the Jacobian's arithmetic.
            return calibration.GetAtIndex(0), calibration.GetAtIndex(1)

        # ---- the law ---------------------------------------------------------------------------

        def evaluate_command(self, context):
            """``[V (6), status]`` at the current inputs (cached)."""
            return self.get_cache_entry(self._command).Eval(context)

        def applied_command(self, context):
            """``[V (6), status]`` this sample applies: the law's, or on a dropped frame the
            previous sample's twist with the status ``RUNNING``."""
            if self._frame_dropped is not None and self._frame_dropped.Eval(context)[0] != 0.0:
                held = context.get_discrete_state(self._previous_twist).CopyToVector()
                return np.concatenate([held, [0.0 * held[0]]])
            return self.evaluate_command(context)

        def _remember_twist(self, context, discrete_state):
            discrete_state.get_mutable_vector(self._previous_twist).SetFromVector(
                self.applied_command(context)[:6]
            )

        def _calc_command(self, context, output):
            focal_length, baseline = self.calibration(context)
            V, status = self.compute_twist(
                self._features.Eval(context),
                self._desired_features.Eval(context),
                self._feature_status.Eval(context)[0],
                None if self._point_depths is None else self._point_depths.Eval(context),
                self.gain(context),
                focal_length,
                baseline,
            )
            output.set_value(np.concatenate([V, [0.0 * V[0] + float(status)]]))

        def jacobian(
            self, s, s_desired, point_depths=None, focal_length=None, baseline=None
        ) -> np.ndarray:
            """The image Jacobian this controller uses at features s (4n x 6 or 2n x 6), with the
            assumed f and d (default: the values it was built with)."""
            f = self.parameters.focal_length if focal_length is None else focal_length
            if self.kind is JacobianKind.STEREO:
                d = self.parameters.baseline if baseline is None else baseline
                return geometry.stereo_image_jacobian(s, f, d)
            J_desired = self._desired_interaction_matrix(s_desired, f)
            if self.kind is JacobianKind.MONO_DESIRED:
                return J_desired
            J_current = geometry.mono_interaction_matrix(s, point_depths, f)
            # mono_estimated: the same matrix, its point_depths from the pose estimator.
            if self.kind in (JacobianKind.MONO_CURRENT, JacobianKind.MONO_ESTIMATED):
                return J_current
            return 0.5 * (J_current + J_desired)

        def _desired_interaction_matrix(self, s_desired, f):
            # Fixed while the desired features and f are: computed once per distinct pair.
            if s_desired.dtype == object or not isinstance(f, float):
                return geometry.mono_interaction_matrix(s_desired, self._desired_depths, f)
            key = (s_desired.tobytes(), f)
            if self._desired_cache is None or self._desired_cache[0] != key:
                J = geometry.mono_interaction_matrix(s_desired, self._desired_depths, f)
                self._desired_cache = (key, J)
            return self._desired_cache[1]

        def failure_reason(self, context) -> str | None:
            """Why the law refuses the features at this context (float), or None. The extractor's
            own failures (``feature_status``) are explained by the extractor."""
            s = np.asarray(self._features.Eval(context), dtype=float)
            s_desired = np.asarray(self._desired_features.Eval(context), dtype=float)
            status = Status.from_code(self.evaluate_command(context)[6])
            if status is Status.DIVERGED:
                return (
                    f"||s - s*|| = {np.linalg.norm(s - s_desired):.4g} m, above divergence_ratio "
                    f"times the initial error ({self.parameters.max_error_norm:.4g} m)"
                )
            if status is Status.INVALID_DISPARITY:
                disparities = geometry.disparities(s)
                i = int(np.argmin(disparities))
                return f"target point {i + 1}'s disparity Lx - Rx = {disparities[i]:.4g} m <= 0"
            if status is Status.SINGULAR_JACOBIAN:
                focal_length, baseline = self.calibration(context)
                depths = None if self._point_depths is None else self._point_depths.Eval(context)
                J = self.jacobian(s, s_desired, depths, focal_length, baseline)
                if self.twist_selection is not None:
                    J = J[:, list(self.twist_selection)]
                return (
                    f"the image Jacobian's sigma_min / sigma_max = "
                    f"{geometry.singular_value_ratio(J):.3g} is below controller.rank_tolerance = "
                    f"{self.rank_tolerance:g}"
                )
            return None

        def compute_twist(
            self, s, s_desired, feature_status, point_depths, gain, focal_length=None, baseline=None
        ):
            """``(V, status)``: the twist (6) and the ``Status`` at these inputs."""
            zero = 0.0 * s[:6]  # of s's scalar type
            if feature_status != 0.0:
                return zero, Status.from_code(geometry.scalar_value(feature_status))
            e = s - s_desired
            if geometry.scalar_value(e @ e) > self._max_error_norm_squared:
                return zero, Status.DIVERGED
            if self._is_stereo and min(geometry.values(geometry.disparities(s)).tolist()) <= 0.0:
                return zero, Status.INVALID_DISPARITY
            J = self.jacobian(s, s_desired, point_depths, focal_length, baseline)
            if self.twist_selection is not None:
                J = J[:, list(self.twist_selection)]
            E = geometry.pseudo_inverse_apply(J, e, self.rank_tolerance)
            if E is None:
                return zero, Status.SINGULAR_JACOBIAN
            if self.parameters.adaptive_gain is not None:
                f = self.parameters.focal_length if focal_length is None else focal_length
                gain = self.parameters.adaptive_gain(infinity_norm(e) / f)
            if self.twist_selection is None:
                return -gain * E, Status.RUNNING
            V = zero.copy()
            V[list(self.twist_selection)] = -gain * E
            return V, Status.RUNNING

    return Impl


IbvsController = IbvsController_[None]


@TemplateSystem.define("DesiredFeatures_", T_list=[float, AutoDiffXd])
def DesiredFeatures_(T):
    class Impl(LeafSystem_[T]):
        """The desired features s* as a source, held in a numeric parameter.

        .. pydrake_system::

            name: DesiredFeatures
            output_ports:
            - desired_features

        Unlike ``ConstantVectorSource``, its output depends on its parameter only, not on time, so
        the controller's cached command stays valid between control samples (a loop whose plant
        steps faster than the controller would otherwise recompute the law at every plant step).
        Set ``context.get_mutable_numeric_parameter(0)`` to teach new desired features.

        Args:
            value: s* (the features at the goal).
        """

        def _construct(self, value, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.value = np.array(value, dtype=float)
            index = self.DeclareNumericParameter(BasicVector_[T](self.value))
            self.DeclareVectorOutputPort(
                "desired_features",
                len(self.value),
                lambda context, out: out.SetFrom(context.get_numeric_parameter(index)),
                prerequisites_of_calc={self.all_parameters_ticket()},
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.value, converter=converter)

    return Impl


DesiredFeatures = DesiredFeatures_[None]
