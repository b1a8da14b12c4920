"""The closed loop as one named Drake Diagram, built from a scenario.

Every loop has the paper's chain, camera -> feature extraction -> controller -> robot::

    desired_features ─────────────────────────────────────────┐
                                                               v
    ┌────────┐ image_points ┌────────────────────┐ features ┌────────────────┐ camera_twist ┌───────┐
    │ camera │─────────────>│ feature_extraction │─────────>│ ibvs_controller│─────────────>│ robot │
    └────────┘ image_status └────────────────────┘ status   └────────────────┘              └───────┘
        ^                                                                                    │
        └──────────────────────────────────── X_WC ──────────────────────────────────────────┘

- camera: the geometric stereo head (or one camera) at X_WC; with ``vision: rendered`` also Drake's
  ``RgbdSensor`` pair, whose colour images feed the image ``FeatureExtractor`` instead (the
  geometric camera then only gives the true depths the monocular oracles read).
- robot: the ``FreeCamera`` (X_WC is its state), or the SCARA: ``RobotController`` (twist to joint
  velocities), an ideal velocity servo (``scara_kinematic``: q[k+1] = q[k] + T qdot_cmd[k] without
  latency) or the 1 ms ``MultibodyPlant`` with its computed-torque velocity servo
  (``scara_dynamic``), and ``HeadKinematics`` (q to X_WC); these blocks are ``loop_robots``'s.
- ``mono_estimated``: a ``PoseEstimator`` between the extraction and the controller (its depths,
  its status as the law's feature status).
- a ``LoopSupervisor`` stops the simulation at the first control sample with a failure status.

One builder for one run and for B samples of a scenario (``X_errs``: B initial errors): every block
is the same system built for B samples (its ports B samples wide, component-major:
``systems.ports``), over the same law (``drake_ibvs.laws``). A batch's plants take the supervisor's
status and freeze a stopped sample; the simulation ends when every sample has stopped. Every
geometric loop batches (``batches``); the dynamic SCARA and rendered vision build one sample.

Exported outputs: ``X_WC``, ``features``, ``camera_twist``, ``status`` (and ``joint_positions`` for
a SCARA). Everything in a geometric loop (``vision: geometric``) is scalar-convertible, so
``diagram.ToAutoDiffXd()`` and ``Linearize`` work on it, except ``mono_estimated``'s pose estimator
(an iterative solver, float only); the rendered loops are simulated only.

Timing: the plant updates every period T at t_k = k T. The twist V_k is computed from the image
at t_k (direct feedthrough through the extractor and the IBVS law) and acts from t_k + tau, the
latency (``Scenario.latency``, 0 <= tau <= T), V_{k-1} before that: one mechanism, on the robot's
side. The free camera integrates both pieces exactly on SE(3),
``X[k+1] = X[k] exp(tau V_{k-1}) exp((T - tau) V_k)``. On a SCARA the joint command qdot_k is
computed at t_k from (V_k, q_k) and acts from t_k + tau: the ideal servo makes
``q[k+1] = q[k] + tau qdot[k-1] + (T - tau) qdot[k]``, the dynamic plant's servo receives the
command latched at t_k at its step at t_k + tau (``servo_command_latency``, a ``ZeroOrderHold``).
tau = 0 builds exactly the loops without latency. Loggers record one row per t_k: the logged
``camera_twist`` is V_k, the twist computed at t_k (not the one acting at t_k when tau > 0).
"""

import dataclasses
from collections.abc import Sequence

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_ibvs import geometry
from drake_ibvs.conventions import ArmLaw, Robot, Vision
from drake_ibvs.laws.arm import SCARA_TWIST_SELECTION
from drake_ibvs.laws.view import ViewRule
from drake_ibvs.loop_robots import ROBOT_BLOCKS
from drake_ibvs.outcome import (
    convergence_threshold,
    divergence_threshold,
    error_floor,
    measurement_model,
)
from drake_ibvs.scenarios import Scenario
from drake_ibvs.systems import scara
from drake_ibvs.systems.camera import GeometricCamera_
from drake_ibvs.systems.controller import (
    AdaptiveGain,
    DesiredFeatures_,
    IbvsController_,
    IbvsParameters,
)
from drake_ibvs.systems.feature_extraction import (
    ExtractionParameters,
    FeatureExtractor,
    GeometricFeatureExtractor_,
)
from drake_ibvs.systems.pose_estimator import EstimatorParameters, PoseEstimator
from drake_ibvs.systems.rendered_head import add_rendered_head
from drake_ibvs.systems.supervisor import LoopSupervisor_


