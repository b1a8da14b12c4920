"""The free-flying camera: the 6-DoF plant of the paper's simulation (section 3)."""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs import geometry


@TemplateSystem.define("FreeCamera_", T_list=[float, AutoDiffXd])
def FreeCamera_(T):
    class Impl(LeafSystem_[T]):
        """A camera that moves exactly as commanded: the held twist, integrated on SE(3).

        .. pydrake_system::

            name: FreeCamera
            input_ports:
            - camera_twist
            output_ports:
            - X_WC

        Discrete state ``[qw, qx, qy, qz, px, py, pz]`` of X_WC (Drake's floating-body layout),
        updated every ``period`` by ``X_WC <- X_WC exp(T [V])`` with the twist ``V = (v, w)`` (in C)
        held over the period: the exact SE(3) exponential, so the only approximation in the loop is
        the zero-order hold itself. The update renormalises the quaternion, so its norm is not a
        mode of the loop: a linearisation shows it as one eigenvalue at 0.

        Args:
            period: T (s).
            x_WC_initial: the initial state, a 7-vector.
        """

        def _construct(self, period, x_WC_initial, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.period = float(period)
            self.x_WC_initial = np.array(x_WC_initial, dtype=float)
            self._camera_twist = self.DeclareVectorInputPort("camera_twist", 6)
            state = self.DeclareDiscreteState(self.x_WC_initial)
            self.DeclarePeriodicDiscreteUpdateEvent(
                period_sec=self.period, offset_sec=0.0, update=self._update
            )
            self.DeclareStateOutputPort("X_WC", state)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.period, other.x_WC_initial, converter=converter)

        def _update(self, context, discrete_state):
            x = context.get_discrete_state_vector().CopyToVector()
            V = self._camera_twist.Eval(context)
            discrete_state.get_mutable_vector(0).SetFromVector(
                geometry.integrate_body_twist(x, V, self.period)
            )

    return Impl


FreeCamera = FreeCamera_[None]
