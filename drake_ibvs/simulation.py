"""Simulating a loop: ``simulate(scenario) -> Result``, and how a run's outcome is classified."""

import dataclasses
import importlib.metadata
import platform
import time

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.loop import (
    ROUND_OFF_FLOOR,
    LoopSystems,
    build_loop,
    error_floor,
    scara_goal_reachable,
)
from drake_ibvs.scenarios import Scenario, validate
from drake_ibvs.version import __version__


@dataclasses.dataclass
class Result:
    """One simulated run, one row per control sample k = 0..N (``times[k] = k T``).

    The row for t_k holds the pose at t_k and the twist computed from the image at t_k. When a
    failure stops the loop, the last row is the sample at which it was detected (zero twist).

    Attributes:
        scenario: the scenario that ran (validated).
        status: the outcome (see ``classify``; the README's status table).
        times: (N+1,) t_k (s).
        x_WC: (N+1, 7) the camera's pose in the world, ``[qw, qx, qy, qz, px, py, pz]``.
        twists: (N+1, 6) the twist ``(v, w)`` commanded at t_k, in the head frame C (m/s, rad/s).
        features: (N+1, nf) the features the controller read at t_k (m on the image plane; 4n
            stereo, 2n monocular; paper eq. 2 order).
        desired_features: (nf,) s*, the true camera's image at the goal (taught).
        X_WO: the target's pose in the world.
        wall_time: seconds spent simulating (build and post-processing excluded).
        failure_reason: a sentence saying why the run failed (which point, which image, which
            bound), or None when it converged.
        joint_positions: (N+1, 4) SCARA only: q at t_k (rad; m for the quill).
        joint_velocity_commands: (N+1, 4) SCARA only: the joint velocity command computed at t_k.
        limit_flags: (N+1, 2) SCARA only: ``[velocity_scaled, joints_stopped_at_a_position_limit]``
            of the command at t_k.

    Derived: ``steps``, ``error_norms``, ``initial_error_norm``, ``final_error_norm``,
    ``converged``, ``joint_limit_hits``, ``velocity_limit_hits``, ``p_OC``, ``rpy_OC``, ``X_OC(k)``;
    ``summary()`` is what ``summary.json`` holds.
    """

    scenario: Scenario
    status: Status
    times: np.ndarray
    x_WC: np.ndarray
    twists: np.ndarray
    features: np.ndarray
    desired_features: np.ndarray
    X_WO: RigidTransform
    wall_time: float
    failure_reason: str | None = None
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
        """The run's figures, as written to ``summary.json`` (keys in the README)."""
        summary = {
            "scenario": self.scenario.name,
            "jacobian": self.jacobian,
            "robot": self.scenario.robot,
            "status": self.status.label,
            "failure_reason": self.failure_reason,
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
            "camera": {
                "focal_length": self.scenario.camera.focal_length,
                "baseline": self.scenario.camera.baseline,
            },
            "assumed_calibration": {
                "focal_length": self.scenario.assumed_focal_length,
                "baseline": self.scenario.assumed_baseline,
            },
            "versions": versions(),
        }
        if self.joint_positions is not None:
            summary.update({
                "arm_law": self.scenario.scara.law,
                "joint_limit_hits": self.joint_limit_hits,
                "velocity_limit_hits": self.velocity_limit_hits,
                "final_joint_positions": self.joint_positions[-1].tolist(),
            })  # fmt: skip
        return summary


# Kept for scripts that read it: the geometric loops' floor (``loop.error_floor``).
CONVERGENCE_FLOOR = ROUND_OFF_FLOOR


def classify(
    failure: Status,
    error_norms: np.ndarray,
    tolerance: float,
    goal_reachable: bool = True,
    joint_limit_hits: int = 0,
    floor: float = ROUND_OFF_FLOOR,
) -> Status:
    """The run's status: a failure the loop stopped on, else judged by the final error norm.

    ``unreachable`` when the robot cannot hold its head at the goal at all (the loop still ran: it
    ends at the best pose the arm can reach); ``converged`` when the final error is at most
    ``tolerance`` times the initial one, or at most ``floor`` (``loop.error_floor``: round-off,
    or a tenth of a pixel for rendered features; a start at the goal); ``joint_limit`` when it did not converge and a joint was
    stopped at a limit on the way; ``diverged`` when it ended above the initial error; ``max_time``
    otherwise (still on its way).
    """
    if failure is not Status.RUNNING:
        return failure
    if not goal_reachable:
        return Status.UNREACHABLE
    initial, final = error_norms[0], error_norms[-1]
    if final <= max(tolerance * initial, floor):
        return Status.CONVERGED
    if joint_limit_hits:
        return Status.JOINT_LIMIT
    if final > max(initial, floor):
        return Status.DIVERGED
    return Status.MAX_TIME


def versions() -> dict:
    """The versions that produced a result: drake-ibvs, Drake, Python."""
    return {
        "drake_ibvs": __version__,
        "drake": _distribution_version("drake"),
        "python": platform.python_version(),
    }


def _distribution_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def simulate(
    scenario: Scenario, loop: LoopSystems | None = None, *, max_steps: int | None = None
) -> Result:
    """Runs the scenario's closed loop for its duration, or until a failure status stops it.

    Args:
        scenario: the scenario; it is validated first (a hand-built or edited ``Scenario`` with a
            bad value raises ``ScenarioError`` naming the field).
        loop: the scenario's loop built by ``build_loop`` (with loggers), to reuse its systems;
            default: built here.
        max_steps: lifts the cap on control steps (``scenarios.LIMITS.max_steps``), as
            ``validate``'s keyword does.
    """
    validate(scenario, max_steps=max_steps)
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
    joint_limit_hits = int(np.count_nonzero(joints["limit_flags"][:, 1])) if joints else 0
    status = classify(
        failure,
        error_norms,
        scenario.convergence_tolerance,
        goal_reachable,
        joint_limit_hits,
        error_floor(scenario),
    )
    reason = _failure_reason(loop, root, status, error_norms, scenario, joint_limit_hits)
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
        failure_reason=reason,
        **joints,
    )


def _failure_reason(loop, root, status, error_norms, scenario, joint_limit_hits) -> str | None:
    """A sentence saying why the run did not converge: asked of the system that stopped the loop
    (at the sample it stopped), or from the error history."""
    if status is Status.CONVERGED:
        return None
    for system in (loop.feature_extraction, loop.camera, loop.controller, loop.robot_controller):
        explain = getattr(system, "failure_reason", None)
        if explain is not None:
            reason = explain(system.GetMyContextFromRoot(root))
            if reason:
                return reason
    initial, final = error_norms[0], error_norms[-1]
    ratio = final / initial if initial > 0 else float("inf")
    if status is Status.UNREACHABLE:
        return "the arm cannot hold its head at the goal (it needs a tilt, or is out of reach)"
    if status is Status.JOINT_LIMIT:
        return (
            f"a joint was stopped at a position limit at {joint_limit_hits} samples; the error "
            f"ended at {ratio:.3g} of its initial value"
        )
    if status is Status.DIVERGED:
        return f"the error ended at {ratio:.3g} times its initial value"
    if status is Status.MAX_TIME:
        return (
            f"the error ended at {ratio:.3g} of its initial value after {scenario.duration:g} s, "
            f"above convergence_tolerance = {scenario.convergence_tolerance:g}"
        )
    return None