@dataclasses.dataclass
class LoopSystems:
    """A built closed loop of B samples (B = 1: one run) and handles to its parts."""

    scenario: Scenario
    diagram: Diagram
    plant: object  # FreeCamera, the SCARA's joint integrator, or its MultibodyPlant
    camera: object
    feature_extraction: object
    controller: object
    desired_features: np.ndarray
    X_WO: RigidTransform
    loggers: dict  # name -> VectorLogSink, empty without loggers
    supervisor: object = None
    robot_controller: object = None  # SCARA only
    head_kinematics: object = None  # SCARA only
    q_initial: np.ndarray | None = None  # SCARA only: (4,), or (B, 4) for a batch
    x_WC_initial: np.ndarray | None = None  # (B, 7): the ideal initial camera poses
    initial_error_norms: np.ndarray | None = None  # (B,) e_0 (m)
    thresholds: np.ndarray | None = None  # (B,) each sample's convergence threshold (m)
    stop_converged: bool = False
    seeds: np.ndarray | None = None  # (B,) each sample's measurement seed (with a model)
    initial_errors: np.ndarray | None = None  # (B, 4, 4) X_errs; None: the scenario's own start

    @property
    def batch_size(self) -> int:
        return len(self.x_WC_initial)

    @property
    def robot(self) -> Robot:
        return self.scenario.robot_kind

    @property
    def pose_estimator(self):
        """The ``PoseEstimator`` whose depths the law reads (``jacobian: mono_estimated``), or
        None."""
        if not self.scenario.jacobian_kind.estimates_depths:
            return None
        return self.diagram.GetSubsystemByName("pose_estimator")

    @property
    def is_single_rate(self) -> bool:
        """Whether every state of the loop updates at the control period (not the dynamic SCARA,
        whose plant steps faster)."""
        return self.robot is not Robot.SCARA_DYNAMIC

    def logs(self, root_context) -> dict:
        """name -> VectorLog of each logger in this context."""
        return {name: sink.FindLog(root_context) for name, sink in self.loggers.items()}

    def initialize(self, root_context) -> None:
        """Sets the initial state: the dynamic SCARA's joints (at rest). The free camera's and
        the ideal servo's default states are their initial poses and joints."""
        if self.robot is Robot.SCARA_DYNAMIC:
            self.set_joint_positions(root_context, self.q_initial)

    def set_joint_positions(self, root_context, q) -> None:
        """Puts the SCARA at joint positions q ((4,) or (B, 4)), at rest."""
        plant_context = self.plant.GetMyContextFromRoot(root_context)
        if self.robot is Robot.SCARA_KINEMATIC:
            from drake_ibvs.systems.ports import from_batch

            q = np.asarray(q, dtype=float).reshape(-1, scara.NUM_JOINTS)
            plant_context.get_mutable_discrete_state(0).SetFromVector(from_batch(q))
        else:
            self.plant.SetPositionsAndVelocities(plant_context, np.concatenate([q, np.zeros(4)]))

    def set_camera_pose(self, root_context, X_WC: RigidTransform) -> None:
        """Puts the camera at X_WC: the free camera's state, or the SCARA's joints by inverse
        kinematics (the scenario's elbow sign; the arm at rest). One sample.

        Raises:
            ValueError: the SCARA cannot hold its head there.
        """
        if self.robot is Robot.FREE_CAMERA:
            plant_context = self.plant.GetMyContextFromRoot(root_context)
            plant_context.get_mutable_discrete_state(0).SetFromVector(geometry.pose_vector(X_WC))
            return
        q = scara.head_inverse_kinematics(
            X_WC, self.scenario.scara.elbow, self.scenario.head_mounting_error
        )
        if q is None:
            raise ValueError(
                "the SCARA cannot hold its head at that pose (tilted, out of reach or of a "
                "joint's range)"
            )
        self.set_joint_positions(root_context, q)

    def set_gain(self, root_context, gain: float) -> None:
        """Sets the IBVS gain lambda (1/s) in a context of this loop (no rebuild)."""
        self.controller.set_gain(self.controller.GetMyContextFromRoot(root_context), gain)

    def set_assumed_calibration(self, root_context, focal_length, baseline=None) -> None:
        """Sets the f and d the IBVS law assumes (m) in a context of this loop (no rebuild)."""
        self.controller.set_calibration(
            self.controller.GetMyContextFromRoot(root_context), focal_length, baseline
        )
        if self.pose_estimator is not None:  # it assumes the law's f
            estimator = self.pose_estimator
            estimator.set_focal_length(estimator.GetMyContextFromRoot(root_context), focal_length)


