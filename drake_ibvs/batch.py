"""B closed loops of one scenario at once: one Drake Diagram, one Simulator, per-sample outcomes.

``simulate_batch(scenario, X_errs)`` runs the scenario from B initial errors (X_err in the goal
camera frame, as ``Scenario.with_initial_error``) and gives each sample what ``simulate`` gives its
single run: the status (``simulation.classify`` of the sample's initial and final error norms, or
the failure it stopped on), the step at which it stopped, the error norms and the final pose;
optionally the histories. The diagram is the single loop's chain with the batched systems of
``systems.batch``::

    desired_features ──────────────────────────────────────────────────┐
                                                                        v
    ┌──────────────┐ image_points ┌──────────────────────────┐ features ┌───────────────────────┐
    │ batch_camera │─────────────>│ batch_feature_extraction │─────────>│ batch_ibvs_controller │
    └──────────────┘ image_status └──────────────────────────┘ status   └───────────────────────┘
           ^                                                                  │ camera_twist
           │          ┌────────────────────────────────────┐ <────────────────┘ status
           └── X_WC ──│ robot: batch_free_camera, or the   │     ┌──────────────────┐
                      │ SCARA's robot controller, joint    │<────│ batch_supervisor │
                      │ integrator and head kinematics     │     └──────────────────┘
                      └────────────────────────────────────┘ status (combined)

The supervisor combines the statuses (the IBVS law's; for a SCARA also the arm's) into the one the
robot freezes samples on, records where each sample stopped (and a SCARA's joint-limit hits), and
ends the run when every sample has stopped. Drake's framework cost is paid once per control step
for the whole batch.

Supported: the free camera and the kinematic SCARA (both arm laws; its plant's kinematics and
Jacobian are evaluated sample by sample, the rest is vectorised), geometric vision, both camera
kinds, every Jacobian choice, the finite sensor, calibration errors (the law's f, d; the head's
mounting), any latency 0 <= tau <= T. Not batched: the dynamic SCARA (a 1 ms MultibodyPlant per
sample) and rendered vision.

Trajectories equal the single runs' to round-off (tests/test_batch.py), except where the loop
itself amplifies round-off: a divergence far into the nonlinear regime, or the naive arm law's
saturated large rotations, where any two implementations (two SVD libraries) drift apart.
"""

import ctypes
import dataclasses
import sys
import time
from collections.abc import Sequence

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_ibvs import geometry
from drake_ibvs.conventions import Robot, Status, Vision
from drake_ibvs.loop import (
    controller_parameters,
    desired_features,
    divergence_threshold,
    error_floor,
    scara_goal_reachable,
)
from drake_ibvs.scenarios import Scenario
from drake_ibvs.simulation import classify, convergence_threshold, rate_window
from drake_ibvs.systems import scara
from drake_ibvs.systems.batch import (
    BatchCamera,
    BatchFeatureExtractor,
    BatchFreeCamera,
    BatchHeadKinematics,
    BatchIbvsController,
    BatchJointIntegrator,
    BatchRobotController,
    BatchSupervisor,
    to_batch,
)
from drake_ibvs.systems.camera import GeometricCamera_
from drake_ibvs.systems.controller import DesiredFeatures_


@dataclasses.dataclass
class BatchLoopSystems:
    """A built batch loop and handles to its parts."""

    scenario: Scenario
    diagram: Diagram
    camera: BatchCamera
    feature_extraction: BatchFeatureExtractor
    controller: BatchIbvsController
    plant: object  # BatchFreeCamera, or the SCARA's BatchJointIntegrator
    supervisor: BatchSupervisor
    desired_features: np.ndarray  # (nf,)
    x_WC_initial: np.ndarray  # (B, 7): the ideal initial camera poses (X_WO X_OC_initial)
    loggers: dict  # name -> VectorLogSink, empty without histories
    X_WO: RigidTransform = dataclasses.field(default_factory=RigidTransform)
    robot_controller: object = None  # the SCARA's BatchRobotController
    initial_error_norms: np.ndarray | None = None  # (B,) e_0 (m)

    @property
    def batch_size(self) -> int:
        return len(self.x_WC_initial)


