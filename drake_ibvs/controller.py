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

import enum

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector_, LeafSystem_, ValueProducer
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs import geometry
from drake_ibvs.status import Status


class JacobianKind(enum.Enum):
    STEREO = "stereo"
    MONO_DESIRED = "mono_desired"
    MONO_CURRENT = "mono_current"
    MONO_MEAN = "mono_mean"

    @property
    def is_stereo(self) -> bool:
        return self is JacobianKind.STEREO

    @property
    def needs_depths(self) -> bool:
        return self in (JacobianKind.MONO_CURRENT, JacobianKind.MONO_MEAN)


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
            output_ports:
            - camera_twist
            - status

        - ``camera_twist``: ``V = (vx, vy, vz, wx, wy, wz)`` in the head frame C (m/s, rad/s).
          With ``latency_periods = 0`` it is computed from the features at the same instant
          (direct feedthrough: the command from the image at t_k acts over [t_k, t_k + T)). With
          ``latency_periods = 1`` it is a discrete state updated every ``period`` (one sample late).
        - ``status``: ``Status.RUNNING`` (0) or the reason the law cannot be applied to the current
          features: the camera's ``feature_status``, ``INVALID_DISPARITY`` (a stereo disparity at
          or below zero), ``SINGULAR_JACOBIAN`` (``sigma_min / sigma_max`` below
          ``rank_tolerance``), ``DIVERGED`` (error norm above ``max_error_norm``). The twist is zero
          then; it is never computed from a rank-deficient Jacobian.

        The gain lambda (1/s) is a numeric parameter (index 0), so it can be changed in a context
        without rebuilding the diagram.

        Args:
            kind: a ``JacobianKind``.
            gain: lambda (1/s).
            period: the control period T (s).
            focal_length: the focal length f the controller assumes (m).
            baseline: the baseline d it assumes (m); stereo only.
            num_points: n.
            desired_depths: the depths Z* of the points at the goal (m); monocular only.
            latency_periods: 0 or 1.
            rank_tolerance: the smallest allowed ``sigma_min / sigma_max`` of the Jacobian.
            max_error_norm: ``||s - s_d||`` above which the loop is declared diverged (m).
            twist_selection: the twist components the robot can make (indices into
                ``(vx, vy, vz, wx, wy, wz)``; None: all six). The law then uses those columns of the
                Jacobian only, ``V_S = -lambda (J S)^+ e``, and outputs zero in the others (a
                4-axis SCARA: ``(0, 1, 2, 5)``).
        """

        def _construct(
            self,
            kind,
            gain,
            period,
            focal_length,
            baseline=None,
            num_points=4,
            desired_depths=None,
            latency_periods=0,
            rank_tolerance=1e-6,
            max_error_norm=np.inf,
            twist_selection=None,
            converter=None,
        ):
            LeafSystem_[T].__init__(self, converter)
            self.kind = JacobianKind(kind)
            self.gain = float(gain)
            self.period = float(period)
            self.focal_length = float(focal_length)
            self.baseline = None if baseline is None else float(baseline)
            self.num_points = int(num_points)
            self.desired_depths = (
                None if desired_depths is None else np.array(desired_depths, dtype=float)
            )
            self.latency_periods = int(latency_periods)
            self.rank_tolerance = float(rank_tolerance)
            self.max_error_norm = float(max_error_norm)
            self._max_error_norm_squared = self.max_error_norm**2
            self.twist_selection = None if twist_selection is None else tuple(twist_selection)
            if self.twist_selection is not None and (
                len(set(self.twist_selection)) != len(self.twist_selection)
                or not set(self.twist_selection) <= set(range(6))
            ):
                raise ValueError(
                    f"twist_selection must be distinct indices 0..5: {twist_selection}"
                )
            self._is_stereo = self.kind.is_stereo
            if self.kind.is_stereo and self.baseline is None:
                raise ValueError("the stereo Jacobian needs a baseline")
            if not self.kind.is_stereo and self.desired_depths is None:
                raise ValueError(f"the {self.kind.value} Jacobian needs the desired depths")
            if self.latency_periods not in (0, 1):
                raise ValueError("latency_periods must be 0 or 1")

            self._desired_cache = None
            nf = (4 if self.kind.is_stereo else 2) * self.num_points
            self.num_features = nf
            self._features = self.DeclareVectorInputPort("features", nf)
            self._desired_features = self.DeclareVectorInputPort("desired_features", nf)
            self._feature_status = self.DeclareVectorInputPort("feature_status", 1)
            self._point_depths = (
                self.DeclareVectorInputPort("point_depths", self.num_points)
                if self.kind.needs_depths
                else None
            )
            self._gain_index = self.DeclareNumericParameter(BasicVector_[T]([self.gain]))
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
            self.DeclareVectorOutputPort(
                "status",
                1,
                lambda context, out: out.SetAtIndex(0, self.evaluate_command(context)[6]),
                prerequisites_of_calc={self.cache_entry_ticket(self._command)},
            )
            if self.latency_periods == 0:
                self.DeclareVectorOutputPort(
                    "camera_twist",
                    6,
                    lambda context, out: out.SetFromVector(self.evaluate_command(context)[:6]),
                    prerequisites_of_calc={self.cache_entry_ticket(self._command)},
                )
            else:
                held = self.DeclareDiscreteState(6)
                self.DeclarePeriodicDiscreteUpdateEvent(
                    period_sec=self.period, offset_sec=0.0, update=self._hold_command
                )
                self.DeclareStateOutputPort("camera_twist", held)

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other.kind,
                other.gain,
                other.period,
                other.focal_length,
                other.baseline,
                other.num_points,
                other.desired_depths,
                other.latency_periods,
                other.rank_tolerance,
                other.max_error_norm,
                other.twist_selection,
                converter=converter,
            )

        def evaluate_command(self, context):
            """``[V (6), status]`` at the current inputs (cached)."""
            return self.get_cache_entry(self._command).Eval(context)

        def _hold_command(self, context, discrete_state):
            discrete_state.get_mutable_vector(0).SetFromVector(self.evaluate_command(context)[:6])

        def _calc_command(self, context, output):
            V, status = self.compute_twist(
                self._features.Eval(context),
                self._desired_features.Eval(context),
                self._feature_status.Eval(context)[0],
                None if self._point_depths is None else self._point_depths.Eval(context),
                context.get_numeric_parameter(self._gain_index).GetAtIndex(0),
            )
            output.set_value(np.concatenate([V, [0.0 * V[0] + float(status)]]))

        def jacobian(self, s, s_desired, point_depths=None):
            """The image Jacobian this controller uses at features s (4n x 6 or 2n x 6)."""
            f = self.focal_length
            if self.kind is JacobianKind.STEREO:
                return geometry.stereo_image_jacobian(s, f, self.baseline)
            J_desired = self._desired_interaction_matrix(s_desired)
            if self.kind is JacobianKind.MONO_DESIRED:
                return J_desired
            J_current = geometry.mono_interaction_matrix(s, point_depths, f)
            if self.kind is JacobianKind.MONO_CURRENT:
                return J_current
            return 0.5 * (J_current + J_desired)

        def _desired_interaction_matrix(self, s_desired):
            # Fixed while the desired features are: computed once per distinct value.
            if s_desired.dtype == object:
                return geometry.mono_interaction_matrix(
                    s_desired, self.desired_depths, self.focal_length
                )
            key = s_desired.tobytes()
            if self._desired_cache is None or self._desired_cache[0] != key:
                J = geometry.mono_interaction_matrix(
                    s_desired, self.desired_depths, self.focal_length
                )
                self._desired_cache = (key, J)
            return self._desired_cache[1]

        def compute_twist(self, s, s_desired, feature_status, point_depths, gain):
            """``(V, status)``: the twist (6) and the ``Status`` at these inputs."""
            zero = 0.0 * s[:6]  # of s's scalar type
            if feature_status != 0.0:
                return zero, Status.from_code(geometry.scalar_value(feature_status))
            e = s - s_desired
            if geometry.scalar_value(e @ e) > self._max_error_norm_squared:
                return zero, Status.DIVERGED
            if self._is_stereo and min(geometry.values(geometry.disparities(s)).tolist()) <= 0.0:
                return zero, Status.INVALID_DISPARITY
            J = self.jacobian(s, s_desired, point_depths)
            if self.twist_selection is not None:
                J = J[:, list(self.twist_selection)]
            E = geometry.pseudo_inverse_apply(J, e, self.rank_tolerance)
            if E is None:
                return zero, Status.SINGULAR_JACOBIAN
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
