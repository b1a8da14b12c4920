"""The robot controller of the paper's Fig. 3: camera twist to joint velocity commands.

The head Jacobian is the plant's own (``CalcJacobianSpatialVelocity`` of the head frame, measured in
the world, expressed in the head frame), its rows reordered from Drake's ``[w; v]`` to the paper's
``[v; w]``. Two laws:

- ``naive``: ``qdot = J_head^+ V``, the least-squares joint velocities for the full 6-D twist the
  IBVS law asked for (the arm cannot make wx, wy; the least squares mixes m/s and rad/s).
- ``consistent``: the IBVS law already restricted to the arm's four twist components
  (``V4 = -lambda (J_im S)^+ e``, S selecting vx, vy, vz, wz; see ``IbvsController``'s
  ``twist_selection``), and ``qdot`` solving ``S^T J_head qdot = V4`` exactly.

Then the limits, as a real controller does them: the command is scaled down uniformly (its
direction kept) until every joint is within its velocity limit, and a joint that would pass a
position limit within one period is commanded to stop at the limit. Both are reported, never silent.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem_, ValueProducer
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs import geometry
from drake_ibvs.conventions import ArmLaw, Status
from drake_ibvs.systems.scara import HEAD_FRAME, NUM_JOINTS, joint_limits, plant_of_scalar

# The twist components a SCARA with a downward-looking head can make: vx, vy, vz, wz.
SCARA_TWIST_SELECTION = (0, 1, 2, 5)


_PAPER_ROWS = [3, 4, 5, 0, 1, 2]


@TemplateSystem.define("RobotController_", T_list=[float, AutoDiffXd])
def RobotController_(T):
    class Impl(LeafSystem_[T]):
        """Maps the commanded head twist to joint velocity commands, with the limits applied.

        .. pydrake_system::

            name: RobotController
            input_ports:
            - camera_twist
            - joint_positions
            output_ports:
            - joint_velocity_command
            - limit_flags
            - status

        - ``camera_twist``: ``V = (v, w)`` of the head frame C, in C.
        - ``joint_positions``: the measured q (4).
        - ``joint_velocity_command``: qdot (4; rad/s, m/s for the quill).
        - ``limit_flags``: ``[velocity_scaled, joints_stopped_at_a_position_limit]``: 1 when the
          command was scaled down to the velocity limits, and how many joints were stopped at a
          position limit, for the current command.
        - ``status``: ``RUNNING``, or ``ARM_SINGULARITY`` when the head Jacobian's four rows are
          rank deficient (elbow stretched or folded); the command is zero then.

        With ``hold = False`` the outputs are computed from the current inputs (direct feedthrough,
        the single-rate kinematic loop). With ``hold = True`` they are discrete state updated every
        ``period`` and held in between (the dynamic loop, whose servo runs faster).

        Args:
            law: an ``ArmLaw``.
            period: the control period T (s).
            hold: see above.
            rank_tolerance: the smallest accepted sigma_min / sigma_max of the arm's Jacobian.
        """

        def _construct(self, law, period, hold=False, rank_tolerance=1e-6, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.law = ArmLaw(law)
            self.period = float(period)
            self.hold = bool(hold)
            self.rank_tolerance = float(rank_tolerance)
            self._plant = plant_of_scalar(T)
            self._plant_context = self._plant.CreateDefaultContext()
            self._head = self._plant.GetFrameByName(HEAD_FRAME)
            self._world = self._plant.world_frame()
            self._origin = np.zeros(3)  # the head frame's origin, in the head frame
            self.limits = joint_limits()
            self._twist = self.DeclareVectorInputPort("camera_twist", 6)
            self._q = self.DeclareVectorInputPort("joint_positions", NUM_JOINTS)
            self._command = self.DeclareCacheEntry(
                "command",
                ValueProducer(
                    allocate=AbstractValue.Make(np.zeros(NUM_JOINTS + 3)).Clone,
                    calc=self._calc_command,
                ),
                prerequisites_of_calc={self.all_input_ports_ticket()},
            ).cache_index()
            if self.hold:
                # Two groups, so the servo reads the command through a C++ state port, with no
                # Python call at the plant's rate: [qdot] and [flags, status].
                command = self.DeclareDiscreteState(NUM_JOINTS)
                report = self.DeclareDiscreteState(3)
                self.DeclarePeriodicDiscreteUpdateEvent(
                    period_sec=self.period, offset_sec=0.0, update=self._latch
                )
                self.DeclareStateOutputPort("joint_velocity_command", command)
                after = {self.discrete_state_ticket(report)}
                self.DeclareVectorOutputPort(
                    "limit_flags",
                    2,
                    lambda context, out: out.SetFromVector(
                        context.get_discrete_state(1).CopyToVector()[:2]
                    ),
                    prerequisites_of_calc=after,
                )
                self.DeclareVectorOutputPort(
                    "status",
                    1,
                    lambda context, out: out.SetFromVector(
                        context.get_discrete_state(1).CopyToVector()[2:]
                    ),
                    prerequisites_of_calc=after,
                )
            else:
                self._feedthrough_outputs()

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.law, other.period, other.hold, other.rank_tolerance, converter=converter
            )

        def _feedthrough_outputs(self):
            after = {self.cache_entry_ticket(self._command)}
            for name, start, size in self._layout():
                self.DeclareVectorOutputPort(
                    name,
                    size,
                    lambda context, out, a=start, b=start + size: out.SetFromVector(
                        self.evaluate_command(context)[a:b]
                    ),
                    prerequisites_of_calc=after,
                )

        @staticmethod
        def _layout():
            return (
                ("joint_velocity_command", 0, NUM_JOINTS),
                ("limit_flags", NUM_JOINTS, 2),
                ("status", NUM_JOINTS + 2, 1),
            )

        def evaluate_command(self, context):
            """``[qdot (4), velocity_scaled, joints_stopped, status]`` at the current inputs."""
            return self.get_cache_entry(self._command).Eval(context)

        def _latch(self, context, discrete_state):
            command = self.evaluate_command(context)
            discrete_state.get_mutable_vector(0).SetFromVector(command[:NUM_JOINTS])
            discrete_state.get_mutable_vector(1).SetFromVector(command[NUM_JOINTS:])

        def failure_reason(self, context) -> str | None:
            """Why the arm refuses the command at this context, or None."""
            command = self.evaluate_command(context)
            if Status.from_code(command[NUM_JOINTS + 2]) is Status.ARM_SINGULARITY:
                q = np.asarray(self._q.Eval(context), dtype=float)
                return (
                    f"the arm's Jacobian lost rank at q = {np.array2string(q, precision=4)} "
                    "(elbow stretched or folded)"
                )
            return None

        def head_jacobian(self, q):
            """The head's 6 x 4 Jacobian, rows ``[v; w]`` of C in C, columns qdot."""
            self._plant.SetPositions(self._plant_context, q)
            J_wv = self._plant.CalcJacobianSpatialVelocity(
                self._plant_context,
                JacobianWrtVariable.kV,
                self._head,
                self._origin,
                self._world,
                self._head,
            )
            return J_wv[_PAPER_ROWS]  # Drake's [w; v] to the paper's [v; w]

        def _calc_command(self, context, output):
            q = self._q.Eval(context)
            qdot, scaled, stopped, status = self.joint_velocities(self._twist.Eval(context), q)
            zero = 0.0 * q[0]
            output.set_value(
                np.concatenate([qdot, [zero + scaled, zero + stopped, zero + float(status)]])
            )

        def joint_velocities(self, V, q):
            """``(qdot, velocity_scaled, joints_stopped, status)`` for the head twist V at q."""
            q, V = np.asarray(q), np.asarray(V)
            J = self.head_jacobian(q)
            zero = 0.0 * q
            if self.law is ArmLaw.CONSISTENT:
                rows = list(SCARA_TWIST_SELECTION)
                qdot = geometry.pseudo_inverse_apply(J[rows], V[rows], self.rank_tolerance)
            else:
                qdot = geometry.pseudo_inverse_apply(J, V, self.rank_tolerance)
            if qdot is None:
                return zero, 0, 0, Status.ARM_SINGULARITY
            return self.apply_limits(qdot, q) + (Status.RUNNING,)

        def apply_limits(self, qdot, q):
            """``(qdot, velocity_scaled, joints_stopped)``: velocity limits, then position limits."""
            values = geometry.values(qdot)
            ratio = float(np.max(np.abs(values) / self.limits.velocity))
            scaled = ratio > 1.0
            if scaled:
                qdot = qdot / ratio
                values = values / ratio
            q_values = geometry.values(q)
            q_next = q_values + self.period * values
            above = q_next > self.limits.upper
            below = q_next < self.limits.lower
            stopped = int(np.count_nonzero(above | below))
            if stopped:
                qdot = np.array(qdot)
                for i in np.nonzero(above)[0]:
                    qdot[i] = (self.limits.upper[i] - q[i]) / self.period
                for i in np.nonzero(below)[0]:
                    qdot[i] = (self.limits.lower[i] - q[i]) / self.period
            return qdot, int(scaled), stopped

    return Impl


RobotController = RobotController_[None]