def initial_pose_vector(scenario: Scenario, X_WO: RigidTransform) -> np.ndarray:
    """The camera's initial X_WC as a 7-vector."""
    return geometry.pose_vector(X_WO @ scenario.X_OC_initial)


def initial_features(scenario: Scenario, camera, X_WO: RigidTransform) -> np.ndarray:
    """The features at the initial pose, as ``camera`` sees them."""
    p_WP = X_WO.multiply(scenario.p_OP.T).T
    return camera.project(geometry.points_in_camera(initial_pose_vector(scenario, X_WO), p_WP))


def desired_features(scenario: Scenario, camera) -> np.ndarray:
    """The features at the goal, as ``camera`` sees them (taught: the true camera at the goal)."""
    p_CP = scenario.X_CO_desired.multiply(scenario.p_OP.T).T
    return camera.project(p_CP)


def initial_pose_vectors(scenario: Scenario, X_errs, X_WO: RigidTransform | None = None):
    """The camera's initial X_WC (B, 7) for each initial error (RigidTransforms, or (B, 4, 4)
    homogeneous matrices), as ``initial_pose_vector`` of ``scenario.with_initial_error``."""
    X_WO = scenario.X_WO if X_WO is None else X_WO
    X_WOd = X_WO @ scenario.X_CO_desired.inverse()  # X_WC at the goal
    transforms = [X if isinstance(X, RigidTransform) else RigidTransform(X) for X in X_errs]
    return np.array([geometry.pose_vector(X_WOd @ X) for X in transforms]).reshape(-1, 7)


def scara_goal_reachable(scenario: Scenario, X_WO: RigidTransform) -> bool:
    """Whether the arm can hold its head at the goal (looking straight down, within its ranges)."""
    X_WC = X_WO @ scenario.X_CO_desired.inverse()
    return any(
        scara.head_inverse_kinematics(X_WC, elbow, scenario.head_mounting_error) is not None
        for elbow in (1, -1)
    )


def batches(scenario: Scenario) -> bool:
    """Whether the scenario's loop runs B samples at once: every geometric loop on the free camera
    or the kinematic SCARA (not the dynamic SCARA's 1 ms MultibodyPlant, nor Drake's rendered
    cameras, which render one head)."""
    return (
        scenario.robot_kind is not Robot.SCARA_DYNAMIC and scenario.vision_kind is Vision.GEOMETRIC
    )


@dataclasses.dataclass
class _Batch:
    """What the blocks of a loop of B samples share."""

    size: int
    x_WC_initial: np.ndarray  # (B, 7)
    seeds: np.ndarray | None
    stop_converged: bool

    @property
    def stoppable(self) -> bool:
        """Whether the plants take the supervisor's status, to freeze stopped samples (a single
        run stops by ending the simulation)."""
        return self.size > 1 or self.stop_converged


