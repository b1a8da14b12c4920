"""Simulating a loop: one runner for one run and for B samples of a scenario at once.

``simulate(scenario) -> Result`` runs the scenario's own start with every history;
``simulate_batch(scenario, X_errs) -> BatchResult`` runs B starts as one Diagram (``loop.build_loop``
with ``X_errs``), and gives each sample what its single run gives: both read the same loggers and
classify each sample's error history by the same rule (``outcome.classify_history``).
"""

import dataclasses
import importlib.metadata
import platform
import time
import warnings
from collections.abc import Sequence

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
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
    noise_norm,
    rate_window,
)
from drake_ibvs.scenarios import Scenario, validate
from drake_ibvs.systems.ports import to_batch
from drake_ibvs.version import __version__


@dataclasses.dataclass
class Result:
    """One simulated run, one row per control sample k = 0..N (``times[k] = k T``).

    The row for t_k holds the pose at t_k and the twist computed from the image at t_k. When a
    failure stops the loop, the last row is the sample at which it was detected (zero twist).

    Attributes:
        scenario: the scenario that ran (validated).
        status: the outcome (see ``classify``; docs/reference/statuses.md).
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
        """The run's figures, as written to ``summary.json`` (keys in docs/reference/outputs.md)."""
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


def __getattr__(name):
    # An early name of the geometric loops' floor: still answered, with a warning.
    if name == "CONVERGENCE_FLOOR":
        warnings.warn(
            "drake_ibvs.simulation.CONVERGENCE_FLOOR is deprecated and will be removed in "
            "drake-ibvs 0.4; read drake_ibvs.outcome.ROUND_OFF_FLOOR, or loop.error_floor for a "
            "scenario's own floor",
            DeprecationWarning,
            stacklevel=2,
        )
        return ROUND_OFF_FLOOR
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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


@dataclasses.dataclass
class BatchResult:
    """B simulated runs of one scenario; sample b is ``simulate(scenario.with_initial_error(X_b))``
    (with its measurement seed, ``seeds[b]``).

    Histories (optional) have one row per control sample k = 0..K of the batch run (K: the last
    step any sample ran); a sample that stopped at step k keeps its pose, features and a zero twist
    after k (its single run's rows are 0..k).
    """

    scenario: Scenario
    status_codes: np.ndarray  # (B,) int, Status codes
    steps: np.ndarray  # (B,) int: the step at which each run stopped (N when it ran to the end;
    # with stop_converged, a converged run stops at the sample it converged at)
    initial_error_norms: np.ndarray  # (B,) m
    final_error_norms: np.ndarray  # (B,) m
    final_x_WC: np.ndarray  # (B, 7)
    desired_features: np.ndarray  # (nf,)
    wall_time: float  # s, simulation only
    times: np.ndarray | None = None  # (K+1,)
    x_WC: np.ndarray | None = None  # (K+1, B, 7)
    twists: np.ndarray | None = None  # (K+1, B, 6)
    features: np.ndarray | None = None  # (K+1, B, nf)
    # SCARA only: each sample's joint-limit hits (as Result.joint_limit_hits) and, with
    # histories, its joint positions (K+1, B, 4).
    joint_limit_hits: np.ndarray | None = None
    joint_positions: np.ndarray | None = None
    # outcome.classify's figures per sample (NaN for None): the sample it was classified at
    # (converged: the first sample at the tolerance), e_end / e_0, the contraction rate (1/s),
    # the time to tolerance (s).
    end_steps: np.ndarray | None = None
    stop_codes: np.ndarray | None = None  # (B,) the failure code each sample stopped on (0: none)
    final_error_ratios: np.ndarray | None = None
    contraction_rates: np.ndarray | None = None
    times_to_tolerance: np.ndarray | None = None
    seeds: np.ndarray | None = None  # (B,) the measurement seeds (with a measurement model)
    error_norms: np.ndarray | None = None  # (K+1, B) each sample's ||s_k - s*|| (m)

    @property
    def batch_size(self) -> int:
        return len(self.status_codes)

    @property
    def statuses(self) -> list[Status]:
        return [Status(int(code)) for code in self.status_codes]

    @property
    def trajectory_steps(self) -> int:
        """Control steps simulated, all samples together."""
        return int(self.steps.sum())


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
            setattr(result, field, np.ascontiguousarray(data))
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
