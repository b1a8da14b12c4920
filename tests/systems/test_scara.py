"""The SCARA: its URDF, kinematics, robot controller and closed loops."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.paths import SCENARIOS_DIR
from drake_ibvs.scenarios import ScenarioError, parse_scenario
from drake_ibvs.simulation import simulate
from drake_ibvs.stability.linearization import linearize
from drake_ibvs.systems import scara
from drake_ibvs.systems.robot_controller import RobotController_

LIMITS = scara.JointLimits()
joint = st.tuples(
    st.floats(-2.6, 2.6), st.floats(-2.5, 2.5), st.floats(0.0, 0.33), st.floats(-6.2, 6.2)
)


def closed_form_head(q):
    """An independent two-link computation of the head pose (the URDF's figures written out)."""
    q1, q2, q3, q4 = q
    x = 0.325 * math.cos(q1) + 0.225 * math.cos(q1 + q2)
    y = 0.325 * math.sin(q1) + 0.225 * math.sin(q1 + q2)
    z = 0.40 - 0.10 - q3 - 0.07  # shoulder height, quill offset, extension, head below flange
    psi = q1 + q2 + q4
    # Head axes: x along the tool's x (yaw psi), z straight down, y = z cross x.
    R = np.array(
        [[math.cos(psi), math.sin(psi), 0], [math.sin(psi), -math.cos(psi), 0], [0, 0, -1]]
    )
    return R, np.array([x, y, z])


def test_urdf_loads_with_drakes_parser():
    plant = MultibodyPlant(0.0)
    (model,) = Parser(plant).AddModels(str(scara.SCARA_URDF))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base"))
    plant.Finalize()
    assert plant.num_positions() == plant.num_velocities() == plant.num_actuators() == 4
    names = [plant.get_joint(i).name() for i in plant.GetJointIndices(model)]
    assert names[:4] == ["shoulder", "elbow", "quill", "wrist"]
    np.testing.assert_allclose(LIMITS.lower, [-2.6529, -2.5744, 0.0, -6.2832])
    np.testing.assert_allclose(LIMITS.upper, [2.6529, 2.5744, 0.33, 6.2832])
    assert np.all(LIMITS.velocity > 0) and np.all(LIMITS.effort > 0)
    assert plant.CalcTotalMass(plant.CreateDefaultContext()) > 15.0


@settings(max_examples=60, deadline=None)
@given(q=joint)
def test_forward_kinematics_agrees_with_the_closed_form(q):
    plant = scara.make_scara_plant()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    X_WC = plant.CalcRelativeTransform(
        context, plant.world_frame(), plant.GetFrameByName("stereo_head")
    )
    R, p = closed_form_head(q)
    np.testing.assert_allclose(X_WC.translation(), p, atol=1e-12)
    np.testing.assert_allclose(X_WC.rotation().matrix(), R, atol=1e-12)
    np.testing.assert_allclose(scara.head_pose(q).GetAsMatrix4(), X_WC.GetAsMatrix4(), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(q=joint)
def test_inverse_kinematics_inverts_forward_kinematics(q):
    X_WC = scara.head_pose(q)
    elbow = 1 if q[1] >= 0 else -1
    q_ik = scara.inverse_kinematics(X_WC, elbow, LIMITS)
    assert q_ik is not None
    np.testing.assert_allclose(scara.head_pose(q_ik).GetAsMatrix4(), X_WC.GetAsMatrix4(), atol=1e-9)


def test_inverse_kinematics_refuses_tilts_and_out_of_reach():
    X = scara.head_pose([0.2, 1.0, 0.1, 0.0])
    tilted = RigidTransform(X.rotation() @ RotationMatrix.MakeXRotation(0.01), X.translation())
    assert scara.inverse_kinematics(tilted, 1, LIMITS) is None
    assert (
        scara.inverse_kinematics(RigidTransform(X.rotation(), [0.7, 0.0, 0.1]), 1, LIMITS) is None
    )
    assert (
        scara.inverse_kinematics(RigidTransform(X.rotation(), [0.4, 0.0, 0.5]), 1, LIMITS) is None
    )


def numerical_head_twist(q, qdot, h=1e-6):
    """(v, w) of the head in its own frame, by central differences of the closed-form FK."""
    R0, p0 = closed_form_head(q)
    Rp, pp = closed_form_head(np.asarray(q) + h * qdot)
    Rm, pm = closed_form_head(np.asarray(q) - h * qdot)
    v = R0.T @ (pp - pm) / (2 * h)
    W = R0.T @ (Rp - Rm) / (2 * h)  # = [w]x
    return np.concatenate([v, [W[2, 1], W[0, 2], W[1, 0]]])


@pytest.mark.parametrize("law", ["consistent", "naive"])
def test_robot_controller_realises_the_four_arm_components_exactly(law):
    controller = RobotController_[float](law, 0.05)
    q = np.array([0.3, 1.2, 0.15, -0.4])  # elbow well bent: non-singular
    rng = np.random.default_rng(0)
    for _ in range(5):
        V = rng.normal(size=6) * [0.05, 0.05, 0.05, 0.0, 0.0, 0.3]  # what the arm can make
        qdot, scaled, stopped, status = controller.joint_velocities(V, q)
        assert status is Status.RUNNING and not scaled and not stopped
        np.testing.assert_allclose(numerical_head_twist(q, qdot), V, atol=1e-8)


def test_naive_law_gives_the_least_squares_twist():
    controller = RobotController_[float]("naive", 0.05)
    q = np.array([0.3, 1.2, 0.15, -0.4])
    V = np.array([0.02, -0.01, 0.03, 0.2, -0.1, 0.3])  # wx, wy are out of the arm's reach
    qdot, *_ = controller.joint_velocities(V, q)
    realised = numerical_head_twist(q, qdot)
    J = controller.head_jacobian(q)
    # The residual is orthogonal to everything the arm can do, and the unreachable part is lost.
    np.testing.assert_allclose(J.T @ (V - realised), 0.0, atol=1e-8)
    np.testing.assert_allclose(realised[3:5], 0.0, atol=1e-9)
    # The consistent law's IBVS never asks for wx, wy; given them, it ignores them.
    qdot_c, *_ = RobotController_[float]("consistent", 0.05).joint_velocities(V, q)
    np.testing.assert_allclose(
        numerical_head_twist(q, qdot_c)[[0, 1, 2, 5]], V[[0, 1, 2, 5]], atol=1e-8
    )


def test_velocity_limits_scale_the_command_and_keep_its_direction():
    controller = RobotController_[float]("consistent", 0.05)
    q = np.array([0.3, 1.2, 0.15, -0.4])
    V = np.array([3.0, -2.0, 1.5, 0.0, 0.0, 40.0])
    unlimited, *_ = controller.joint_velocities(V / 1000.0, q)
    qdot, scaled, stopped, status = controller.joint_velocities(V, q)
    assert scaled == 1 and stopped == 0 and status is Status.RUNNING
    np.testing.assert_allclose(np.max(np.abs(qdot) / LIMITS.velocity), 1.0)
    np.testing.assert_allclose(
        qdot / np.linalg.norm(qdot), unlimited / np.linalg.norm(unlimited), atol=1e-12
    )


def test_position_limit_stops_the_joint_at_the_limit():
    controller = RobotController_[float]("consistent", 0.05)
    q = np.array([0.3, 1.2, 0.329, -0.4])  # the quill 1 mm from its lower end stop
    V = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])  # down the optical axis: the quill extends
    qdot, scaled, stopped, status = controller.joint_velocities(V, q)
    assert stopped == 1
    assert q[2] + 0.05 * qdot[2] == pytest.approx(LIMITS.upper[2])


