"""The free-flying camera: the 6-DoF plant of the paper's simulation (section 3)."""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs.laws.holds import check_latency, held_step, pose_step
from drake_ibvs.systems.ports import from_batch, to_batch

__all__ = ["FreeCamera", "FreeCamera_", "check_latency"]


@TemplateSystem.define("FreeCamera_", T_list=[float, AutoDiffXd])
def FreeCamera_(T):
    class Impl(LeafSystem_[T]):
        """Cameras that move exactly as commanded: the held twists, integrated on SE(3), for B
        samples.

        .. pydrake_system::

            name: FreeCamera
            input_ports:
            - camera_twist
            - status (with stoppable)
            output_ports:
            - X_WC

        Discrete state: group 0, ``[qw, qx, qy, qz, px, py, pz]`` of each X_WC (Drake's
        floating-body layout; B samples component-major, ``systems.ports``), updated every
        ``period`` T by ``laws.holds.pose_step``: the twist ``V_k = (v, w)`` (in C) computed from
        the image at t_k acts from t_k + tau (the latency), the previous one ``V_{k-1}`` before,

            X_WC[k+1] = X_WC[k] exp(tau [V_{k-1}]) exp((T - tau) [V_k])

        with the exact SE(3) exponential, so the only approximation in the loop is the zero-order
        hold itself. With tau > 0, group 1 holds ``V_{k-1}`` (zero at the start). Each
        exponential renormalises the quaternion, so its norm is not a mode of the loop: a
        linearisation shows it as one eigenvalue at 0. With ``stoppable``, a sample whose
        ``status`` input is not 0 keeps its pose (its loop has stopped).

        Args:
            period: T (s).
            x_WC_initial: the initial state, a 7-vector or (B, 7).
            latency: tau (s), 0 <= tau <= T.
            stoppable: add the ``status`` input.
        """

        def _construct(self, period, x_WC_initial, latency=0.0, stoppable=False, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.period, self.latency = check_latency(period, latency)
            self.x_WC_initial = np.array(x_WC_initial, dtype=float).reshape(-1, 7)
            self.batch_size = B = len(self.x_WC_initial)
            self.stoppable = bool(stoppable)
            self._camera_twist = self.DeclareVectorInputPort("camera_twist", 6 * B)
            self._status = self.DeclareVectorInputPort("status", B) if stoppable else None
            state = self.DeclareDiscreteState(from_batch(self.x_WC_initial))
            if self.latency > 0.0:
                self.DeclareDiscreteState(6 * B)  # V_{k-1}
            self.DeclarePeriodicDiscreteUpdateEvent(
                period_sec=self.period, offset_sec=0.0, update=self._update
            )
            self.DeclareStateOutputPort("X_WC", state)

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.period, other.x_WC_initial, other.latency, other.stoppable,
                converter=converter,
            )  # fmt: skip

        def _update(self, context, discrete_state):
            V_previous = None
            if self.latency > 0.0:
                V_previous = to_batch(context.get_discrete_state(1).CopyToVector(), 6)
            x, V_held = held_step(
                pose_step, to_batch(context.get_discrete_state(0).CopyToVector(), 7), V_previous,
                to_batch(self._camera_twist.Eval(context), 6), self.period, self.latency,
                None if self._status is None else self._status.Eval(context),
            )  # fmt: skip
            discrete_state.get_mutable_vector(0).SetFromVector(from_batch(x))
            if V_held is not None:
                discrete_state.get_mutable_vector(1).SetFromVector(from_batch(V_held))

    return Impl


FreeCamera = FreeCamera_[None]
