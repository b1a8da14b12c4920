"""The robot controller of the paper's Fig. 3: camera twist to joint velocity commands.

A port adapter over the arm law ``laws.arm`` (naive or consistent, then the velocity and position
limits). The head Jacobian is the plant's own (``CalcJacobianSpatialVelocity`` of the head frame,
measured in the world, expressed in the head frame), its rows reordered from Drake's ``[w; v]`` to
the paper's ``[v; w]``, one plant call per sample.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs import geometry
from drake_ibvs.conventions import ArmLaw, Status
from drake_ibvs.laws import arm
from drake_ibvs.laws.arm import SCARA_TWIST_SELECTION
from drake_ibvs.systems.cache import declare_cache_entry
from drake_ibvs.systems.ports import explained_sample, from_batch, to_batch
from drake_ibvs.systems.scara import HEAD_FRAME, NUM_JOINTS, joint_limits, plant_of_scalar

__all__ = ["SCARA_TWIST_SELECTION", "RobotController", "RobotController_"]

_PAPER_ROWS = [3, 4, 5, 0, 1, 2]


@TemplateSystem.define("RobotController_", T_list=[float, AutoDiffXd])
def RobotController_(T):
    class Impl(LeafSystem_[T]):
        """Maps the commanded head twist to joint velocity commands, with the limits applied,
        for B samples.

        .. pydrake_system::

            name: RobotController
            input_ports:
            - camera_twist
            - joint_positions
            output_ports:
            - joint_velocity_command
            - limit_flags
            - status

        Per sample (component-major, ``systems.ports``):

        - ``camera_twist``: ``V = (v, w)`` of the head frame C, in C.
        - ``joint_positions``: the measured q (4).
        - ``joint_velocity_command``: qdot (4; rad/s, m/s for the quill).
        - ``limit_flags``: ``[velocity_scaled, joints_stopped_at_a_position_limit]``: 1 when the
          command was scaled down to the velocity limits, and how many joints were stopped at a
          position limit, for the current command.
        - ``status``: ``RUNNING``, or ``ARM_SINGULARITY`` when the head Jacobian's rows are
          rank deficient (elbow stretched or folded); the command is zero then.

        With ``hold = False`` the outputs are computed from the current inputs (direct feedthrough,
        the single-rate kinematic loop). With ``hold = True`` (one sample only) they are discrete
        state updated every ``period`` and held in between (the dynamic loop, whose servo runs
        faster).

        Args:
            law: an ``ArmLaw``.
            period: the control period T (s).
            hold: see above.
            rank_tolerance: the smallest accepted sigma_min / sigma_max of the arm's Jacobian.
            batch_size: B.
        """

        def _construct(self, law, period, hold=False, rank_tolerance=1e-6, batch_size=1,
                       converter=None):  # fmt: skip
            LeafSystem_[T].__init__(self, converter)
            self.law = ArmLaw(law)
            self.period = float(period)
            self.hold = bool(hold)
            self.rank_tolerance = float(rank_tolerance)
            self.batch_size = B = int(batch_size)
            if self.hold and B != 1:
                raise ValueError("a held command (the dynamic SCARA) is for one sample")
            self._plant = plant_of_scalar(T)
            self._plant_context = self._plant.CreateDefaultContext()
            self._head = self._plant.GetFrameByName(HEAD_FRAME)
            self._world = self._plant.world_frame()
            self._origin = np.zeros(3)  # the head frame's origin, in the head frame
            self.limits = joint_limits()
            self._twist = self.DeclareVectorInputPort("camera_twist", 6 * B)
            self._q = self.DeclareVectorInputPort("joint_positions", NUM_JOINTS * B)
            # [qdot (4), velocity_scaled, joints_stopped, status] per sample, component-major.
            self._command = declare_cache_entry(
                self,
                "command",
                np.zeros((NUM_JOINTS + 3) * B),
                self._calc_command,
                {self.all_input_ports_ticket()},
            )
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
                after = {self.cache_entry_ticket(self._command)}
                for name, start, size in self._layout():
                    self.DeclareVectorOutputPort(
                        name,
                        size * B,
                        lambda context, out, a=start * B, b=(start + size) * B: out.SetFromVector(
                            self.evaluate_command(context)[a:b]
                        ),
                        prerequisites_of_calc=after,
                    )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.law, other.period, other.hold, other.rank_tolerance,
                other.batch_size, converter=converter,
            )  # fmt: skip

        @staticmethod
        def _layout():
            return (
                ("joint_velocity_command", 0, NUM_JOINTS),
                ("limit_flags", NUM_JOINTS, 2),
                ("status", NUM_JOINTS + 2, 1),
            )

        def evaluate_command(self, context):
            """``[qdot (4), velocity_scaled, joints_stopped, status]`` of every sample at the
            current inputs, component-major ((4 + 3) B)."""
            return self.get_cache_entry(self._command).Eval(context)

        def _latch(self, context, discrete_state):
            command = self.evaluate_command(context)
            discrete_state.get_mutable_vector(0).SetFromVector(command[:NUM_JOINTS])
            discrete_state.get_mutable_vector(1).SetFromVector(command[NUM_JOINTS:])

        def failure_reason(self, context, sample: int | None = None) -> str | None:
            """Why the arm refuses sample ``sample``'s (default: the first refused sample's)
            command at this context, or None."""
            B = self.batch_size
            status = geometry.values(self.evaluate_command(context)[(NUM_JOINTS + 2) * B :])
            b = explained_sample(status == float(Status.ARM_SINGULARITY), sample)
            if b is None:
                return None
            q = geometry.values(to_batch(self._q.Eval(context), NUM_JOINTS)[b])
            return (
                f"the arm's Jacobian lost rank at q = {np.array2string(q, precision=4)} "
                "(elbow stretched or folded)"
            )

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

        def joint_velocities_batch(self, V, q):
            """``(qdot (B, 4), flags (B, 2), status codes (B))`` for twists V (B, 6) at q (B, 4):
            ``laws.arm.joint_velocities`` with each sample's head Jacobian."""
            J = np.array([self.head_jacobian(q_b) for q_b in q])
            return arm.joint_velocities(
                self.law, J, V, q, self.limits, self.period, self.rank_tolerance
            )

        def _calc_command(self, context, output):
            q = to_batch(self._q.Eval(context), NUM_JOINTS)
            qdot, flags, status = self.joint_velocities_batch(
                to_batch(self._twist.Eval(context), 6), q
            )
            zero = 0.0 * q[:, :1]
            report = np.concatenate([qdot, zero + flags, zero + status[:, None]], axis=1)
            output.set_value(from_batch(report))

        def joint_velocities(self, V, q):
            """``(qdot, velocity_scaled, joints_stopped, status)`` for one head twist V at q."""
            qdot, flags, status = self.joint_velocities_batch(
                np.asarray(V)[None], np.asarray(q)[None]
            )
            return qdot[0], int(flags[0, 0]), int(flags[0, 1]), Status.from_code(status[0])

        def apply_limits(self, qdot, q):
            """``(qdot, velocity_scaled, joints_stopped)`` of one sample: ``laws.arm``'s limits."""
            qdot, flags = arm.apply_limits(
                np.asarray(qdot)[None], np.asarray(q)[None], self.limits, self.period
            )
            return qdot[0], int(flags[0, 0]), int(flags[0, 1])

    return Impl


RobotController = RobotController_[None]