def build_loop(
    scenario: Scenario,
    *,
    loggers: bool = True,
    X_WO: RigidTransform | None = None,
    X_errs: Sequence | None = None,
    seeds=None,
    stop_converged: bool = False,
    histories: bool | None = None,
) -> LoopSystems:
    """The closed loop of ``scenario`` as a named Diagram (see the module's block diagram), for
    one run or for B samples at once.

    Args:
        scenario: a validated scenario.
        loggers: add ``VectorLogSink``s, sampled every control period: the supervisor's
            ``status`` and, with ``histories``, the exported X_WC, features, camera_twist (and a
            SCARA's joint positions), else each sample's ``error_norms`` (and a SCARA's
            ``limit_flags``).
        X_WO: the object's pose in the world (default: the scenario's ``target.X_WO``).
        X_errs: B initial errors (RigidTransforms or (B, 4, 4) matrices), each replacing the
            scenario's ``initial_error``; None: the scenario's own (B = 1). A batch runs geometric
            vision on the free camera or the kinematic SCARA.
        seeds: each sample's measurement seed (B; default: the scenario's for all).
        stop_converged: freeze a sample at the first sample its error is at the tolerance (a
            batch's outcome is the same: ``outcome.classify`` ends a converged run there).
        histories: log the poses, features and twists (default: for a single run only).
    """
    X_WO = scenario.X_WO if X_WO is None else X_WO
    initial_errors = None
    if X_errs is None:
        x_WC_initial = initial_pose_vector(scenario, X_WO)[None]
    else:
        initial_errors = np.array([_matrix(X) for X in X_errs]).reshape(-1, 4, 4)
        x_WC_initial = initial_pose_vectors(scenario, X_errs, X_WO)
        if not len(x_WC_initial):
            raise ValueError("a batch needs at least one initial error")
    B = len(x_WC_initial)
    if B > 1 and not batches(scenario):
        raise NotImplementedError(
            "a batch runs geometric vision on the free camera or the kinematic SCARA (the dynamic "
            "SCARA's 1 ms plant and the rendered cameras run one sample at a time)"
        )
    if seeds is not None:
        seeds = np.asarray(seeds, dtype=np.int64).reshape(B)
    elif scenario.measurement.is_active:
        seeds = np.full(B, scenario.measurement.seed, dtype=np.int64)
    batch = _Batch(B, x_WC_initial, seeds, bool(stop_converged))
    histories = B == 1 if histories is None else bool(histories)
    builder = DiagramBuilder()
    camera = _add_camera(builder, scenario, X_WO, batch)
    s_desired = desired_features(scenario, camera)
    p_WP = X_WO.multiply(scenario.p_OP.T).T
    s_initial = camera.project(geometry.points_in_camera_batch(x_WC_initial, p_WP))
    e_initial = np.linalg.norm(s_initial - s_desired, axis=1)
    extractor = _add_feature_extraction(builder, scenario, camera, X_WO, batch)
    controller = _add_controller(builder, scenario, camera, extractor, s_desired, e_initial, batch)
    robot = ROBOT_BLOCKS[scenario.robot_kind](builder, scenario, controller, X_WO, batch)
    builder.Connect(robot.X_WC, camera.GetInputPort("X_WC"))
    if extractor.head_pose is not None:
        builder.Connect(robot.X_WC, extractor.head_pose.GetInputPort("X_WC"))
    floor = error_floor(scenario)
    thresholds = np.array(
        [convergence_threshold(e0, scenario.convergence_tolerance, floor) for e0 in e_initial]
    )
    # The supervisor watches the errors where it stops converged samples or their errors are
    # logged by it (a batch without histories); a single run logs its features.
    watch = batch.stop_converged or (loggers and not histories)
    supervisor = _add_supervisor(
        builder,
        scenario,
        [controller, robot.controller],
        extractor if watch else None,
        s_desired,
        thresholds,
        batch,
    )
    for stopped in robot.stopped_by_supervisor:
        builder.Connect(supervisor.GetOutputPort("status"), stopped)
    exported = {
        **robot.exported,
        "X_WC": robot.X_WC,
        "features": extractor.system.GetOutputPort("features"),
        "camera_twist": controller.GetOutputPort("camera_twist"),
        "status": controller.GetOutputPort("status"),
    }
    for name, port in exported.items():
        builder.ExportOutput(port, name)
    sinks = {}
    if loggers:
        # A single run ends at its stop (the supervisor's status at the end says why); a batch
        # logs where each sample stopped.
        logged = {} if B == 1 else {"status": supervisor.GetOutputPort("status")}
        if histories:
            logged.update({name: port for name, port in exported.items() if name != "status"})
        else:
            logged["error_norms"] = supervisor.GetOutputPort("error_norms")
            if robot.controller is not None:
                logged["limit_flags"] = robot.controller.GetOutputPort("limit_flags")
        sinks = _add_loggers(builder, logged, scenario.controller.period)
    diagram = builder.Build()
    batch_name = "" if B == 1 else "batch_"
    diagram.set_name(f"ibvs_{batch_name}{scenario.jacobian_kind.value}_{scenario.robot_kind.value}")
    return LoopSystems(
        scenario=scenario,
        diagram=diagram,
        plant=robot.plant,
        camera=camera,
        feature_extraction=extractor.system,
        controller=controller,
        desired_features=s_desired,
        X_WO=X_WO,
        loggers=sinks,
        supervisor=supervisor,
        robot_controller=robot.controller,
        head_kinematics=robot.head_kinematics,
        q_initial=robot.q_initial,
        x_WC_initial=x_WC_initial,
        initial_error_norms=e_initial,
        thresholds=thresholds,
        stop_converged=batch.stop_converged,
        seeds=seeds,
        initial_errors=initial_errors,
    )


