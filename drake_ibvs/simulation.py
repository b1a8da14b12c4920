"""Simulating a loop: ``simulate(scenario) -> Result``, and how a run's outcome is classified."""

import dataclasses
import time

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.loop import LoopSystems, build_loop, scara_goal_reachable
from drake_ibvs.scenarios import Scenario


@dataclasses.dataclass
class Result:
    """One simulated run, one row per control sample k = 0..N (``times[k] = k T``)."""

    scenario: Scenario
    status: Status
    times: np.ndarray  # (N+1,)
    x_WC: np.ndarray  # (N+1, 7) camera pose [q; p]
    twists: np.ndarray  # (N+1, 6) the twist commanded at t_k
    features: np.ndarray  # (N+1, nf)
    desired_features: np.ndarray  # (nf,)
    X_WO: RigidTransform
    wall_time: float  # s, simulation only
    # SCARA only: joint positions at t_k, the joint velocity command computed at t_k, and its
    # limit flags [velocity_scaled, joints_stopped_at_a_position_limit].
    joint_positions: np.ndarray | None = None
    joint_velocity_commands: np.ndarray | None = None
    limit_flags: np.ndarray | None = None

    @property
    def jacobian(self) -> str:
        return self.scenario.controller.jacobian

    @property
    def steps(self) -> int:
        return len(self.times) - 1

    @property
    def error_norms(self) -> np.ndarray:
        return np.linalg.norm(self.features - self.desired_features, axis=1)

    @property
    def initial_error_norm(self) -> float:
        return float(self.error_norms[0])

    @property
    def final_error_norm(self) -> float:
        return float(self.error_norms[-1])

    @property
    def converged(self) -> bool:
        return self.status is Status.CONVERGED

    @property
    def joint_limit_hits(self) -> int:
        """Samples at which a joint was stopped at a position limit."""
        return 0 if self.limit_flags is None else int(np.count_nonzero(self.limit_flags[:, 1]))

    @property
    def velocity_limit_hits(self) -> int:
        """Samples at which the joint command was scaled down to the velocity limits."""
        return 0 if self.limit_flags is None else int(np.count_nonzero(self.limit_flags[:, 0]))

    def X_OC(self, k: int) -> RigidTransform:
        return self.X_WO.inverse() @ geometry.transform_from_pose_vector(self.x_WC[k])

    @property
    def p_OC(self) -> np.ndarray:
        """(N+1, 3) camera position in the object frame (m)."""
        return np.array([self.X_OC(k).translation() for k in range(len(self.times))])

    @property
    def rpy_OC(self) -> np.ndarray:
        """(N+1, 3) roll, pitch, yaw of R_OC (rad), Drake's RollPitchYaw."""
        return np.array(
            [RollPitchYaw(self.X_OC(k).rotation()).vector() for k in range(len(self.times))]
        )

    def summary(self) -> dict:
        summary = {
            "scenario": self.scenario.name,
            "jacobian": self.jacobian,
            "robot": self.scenario.robot,
            "status": self.status.label,
            "converged": self.converged,
            "steps": self.steps,
            "period": self.scenario.controller.period,
            "final_time": float(self.times[-1]),
            "initial_error_norm": self.initial_error_norm,
            "final_error_norm": self.final_error_norm,
            "convergence_tolerance": self.scenario.convergence_tolerance,
            "final_p_OC": self.p_OC[-1].tolist(),
            "final_rpy_OC": self.rpy_OC[-1].tolist(),
            "desired_features": self.desired_features.tolist(),
            "wall_time": self.wall_time,
        }
        if self.joint_positions is not None:
            summary.update({
                "arm_law": self.scenario.scara.law,
                "joint_limit_hits": self.joint_limit_hits,
                "velocity_limit_hits": self.velocity_limit_hits,
                "final_joint_positions": self.joint_positions[-1].tolist(),
            })  # fmt: skip
        return summary


# An image error norm this small is round-off (m on the image plane; 1e-7 pixel at 10 um).
CONVERGENCE_FLOOR = 1e-12


def classify(
    failure: Status,
    error_norms: np.ndarray,
    tolerance: float,
    goal_reachable: bool = True,
    joint_limit_hits: int = 0,
) -> Status:
    """The run's status: a failure the loop stopped on, else judged by the final error norm.

    ``unreachable`` when the robot cannot hold its head at the goal at all (the loop still ran: it
    ends at the best pose the arm can reach); ``converged`` when the final error is at most
    ``tolerance`` times the initial one, or below ``CONVERGENCE_FLOOR`` (round-off: a start at the
    goal); ``joint_limit`` when it did not converge and a joint was
    stopped at a limit on the way; ``diverged`` when it ended above the initial error; ``max_time``
    otherwise (still on its way).
    """
    if failure is not Status.RUNNING:
        return failure
    if not goal_reachable:
        return Status.UNREACHABLE
    initial, final = error_norms[0], error_norms[-1]
    if final <= max(tolerance * initial, CONVERGENCE_FLOOR):
        return Status.CONVERGED
    if joint_limit_hits:
        return Status.JOINT_LIMIT
    if final > initial:
        return Status.DIVERGED
    return Status.MAX_TIME


def simulate(scenario: Scenario, loop: LoopSystems | None = None) -> Result:
    """Runs the scenario's closed loop for its duration, or until a failure status stops it."""
    loop = build_loop(scenario) if loop is None else loop
    period = scenario.controller.period
    num_steps = int(round(scenario.duration / period))
    simulator = Simulator(loop.diagram)
    root = simulator.get_mutable_context()
    loop.initialize(root)
    supervisor_context = loop.supervisor.GetMyContextFromRoot(root)
    start = time.perf_counter()
    simulator.Initialize()
    # The supervisor stops AdvanceTo at the first failing sample; Initialize does not stop, so
    # the sample at t = 0 is checked here.
    if loop.supervisor.status_code(supervisor_context) == 0.0:
        simulator.AdvanceTo(num_steps * period)
    wall_time = time.perf_counter() - start

    logs = loop.logs(root)
    times = logs["X_WC"].sample_times()
    data = {name: log.data().T for name, log in logs.items()}
    failure = Status.from_code(loop.supervisor.status_code(supervisor_context))
    error_norms = np.linalg.norm(data["features"] - loop.desired_features, axis=1)
    joints = {}
    goal_reachable = True
    if loop.robot_controller is not None:
        q = data["joint_positions"]
        # The command computed at each t_k (the robot controller's law is a pure function of the
        # logged twist and joints; the dynamic loop latches exactly this value at t_k).
        commands = [
            loop.robot_controller.joint_velocities(V, qk)
            for V, qk in zip(data["camera_twist"], q, strict=True)
        ]
        joints = {
            "joint_positions": q,
            "joint_velocity_commands": np.array([c[0] for c in commands]),
            "limit_flags": np.array([[c[1], c[2]] for c in commands], dtype=float),
        }
        goal_reachable = scara_goal_reachable(scenario, loop.X_WO)
    status = classify(
        failure,
        error_norms,
        scenario.convergence_tolerance,
        goal_reachable,
        int(np.count_nonzero(joints["limit_flags"][:, 1])) if joints else 0,
    )
    return Result(
        scenario=scenario,
        status=status,
        times=times,
        x_WC=data["X_WC"],
        twists=data["camera_twist"],
        features=data["features"],
        desired_features=loop.desired_features,
        X_WO=loop.X_WO,
        wall_time=wall_time,
        **joints,
    )
