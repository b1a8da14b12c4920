"""The closed loop as one Drake Diagram, built from a scenario, and ``simulate``.

Loop (free camera)::

    desired_features (constant) ──────────────┐
                                              v
    ┌────────────┐ X_WC ┌──────────┐ features ┌────────────┐ camera_twist ┌────────────┐
    │ FreeCamera │─────>│  Camera  │─────────>│ Controller │─────────────>│ FreeCamera │
    └────────────┘      └──────────┘ status…  └────────────┘              └────────────┘

Exported outputs: ``X_WC``, ``features``, ``camera_twist``, ``status``. Everything in the loop is
scalar-convertible in the geometric loops (``vision: geometric``), so ``diagram.ToAutoDiffXd()``
and ``Linearize`` work on them; the rendered loops (Drake's cameras, the image feature extractor)
are simulated only.

Timing: the plant and (with latency) the controller update every period T at t_k = k T; the
twist computed from the image at t_k acts over [t_k, t_k+1). Loggers record one row per t_k.
"""

import dataclasses
import time

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    DiscreteTimeIntegrator,
    Gain,
    LogVectorOutput,
    MatrixGain,
    Saturation,
)

from drake_ibvs import features, geometry, rendering, scara
from drake_ibvs.camera import MonoCamera, StereoCamera
from drake_ibvs.controller import DesiredFeatures_, IbvsController_
from drake_ibvs.plant import FreeCamera_
from drake_ibvs.robot_controller import SCARA_TWIST_SELECTION, ArmLaw, RobotController_
from drake_ibvs.scenarios import Scenario
from drake_ibvs.status import Status
from drake_ibvs.supervisor import LoopSupervisor_


@dataclasses.dataclass
class LoopSystems:
    """A built closed loop and handles to its parts."""

    scenario: Scenario
    diagram: Diagram
    plant: object  # FreeCamera, the SCARA's joint integrator, or its MultibodyPlant
    camera: object
    controller: object
    desired_features: np.ndarray
    X_WO: RigidTransform
    loggers: dict  # name -> VectorLogSink, empty without loggers
    supervisor: object = None
    robot_controller: object = None  # SCARA only
    head_kinematics: object = None  # SCARA only
    q_initial: np.ndarray | None = None  # SCARA only

    def logs(self, root_context) -> dict:
        """name -> VectorLog of each logger in this context."""
        return {name: sink.FindLog(root_context) for name, sink in self.loggers.items()}

    def initialize(self, root_context) -> None:
        """Sets the initial state: the camera's pose, or the SCARA's joints (at rest)."""
        if self.q_initial is None:
            return  # the free camera's default state is its initial pose
        plant_context = self.plant.GetMyContextFromRoot(root_context)
        if self.scenario.robot == "scara_kinematic":
            plant_context.get_mutable_discrete_state(0).SetFromVector(self.q_initial)
        else:
            self.plant.SetPositionsAndVelocities(
                plant_context, np.concatenate([self.q_initial, np.zeros(4)])
            )