@dataclasses.dataclass
class BatchResult:
    """B simulated runs of one scenario; sample b is ``simulate(scenario.with_initial_error(X_b))``.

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
    # simulation.classify's figures per sample (NaN for None): the sample it was classified at
    # (converged: the first sample at the tolerance), e_end / e_0, the contraction rate (1/s),
    # the time to tolerance (s).
    end_steps: np.ndarray | None = None
    stop_codes: np.ndarray | None = None  # (B,) the failure code each sample stopped on (0: none)
    final_error_ratios: np.ndarray | None = None
    contraction_rates: np.ndarray | None = None
    times_to_tolerance: np.ndarray | None = None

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


def tune_allocator() -> bool:
    """Keeps freed memory in the process (glibc only; process-wide; optional): returns whether it
    could.

    A batch step allocates and frees temporaries of megabytes; glibc's default returns such blocks
    to the system and page-faults them in again at the next step, which was about half the cost
    of a step at B = 5000 here. Raising its mmap and trim thresholds (``mallopt``) keeps them. The
    benchmark and sweep workers may call it; ``simulate_batch`` does not (it is the caller's
    process).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None)
        m_trim_threshold, m_mmap_threshold = -1, -3
        # 32 MiB: glibc's largest mmap threshold on 64-bit systems.
        return bool(libc.mallopt(m_mmap_threshold, 32 << 20)) and bool(
            libc.mallopt(m_trim_threshold, 1 << 30)
        )
    except (OSError, AttributeError):
        return False


def initial_pose_vectors(scenario: Scenario, X_errs, X_WO: RigidTransform | None = None):
    """The camera's initial X_WC (B, 7) for each initial error (RigidTransforms, or (B, 4, 4)
    homogeneous matrices), as ``loop.initial_pose_vector`` of ``scenario.with_initial_error``."""
    X_WO = scenario.X_WO if X_WO is None else X_WO
    X_WOd = X_WO @ scenario.X_CO_desired.inverse()  # X_WC at the goal
    transforms = [X if isinstance(X, RigidTransform) else RigidTransform(X) for X in X_errs]
    return np.array([geometry.pose_vector(X_WOd @ X) for X in transforms]).reshape(-1, 7)


