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
  latency) or the
  1 ms ``MultibodyPlant`` with its computed-torque velocity servo (``scara_dynamic``), and
  ``HeadKinematics`` (q to X_WC).
- a ``LoopSupervisor`` stops the simulation at the first control sample with a failure status.

Exported outputs: ``X_WC``, ``features``, ``camera_twist``, ``status`` (and ``joint_positions`` for
a SCARA). Everything in a geometric loop (``vision: geometric``) is scalar-convertible, so
``diagram.ToAutoDiffXd()`` and ``Linearize`` work on it, except ``mono_estimated``'s pose estimator
(scipy's solver); the rendered loops are simulated only.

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

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    DiscreteTimeIntegrator,
    Gain,
    LogVectorOutput,
    MatrixGain,
    Saturation,
    ZeroOrderHold,
)

from drake_ibvs import geometry
from drake_ibvs.conventions import ArmLaw, Robot, Vision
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
    MeasurementModel,
)
from drake_ibvs.systems.free_camera import FreeCamera_
from drake_ibvs.systems.pose_estimator import EstimatorParameters, PoseEstimator
from drake_ibvs.systems.rendered_head import add_rendered_head
from drake_ibvs.systems.robot_controller import SCARA_TWIST_SELECTION, RobotController_
from drake_ibvs.systems.supervisor import LoopSupervisor_


