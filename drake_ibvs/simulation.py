"""Simulating a loop: one runner for one run and for B samples of a scenario at once.

``simulate_batch(scenario, X_errs) -> BatchResult`` runs B starts as one Diagram
(``loop.build_loop`` with ``X_errs``) and classifies each sample's error history by the rule of
every run (``outcome.classify_history``); ``simulate(scenario) -> Result`` is the batch of one
sample, the scenario's own start with every history: its ``BatchResult.sample(0)``. Both run a
built loop and collect it by the same code (``_simulate``: ``_run``, then ``_collect``).
"""

import dataclasses
import time
import warnings
from collections.abc import Sequence

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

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


def simulate(
    scenario: Scenario,
    loop: LoopSystems | None = None,
    *,
    max_steps: int | None = None,
    progress=None,
) -> Result:
    """Runs the scenario's closed loop for its duration, or until a failure status stops it: the
    batch of one sample (``simulate_batch``'s run and collection), as its ``sample(0)``.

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
    return _simulate(scenario, loop, progress).sample(0)


def simulate_batch(
    scenario: Scenario,
    X_errs: Sequence | None,
    histories: bool = False,
    loop: LoopSystems | None = None,
    stop_converged: bool = True,
    seeds=None,
) -> BatchResult:
    """Runs the scenario from every initial error at once, until every sample has stopped or the
    scenario's duration is reached; each sample's outcome is its single ``simulate`` run's, and
    with ``histories`` (and ``stop_converged=False``) ``result.sample(b)`` is that run's
    ``Result``.

    Args:
        scenario: a validated scenario. B > 1 runs geometric vision on the free camera or the
            kinematic SCARA (``loop.batches``); the dynamic SCARA and rendered vision run B = 1.
        X_errs: B initial errors (see ``loop.build_loop``), or None for the scenario's own start
            (B = 1); ignored when ``loop`` is given.
        histories: keep every sample's poses, twists and features at every step (and what
            ``sample`` needs: the exact features, the failure reasons, a SCARA's joint commands).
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
    return _simulate(scenario, loop)


def _simulate(scenario: Scenario, loop: LoopSystems, progress=None) -> BatchResult:
    """Runs a built loop of B >= 1 samples and collects it. With histories, the loop's systems
    explain each sample's stop where it stopped (``_StopReasons``)."""
    reasons = _StopReasons(loop) if "X_WC" in loop.loggers else None
    # A batch runs on past a sample's stop, so each is asked at its stop (every step of a
    # single-rate loop is a control sample); one sample's run ends at its stop (the dynamic
    # SCARA's too), so it is asked at the end, at no cost per step.
    watch = loop.is_single_rate and reasons is not None and loop.batch_size > 1
    root, wall_time = _run(loop, progress, reasons if watch else None)
    if reasons is not None and not watch:
        reasons(root)
    return _collect(scenario, loop, root, wall_time, reasons)


def _run(loop: LoopSystems, progress=None, monitor=None):
    """Simulates a built loop from its initial state until every sample has stopped or the
    horizon; returns ``(root context, wall time in s)``. ``progress``: None, or a function of
    (t, horizon) (s) called as the run advances (the horizon in ``PROGRESS_PIECES`` pieces, each
    a whole number of control periods: every event falls where it does in one AdvanceTo).
    ``monitor``: None, or the Simulator's monitor (called at the end of every step)."""
    scenario = loop.scenario
    simulator = Simulator(loop.diagram)
    if monitor is not None:
        simulator.set_monitor(monitor)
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


class _StopReasons:
    """Why each sample stopped, in the words of the loop's systems (their ``failure_reason``),
    asked at the control sample it stopped at, where its context is its single run's last one (a
    batch runs on past it). Called with the root context (as a Simulator monitor, or once)."""

    def __init__(self, loop: LoopSystems):
        self.loop = loop
        systems = (loop.feature_extraction, loop.camera, loop.pose_estimator, loop.controller)
        self.systems = [
            system
            for system in (*systems, loop.robot_controller)
            if getattr(system, "failure_reason", None) is not None
        ]
        self.reasons = [None] * loop.batch_size
        self.stopped = np.zeros(loop.batch_size, dtype=bool)

    def __call__(self, root):
        supervisor = self.loop.supervisor
        status = supervisor.status(supervisor.GetMyContextFromRoot(root))
        for b in np.flatnonzero((status != 0.0) & ~self.stopped):
            if status[b] != float(Status.CONVERGED):
                explained = (
                    system.failure_reason(system.GetMyContextFromRoot(root), int(b))
                    for system in self.systems
                )
                self.reasons[b] = next(filter(None, explained), None)
        self.stopped |= status != 0.0
        return EventStatus.Succeeded()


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