def build_batch_loop(
    scenario: Scenario,
    X_errs: Sequence,
    *,
    histories: bool = False,
    X_WO: RigidTransform | None = None,
    stop_converged: bool = True,
) -> BatchLoopSystems:
    """The batch loop of ``scenario`` from the initial errors ``X_errs`` (see the module's diagram).

    Args:
        scenario: a validated scenario (free camera or kinematic SCARA, geometric vision).
        X_errs: B initial errors (RigidTransforms or (B, 4, 4) homogeneous matrices), each
            replacing the scenario's ``initial_error``.
        histories: add ``VectorLogSink``s (X_WC, features, camera_twist) sampled every period.
        X_WO: the object's pose in the world (default: the scenario's ``target.X_WO``).
        stop_converged: stop each sample at the first sample it converged at (its outcome is the
            same: ``simulation.classify`` ends a converged run there; ``simulate`` runs on).
    """
    if scenario.robot_kind is Robot.SCARA_DYNAMIC:
        raise NotImplementedError("batch loops support the free camera and the kinematic SCARA")
    if scenario.vision_kind is not Vision.GEOMETRIC:
        raise NotImplementedError("batch loops support geometric vision only")
    if scenario.measurement.is_active:
        raise NotImplementedError(
            "batch loops measure exact features: run a scenario with a measurement model "
            "(noise, quantize, dropped frames) with simulate"
        )
    if scenario.jacobian_kind.estimates_depths:
        raise NotImplementedError(
            "batch loops have no pose estimator: run mono_estimated by simulate"
        )
    X_WO = scenario.X_WO if X_WO is None else X_WO
    x_WC_initial = initial_pose_vectors(scenario, X_errs, X_WO)
    B = len(x_WC_initial)
    if B == 0:
        raise ValueError("a batch needs at least one initial error")
    kind = scenario.jacobian_kind
    ctl = scenario.controller
    cam = scenario.camera
    p_WP = X_WO.multiply(scenario.p_OP.T).T
    builder = DiagramBuilder()
    camera = builder.AddNamedSystem(
        "batch_camera",
        BatchCamera(
            p_WP,
            cam.focal_length,
            cam.baseline if kind.is_stereo else None,
            scenario.image_sensor,
            cam.min_depth,
            B,
        ),
    )
    # The goal's features exactly as the single loop teaches them (its camera's projection).
    s_desired = desired_features(
        scenario,
        GeometricCamera_[float](p_WP, camera.focal_length, camera.baseline, None, cam.min_depth),
    )
    extractor = builder.AddNamedSystem(
        "batch_feature_extraction", BatchFeatureExtractor(len(p_WP), kind.is_stereo, B)
    )
    s_initial = camera.project(geometry.points_in_camera_batch(x_WC_initial, p_WP))
    initial_error_norms = np.linalg.norm(s_initial - s_desired, axis=1)
    controller = builder.AddNamedSystem(
        "batch_ibvs_controller",
        BatchIbvsController(
            controller_parameters(scenario),
            divergence_threshold(scenario, initial_error_norms),
        ),
    )
    watch = {
        "desired_features": s_desired,
        "thresholds": [
            convergence_threshold(e0, scenario.convergence_tolerance, error_floor(scenario))
            for e0 in initial_error_norms
        ],
        "window": rate_window(horizon_steps(scenario)),
        "stop_converged": stop_converged,
    }
    source = builder.AddNamedSystem("desired_features", DesiredFeatures_[float](s_desired))
    connections = [
        (camera, "image_points", extractor, "image_points"),
        (camera, "image_status", extractor, "image_status"),
        (extractor, "features", controller, "features"),
        (extractor, "feature_status", controller, "feature_status"),
        (source, "desired_features", controller, "desired_features"),
    ]
    if kind.needs_depths:
        connections.append((camera, "point_depths", controller, "point_depths"))
    if scenario.is_scara:
        robot = _add_batch_scara(builder, scenario, X_errs, X_WO, controller, B, watch)
    else:
        robot = _add_batch_free_camera(builder, scenario, x_WC_initial, controller, B, watch)
    connections.append((robot.X_WC[0], robot.X_WC[1], camera, "X_WC"))
    connections.append((extractor, "features", robot.supervisor, "features"))
    for source_system, output, sink_system, input_ in connections:
        builder.Connect(source_system.GetOutputPort(output), sink_system.GetInputPort(input_))
    exported = {
        **robot.exported,
        "X_WC": robot.X_WC[0].GetOutputPort(robot.X_WC[1]),
        "features": extractor.GetOutputPort("features"),
        "camera_twist": controller.GetOutputPort("camera_twist"),
        "status": robot.supervisor.GetOutputPort("status"),
    }
    for name, port in exported.items():
        builder.ExportOutput(port, name)
    sinks = {}
    if histories:
        for name in ("X_WC", "features", "camera_twist", *robot.exported):
            sinks[name] = LogVectorOutput(exported[name], builder, publish_period=ctl.period)
            sinks[name].set_name(f"{name}_logger")
    diagram = builder.Build()
    diagram.set_name(f"ibvs_batch_{kind.value}_{scenario.robot_kind.value}")
    return BatchLoopSystems(
        scenario=scenario,
        diagram=diagram,
        camera=camera,
        feature_extraction=extractor,
        controller=controller,
        plant=robot.plant,
        supervisor=robot.supervisor,
        desired_features=s_desired,
        x_WC_initial=x_WC_initial,
        loggers=sinks,
        X_WO=X_WO,
        robot_controller=robot.robot_controller,
        initial_error_norms=initial_error_norms,
    )


def horizon_steps(scenario: Scenario) -> int:
    """N: the scenario's duration in control samples."""
    return int(round(scenario.duration / scenario.controller.period))