def initial_pose_vector(scenario: Scenario, X_WO: RigidTransform) -> np.ndarray:
    """The camera's initial X_WC as a 7-vector."""
    return geometry.pose_vector(X_WO @ scenario.X_OC_initial)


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
    """The closed loop of ``scenario`` as a named Diagram.

    Args:
        scenario: a validated scenario.
        loggers: add ``VectorLogSink``s (X_WC, features, camera_twist, and the joint positions of
            a SCARA), sampled every control period.
        X_WO: the object's pose in the world (default: the scenario's ``target.X_WO``).
    """
    X_WO = scenario.X_WO if X_WO is None else X_WO
    kind = scenario.jacobian_kind
    cam = scenario.camera
    ctl = scenario.controller
    p_WP = X_WO.multiply(scenario.p_OP.T).T

    builder = DiagramBuilder()
    # The camera sees with the true calibration; the law assumes the scenario's calibration.
    camera = builder.AddNamedSystem(
        "stereo_camera" if kind.is_stereo else "mono_camera",
        StereoCamera(p_WP, cam.focal_length, cam.baseline, scenario.image_sensor, cam.min_depth)
        if kind.is_stereo
        else MonoCamera(p_WP, cam.focal_length, scenario.image_sensor, cam.min_depth),
    )
    s_desired = desired_features(scenario, camera)
    p_CP_desired = scenario.X_CO_desired.multiply(scenario.p_OP.T).T
    s_initial = camera.project(geometry.points_in_camera(initial_pose_vector(scenario, X_WO), p_WP))
    initial_error_norm = float(np.linalg.norm(s_initial - s_desired))
    consistent_arm = scenario.is_scara and scenario.scara.law == ArmLaw.CONSISTENT.value
    controller = builder.AddNamedSystem(
        "ibvs_controller",
        IbvsController_[float](
            kind,
            ctl.gain,
            ctl.period,
            scenario.assumed_focal_length,
            scenario.assumed_baseline if kind.is_stereo else None,
            len(p_WP),
            None if kind.is_stereo else p_CP_desired[:, 2],
            ctl.latency_periods,
            ctl.rank_tolerance,
            scenario.divergence_ratio * initial_error_norm,
            SCARA_TWIST_SELECTION if consistent_arm else None,
        ),
    )
    source = builder.AddNamedSystem("desired_features", DesiredFeatures_[float](s_desired))
    rendered = None
    feature_source = camera
    if scenario.vision == "rendered":
        rendered, feature_source = _add_rendered_vision(builder, scenario, camera, s_initial, X_WO)
    builder.Connect(feature_source.GetOutputPort("features"), controller.GetInputPort("features"))
    builder.Connect(
        feature_source.GetOutputPort("feature_status"), controller.GetInputPort("feature_status")
    )
    builder.Connect(source.get_output_port(), controller.GetInputPort("desired_features"))
    if kind.needs_depths:
        builder.Connect(
            camera.GetOutputPort("point_depths"), controller.GetInputPort("point_depths")
        )

    robot_controller = head = q_initial = None
    exported = {}
    if not scenario.is_scara:
        plant = builder.AddNamedSystem(
            "free_camera", FreeCamera_[float](ctl.period, initial_pose_vector(scenario, X_WO))
        )
        builder.Connect(
            controller.GetOutputPort("camera_twist"), plant.GetInputPort("camera_twist")
        )
        X_WC_port = plant.GetOutputPort("X_WC")
    else:
        q_initial = scara_initial_joints(scenario, X_WO)
        head = builder.AddNamedSystem(
            "head_kinematics", scara.HeadKinematics_[float](scenario.head_mounting_error)
        )
        dynamic = scenario.robot == "scara_dynamic"
        robot_controller = builder.AddNamedSystem(
            "robot_controller",
            RobotController_[float](scenario.scara.law, ctl.period, hold=dynamic),
        )
        if dynamic:
            plant, q_port = _add_dynamic_scara(builder, scenario, robot_controller)
        else:
            # The ideal velocity servo: q[k+1] = q[k] + T qdot_cmd[k].
            plant = builder.AddNamedSystem(
                "joint_integrator", DiscreteTimeIntegrator(4, ctl.period)
            )
            builder.Connect(
                robot_controller.GetOutputPort("joint_velocity_command"), plant.get_input_port()
            )
            q_port = plant.get_output_port()
        builder.Connect(q_port, head.GetInputPort("joint_positions"))
        builder.Connect(q_port, robot_controller.GetInputPort("joint_positions"))
        builder.Connect(
            controller.GetOutputPort("camera_twist"), robot_controller.GetInputPort("camera_twist")
        )
        X_WC_port = head.GetOutputPort("X_WC")
        exported["joint_positions"] = q_port
    builder.Connect(X_WC_port, camera.GetInputPort("X_WC"))
    if rendered is not None:
        builder.Connect(X_WC_port, rendered.head_pose.GetInputPort("X_WC"))
    statuses = [controller.GetOutputPort("status")]
    if robot_controller is not None:
        statuses.append(robot_controller.GetOutputPort("status"))
    supervisor = builder.AddNamedSystem(
        "supervisor", LoopSupervisor_[float](ctl.period, len(statuses))
    )
    for i, port in enumerate(statuses):
        builder.Connect(port, supervisor.get_input_port(i))

    exported.update(
        {
            "X_WC": X_WC_port,
            "features": feature_source.GetOutputPort("features"),
            "camera_twist": controller.GetOutputPort("camera_twist"),
            "status": controller.GetOutputPort("status"),
        }
    )
    for name, port in exported.items():
        builder.ExportOutput(port, name)
    sinks = {}
    if loggers:
        # The status is read by the monitor (see simulate): logging it would cost a Python call
        # per step.
        for name, port in exported.items():
            if name == "status":
                continue
            sinks[name] = LogVectorOutput(port, builder, publish_period=ctl.period)
            sinks[name].set_name(f"{name}_logger")
    diagram = builder.Build()
    diagram.set_name(f"ibvs_{kind.value}_{scenario.robot}")
    return LoopSystems(
        scenario, diagram, plant, camera, controller, s_desired, X_WO, sinks,
        supervisor, robot_controller, head, q_initial,
    )  # fmt: skip


def _add_rendered_vision(builder, scenario: Scenario, camera, s_initial, X_WO):
    """The rendered head (Drake RgbdSensors on the target's model) and the feature extractor.

    The extractor's correspondence at the first sample is the nominal projection of the initial
    pose (the paper: "the stereo correspondence of the feature point was provided in the first
    sampling"). The geometric camera stays in the loop for the true depths of the monocular
    oracles only.

    Returns:
        (RenderedHead, FeatureExtractor).
    """
    sensor = scenario.image_sensor
    stereo = camera.is_stereo
    head = rendering.add_rendered_head(
        builder,
        sensor,
        scenario.camera.focal_length,
        scenario.camera.baseline if stereo else None,
        scenario.p_OP,
        scenario.target.disc_radius,
        X_WO,
    )
    ext = scenario.extraction
    extractor = builder.AddNamedSystem(
        "feature_extractor",
        features.FeatureExtractor(
            sensor,
            len(scenario.p_OP),
            stereo,
            features.pixels_of_features(s_initial, sensor, stereo),
            scenario.controller.period,
            features.ExtractionParameters(
                ext.threshold, ext.min_blob_area, ext.search_radius, ext.epipolar_tolerance
            ),
        ),
    )
    for rgbd, port in zip(head.sensors, extractor._images, strict=True):
        builder.Connect(rgbd.color_image_output_port(), port)
    return head, extractor


def _add_dynamic_scara(builder, scenario: Scenario, robot_controller):
    """The SCARA's MultibodyPlant (fine time step) with its joint velocity servo (paper Fig. 3).

    Servo: computed-torque velocity control, ``tau = ID(q, v, a_des)`` with
    ``a_des = Kv (qdot_cmd - v)``, saturated at the URDF's effort limits: a first-order velocity
    loop of time constant 1 / Kv where the torques are not saturated. All C++ systems: nothing in
    Python runs at the plant's rate.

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
    builder.Connect(
        robot_controller.GetOutputPort("joint_velocity_command"), kv_command.get_input_port()
    )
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
