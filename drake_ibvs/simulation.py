"""Simulating a loop: one runner for one run and for B samples of a scenario at once.

``simulate(scenario) -> Result`` runs the scenario's own start with every history;
``simulate_batch(scenario, X_errs) -> BatchResult`` runs B starts as one Diagram (``loop.build_loop``
with ``X_errs``), and gives each sample what its single run gives: both read the same loggers and
classify each sample's error history by the same rule (``outcome.classify_history``).
"""

import dataclasses
import time
import warnings
from collections.abc import Sequence

import numpy as np
from pydrake.systems.analysis import Simulator

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.loop import LoopSystems, build_loop, scara_goal_reachable
from drake_ibvs.outcome import (
    ROUND_OFF_FLOOR,
    STALL_RATE,
    Outcome,
    classify_history,
    error_floor,
    horizon_steps,
    rate_window,
)
from drake_ibvs.results import BatchResult, Result
from drake_ibvs.scenarios import Scenario, validate
from drake_ibvs.systems.ports import to_batch


def __getattr__(name):
    # An early name of the geometric loops' floor: still answered, with a warning.
    if name == "CONVERGENCE_FLOOR":
        warnings.warn(
            "drake_ibvs.simulation.CONVERGENCE_FLOOR is deprecated and will be removed in "
            "drake-ibvs 0.4; read drake_ibvs.outcome.ROUND_OFF_FLOOR, or outcome.error_floor for a "
            "scenario's own floor",
            DeprecationWarning,
            stacklevel=2,
        )
        return ROUND_OFF_FLOOR
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


PROGRESS_PIECES = 100  # a progress callback is told this often over the horizon