@dataclasses.dataclass
class _BatchRobot:
    plant: object
    supervisor: BatchSupervisor
    X_WC: tuple  # (system, output port name) of the camera poses
    robot_controller: object = None
    exported: dict = dataclasses.field(default_factory=dict)


def _add_batch_free_camera(builder, scenario: Scenario, x_WC_initial, controller, B, watch):
    """The free cameras and the supervisor (one status: the IBVS law's)."""
    period = scenario.controller.period
    plant = builder.AddNamedSystem(
        "batch_free_camera", BatchFreeCamera(period, x_WC_initial, scenario.latency)
    )
    supervisor = builder.AddNamedSystem("batch_supervisor", BatchSupervisor(period, B, **watch))
    builder.Connect(controller.GetOutputPort("camera_twist"), plant.GetInputPort("camera_twist"))
    builder.Connect(controller.GetOutputPort("status"), supervisor.GetInputPort("status_0"))
    builder.Connect(supervisor.GetOutputPort("status"), plant.GetInputPort("status"))
    return _BatchRobot(plant, supervisor, (plant, "X_WC"))


def _add_batch_scara(builder, scenario: Scenario, X_errs, X_WO, controller, B, watch):
    """The kinematic SCARA (robot controller, ideal servo, head kinematics) and the supervisor
    (the IBVS law's and the arm's statuses, the joint-limit hits)."""
    period = scenario.controller.period
    robot_controller = builder.AddNamedSystem(
        "batch_robot_controller", BatchRobotController(scenario.arm_law, period, B)
    )
    integrator = builder.AddNamedSystem(
        "batch_joint_integrator",
        BatchJointIntegrator(
            period, initial_joint_positions(scenario, X_errs, X_WO), scenario.latency
        ),
    )
    head = builder.AddNamedSystem(
        "batch_head_kinematics", BatchHeadKinematics(B, scenario.head_mounting_error)
    )
    supervisor = builder.AddNamedSystem(
        "batch_supervisor", BatchSupervisor(period, B, num_inputs=2, count_limit_hits=True, **watch)
    )
    q = integrator.GetOutputPort("joint_positions")
    for source, output, sink, input_ in (
        (controller, "camera_twist", robot_controller, "camera_twist"),
        (integrator, "joint_positions", robot_controller, "joint_positions"),
        (integrator, "joint_positions", head, "joint_positions"),
        (robot_controller, "joint_velocity_command", integrator, "joint_velocity_command"),
        (controller, "status", supervisor, "status_0"),
        (robot_controller, "status", supervisor, "status_1"),
        (robot_controller, "limit_flags", supervisor, "limit_flags"),
        (supervisor, "status", integrator, "status"),
    ):
        builder.Connect(source.GetOutputPort(output), sink.GetInputPort(input_))
    return _BatchRobot(
        integrator, supervisor, (head, "X_WC"), robot_controller, {"joint_positions": q}
    )


def initial_joint_positions(scenario: Scenario, X_errs, X_WO: RigidTransform) -> np.ndarray:
    """The SCARA's joints (B, 4) at each initial head pose, as ``loop.scara_initial_joints``.

    Raises:
        ValueError: the arm cannot reach some sample's initial head pose.
    """
    X_CO_inverse = scenario.X_CO_desired.inverse()
    mounting_inverse = scenario.head_mounting_error.inverse()
    q = []
    for b, X in enumerate(X_errs):
        X = X if isinstance(X, RigidTransform) else RigidTransform(X)
        X_WHn = X_WO @ (X_CO_inverse @ X) @ mounting_inverse
        q_b = scara.inverse_kinematics(
            X_WHn, scenario.scara.elbow, scara.joint_limits(), scara.TILT_TOLERANCE
        )
        if q_b is None:
            raise ValueError(f"the SCARA cannot reach the initial head pose of sample {b}")
        q.append(q_b)
    return np.array(q)