def test_stretched_arm_is_an_arm_singularity():
    controller = RobotController_[float]("consistent", 0.05)
    qdot, _, _, status = controller.joint_velocities(
        np.array([0.01, 0, 0, 0, 0, 0]), [0.2, 0.0, 0.1, 0.0]
    )
    assert status is Status.ARM_SINGULARITY
    np.testing.assert_array_equal(qdot, 0.0)


@pytest.mark.parametrize("robot", ["scara_kinematic", "scara_dynamic"])
def test_experiment_converges_with_stereo(experiment, robot):
    result = simulate(dataclasses.replace(experiment, robot=robot))
    assert result.status is Status.CONVERGED
    np.testing.assert_allclose(result.p_OC[-1], [0.0, 0.0, -0.5], atol=1e-8)
    assert result.joint_limit_hits == 0
    # The three discs are the features: 12 stereo coordinates.
    assert result.features.shape[1] == 12


def test_kinematic_scara_linearises_to_four_eigenvalues(experiment):
    for law in ("consistent", "naive"):
        scenario = dataclasses.replace(
            experiment,
            robot="scara_kinematic",
            scara=dataclasses.replace(experiment.scara, law=law),
        )
        # Without latency (with it: tests/stability, the roots of the latency polynomial).
        scenario.controller = dataclasses.replace(scenario.controller, gain=2.0, latency=0.0)
        linear = linearize(scenario)
        assert linear.method == "Linearize" and linear.A.shape == (4, 4)
        np.testing.assert_allclose(np.sort(linear.eigenvalues.real), 1.0 - 2.0 * 0.05, atol=1e-9)


