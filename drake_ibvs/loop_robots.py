"""The robot block of the closed loop (``loop.build_loop``): the free camera, or the SCARA (its
``RobotController``, a joint servo and plant, its ``HeadKinematics``) with the ideal velocity servo
(``scara_kinematic``) or the 1 ms ``MultibodyPlant`` with its computed-torque velocity servo
(``scara_dynamic``). ``ROBOT_BLOCKS`` gives the helper that adds each robot; each returns the
plant, the port of X_WC and the inputs the supervisor's status stops. The timing (the latency, the held
command) is described in ``loop``.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.primitives import Adder, Gain, MatrixGain, Saturation, ZeroOrderHold

from drake_ibvs import geometry
from drake_ibvs.conventions import Robot
from drake_ibvs.scenarios import Scenario
from drake_ibvs.systems import scara
from drake_ibvs.systems.free_camera import FreeCamera_
from drake_ibvs.systems.robot_controller import RobotController_


def scara_initial_joints(scenario: Scenario, X_WO: RigidTransform, x_WC=None) -> np.ndarray:
    """The SCARA's joint positions at the initial head pose (inverse kinematics): (4,), or
    (B, 4) at the poses x_WC (B, 7).

    Raises:
        ValueError: the arm cannot reach a sample's initial head pose (``validate`` catches a
            scenario's own).
    """
    if x_WC is None:
        poses = [X_WO @ scenario.X_OC_initial]
    else:
        poses = [geometry.transform_from_pose_vector(x) for x in x_WC]
    q = []
    for b, X_WC in enumerate(poses):
        q_b = scara.head_inverse_kinematics(
            X_WC, scenario.scara.elbow, scenario.head_mounting_error
        )
        if q_b is None:
            raise ValueError(f"the SCARA cannot reach the initial head pose of sample {b}")
        q.append(q_b)
    return q[0] if x_WC is None else np.array(q)


@dataclasses.dataclass
class _Robot:
    plant: object
    X_WC: object  # the output port of the camera's pose
    controller: object = None  # the SCARA's RobotController
    head_kinematics: object = None
    q_initial: np.ndarray | None = None
    exported: dict = dataclasses.field(default_factory=dict)
    # Input ports that take the supervisor's status (a stopped sample's plant keeps its state).
    stopped_by_supervisor: list = dataclasses.field(default_factory=list)


def _add_free_camera(builder, scenario: Scenario, controller, X_WO, batch) -> _Robot:
    """The free-flying camera of the paper's simulation: the twists integrated on SE(3), each
    from the latency after the image it was computed from."""
    plant = builder.AddNamedSystem(
        "free_camera",
        FreeCamera_[float](
            scenario.controller.period, batch.x_WC_initial, scenario.latency, batch.stoppable
        ),
    )
    builder.Connect(controller.GetOutputPort("camera_twist"), plant.GetInputPort("camera_twist"))
    stopped = [plant.GetInputPort("status")] if batch.stoppable else []
    return _Robot(plant, plant.GetOutputPort("X_WC"), stopped_by_supervisor=stopped)


def _add_scara(builder, scenario: Scenario, controller, X_WO, batch, add_servo) -> _Robot:
    """The SCARA: robot controller, joint servo and plant (``add_servo``), head kinematics."""
    period = scenario.controller.period
    hold = scenario.robot_kind is Robot.SCARA_DYNAMIC  # the servo runs faster: hold the command
    robot_controller = builder.AddNamedSystem(
        "robot_controller",
        RobotController_[float](scenario.arm_law, period, hold=hold, batch_size=batch.size),
    )
    head = builder.AddNamedSystem(
        "head_kinematics",
        scara.HeadKinematics_[float](scenario.head_mounting_error, batch.size),
    )
    q_initial = scara_initial_joints(scenario, X_WO, batch.x_WC_initial)
    plant, q_port, stopped = add_servo(builder, scenario, robot_controller, q_initial, batch)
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
        q_initial[0] if batch.size == 1 else q_initial,
        {"joint_positions": q_port},
        stopped,
    )


def _add_ideal_servo(builder, scenario: Scenario, robot_controller, q_initial, batch):
    """The ideal velocity servo: q[k+1] = q[k] + T qdot_cmd[k], or with a latency tau,
    q[k+1] = q[k] + tau qdot_cmd[k-1] + (T - tau) qdot_cmd[k]. Returns (plant, q port, the
    inputs the supervisor stops)."""
    integrator = builder.AddNamedSystem(
        "joint_integrator",
        scara.JointIntegrator_[float](
            scenario.controller.period, scenario.latency, q_initial, batch.stoppable
        ),
    )
    builder.Connect(
        robot_controller.GetOutputPort("joint_velocity_command"),
        integrator.GetInputPort("joint_velocity_command"),
    )
    stopped = [integrator.GetInputPort("status")] if batch.stoppable else []
    return integrator, integrator.GetOutputPort("joint_positions"), stopped


def _add_dynamic_servo(builder, scenario: Scenario, robot_controller, q_initial, batch):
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
        (plant, the output port of its joint positions, no stopped inputs: one sample, which the
        supervisor stops by ending the simulation).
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
    return plant, q_of_state.get_output_port(), []


ROBOT_BLOCKS = {
    Robot.FREE_CAMERA: _add_free_camera,
    Robot.SCARA_KINEMATIC: lambda b, s, c, X, n: _add_scara(b, s, c, X, n, _add_ideal_servo),
    Robot.SCARA_DYNAMIC: lambda b, s, c, X, n: _add_scara(b, s, c, X, n, _add_dynamic_servo),
}