def _matrix(X) -> np.ndarray:
    """An initial error as a 4 x 4 homogeneous matrix (from a RigidTransform or a matrix)."""
    return X.GetAsMatrix4() if isinstance(X, RigidTransform) else np.asarray(X, dtype=float)


# ---- one helper per block -------------------------------------------------------------------------


def _add_camera(builder, scenario: Scenario, X_WO, batch: _Batch):
    """The geometric camera, with the true calibration (the law assumes the scenario's)."""
    view = ViewRule.of(scenario)
    p_WP = X_WO.multiply(scenario.p_OP.T).T
    return builder.AddNamedSystem(
        "stereo_camera" if view.is_stereo else "mono_camera",
        GeometricCamera_[float](
            p_WP, view.focal_length, view.baseline, view.sensor, view.min_depth, batch.size
        ),
    )


@dataclasses.dataclass
class _Extraction:
    system: object  # its outputs: features, feature_status
    head_pose: object = None  # the rendered head's pose input (rendered vision only)


def _add_feature_extraction(builder, scenario: Scenario, camera, X_WO, batch) -> _Extraction:
    """Features from the camera's image points (geometric), or from rendered images."""
    if scenario.vision_kind is Vision.GEOMETRIC:
        extractor = builder.AddNamedSystem(
            "feature_extraction",
            GeometricFeatureExtractor_[float](
                len(scenario.p_OP),
                camera.is_stereo,
                measurement_model(scenario),
                batch.size,
                batch.seeds,
            ),
        )
        builder.Connect(
            camera.GetOutputPort("image_points"), extractor.GetInputPort("image_points")
        )
        builder.Connect(
            camera.GetOutputPort("image_status"), extractor.GetInputPort("image_status")
        )
        return _Extraction(extractor)
    return _add_rendered_vision(builder, scenario, camera, X_WO)


def _add_rendered_vision(builder, scenario: Scenario, camera, X_WO) -> _Extraction:
    """The rendered head (Drake RgbdSensors on the target's model) and the image extractor.

    The extractor's correspondence at the first sample is the nominal projection of the initial
    pose (the paper: "the stereo correspondence of the feature point was provided in the first
    sampling").
    """
    sensor = scenario.image_sensor
    stereo = camera.is_stereo
    head = add_rendered_head(
        builder,
        sensor,
        scenario.camera.focal_length,
        scenario.camera.baseline if stereo else None,
        scenario.p_OP,
        scenario.target.disc_radius,
        X_WO,
    )
    s_initial = initial_features(scenario, camera, X_WO)
    ext = scenario.extraction
    extractor = builder.AddNamedSystem(
        "feature_extraction",
        FeatureExtractor(
            sensor,
            len(scenario.p_OP),
            stereo,
            sensor.pixels_of_features(s_initial, stereo),
            scenario.controller.period,
            ExtractionParameters(
                ext.threshold, ext.min_blob_area, ext.search_radius, ext.epipolar_tolerance
            ),
        ),
    )
    for rgbd, port in zip(head.sensors, extractor.image_ports, strict=True):
        builder.Connect(rgbd.color_image_output_port(), port)
    return _Extraction(extractor, head.head_pose)