@dataclasses.dataclass
class LoopSystems:
    """A built closed loop and handles to its parts."""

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
    q_initial: np.ndarray | None = None  # SCARA only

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
        """Sets the initial state: the camera's pose, or the SCARA's joints (at rest)."""
        if self.q_initial is not None:
            self.set_joint_positions(root_context, self.q_initial)
        # The free camera's default state is its initial pose.

    def set_joint_positions(self, root_context, q) -> None:
        """Puts the SCARA at joint positions q, at rest."""
        plant_context = self.plant.GetMyContextFromRoot(root_context)
        if self.robot is Robot.SCARA_KINEMATIC:
            plant_context.get_mutable_discrete_state(0).SetFromVector(q)
        else:
            self.plant.SetPositionsAndVelocities(plant_context, np.concatenate([q, np.zeros(4)]))

    def set_camera_pose(self, root_context, X_WC: RigidTransform) -> None:
        """Puts the camera at X_WC: the free camera's state, or the SCARA's joints by inverse
        kinematics (the scenario's elbow sign; the arm at rest).

        Raises:
            ValueError: the SCARA cannot hold its head there.
        """
        if self.robot is Robot.FREE_CAMERA:
            plant_context = self.plant.GetMyContextFromRoot(root_context)
            plant_context.get_mutable_discrete_state(0).SetFromVector(geometry.pose_vector(X_WC))
            return
        X_WHn = X_WC @ self.scenario.head_mounting_error.inverse()
        q = scara.inverse_kinematics(
            X_WHn, self.scenario.scara.elbow, scara.joint_limits(), scara.TILT_TOLERANCE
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


# An image error norm this small is round-off (m on the image plane; 1e-7 pixel at 10 um).
ROUND_OFF_FLOOR = 1e-12
# Rendered features sit within a tenth of a pixel of the pinhole projection (measured, pinned by
# tests/systems/test_vision.py): the floor of their error, per image coordinate.
RENDERED_FLOOR_PIXELS = 0.1


# With a measurement model, the error is judged against this multiple of the noise's expected norm
# sigma sqrt(nf): the measured error of a loop at rest at the goal is about that norm, and exceeds
# three times it with a probability below 1e-8 for nf >= 6 (chi distribution).
NOISE_FLOOR_MULTIPLE = 3.0


def measurement_model(scenario: Scenario) -> MeasurementModel | None:
    """The geometric extractor's measurement model (None when ``measurement`` is all off)."""
    m = scenario.measurement
    if not m.is_active:
        return None
    sensor = scenario.image_sensor
    pixel_noise = m.pixel_noise_std * sensor.pixel_size if m.pixel_noise_std > 0.0 else 0.0
    return MeasurementModel(
        noise_std=float(np.hypot(m.noise_std, pixel_noise)),
        sensor=sensor,
        quantize=m.quantize,
        dropout_probability=m.dropout_probability,
        seed=m.seed,
        period=scenario.controller.period,
    )


def num_features(scenario: Scenario) -> int:
    return (4 if scenario.jacobian_kind.is_stereo else 2) * len(scenario.p_OP)


def noise_norm(scenario: Scenario) -> float:
    """sigma sqrt(nf): the expected norm of the measurement error of the features (m; 0 without a
    measurement model), sigma the per-coordinate standard deviation of noise and rounding."""
    model = measurement_model(scenario)
    if model is None:
        return 0.0
    return model.coordinate_std() * float(np.sqrt(num_features(scenario)))


def error_floor(scenario: Scenario) -> float:
    """The image error norm (m) below which the loop cannot resolve the error: round-off for
    exact geometric features, ``NOISE_FLOOR_MULTIPLE`` times the noise's expected norm with a
    measurement model, a tenth of a pixel per coordinate for rendered ones. Convergence and
    divergence are judged against at least this (a start at the goal has a zero initial error)."""
    if scenario.vision_kind is Vision.GEOMETRIC:
        return max(ROUND_OFF_FLOOR, NOISE_FLOOR_MULTIPLE * noise_norm(scenario))
    nf = num_features(scenario)
    return RENDERED_FLOOR_PIXELS * scenario.image_sensor.pixel_size * float(np.sqrt(nf))


def initial_features(scenario: Scenario, camera, X_WO: RigidTransform) -> np.ndarray:
    """The features at the initial pose, as ``camera`` sees them."""
    p_WP = X_WO.multiply(scenario.p_OP.T).T
    return camera.project(geometry.points_in_camera(initial_pose_vector(scenario, X_WO), p_WP))


def desired_features(scenario: Scenario, camera) -> np.ndarray:
    """The features at the goal, as ``camera`` sees them (taught: the true camera at the goal)."""
    p_CP = scenario.X_CO_desired.multiply(scenario.p_OP.T).T
    return camera.project(p_CP)


def scara_initial_joints(scenario: Scenario, X_WO: RigidTransform) -> np.ndarray:
    """The SCARA's joint positions at the initial head pose (inverse kinematics)."""
    X_WHn = X_WO @ scenario.X_OC_initial @ scenario.head_mounting_error.inverse()
    q = scara.inverse_kinematics(
        X_WHn, scenario.scara.elbow, scara.joint_limits(), scara.TILT_TOLERANCE
    )
    if q is None:
        raise ValueError("the SCARA cannot reach the initial head pose")  # validate() catches it
    return q


def scara_goal_reachable(scenario: Scenario, X_WO: RigidTransform) -> bool:
    """Whether the arm can hold its head at the goal (looking straight down, within its ranges)."""
    X_WHn = X_WO @ scenario.X_CO_desired.inverse() @ scenario.head_mounting_error.inverse()
    return any(
        scara.inverse_kinematics(X_WHn, elbow, scara.joint_limits(), scara.TILT_TOLERANCE)
        is not None
        for elbow in (1, -1)
    )


def build_loop(
    scenario: Scenario, *, loggers: bool = True, X_WO: RigidTransform | None = None
) -> LoopSystems:
    """The closed loop of ``scenario`` as a named Diagram (see the module's block diagram).

    Args:
        scenario: a validated scenario.
        loggers: add ``VectorLogSink``s (X_WC, features, camera_twist, and the joint positions of
            a SCARA), sampled every control period.
        X_WO: the object's pose in the world (default: the scenario's ``target.X_WO``).
    """
    X_WO = scenario.X_WO if X_WO is None else X_WO
    builder = DiagramBuilder()
    camera = _add_camera(builder, scenario, X_WO)
    s_desired = desired_features(scenario, camera)
    extractor = _add_feature_extraction(builder, scenario, camera, X_WO)
    controller = _add_controller(builder, scenario, camera, extractor, s_desired, X_WO)
    robot = _ROBOTS[scenario.robot_kind](builder, scenario, controller, X_WO)
    builder.Connect(robot.X_WC, camera.GetInputPort("X_WC"))
    if extractor.head_pose is not None:
        builder.Connect(robot.X_WC, extractor.head_pose.GetInputPort("X_WC"))
    supervisor = _add_supervisor(builder, scenario, [controller, robot.controller])
    exported = {
        **robot.exported,
        "X_WC": robot.X_WC,
        "features": extractor.system.GetOutputPort("features"),
        "camera_twist": controller.GetOutputPort("camera_twist"),
        "status": controller.GetOutputPort("status"),
    }
    for name, port in exported.items():
        builder.ExportOutput(port, name)
    sinks = _add_loggers(builder, exported, scenario.controller.period) if loggers else {}
    diagram = builder.Build()
    diagram.set_name(f"ibvs_{scenario.jacobian_kind.value}_{scenario.robot_kind.value}")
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
    )


# ---- one helper per block -------------------------------------------------------------------------


def _add_camera(builder, scenario: Scenario, X_WO):
    """The geometric camera, with the true calibration (the law assumes the scenario's)."""
    cam = scenario.camera
    stereo = scenario.jacobian_kind.is_stereo
    p_WP = X_WO.multiply(scenario.p_OP.T).T
    return builder.AddNamedSystem(
        "stereo_camera" if stereo else "mono_camera",
        GeometricCamera_[float](
            p_WP,
            cam.focal_length,
            cam.baseline if stereo else None,
            scenario.image_sensor,
            cam.min_depth,
        ),
    )


