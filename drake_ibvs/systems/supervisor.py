"""The loop supervisor: stops the simulation when a status says the loop cannot go on."""

from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import EventStatus, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs.geometry import scalar_value


@TemplateSystem.define("LoopSupervisor_", T_list=[float, AutoDiffXd])
def LoopSupervisor_(T):
    class Impl(LeafSystem_[T]):
        """Ends the simulation at the first control sample where a status input is not 0.

        .. pydrake_system::

            name: LoopSupervisor
            input_ports:
            - status_0
            - ...
            - status_(n-1)

        A periodic publish event every ``period`` (at the control samples, t = 0 included) returns
        ``ReachedTermination`` when any status is not ``Status.RUNNING``, so ``AdvanceTo`` stops at
        that sample. It runs at the control rate whatever the plant's rate, so a 1 ms plant costs
        no Python call per plant step. It has no state and no output: linearisations ignore it.

        Args:
            period: the control period T (s).
            num_inputs: how many status inputs (e.g. the IBVS law's and the arm's).
        """

        def _construct(self, period, num_inputs=1, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.period = float(period)
            self.num_inputs = int(num_inputs)
            self._inputs = [
                self.DeclareVectorInputPort(f"status_{i}", 1) for i in range(num_inputs)
            ]
            self.DeclarePeriodicPublishEvent(
                period_sec=self.period, offset_sec=0.0, publish=self._check
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.period, other.num_inputs, converter=converter)

        def status_code(self, context) -> float:
            """The first non-zero status code among the inputs, or 0."""
            for port in self._inputs:
                code = scalar_value(port.Eval(context)[0])
                if code != 0.0:
                    return code
            return 0.0

        def _check(self, context):
            if self.status_code(context) != 0.0:
                return EventStatus.ReachedTermination(self, "loop status")
            return EventStatus.Succeeded()

    return Impl


LoopSupervisor = LoopSupervisor_[None]