def test_dynamic_and_kinematic_loops_agree(experiment):
    """The servo tracks each 50 ms command within its time constant (1 / Kv = 10 ms)."""
    kinematic = simulate(dataclasses.replace(experiment, robot="scara_kinematic", duration=5.0))
    dynamic = simulate(dataclasses.replace(experiment, robot="scara_dynamic", duration=5.0))
    assert np.max(np.abs(kinematic.p_OC - dynamic.p_OC)) < 5e-3
    ratio = dynamic.error_norms[1:] / dynamic.error_norms[:-1]
    assert np.all(ratio[5:60] < 1.0)  # monotone decrease once under way


def test_goal_needing_a_tilt_is_unreachable_and_ends_at_the_least_squares_optimum(experiment):
    tilted = Transform(
        translation=[0.0, 0.0, 0.5], rotation=Rotation(RollPitchYaw(np.radians([8, 0, 0])))
    )
    # The start untilted (reachable): the initial error undoes the goal's tilt.
    error = Transform(
        translation=[0.02, 0.02, 0.03], rotation=Rotation(RollPitchYaw(np.radians([8, 0, 0])))
    )
    scenario = dataclasses.replace(
        experiment, robot="scara_kinematic", desired=tilted, initial_error=error
    )
    result = simulate(scenario)
    assert result.status is Status.UNREACHABLE
    # It settles where the 4-DoF law's error stops changing: the command goes to zero.
    assert np.linalg.norm(result.twists[-1]) < 1e-9
    assert result.final_error_norm > 1e-5  # and the image error cannot vanish
    assert np.all(np.isfinite(result.features))


def test_joint_limit_is_reported_and_respected(experiment):
    # The goal with the quill 5 mm from its end stop; a high gain (lambda T = 1.6) overshoots it.
    X_WC_goal = experiment.X_WO @ experiment.X_CO_desired.inverse()
    q_goal = scara.inverse_kinematics(X_WC_goal, 1, LIMITS)
    lift = q_goal[2] - (0.33 - 0.005)  # lower the target so that the goal's q3 is 0.325
    X_WO = Transform(
        translation=experiment.X_WO.translation() + [0.0, 0.0, lift],
        rotation=Rotation(RollPitchYaw(experiment.X_WO.rotation())),
    )
    target = dataclasses.replace(experiment.target, X_WO=X_WO)
    error = Transform(translation=[0.0, 0.0, -0.04])
    scenario = dataclasses.replace(
        experiment, robot="scara_kinematic", target=target, initial_error=error, duration=10.0
    )
    # Without latency: the limit guard stops a joint at the limit within one period of the
    # command's own computation; a latency (the previous command acting for tau first) can carry
    # the ideal servo past it (0.356 m at tau = 36 ms and this gain).
    scenario.controller = dataclasses.replace(scenario.controller, gain=32.0, latency=0.0)
    result = simulate(scenario)
    assert result.joint_limit_hits >= 1
    assert result.joint_positions[:, 2].max() <= 0.33 + 1e-12
    assert result.summary()["joint_limit_hits"] == result.joint_limit_hits


def test_calibration_errors_still_converge_to_the_taught_goal(experiment):
    """With features taught at the goal, zero image error means the goal pose, whatever f and d
    the law assumes; a wrong mounting only changes the path."""
    calibration = dataclasses.replace(
        experiment.calibration,
        focal_length=0.016 * 1.15,
        baseline=0.130 * 0.85,
        head_mounting_error=Transform(
            translation=[0.004, -0.003, 0.002], rotation=Rotation(RollPitchYaw(0, 0, 0.05))
        ),
    )
    scenario = dataclasses.replace(experiment, robot="scara_kinematic", calibration=calibration)
    result = simulate(scenario)
    assert result.status is Status.CONVERGED
    np.testing.assert_allclose(result.p_OC[-1], [0.0, 0.0, -0.5], atol=1e-8)
    exact = simulate(dataclasses.replace(experiment, robot="scara_kinematic"))
    assert not np.allclose(result.p_OC[10], exact.p_OC[10], atol=1e-4)  # but another path


def test_unreachable_initial_pose_is_a_scenario_error(experiment):
    text = (SCENARIOS_DIR / "paper-experiment.scenario.yaml").read_text()
    text = text.replace(
        "initial_error: {translation: [0.05, 0.05, 0.05], rotation: !Rpy { deg: [0, 0, 0] }}",
        "initial_error: {translation: [0.05, 0.05, 0.05], rotation: !Rpy { deg: [10, 0, 0] }}",
    )
    with pytest.raises(ScenarioError, match="initial_error"):
        parse_scenario(text)