def _collect(scenario, loop: LoopSystems, root, wall_time, reasons=None) -> BatchResult:
    """A finished run's results, per sample: where it stopped, its outcome, its histories (if
    logged; with what ``BatchResult.sample`` needs) and, given its ``_StopReasons``, why it
    failed."""
    B = loop.batch_size
    logs = loop.logs(root)
    history = _histories(loop, logs) if "X_WC" in logs else None
    if history is not None:  # each sample's ||s_k - s*|| as a single run computes it
        error_log = np.linalg.norm(history["features"] - loop.desired_features, axis=2).T
    else:
        error_log = logs["error_norms"].data()  # (B, K+1)
    if "status" in logs:
        stops = _Stops.of(logs["status"].data())
    else:  # one sample: its run ends at its stop, or at the horizon
        status = loop.supervisor.status(loop.supervisor.GetMyContextFromRoot(root))
        stops = _Stops.at_end(status, error_log.shape[1] - 1)
    hits = np.zeros(B, dtype=int)
    if loop.robot_controller is not None:
        if history is not None:
            stopped_joints = history["limit_flags"][:, :, 1].T
        else:
            stopped_joints = logs["limit_flags"].data()[B:]  # (B, K+1): row 1 of each sample
        for b in range(B):
            hits[b] = np.count_nonzero(stopped_joints[b, : stops.steps[b] + 1])
    outcomes = [
        _classify(loop, stops.failure(b), error_log[b, : stops.steps[b] + 1], hits[b])
        for b in range(B)
    ]
    failure_reasons = None
    if reasons is not None:
        failure_reasons = [
            None
            if o.status is Status.CONVERGED
            else reasons.reasons[b]
            or _history_reason(scenario, o, error_log[b, : stops.steps[b] + 1], hits[b])
            for b, o in enumerate(outcomes)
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
        X_WO=loop.X_WO,
        initial_errors=loop.initial_errors,
        failure_reasons=failure_reasons,
    )
    if history is not None:
        result.times = logs["X_WC"].sample_times()
        # A stopped sample's rows after its stop are not part of its run: its pose (and joints)
        # stay, and its twist and joint commands are zero there (the IBVS law may still command
        # one when the arm stopped it).
        after_stop = np.arange(len(result.times))[:, None] > stops.steps[None, :]
        for field in ("twists", "joint_velocity_commands", "limit_flags"):
            if field in history:
                history[field][after_stop] = 0
        for field, rows in history.items():
            setattr(result, field, rows)
    return result


def _histories(loop: LoopSystems, logs: dict) -> dict:
    """Every sample's rows (K+1, B, width), fresh arrays (a log's data is Drake's read-only view):
    the logged poses, twists, features (and joints), the exact features at the poses and, on a
    SCARA, the joint command and limit flags computed at each t_k (the robot controller's law is
    a pure function of the logged twist and joints; the dynamic loop latches exactly this value
    at t_k)."""
    B = loop.batch_size
    widths = {"x_WC": 7, "twists": 6, "features": loop.controller.num_features}
    names = {"x_WC": "X_WC", "twists": "camera_twist", "features": "features"}
    if loop.robot_controller is not None:
        widths["joint_positions"], names["joint_positions"] = 4, "joint_positions"
    # Logged columns are component-major port vectors: (width, B, K+1) -> (K+1, B, width).
    history = {
        field: np.array(logs[names[field]].data().reshape(width, B, -1).transpose(2, 1, 0))
        for field, width in widths.items()
    }
    p_WP = loop.X_WO.multiply(loop.scenario.p_OP.T).T
    p_CP = geometry.points_in_camera_batch(history["x_WC"].reshape(-1, 7), p_WP)
    history["true_features"] = loop.camera.project(p_CP).reshape(-1, B, widths["features"])
    if loop.robot_controller is not None:
        qdot, flags, _ = loop.robot_controller.joint_velocities_batch(
            history["twists"].reshape(-1, 6), history["joint_positions"].reshape(-1, 4)
        )
        history["joint_velocity_commands"] = qdot.reshape(-1, B, 4)
        history["limit_flags"] = flags.reshape(-1, B, 2)
    return history


def _history_reason(scenario, outcome, error_norms, joint_limit_hits) -> str | None:
    """A sentence saying why a run that no system stopped did not converge, from its status and
    its error history (``error_norms``: e_0..e_k)."""
    status = outcome.status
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
