"""The IBVS controller: a port adapter over the IBVS law ``laws.ibvs`` (paper eqs. 16-20).

The law, its Jacobian choices and its parameters are ``laws.ibvs``'s (re-exported here:
``IbvsParameters``, ``AdaptiveGain``); this system reads its ports, calls the law for its B
samples, and on a dropped frame applies ``laws.measurement.held_twist``.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs.conventions import Status
from drake_ibvs.laws.ibvs import AdaptiveGain, IbvsLaw, IbvsParameters, infinity_norm
from drake_ibvs.laws.measurement import held_twist
from drake_ibvs.systems.cache import declare_cache_entry
from drake_ibvs.systems.ports import explained_sample, from_batch, to_batch

__all__ = [
    "AdaptiveGain",
    "DesiredFeatures",
    "DesiredFeatures_",
    "IbvsController",
    "IbvsController_",
    "IbvsParameters",
    "infinity_norm",
]


@TemplateSystem.define("IbvsController_", T_list=[float, AutoDiffXd])
def IbvsController_(T):
    class Impl(LeafSystem_[T]):
        """Image-based visual servo law with a choice of image Jacobian, for B samples.

        .. pydrake_system::

            name: IbvsController
            input_ports:
            - features
            - desired_features
            - feature_status
            - point_depths (mono_current, mono_mean, mono_estimated only)
            - frame_dropped (hold_on_dropped_frames only)
            output_ports:
            - camera_twist
            - status

        Ports carry B samples component-major (``systems.ports``; the desired features s* are
        shared); per sample:

        - ``camera_twist``: ``V = (vx, vy, vz, wx, wy, wz)`` in the head frame C (m/s, rad/s).
          It is computed from the features at the same instant (direct feedthrough): the robot
          applies the command from the image at t_k from t_k + latency (``laws.holds``).
        - ``frame_dropped`` (with ``hold_on_dropped_frames``): 1 when this sample's frame was lost;
          the twist is then the previous sample's (a discrete state, updated every ``period``)
          and the status ``RUNNING``: nothing new was measured; but a failing ``feature_status``
          (the camera's, of the true state) stops the sample as on any frame.
        - ``status``: ``Status.RUNNING`` (0) or the reason the law cannot be applied to the current
          features (``laws.ibvs``): the extractor's ``feature_status``, ``DIVERGED``,
          ``INVALID_DISPARITY``, ``SINGULAR_JACOBIAN``. The twist is zero then; it is never
          computed from a rank-deficient Jacobian.

        Numeric parameters (change them in a context, not in the diagram): ``gain`` (index 0,
        lambda in 1/s; unused with an adaptive gain) and ``calibration`` (index 1, ``[f, d]`` the
        law assumes, m; d is unused by the monocular laws), shared by the samples. See
        ``set_gain`` and ``set_calibration``.

        Args:
            parameters: an ``IbvsParameters``.
            batch_size: B.
            max_error_norms: each sample's divergence bound (B, m; default: the parameters'
                ``max_error_norm`` for all).
        """

        def _construct(self, parameters: IbvsParameters, batch_size=1, max_error_norms=None,
                       converter=None):  # fmt: skip
            LeafSystem_[T].__init__(self, converter)
            self.parameters = parameters
            self.law = IbvsLaw(parameters)
            self.kind = parameters.kind
            self.period = parameters.period
            self.num_points = parameters.num_points
            self.num_features = nf = parameters.num_features
            self.twist_selection = parameters.twist_selection
            self.rank_tolerance = parameters.rank_tolerance
            self.batch_size = B = int(batch_size)
            self.max_error_norms = np.broadcast_to(
                np.asarray(
                    parameters.max_error_norm if max_error_norms is None else max_error_norms,
                    dtype=float,
                ),
                (B,),
            ).copy()
            self._features = self.DeclareVectorInputPort("features", nf * B)
            self._desired_features = self.DeclareVectorInputPort("desired_features", nf)
            self._feature_status = self.DeclareVectorInputPort("feature_status", B)
            self._point_depths = (
                self.DeclareVectorInputPort("point_depths", self.num_points * B)
                if self.kind.needs_depths
                else None
            )
            self._gain_index = self.DeclareNumericParameter(BasicVector_[T]([parameters.gain]))
            baseline = 0.0 if parameters.baseline is None else parameters.baseline
            self._calibration_index = self.DeclareNumericParameter(
                BasicVector_[T]([parameters.focal_length, baseline])
            )
            # The law's (V (B, 6), status (B)) at the current inputs, once per context change.
            self._command = declare_cache_entry(
                self,
                "command",
                (),
                self._calc_command,
                {
                    self.all_input_ports_ticket(),
                    self.all_parameters_ticket(),
                },
            )
            output_prerequisites = {self.cache_entry_ticket(self._command)}
            self._frame_dropped = None
            if parameters.hold_on_dropped_frames:
                self._frame_dropped = self.DeclareVectorInputPort("frame_dropped", B)
                self._previous_twist = self.DeclareDiscreteState(6 * B)
                self.DeclarePeriodicDiscreteUpdateEvent(
                    period_sec=self.period, offset_sec=0.0, update=self._remember_twist
                )
                output_prerequisites |= {
                    self.input_port_ticket(self._frame_dropped.get_index()),
                    self.discrete_state_ticket(self._previous_twist),
                }
            self.DeclareVectorOutputPort(
                "status",
                B,
                lambda context, out: out.SetFromVector(self.applied_command(context)[1]),
                prerequisites_of_calc=output_prerequisites,
            )
            self.DeclareVectorOutputPort(
                "camera_twist",
                6 * B,
                lambda context, out: out.SetFromVector(
                    from_batch(self.applied_command(context)[0])
                ),
                prerequisites_of_calc=output_prerequisites,
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.parameters, other.batch_size, other.max_error_norms,
                converter=converter,
            )  # fmt: skip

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
            """``(V (B, 6), status codes (B))`` of the law at the current inputs (cached)."""
            return self.get_cache_entry(self._command).Eval(context)

        def applied_command(self, context):
            """``(V (B, 6), status (B))`` this sample applies: the law's, or for a sample whose
            frame was dropped the previous sample's twist with the status ``RUNNING``."""
            V, status = self.evaluate_command(context)
            if self._frame_dropped is None:
                return V, status
            return held_twist(
                V, status, self._frame_dropped.Eval(context), self._feature_status.Eval(context),
                to_batch(context.get_discrete_state(self._previous_twist).CopyToVector(), 6),
            )  # fmt: skip

        def _remember_twist(self, context, discrete_state):
            discrete_state.get_mutable_vector(self._previous_twist).SetFromVector(
                from_batch(self.applied_command(context)[0])
            )

        def _inputs(self, context):
            depths = self._point_depths
            return (
                to_batch(self._features.Eval(context), self.num_features),
                self._desired_features.Eval(context),
                self._feature_status.Eval(context),
                None if depths is None else to_batch(depths.Eval(context), self.num_points),
            )

        def _calc_command(self, context, output):
            focal_length, baseline = self.calibration(context)
            s, s_desired, feature_status, depths = self._inputs(context)
            V, status = self.law(
                s, s_desired, feature_status, depths, self.gain(context), focal_length, baseline,
                self.max_error_norms,
            )  # fmt: skip
            if V.dtype == object:  # ports of AutoDiffXd take AutoDiffXd statuses
                status = 0.0 * V[:, 0] + status
            output.set_value((V, status))

        def compute_twist(
            self, s, s_desired, feature_status, point_depths, gain, focal_length=None, baseline=None
        ):
            """``(V (6), Status)``: the law for one sample's inputs (default calibration: the
            parameters')."""
            p = self.parameters
            f = p.focal_length if focal_length is None else focal_length
            d = (p.baseline or 0.0) if baseline is None else baseline
            V, status = self.law(
                np.asarray(s)[None], np.asarray(s_desired), np.array([feature_status]),
                None if point_depths is None else np.asarray(point_depths)[None], gain, f, d,
                self.max_error_norms[:1],
            )  # fmt: skip
            return V[0], Status.from_code(status[0])

        def jacobian(
            self, s, s_desired, point_depths=None, focal_length=None, baseline=None
        ) -> np.ndarray:
            """The image Jacobian this controller uses at one sample's features s (4n x 6 or
            2n x 6), with the assumed f and d (default: the values it was built with)."""
            p = self.parameters
            f = p.focal_length if focal_length is None else focal_length
            d = p.baseline if baseline is None else baseline
            depths = None if point_depths is None else np.asarray(point_depths)[None]
            return self.law.jacobian(np.asarray(s)[None], np.asarray(s_desired), depths, f, d)[0]

        def failure_reason(self, context, sample: int | None = None) -> str | None:
            """Why the law refuses sample ``sample``'s (default: the first refused sample's)
            features at this context (float), or None. The extractor's own failures
            (``feature_status``) are explained by the extractor."""
            V, status = self.evaluate_command(context)
            b = explained_sample(np.asarray(status, dtype=float) != 0.0, sample)
            if b is None:
                return None
            s, s_desired, _, depths = self._inputs(context)
            focal_length, baseline = self.calibration(context)
            return self.law.error_explanation(
                Status.from_code(status[b]), np.asarray(s[b], dtype=float),
                np.asarray(s_desired, dtype=float), None if depths is None else depths[b],
                focal_length, baseline, self.max_error_norms[b],
            )  # fmt: skip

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