def test_meshcat_listens_on_localhost_only():
    from pydrake.geometry import Meshcat, MeshcatParams

    meshcat = Meshcat(MeshcatParams(host="localhost"))
    assert meshcat.web_url().startswith("http://localhost:")


def test_geometry_module_pose_vector_round_trip():
    X = RigidTransform(RollPitchYaw(0.1, -0.2, 2.5), [0.3, -0.1, 0.2])
    np.testing.assert_allclose(
        geometry.transform_from_pose_vector(geometry.pose_vector(X)).GetAsMatrix4(),
        X.GetAsMatrix4(),
        rtol=0,
        atol=1e-15,
    )


# ---- the SCARA section of the validation: a row each ---------------------------------------------


# The experiment's 36 ms latency is a whole number of 1 ms plant steps, not of every step below.
NO_LATENCY = {"controller.latency": 0.0}


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({}, None),
        ({"scara.law": "naive"}, None),
        ({"scara.law": "consistent"}, None),
        ({"scara.law": "Naive"}, "scara.law"),
        ({"scara.law": "least_squares"}, "scara.law"),
        ({"scara.elbow": -1}, None),
        ({"scara.elbow": 1}, None),
        ({"scara.elbow": 0}, "scara.elbow"),
        ({"scara.elbow": 2}, "scara.elbow"),
        ({"scara.elbow": -2}, "scara.elbow"),
        # plant_time_step: in range, at most the period, dividing it into whole steps
        (
            {"scara.plant_time_step": 0.05, "scara.velocity_gain": 10.0, **NO_LATENCY},
            None,
        ),  # one plant step per period
        ({"scara.plant_time_step": 0.025, "scara.velocity_gain": 10.0, **NO_LATENCY}, None),
        ({"scara.plant_time_step": 0.0125, "scara.velocity_gain": 10.0, **NO_LATENCY}, None),
        ({"scara.plant_time_step": 0.0001, "duration": 1.0}, None),
        ({"scara.plant_time_step": 0.1}, "scara.plant_time_step"),  # above the period
        ({"scara.plant_time_step": 0.05000001}, "scara.plant_time_step"),
        ({"scara.plant_time_step": 0.02}, "scara.plant_time_step"),  # 2.5 steps
        ({"scara.plant_time_step": 0.0011}, "scara.plant_time_step"),
        ({"scara.plant_time_step": 0.0}, "scara.plant_time_step"),
        ({"scara.plant_time_step": 1e-7}, "scara.plant_time_step"),  # below the range
        # velocity_gain * plant_time_step < 1
        ({"scara.velocity_gain": 999.0}, None),  # 0.999
        ({"scara.velocity_gain": 1000.0}, "scara.velocity_gain"),  # exactly 1
        ({"scara.velocity_gain": 1001.0}, "scara.velocity_gain"),
        ({"scara.plant_time_step": 0.01, "scara.velocity_gain": 99.0, **NO_LATENCY}, None),
        (
            {"scara.plant_time_step": 0.01, "scara.velocity_gain": 100.0, **NO_LATENCY},
            "scara.velocity_gain",
        ),
        ({"scara.velocity_gain": 0.0}, "scara.velocity_gain"),
        ({"scara.velocity_gain": -1.0}, "scara.velocity_gain"),
        # the same checks for the kinematic SCARA (they belong to the scara section)
        ({"robot": "scara_kinematic", "scara.elbow": 0}, "scara.elbow"),
        ({"robot": "scara_kinematic", "scara.law": "x"}, "scara.law"),
        ({"robot": "scara_kinematic", "scara.plant_time_step": 0.02}, "scara.plant_time_step"),
        ({"robot": "scara_kinematic"}, None),
        # a free camera does not look at the scara section
        ({"robot": "free_camera", "scara.elbow": 0, "scara.law": "x"}, None),
    ],
)
def test_scara_section_validation_rows(experiment, overrides, field):
    if field is None:
        scenario = experiment.with_overrides(overrides)
        for key, value in overrides.items():
            section, _, name = key.partition(".")
            actual = getattr(getattr(scenario, section), name) if name else getattr(scenario, key)
            assert actual == value
        return
    with pytest.raises(ScenarioError) as info:
        experiment.with_overrides(overrides)
    assert info.value.field == field
    assert str(info.value).startswith(field + ":")


def test_the_elbow_sign_chooses_the_inverse_kinematics_branch(experiment):
    """elbow +1 and -1 both validate and start the arm with that sign of the elbow angle."""
    from drake_ibvs.loop import build_loop

    for elbow in (1, -1):
        scenario = experiment.with_overrides({"scara.elbow": elbow, "robot": "scara_kinematic"})
        q0 = build_loop(scenario, loggers=False).q_initial
        assert np.sign(q0[1]) == elbow
