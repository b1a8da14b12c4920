"""The free-flying camera: the 6-DoF plant of the paper's simulation (section 3)."""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs import geometry


def check_latency(period: float, latency: float) -> tuple:
    """``(T, tau)`` as floats, or ValueError unless 0 <= tau <= T."""
    period, latency = float(period), float(latency)
    if not 0.0 <= latency <= period:
        raise ValueError(f"latency must be in [0, period = {period:g}] s (got {latency:g})")
    return period, latency


@TemplateSystem.define("FreeCamera_", T_list=[float, AutoDiffXd])
def FreeCamera_(T):
    class Impl(LeafSystem_[T]):
        """A camera that moves exactly as commanded: the held twists, integrated on SE(3).

        .. pydrake_system::

            name: FreeCamera
            input_ports:
            - camera_twist
            output_ports:
            - X_WC

        Discrete state: group 0, ``[qw, qx, qy, qz, px, py, pz]`` of X_WC (Drake's floating-body
        layout), updated every ``period`` T. The twist ``V_k = (v, w)`` (in C) computed from the
        image at t_k acts from t_k + tau (the latency), the previous one ``V_{k-1}`` before that:

            X_WC[k+1] = X_WC[k] exp(tau [V_{k-1}]) exp((T - tau) [V_k])

        with the exact SE(3) exponential, so the only approximation in the loop is the zero-order
        hold itself. With tau > 0, group 1 holds ``V_{k-1}`` (zero at the start); with tau = 0
        there is no group 1 and the update is ``X_WC exp(T [V_k])``. Each exponential
        renormalises the quaternion, so its norm is not a mode of the loop: a linearisation shows
        it as one eigenvalue at 0.

        Args:
            period: T (s).
            x_WC_initial: the initial state, a 7-vector.
            latency: tau (s), 0 <= tau <= T.
        """

        def _construct(self, period, x_WC_initial, latency=0.0, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.period, self.latency = check_latency(period, latency)
            self.x_WC_initial = np.array(x_WC_initial, dtype=float)
            self._camera_twist = self.DeclareVectorInputPort("camera_twist", 6)
            state = self.DeclareDiscreteState(self.x_WC_initial)
            if self.latency > 0.0:
                self.DeclareDiscreteState(6)  # V_{k-1}
            self.DeclarePeriodicDiscreteUpdateEvent(
                period_sec=self.period, offset_sec=0.0, update=self._update
            )
            self.DeclareStateOutputPort("X_WC", state)

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.period, other.x_WC_initial, other.latency, converter=converter
            )

        def _update(self, context, discrete_state):
            x = context.get_discrete_state(0).CopyToVector()
            V = self._camera_twist.Eval(context)
            tau = self.latency
            if tau > 0.0:
                x = geometry.integrate_body_twist(
                    x, context.get_discrete_state(1).CopyToVector(), tau
                )
                discrete_state.get_mutable_vector(1).SetFromVector(V)
            if tau < self.period:  # tau = T: V_k waits for the next period (no exp(0) round-off)
                x = geometry.integrate_body_twist(x, V, self.period - tau)
            discrete_state.get_mutable_vector(0).SetFromVector(x)

    return Impl


FreeCamera = FreeCamera_[None]
