"""The loop supervisor: which samples of a loop have stopped, and when the simulation ends."""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import EventStatus, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs import geometry
from drake_ibvs.laws.supervision import first_failure, stop_status


@TemplateSystem.define("LoopSupervisor_", T_list=[float, AutoDiffXd])
def LoopSupervisor_(T):
    class Impl(LeafSystem_[T]):
        """Combines a loop's statuses for B samples and ends the simulation when every sample has
        stopped.

        .. pydrake_system::

            name: LoopSupervisor
            input_ports:
            - status_0
            - ...
            - status_(n-1)
            - features (with desired_features)
            output_ports:
            - status
            - error_norms (with desired_features)

        - ``status``: each sample's first non-zero code among the inputs (the IBVS law's, then the
          arm's: ``laws.supervision``), then, with ``stop_converged``, ``CONVERGED`` where its
          error is at most its threshold: what the plant freezes a sample on.
        - ``error_norms``: each sample's ``||s - s*||`` (m), from the ``features`` (nf x B).

        A periodic publish event every ``period`` (at the control samples, t = 0 included) returns
        ``ReachedTermination`` when every sample's status is not ``RUNNING``, so ``AdvanceTo``
        stops at that sample. It runs at the control rate whatever the plant's rate. It has no
        state: linearisations ignore it, and a run's record (where each sample stopped, its
        error history) is the loggers' (``simulation``).

        Args:
            period: the control period T (s).
            num_inputs: how many status inputs (e.g. the IBVS law's and the arm's).
            batch_size: B.
            desired_features: s* (nf,): add the ``features`` input and the ``error_norms``.
            thresholds: each sample's convergence threshold (B; with ``stop_converged``).
            stop_converged: freeze a sample at the first sample it converged at.
        """

        def _construct(
            self,
            period,
            num_inputs=1,
            batch_size=1,
            desired_features=None,
            thresholds=None,
            stop_converged=False,
            converter=None,
        ):
            LeafSystem_[T].__init__(self, converter)
            self.period = float(period)
            self.num_inputs = int(num_inputs)
            self.batch_size = B = int(batch_size)
            self._inputs = [
                self.DeclareVectorInputPort(f"status_{i}", B) for i in range(num_inputs)
            ]
            self.desired_features = None
            self._features = None
            self.thresholds = None if thresholds is None else np.asarray(thresholds, float)
            self.stop_converged = bool(stop_converged)
            if desired_features is not None:
                self.desired_features = np.asarray(desired_features, dtype=float)
                nf = len(self.desired_features)
                self._features = self.DeclareVectorInputPort("features", nf * B)
                self.DeclareVectorOutputPort(
                    "error_norms",
                    B,
                    lambda context, out: out.SetFromVector(self._as_T(self.error_norms(context))),
                    prerequisites_of_calc={self.all_input_ports_ticket()},
                )
            if self.stop_converged and (self._features is None or self.thresholds is None):
                raise ValueError("stop_converged needs the desired features and the thresholds")
            self._status = self.DeclareVectorOutputPort(
                "status",
                B,
                lambda context, out: out.SetFromVector(self._as_T(self.status(context))),
                prerequisites_of_calc={self.all_input_ports_ticket()},
            )
            self.DeclarePeriodicPublishEvent(
                period_sec=self.period, offset_sec=0.0, publish=self._check
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.period, other.num_inputs, other.batch_size, other.desired_features,
                other.thresholds, other.stop_converged, converter=converter,
            )  # fmt: skip

        @staticmethod
        def _as_T(codes):
            return codes if T is float else np.array([AutoDiffXd(c) for c in codes])

        def failure_status(self, context) -> np.ndarray:
            """Each sample's first non-zero status code among the inputs, or 0 (B)."""
            return first_failure([port.Eval(context) for port in self._inputs])

        def error_norms(self, context) -> np.ndarray:
            """Each sample's error norm ||s - s*|| (B)."""
            nf = len(self.desired_features)
            features = geometry.values(self._features.Eval(context)).reshape(nf, -1)
            return np.linalg.norm(features - self.desired_features[:, None], axis=0)

        def status(self, context) -> np.ndarray:
            """The status the plant freezes samples on (B, float)."""
            failure = self.failure_status(context)
            if not self.stop_converged:
                return failure
            return stop_status(failure, self.error_norms(context), self.thresholds)

        def _check(self, context):
            # The rule itself, not the status port: a single run's plant does not read the port,
            # and computing it here costs less than the port's evaluation.
            if (self.status(context) != 0.0).all():
                return EventStatus.ReachedTermination(self, "every sample stopped")
            return EventStatus.Succeeded()

    return Impl


LoopSupervisor = LoopSupervisor_[None]