def controller_parameters(scenario: Scenario, max_error_norm: float = np.inf) -> IbvsParameters:
    """The IBVS law's parameters for a scenario (shared by the single and the batched loops)."""
    kind = scenario.jacobian_kind
    ctl = scenario.controller
    consistent_arm = scenario.is_scara and scenario.arm_law is ArmLaw.CONSISTENT
    return IbvsParameters(
        kind=kind,
        num_points=len(scenario.p_OP),
        period=ctl.period,
        gain=ctl.gain,
        focal_length=scenario.assumed_focal_length,
        baseline=scenario.assumed_baseline if kind.is_stereo else None,
        desired_depths=None
        if kind.is_stereo
        else scenario.X_CO_desired.multiply(scenario.p_OP.T).T[:, 2],
        rank_tolerance=ctl.rank_tolerance,
        max_error_norm=float(max_error_norm),
        twist_selection=SCARA_TWIST_SELECTION if consistent_arm else None,
        hold_on_dropped_frames=scenario.measurement.dropout_probability > 0.0,
        adaptive_gain=None
        if ctl.adaptive_gain is None
        else AdaptiveGain(
            ctl.adaptive_gain.at_zero,
            ctl.adaptive_gain.at_infinity,
            ctl.adaptive_gain.slope_at_zero,
            ctl.adaptive_gain.argument,
        ),
    )


def _add_controller(builder, scenario: Scenario, camera, extractor, s_desired, e_initial, batch):
    """The IBVS law, its desired features (a source) and, for the oracles, the true depths; for
    ``mono_estimated``, the pose estimator's depths, its status as the law's feature status."""
    kind = scenario.jacobian_kind
    max_error_norms = divergence_threshold(scenario, e_initial)
    parameters = controller_parameters(scenario, max_error_norm=max_error_norms[0])
    controller = builder.AddNamedSystem(
        "ibvs_controller", IbvsController_[float](parameters, batch.size, max_error_norms)
    )
    source = builder.AddNamedSystem("desired_features", DesiredFeatures_[float](s_desired))
    features = extractor.system
    feature_status = features.GetOutputPort("feature_status")
    depths = camera.GetOutputPort("point_depths") if kind.reads_true_depths else None
    if kind.estimates_depths:
        estimator = builder.AddNamedSystem(
            "pose_estimator",
            PoseEstimator(
                scenario.p_OP,
                scenario.assumed_focal_length,
                scenario.X_CO_desired,
                scenario.controller.period,
                EstimatorParameters(min_depth=scenario.camera.min_depth),
                batch_size=batch.size,
            ),
        )
        builder.Connect(features.GetOutputPort("features"), estimator.GetInputPort("features"))
        builder.Connect(feature_status, estimator.GetInputPort("feature_status"))
        feature_status = estimator.GetOutputPort("status")
        depths = estimator.GetOutputPort("point_depths")
    builder.Connect(features.GetOutputPort("features"), controller.GetInputPort("features"))
    builder.Connect(feature_status, controller.GetInputPort("feature_status"))
    builder.Connect(source.get_output_port(), controller.GetInputPort("desired_features"))
    if parameters.hold_on_dropped_frames:
        builder.Connect(
            features.GetOutputPort("frame_dropped"), controller.GetInputPort("frame_dropped")
        )
    if depths is not None:
        builder.Connect(depths, controller.GetInputPort("point_depths"))
    return controller


def _add_supervisor(builder, scenario: Scenario, systems, extractor, s_desired, thresholds, batch):
    """Combines the statuses (the IBVS law's, the arm's), watches each sample's error, and stops
    the simulation when every sample has stopped."""
    statuses = [system.GetOutputPort("status") for system in systems if system is not None]
    supervisor = builder.AddNamedSystem(
        "supervisor",
        LoopSupervisor_[float](
            scenario.controller.period,
            len(statuses),
            batch.size,
            None if extractor is None else s_desired,
            thresholds,
            batch.stop_converged,
        ),
    )
    for i, port in enumerate(statuses):
        builder.Connect(port, supervisor.get_input_port(i))
    if extractor is not None:
        builder.Connect(
            extractor.system.GetOutputPort("features"), supervisor.GetInputPort("features")
        )
    return supervisor


def _add_loggers(builder, ports: dict, period: float) -> dict:
    """One ``VectorLogSink`` per port, sampled at the control samples."""
    sinks = {}
    for name, port in ports.items():
        sinks[name] = LogVectorOutput(port, builder, publish_period=period)
        sinks[name].set_name(f"{name}_logger")
    return sinks