def simulate_batch(
    scenario: Scenario,
    X_errs: Sequence,
    histories: bool = False,
    loop: BatchLoopSystems | None = None,
    stop_converged: bool = True,
) -> BatchResult:
    """Runs the scenario from every initial error at once, until every sample has stopped or the
    scenario's duration is reached; each sample's outcome (``simulation.classify``) is its single
    ``simulate`` run's.

    Args:
        scenario: a validated scenario (free camera or kinematic SCARA, geometric vision).
        X_errs: B initial errors (see ``build_batch_loop``); ignored when ``loop`` is given.
        histories: keep every sample's poses, twists and features at every step.
        loop: a loop built by ``build_batch_loop`` (with ``histories`` if asked for).
        stop_converged: stop a sample once it has converged (ignored when ``loop`` is given): its
            ``steps`` are then the sample it converged at, where ``simulate`` runs to the horizon.
    """
    if loop is None:
        loop = build_batch_loop(
            scenario, X_errs, histories=histories, stop_converged=stop_converged
        )
    period = scenario.controller.period
    num_steps = horizon_steps(scenario)
    simulator = Simulator(loop.diagram)
    root = simulator.get_mutable_context()
    B, nf = loop.batch_size, loop.controller.num_features
    features_port = loop.diagram.GetOutputPort("features")
    status_port = loop.diagram.GetOutputPort("status")
    start = time.perf_counter()
    simulator.Initialize()
    # As simulate: Initialize does not stop, so the sample at t = 0 is checked here.
    if np.any(status_port.Eval(root) == 0.0):
        simulator.AdvanceTo(num_steps * period)
    wall_time = time.perf_counter() - start

    last_step = int(round(root.get_time() / period))
    supervisor_context = loop.supervisor.GetMyContextFromRoot(root)
    codes, steps, limit_hits, converged_steps = loop.supervisor.stops(supervisor_context)
    steps = np.where(steps < 0, last_step, steps)
    # Where each run is classified (as simulation.classify_history): the first sample it
    # converged at, else where it stopped.
    end_steps = np.where(converged_steps >= 0, converged_steps, steps)
    tails = loop.supervisor.error_tails(end_steps)
    goal_reachable = scara_goal_reachable(scenario, loop.X_WO) if scenario.is_scara else True
    floor = error_floor(scenario)
    outcomes = [
        classify(
            Status.RUNNING if converged >= 0 else Status.from_code(code),
            e0,
            tail,
            end,
            period,
            num_steps,
            scenario.convergence_tolerance,
            goal_reachable,
            int(hits),
            floor,
        )
        for code, e0, tail, end, converged, hits in zip(
            codes,
            loop.initial_error_norms,
            tails,
            end_steps,
            converged_steps,
            limit_hits,
            strict=True,
        )
    ]
    result = BatchResult(
        scenario=scenario,
        status_codes=np.array([int(o.status) for o in outcomes], dtype=int),
        steps=steps,
        initial_error_norms=np.array(loop.initial_error_norms),
        final_error_norms=np.linalg.norm(
            to_batch(features_port.Eval(root), nf) - loop.desired_features, axis=1
        ),
        final_x_WC=np.array(to_batch(loop.diagram.GetOutputPort("X_WC").Eval(root), 7)),
        desired_features=loop.desired_features,
        wall_time=wall_time,
        joint_limit_hits=limit_hits if scenario.is_scara else None,
        end_steps=end_steps,
        stop_codes=np.where(converged_steps >= 0, 0, codes).astype(int),
        final_error_ratios=np.array([o.final_error_ratio for o in outcomes]),
        contraction_rates=np.array(
            [np.nan if o.contraction_rate is None else o.contraction_rate for o in outcomes]
        ),
        times_to_tolerance=np.array(
            [np.nan if o.time_to_tolerance is None else o.time_to_tolerance for o in outcomes]
        ),
    )
    if histories:
        logs = {name: sink.FindLog(root) for name, sink in loop.loggers.items()}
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
        after_stop = np.arange(len(result.times))[:, None] > steps[None, :]
        result.twists[after_stop] = 0.0
    return result