@dataclasses.dataclass
class _Extraction:
    system: object  # its outputs: features, feature_status
    head_pose: object = None  # the rendered head's pose input (rendered vision only)


def _add_feature_extraction(builder, scenario: Scenario, camera, X_WO) -> _Extraction:
    """Features from the camera's image points (geometric), or from rendered images."""
    if scenario.vision_kind is Vision.GEOMETRIC:
        extractor = builder.AddNamedSystem(
            "feature_extraction",
            GeometricFeatureExtractor_[float](
                len(scenario.p_OP), camera.is_stereo, measurement_model(scenario)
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


def divergence_threshold(scenario: Scenario, initial_error_norm):
    """The error norm above which the loop stops as diverged: ``divergence_ratio`` times the
    initial error, or times the error floor for a start at the goal (float or array)."""
    return scenario.divergence_ratio * np.maximum(initial_error_norm, error_floor(scenario))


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
        ),
    )


def _add_controller(builder, scenario: Scenario, camera, extractor, s_desired, X_WO):
    """The IBVS law, its desired features (a source) and, for the oracles, the true depths; for
    ``mono_estimated``, the pose estimator's depths, its status as the law's feature status."""
    kind = scenario.jacobian_kind
    s_initial = initial_features(scenario, camera, X_WO)
    parameters = controller_parameters(
        scenario,
        max_error_norm=divergence_threshold(scenario, np.linalg.norm(s_initial - s_desired)),
    )
    controller = builder.AddNamedSystem("ibvs_controller", IbvsController_[float](parameters))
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


@dataclasses.dataclass
class _Robot:
    plant: object
    X_WC: object  # the output port of the camera's pose
    controller: object = None  # the SCARA's RobotController
    head_kinematics: object = None
    q_initial: np.ndarray | None = None
    exported: dict = dataclasses.field(default_factory=dict)


def _add_free_camera(builder, scenario: Scenario, controller, X_WO) -> _Robot:
    """The free-flying camera of the paper's simulation: the twists integrated on SE(3), each
    from the latency after the image it was computed from."""
    plant = builder.AddNamedSystem(
        "free_camera",
        FreeCamera_[float](
            scenario.controller.period, initial_pose_vector(scenario, X_WO), scenario.latency
        ),
    )
    builder.Connect(controller.GetOutputPort("camera_twist"), plant.GetInputPort("camera_twist"))
    return _Robot(plant, plant.GetOutputPort("X_WC"))


def _add_scara(builder, scenario: Scenario, controller, X_WO, add_servo) -> _Robot:
    """The SCARA: robot controller, joint servo and plant (``add_servo``), head kinematics."""
    period = scenario.controller.period
    hold = scenario.robot_kind is Robot.SCARA_DYNAMIC  # the servo runs faster: hold the command
    robot_controller = builder.AddNamedSystem(
        "robot_controller", RobotController_[float](scenario.arm_law, period, hold=hold)
    )
    head = builder.AddNamedSystem(
        "head_kinematics", scara.HeadKinematics_[float](scenario.head_mounting_error)
    )
    plant, q_port = add_servo(builder, scenario, robot_controller)
    builder.Connect(q_port, head.GetInputPort("joint_positions"))
    builder.Connect(q_port, robot_controller.GetInputPort("joint_positions"))
    builder.Connect(
        controller.GetOutputPort("camera_twist"), robot_controller.GetInputPort("camera_twist")
    )
    return _Robot(
        plant,
        head.GetOutputPort("X_WC"),
        robot_controller,
        head,
        scara_initial_joints(scenario, X_WO),
        {"joint_positions": q_port},
    )


def _add_ideal_servo(builder, scenario: Scenario, robot_controller):
    """The ideal velocity servo: q[k+1] = q[k] + T qdot_cmd[k], or with a latency tau,
    q[k+1] = q[k] + tau qdot_cmd[k-1] + (T - tau) qdot_cmd[k]. Returns (plant, q port)."""
    period, latency = scenario.controller.period, scenario.latency
    integrator = builder.AddNamedSystem(
        "joint_integrator",
        scara.LatentJointIntegrator_[float](period, latency)
        if latency > 0.0
        else DiscreteTimeIntegrator(scara.NUM_JOINTS, period),
    )
    builder.Connect(
        robot_controller.GetOutputPort("joint_velocity_command"), integrator.get_input_port()
    )
    return integrator, integrator.get_output_port()


