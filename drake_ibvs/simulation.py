"""Simulating a loop: ``simulate(scenario) -> Result``, and how a run's outcome is classified."""

import dataclasses
import importlib.metadata
import math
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
    noise_norm,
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
        contraction_rate: the least-squares slope of log ||e|| against t over the last quarter of
            the run up to the sample it was classified at (``classify``; 1/s, negative when the
            error shrinks), or None.
        time_to_tolerance: the first time the error reached the tolerance (s; converged), or the
            time it would at ``contraction_rate`` (converging), or None.

        true_features: (N+1, nf) the exact features at the logged poses (what a noise-free camera
            sees; equal to ``features`` without a measurement model).
        steady_state_start: the first sample of the steady state (``steady_state()``): the
            start of the last quarter of the run, or the sample it converged at if later.

    Derived: ``steps``, ``error_norms``, ``true_error_norms``, ``steady_state()``, ``initial_error_norm``, ``final_error_norm``,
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
    contraction_rate: float | None = None
    time_to_tolerance: float | None = None
    true_features: np.ndarray | None = None
    steady_state_start: int | None = None

    @property
    def jacobian(self) -> str:
        return self.scenario.controller.jacobian

    @property
    def label(self) -> str:
        """What distinguishes this run in a comparison: its Jacobian choice, and the adaptive gain
        when it has one (mathtext for lambda)."""
        if self.scenario.controller.adaptive_gain is None:
            return self.jacobian
        return f"{self.jacobian}, adaptive $\\lambda$"

    @property
    def folder_name(self) -> str:
        """The run's folder in a comparison (``stereo``, ``stereo-adaptive_gain``)."""
        adaptive = self.scenario.controller.adaptive_gain is not None
        return f"{self.jacobian}-adaptive_gain" if adaptive else self.jacobian

    @property
    def steps(self) -> int:
        return len(self.times) - 1

    @property
    def error_norms(self) -> np.ndarray:
        return np.linalg.norm(self.features - self.desired_features, axis=1)

    @property
    def true_error_norms(self) -> np.ndarray:
        """||s_true - s*|| at each t_k: the error of the exact features (m)."""
        truth = self.features if self.true_features is None else self.true_features
        return np.linalg.norm(truth - self.desired_features, axis=1)

    def steady_state(self, start: int | None = None) -> dict:
        """Statistics of the run from sample ``start`` (default ``steady_state_start``: the last
        quarter of the run, or from where it converged if later) to its end: the measured and the
        true image error norms (m: mean, rms, max), the camera's pose error from the goal
        (position in m, rotation angle in rad: rms, max), the number of samples and the expected
        noise norm."""
        if start is None:
            start = 0 if self.steady_state_start is None else self.steady_state_start
        X_CO_goal = self.scenario.X_CO_desired
        position, angle = [], []
        for k in range(start, len(self.times)):
            X_err = X_CO_goal @ self.X_OC(k)  # the camera in the goal camera frame
            position.append(np.linalg.norm(X_err.translation()))
            angle.append(abs(X_err.rotation().ToAngleAxis().angle()))

        def stats(x, keys=("mean", "rms", "max")):
            x = np.asarray(x, dtype=float)
            values = {"mean": x.mean(), "rms": np.sqrt(np.mean(x**2)), "max": x.max()}
            return {key: float(values[key]) for key in keys}

        return {
            "from_time": float(self.times[start]),
            "samples": len(self.times) - start,
            "noise_norm": noise_norm(self.scenario),
            "error_norm": stats(self.error_norms[start:]),
            "true_error_norm": stats(self.true_error_norms[start:]),
            "position_error": stats(position, ("rms", "max")),
            "rotation_error": stats(angle, ("rms", "max")),
        }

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
            "contraction_rate": self.contraction_rate,
            "time_to_tolerance": self.time_to_tolerance,
            "steady_state": self.steady_state(),
            "final_p_OC": self.p_OC[-1].tolist(),
            "final_rpy_OC": self.rpy_OC[-1].tolist(),
            "desired_features": self.desired_features.tolist(),
            "wall_time": self.wall_time,
            "camera": {
                "focal_length": self.scenario.camera.focal_length,
                "baseline": self.scenario.camera.baseline,
            },
            "measurement": dataclasses.asdict(self.scenario.measurement),
            "gain": self.scenario.controller.gain,
            "adaptive_gain": None
            if self.scenario.controller.adaptive_gain is None
            else dataclasses.asdict(self.scenario.controller.adaptive_gain),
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


# The classification rule (documented in the README's status table; tests/stability/
# test_classification.py checks it against closed forms).
RATE_WINDOW_FRACTION = 0.25  # the contraction rate is fitted over the last quarter of the horizon
STALL_RATE = 0.01  # 1/s: slower than this (an e-fold in 100 s) is no progress
INFEASIBLE_AT_START = (
    Status.POINT_BEHIND_CAMERA,
    Status.FEATURE_OUT_OF_VIEW,
    Status.INVALID_DISPARITY,
)