def _run(loop: LoopSystems, progress=None):
    """Simulates a built loop from its initial state until every sample has stopped or the
    horizon; returns ``(root context, wall time in s)``. ``progress``: None, or a function of
    (t, horizon) (s) called as the run advances (the horizon in ``PROGRESS_PIECES`` pieces, each
    a whole number of control periods: every event falls where it does in one AdvanceTo)."""
    scenario = loop.scenario
    simulator = Simulator(loop.diagram)
    root = simulator.get_mutable_context()
    loop.initialize(root)
    supervisor_context = loop.supervisor.GetMyContextFromRoot(root)
    status = loop.supervisor.GetOutputPort("status")
    start = time.perf_counter()
    simulator.Initialize()
    # The supervisor stops AdvanceTo when every sample has stopped; Initialize does not stop, so
    # the sample at t = 0 is checked here.
    steps, period = horizon_steps(scenario), scenario.controller.period
    if np.any(status.Eval(supervisor_context) == 0.0):
        if progress is None:
            simulator.AdvanceTo(steps * period)
        else:
            stride = max(1, steps // PROGRESS_PIECES)
            for k in (*range(stride, steps, stride), steps):
                reached = simulator.AdvanceTo(k * period)
                progress(root.get_time(), steps * period)
                if reached.reason() == reached.ReturnReason.kReachedTerminationCondition:
                    break
    return root, time.perf_counter() - start


@dataclasses.dataclass
class _Stops:
    """Where each sample of a run stopped, read from the supervisor's status log."""

    steps: np.ndarray  # (B,) the first sample with a non-zero status, else the last logged
    codes: np.ndarray  # (B,) that status (0: none)

    @classmethod
    def at_end(cls, status: np.ndarray, last_step: int) -> "_Stops":
        """A single run's: it ends at its first non-zero status (or the horizon)."""
        return cls(np.array([last_step]), np.asarray(status, dtype=float).astype(int))

    @classmethod
    def of(cls, status_log: np.ndarray) -> "_Stops":
        stopped = status_log != 0.0  # (B, K+1)
        any_stop = stopped.any(axis=1)
        steps = np.where(any_stop, stopped.argmax(axis=1), status_log.shape[1] - 1)
        codes = np.where(any_stop, status_log[np.arange(len(steps)), steps], 0.0)
        return cls(steps.astype(int), codes.astype(int))

    def failure(self, b: int) -> Status:
        """The failure sample b stopped on (``RUNNING`` for none, or a convergence stop)."""
        code = int(self.codes[b])
        return Status.RUNNING if code in (0, int(Status.CONVERGED)) else Status(code)


def _classify(loop: LoopSystems, failure: Status, error_norms, joint_limit_hits) -> Outcome:
    """One sample's outcome from its error history (the rule of every run)."""
    scenario = loop.scenario
    goal_reachable = scara_goal_reachable(scenario, loop.X_WO) if scenario.is_scara else True
    return classify_history(
        failure,
        error_norms,
        scenario.controller.period,
        horizon_steps(scenario),
        scenario.convergence_tolerance,
        goal_reachable,
        int(joint_limit_hits),
        error_floor(scenario),
        settle=scenario.measurement.is_active,
    )


def simulate(
    scenario: Scenario,
    loop: LoopSystems | None = None,
    *,
    max_steps: int | None = None,
    progress=None,
) -> Result:
    """Runs the scenario's closed loop for its duration, or until a failure status stops it.

    Args:
        scenario: the scenario; it is validated first (a hand-built or edited ``Scenario`` with a
            bad value raises ``ScenarioError`` naming the field).
        loop: the scenario's loop built by ``build_loop`` (one sample, with loggers), to reuse
            its systems; default: built here.
        max_steps: lifts the cap on control steps (``scenarios.LIMITS.max_steps``), as
            ``validate``'s keyword does.
        progress: None, or a function of (t, horizon) in s, called about a hundred times as
            the run advances (the same run: events fall where they do without it).
    """
    validate(scenario, max_steps=max_steps)
    loop = build_loop(scenario) if loop is None else loop
    if loop.batch_size != 1:
        raise ValueError("simulate runs one sample: use simulate_batch for a batch loop")
    root, wall_time = _run(loop, progress)
    num_steps = horizon_steps(scenario)
    logs = loop.logs(root)
    times = logs["X_WC"].sample_times()
    data = {name: log.data().T for name, log in logs.items()}
    supervisor_context = loop.supervisor.GetMyContextFromRoot(root)
    failure = _Stops.at_end(loop.supervisor.status(supervisor_context), len(times) - 1).failure(0)
    error_norms = np.linalg.norm(data["features"] - loop.desired_features, axis=1)
    joints = {}
    if loop.robot_controller is not None:
        q = data["joint_positions"]
        # The command computed at each t_k (the robot controller's law is a pure function of the
        # logged twist and joints; the dynamic loop latches exactly this value at t_k).
        qdot, flags, _ = loop.robot_controller.joint_velocities_batch(data["camera_twist"], q)
        joints = {
            "joint_positions": q,
            "joint_velocity_commands": qdot,
            "limit_flags": flags,
        }
    joint_limit_hits = int(np.count_nonzero(joints["limit_flags"][:, 1])) if joints else 0
    outcome = _classify(loop, failure, error_norms, joint_limit_hits)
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


def simulate_batch(
    scenario: Scenario,
    X_errs: Sequence,
    histories: bool = False,
    loop: LoopSystems | None = None,
    stop_converged: bool = True,
    seeds=None,
) -> BatchResult:
    """Runs the scenario from every initial error at once, until every sample has stopped or the
    scenario's duration is reached; each sample's outcome is its single ``simulate`` run's.

    Args:
        scenario: a validated scenario (free camera or kinematic SCARA, geometric vision).
        X_errs: B initial errors (see ``loop.build_loop``); ignored when ``loop`` is given.
        histories: keep every sample's poses, twists and features at every step.
        loop: a loop built by ``build_loop`` with ``X_errs`` (with ``histories`` if asked for).
        stop_converged: stop a sample once it has converged (ignored when ``loop`` is given, and
            with a measurement model, whose runs converge when their error stays at the noise
            floor to the end): its ``steps`` are then the sample it converged at, where
            ``simulate`` runs to the horizon.
        seeds: each sample's measurement seed (B; default: the scenario's for all).
    """
    if loop is None:
        loop = build_loop(
            scenario,
            X_errs=X_errs,
            histories=histories,
            seeds=seeds,
            stop_converged=stop_converged and not scenario.measurement.is_active,
        )
    root, wall_time = _run(loop)
    B, nf = loop.batch_size, loop.controller.num_features
    logs = loop.logs(root)
    if "status" in logs:
        stops = _Stops.of(logs["status"].data())
    else:  # one sample
        status = loop.supervisor.status(loop.supervisor.GetMyContextFromRoot(root))
        stops = _Stops.at_end(status, int(round(root.get_time() / scenario.controller.period)))
    if "error_norms" in logs:
        error_log = logs["error_norms"].data()  # (B, K+1)
    else:
        features = logs["features"].data().reshape(nf, B, -1)
        error_log = np.linalg.norm(features - loop.desired_features[:, None, None], axis=0)
    hits = np.zeros(B, dtype=int)
    if loop.robot_controller is not None:
        if "limit_flags" in logs:
            stopped_joints = logs["limit_flags"].data()[B:]  # (B, K+1): row 1 of each sample
        else:
            V = logs["camera_twist"].data().reshape(6, B, -1).transpose(2, 1, 0)
            q = logs["joint_positions"].data().reshape(4, B, -1).transpose(2, 1, 0)
            flags = loop.robot_controller.joint_velocities_batch(
                V.reshape(-1, 6), q.reshape(-1, 4)
            )[1]
            stopped_joints = flags[:, 1].reshape(-1, B).T
        for b in range(B):
            hits[b] = np.count_nonzero(stopped_joints[b, : stops.steps[b] + 1])
    outcomes = [
        _classify(loop, stops.failure(b), error_log[b, : stops.steps[b] + 1], hits[b])
        for b in range(B)
    ]
    result = BatchResult(
        scenario=scenario,
        status_codes=np.array([int(o.status) for o in outcomes], dtype=int),
        steps=stops.steps,
        initial_error_norms=np.array(error_log[:, 0]),  # measured, as Result's
        # At each sample's stop (a stopped sample's measured features still change with noise).
        final_error_norms=error_log[np.arange(B), stops.steps],
        final_x_WC=np.array(to_batch(loop.diagram.GetOutputPort("X_WC").Eval(root), 7)),
        desired_features=loop.desired_features,
        wall_time=wall_time,
        joint_limit_hits=hits if scenario.is_scara else None,
        end_steps=np.array([o.end_step for o in outcomes], dtype=int),
        stop_codes=np.array([int(stops.failure(b)) for b in range(B)], dtype=int),
        final_error_ratios=np.array([o.final_error_ratio for o in outcomes]),
        contraction_rates=np.array(
            [np.nan if o.contraction_rate is None else o.contraction_rate for o in outcomes]
        ),
        times_to_tolerance=np.array(
            [np.nan if o.time_to_tolerance is None else o.time_to_tolerance for o in outcomes]
        ),
        seeds=loop.seeds,
        error_norms=np.ascontiguousarray(error_log.T),
    )
    if "X_WC" in logs:
        result.times = logs["X_WC"].sample_times()
        # Logged columns are component-major port vectors: (width, B, K+1) -> (K+1, B, width).
        for name, field, width in (
            ("X_WC", "x_WC", 7),
            ("camera_twist", "twists", 6),
            ("features", "features", nf),
            *([("joint_positions", "joint_positions", 4)] if scenario.is_scara else []),
        ):
            data = logs[name].data().reshape(width, B, -1).transpose(2, 1, 0)
            # A copy: for B = 1 the transpose is already contiguous, Drake's read-only log view.
            setattr(result, field, np.array(data))
        # A stopped sample's rows after its stop are not part of its run: its pose (and joints)
        # stay, and its twist is zero there (the IBVS law may still command one when the arm
        # stopped it).
        after_stop = np.arange(len(result.times))[:, None] > stops.steps[None, :]
        result.twists[after_stop] = 0.0
    return result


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