def _add_dynamic_servo(builder, scenario: Scenario, robot_controller):
    """The SCARA's MultibodyPlant (fine time step) with its joint velocity servo (paper Fig. 3).

    Servo: computed-torque velocity control, ``tau = ID(q, v, a_des)`` with
    ``a_des = Kv (qdot_cmd - v)``, saturated at the URDF's effort limits: a first-order velocity
    loop of time constant 1 / Kv where the torques are not saturated. All C++ systems: nothing in
    Python runs at the plant's rate.

    Latency tau > 0: a ``ZeroOrderHold`` (``servo_command_latency``) passes the command latched at
    t_k on to the servo half a plant step before t_k + tau, so the plant's step at t_k + tau (a
    whole number of plant steps, ``validate``) is the first to use it, whatever the rounding of
    the two event clocks (a hold at exactly t_k + tau would be simultaneous with that step, which
    reads the value from before it).

    Returns:
        (plant, the output port of its joint positions).
    """
    config = scenario.scara
    plant = builder.AddNamedSystem("scara", scara.make_scara_plant(config.plant_time_step))
    n = plant.num_positions()
    kv = config.velocity_gain
    q_of_state = builder.AddNamedSystem(
        "joint_positions", MatrixGain(np.hstack([np.eye(n), np.zeros((n, n))]))
    )
    minus_kv_v = builder.AddNamedSystem(
        "servo_velocity_feedback", MatrixGain(np.hstack([np.zeros((n, n)), -kv * np.eye(n)]))
    )
    kv_command = builder.AddNamedSystem("servo_velocity_gain", Gain(kv, n))
    desired_acceleration = builder.AddNamedSystem("servo_desired_acceleration", Adder(2, n))
    # Keep the plant alive: InverseDynamics holds only a reference (the Diagram owns the plant).
    inverse_dynamics = builder.AddNamedSystem(
        "servo_inverse_dynamics",
        InverseDynamics(plant, InverseDynamics.InverseDynamicsMode.kInverseDynamics),
    )
    effort = plant.GetEffortUpperLimits()
    saturation = builder.AddNamedSystem("servo_torque_limits", Saturation(-effort, effort))
    state = plant.get_state_output_port()
    builder.Connect(state, q_of_state.get_input_port())
    builder.Connect(state, minus_kv_v.get_input_port())
    builder.Connect(state, inverse_dynamics.get_input_port_estimated_state())
    command = robot_controller.GetOutputPort("joint_velocity_command")
    # The latency in whole plant steps, as validated (within 1e-9 of a whole number): a latency
    # that rounds to no step is none (a half-step offset would be negative).
    latency_steps = round(scenario.latency / config.plant_time_step)
    if latency_steps > 0:
        hold = builder.AddNamedSystem(
            "servo_command_latency",
            ZeroOrderHold(
                scenario.controller.period,
                n,
                offset_sec=(latency_steps - 0.5) * config.plant_time_step,
            ),
        )
        builder.Connect(command, hold.get_input_port())
        command = hold.get_output_port()
    builder.Connect(command, kv_command.get_input_port())
    builder.Connect(kv_command.get_output_port(), desired_acceleration.get_input_port(0))
    builder.Connect(minus_kv_v.get_output_port(), desired_acceleration.get_input_port(1))
    builder.Connect(
        desired_acceleration.get_output_port(),
        inverse_dynamics.get_input_port_desired_acceleration(),
    )
    builder.Connect(
        inverse_dynamics.get_output_port_generalized_force(), saturation.get_input_port()
    )
    builder.Connect(saturation.get_output_port(), plant.get_actuation_input_port())
    return plant, q_of_state.get_output_port()


_ROBOTS = {
    Robot.FREE_CAMERA: _add_free_camera,
    Robot.SCARA_KINEMATIC: lambda b, s, c, X: _add_scara(b, s, c, X, _add_ideal_servo),
    Robot.SCARA_DYNAMIC: lambda b, s, c, X: _add_scara(b, s, c, X, _add_dynamic_servo),
}


def _add_supervisor(builder, scenario: Scenario, systems):
    """Stops the simulation at the first control sample where a status is not RUNNING."""
    statuses = [system.GetOutputPort("status") for system in systems if system is not None]
    supervisor = builder.AddNamedSystem(
        "supervisor", LoopSupervisor_[float](scenario.controller.period, len(statuses))
    )
    for i, port in enumerate(statuses):
        builder.Connect(port, supervisor.get_input_port(i))
    return supervisor


def _add_loggers(builder, exported: dict, period: float) -> dict:
    """One ``VectorLogSink`` per exported output, sampled at the control samples. Not the status:
    the supervisor reads it (logging it would cost a Python call per step)."""
    sinks = {}
    for name, port in exported.items():
        if name == "status":
            continue
        sinks[name] = LogVectorOutput(port, builder, publish_period=period)
        sinks[name].set_name(f"{name}_logger")
    return sinks