@dataclasses.dataclass(frozen=True)
class Outcome:
    """How a run ended (``classify``).

    Attributes:
        status: the run's status.
        end_step: the sample k at which it was classified: the first sample at which it converged,
            the one it failed at, or the horizon N.
        final_error_ratio: e_k / e_0 at ``end_step`` (1 for a zero initial error).
        contraction_rate: the least-squares slope of log e_k against t_k over the rate window
            ending at ``end_step`` (1/s; negative when contracting); None before two samples.
        time_to_tolerance: when the error reaches the tolerance (s): measured (``end_step`` T)
            when converged, extrapolated at ``contraction_rate`` when converging, else None.
    """

    status: Status
    end_step: int
    final_error_ratio: float
    contraction_rate: float | None
    time_to_tolerance: float | None


def rate_window(horizon_steps: int) -> int:
    """W: the contraction rate is fitted over the samples end_step - W .. end_step (the last quarter
    of the horizon N, at least one step)."""
    return max(1, math.ceil(RATE_WINDOW_FRACTION * horizon_steps))


def convergence_threshold(initial_error: float, tolerance: float, floor: float) -> float:
    """The error norm at or below which a run has converged: ``tolerance`` of the initial error, or
    the floor (round-off, or the rendered features' resolution)."""
    return max(tolerance * initial_error, floor)


def _slope(t: np.ndarray, y: np.ndarray) -> float | None:
    if len(t) < 2:
        return None
    t = t - t.mean()
    return float(np.dot(t, y - y.mean()) / np.dot(t, t))


def classify(
    failure: Status,
    initial_error: float,
    tail: np.ndarray,
    end_step: int,
    period: float,
    horizon_steps: int,
    tolerance: float,
    goal_reachable: bool = True,
    joint_limit_hits: int = 0,
    floor: float = ROUND_OFF_FLOOR,
) -> Outcome:
    """A run's outcome from its measured behaviour (one rule for ``simulate`` and for batches).

    Args:
        failure: the failure status the loop stopped on at ``end_step``, or ``RUNNING``.
        initial_error: e_0, the initial error norm (m).
        tail: the error norms e_k of the samples ``end_step - len(tail) + 1 .. end_step``, at least
            the rate window (``rate_window(horizon_steps) + 1`` samples, fewer near the start).
        end_step: the sample at which the run is classified: the first sample whose error is at
            most ``convergence_threshold`` (a converged run; ``simulate`` runs on, a batch stops
            it), the sample a failure stopped it at, or the horizon N.
        period: T (s).
        horizon_steps: N, the scenario's duration in samples.
        tolerance, floor: see ``convergence_threshold``.
        goal_reachable: False when the SCARA cannot hold its head at the goal.
        joint_limit_hits: samples at which a joint was stopped at a position limit.

    The rule, in order:

    1. a failure at sample 0 that concerns the start's view (a point behind the camera, a feature
       out of a finite sensor, a non-positive disparity): ``infeasible_start``; any other failure:
       itself;
    2. the SCARA cannot hold its head at the goal: ``unreachable``;
    3. e_end at most the threshold: ``converged`` (time to tolerance: end_step T, measured);
    4. a joint stopped at a position limit on the way: ``joint_limit``;
    5. e_end above max(e_0, floor): ``diverged``;
    6. the rate r (least-squares slope of log e_k against t_k over the last W = ceil(N / 4)
       samples up to end_step) and the rate over the last half of that window both at most
       -``STALL_RATE``: ``converging``, with the time to tolerance t_end + log(threshold / e_end) / r
       (extrapolated); otherwise ``stalled`` (no steady progress).
    """
    tail = np.asarray(tail, dtype=float)
    final = float(tail[-1])
    ratio = final / initial_error if initial_error > 0 else 1.0
    window = rate_window(horizon_steps)
    ks = np.arange(end_step - len(tail) + 1, end_step + 1)
    keep = ks >= end_step - window
    ks, logs = ks[keep], np.log(np.maximum(tail[keep], 1e-300))
    rate = _slope(ks * period, logs)
    threshold = convergence_threshold(initial_error, tolerance, floor)

    def outcome(status, time_to_tolerance=None):
        return Outcome(status, int(end_step), float(ratio), rate, time_to_tolerance)

    if failure is not Status.RUNNING:
        if end_step == 0 and failure in INFEASIBLE_AT_START:
            return outcome(Status.INFEASIBLE_START)
        return outcome(failure)
    if not goal_reachable:
        return outcome(Status.UNREACHABLE)
    if final <= threshold:
        return outcome(Status.CONVERGED, end_step * period)
    if joint_limit_hits:
        return outcome(Status.JOINT_LIMIT)
    if final > max(initial_error, floor):
        return outcome(Status.DIVERGED)
    half = ks >= end_step - window // 2
    recent = _slope(ks[half] * period, logs[half])
    if rate is not None and recent is not None and max(rate, recent) <= -STALL_RATE:
        return outcome(Status.CONVERGING, end_step * period + math.log(threshold / final) / rate)
    return outcome(Status.STALLED)


def classify_history(
    failure: Status,
    error_norms: np.ndarray,
    period: float,
    horizon_steps: int,
    tolerance: float,
    goal_reachable: bool = True,
    joint_limit_hits: int = 0,
    floor: float = ROUND_OFF_FLOOR,
    settle: bool = False,
) -> Outcome:
    """``classify`` of a whole run's error history e_0..e_K (``simulate``'s): it ends at the first
    sample at or below the threshold (before any failure), else at its last sample K (the failure's,
    or the horizon).

    With ``settle`` (a run with measurement noise, whose error hovers at the noise floor): it ends
    at the first sample from which the error stays at or below the threshold to the end of the
    run (K included), so that a noise dip below the floor on the way does not count."""
    error_norms = np.asarray(error_norms, dtype=float)
    threshold = convergence_threshold(error_norms[0], tolerance, floor)
    # A failure is detected at the last sample; the same sample cannot also count as converged.
    searched = error_norms[:-1] if failure is not Status.RUNNING else error_norms
    if settle:
        above = np.flatnonzero(error_norms > threshold)
        first_settled = 0 if len(above) == 0 else int(above[-1]) + 1
        reached = np.arange(first_settled, len(searched))[:1]
    else:
        reached = np.flatnonzero(searched <= threshold)
    end_step = int(reached[0]) if len(reached) else len(error_norms) - 1
    if len(reached):
        failure = Status.RUNNING
    start = max(0, end_step - rate_window(horizon_steps))
    return classify(
        failure,
        float(error_norms[0]),
        error_norms[start : end_step + 1],
        end_step,
        period,
        horizon_steps,
        tolerance,
        goal_reachable,
        joint_limit_hits,
        floor,
    )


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
    outcome = classify_history(
        failure,
        error_norms,
        period,
        num_steps,
        scenario.convergence_tolerance,
        goal_reachable,
        joint_limit_hits,
        error_floor(scenario),
        settle=scenario.measurement.is_active,
    )
    status = outcome.status
    reason = _failure_reason(loop, root, outcome, error_norms, scenario, joint_limit_hits)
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
        contraction_rate=outcome.contraction_rate,
        time_to_tolerance=outcome.time_to_tolerance,
        true_features=_true_features(loop, data["X_WC"]),
        # The last quarter of the run, or from where it converged if that is later (a noisy run
        # settles under its floor before its true error has decayed to the noise's level).
        steady_state_start=max(
            outcome.end_step if status is Status.CONVERGED else 0,
            len(times) - 1 - rate_window(num_steps),
            0,
        ),
        **joints,
    )


def _true_features(loop: LoopSystems, x_WC: np.ndarray) -> np.ndarray:
    """The exact features at each logged pose (the geometric camera's projection)."""
    p_WP = loop.X_WO.multiply(loop.scenario.p_OP.T).T
    return np.array([loop.camera.project(geometry.points_in_camera(x, p_WP)) for x in x_WC])


def _failure_reason(loop, root, outcome, error_norms, scenario, joint_limit_hits) -> str | None:
    """A sentence saying why the run did not converge: asked of the system that stopped the loop
    (at the sample it stopped; for an ``infeasible_start``, what is wrong with the start), or from
    the error history."""
    status = outcome.status
    if status is Status.CONVERGED:
        return None
    systems = (loop.feature_extraction, loop.camera, loop.pose_estimator, loop.controller)
    for system in (*systems, loop.robot_controller):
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
    rate = outcome.contraction_rate
    rate_text = "no rate (a single sample)" if rate is None else f"a rate of {rate:.3g}/s"
    if status is Status.CONVERGING:
        return (
            f"the error ended at {ratio:.3g} of its initial value after {scenario.duration:g} s, "
            f"above convergence_tolerance = {scenario.convergence_tolerance:g}, contracting at "
            f"{rate_text}: at that rate it reaches the tolerance at t = "
            f"{outcome.time_to_tolerance:.3g} s"
        )
    if status is Status.STALLED:
        return (
            f"the error ended at {ratio:.3g} of its initial value after {scenario.duration:g} s, "
            f"with {rate_text} over the last quarter of the run (no steady progress: converging "
            f"needs a rate of at most -{STALL_RATE:g}/s)"
        )
    return None
