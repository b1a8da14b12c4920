"""The command latency tau (``controller.latency``): the command computed from the image at t_k acts
from t_k + tau, the previous one before that, on the robot's side.

Oracles: the SE(3) exponential of ``scipy.linalg.expm`` (not the project's closed form), the
joint-integrator recursion written out, the logged runs replayed step by step, the dynamic plant at
rest until the plant step at t_k + tau, and the scenario's validation messages.
"""

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from drake_ibvs import geometry
from drake_ibvs.loop import build_loop
from drake_ibvs.scenarios import ScenarioError, load_scenario
from drake_ibvs.simulation import simulate
from drake_ibvs.systems import scara
from drake_ibvs.systems.free_camera import FreeCamera_

T = 0.05


def twist_matrix(V):
    """[V] in se(3): the 4 x 4 matrix of the body twist (v, w)."""
    v, w = np.asarray(V[:3]), np.asarray(V[3:])
    return np.block(
        [
            [np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]), v[:, None]],
            [np.zeros((1, 4))],
        ]
    )


def pose_matrix(x):
    """The 4 x 4 matrix of a pose 7-vector [qw, qx, qy, qz, px, py, pz]."""
    q = np.asarray(x[:4]) / np.linalg.norm(x[:4])
    return RigidTransform(RotationMatrix(Quaternion(q)), np.asarray(x[4:])).GetAsMatrix4()


def expected_step(x, V_previous, V, tau, period=T):
    """X exp(tau [V_{k-1}]) exp((T - tau) [V_k]) with scipy's matrix exponential."""
    return (
        pose_matrix(x)
        @ scipy.linalg.expm(tau * twist_matrix(V_previous))
        @ scipy.linalg.expm((period - tau) * twist_matrix(V))
    )


twists = st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6).map(np.array)
poses = st.tuples(
    st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
        lambda q: np.linalg.norm(q) > 0.1
    ),
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
).map(lambda qp: np.concatenate([np.array(qp[0]) / np.linalg.norm(qp[0]), qp[1]]))


# ---- the free camera ----------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(x=poses, V_previous=twists, V=twists, ratio=st.floats(0.0, 1.0))
def test_free_camera_step_is_the_product_of_the_two_exponentials(x, V_previous, V, ratio):
    tau = ratio * T
    camera = FreeCamera_[float](T, x, tau)
    context = camera.CreateDefaultContext()
    camera.GetInputPort("camera_twist").FixValue(context, V)
    if tau > 0.0:
        context.get_mutable_discrete_state(1).SetFromVector(V_previous)
    else:
        assert context.num_discrete_state_groups() == 1  # no held twist without latency
        V_previous = np.zeros(6)
    updated = camera.EvalUniquePeriodicDiscreteUpdate(context)
    np.testing.assert_allclose(
        pose_matrix(updated.get_vector(0).CopyToVector()),
        expected_step(x, V_previous, V, tau),
        atol=1e-12,
    )
    if tau > 0.0:  # the held twist becomes this period's
        np.testing.assert_array_equal(updated.get_vector(1).CopyToVector(), V)


def test_free_camera_latency_of_one_period_is_the_previous_twist_over_the_whole_period():
    """tau = T: X[k+1] = X[k] exp(T [V_{k-1}]), bitwise the one-exponential step (the update does
    not multiply by exp(0 [V_k])), which is main's ``latency_periods: 1``."""
    rng = np.random.default_rng(0)
    x = geometry.integrate_body_twist(np.r_[1.0, 0, 0, 0, 0.1, 0.2, 0.3], rng.normal(size=6), 1.0)
    V_previous, V = rng.normal(0, 0.3, 6), rng.normal(0, 0.3, 6)
    camera = FreeCamera_[float](T, x, T)
    context = camera.CreateDefaultContext()
    camera.GetInputPort("camera_twist").FixValue(context, V)
    context.get_mutable_discrete_state(1).SetFromVector(V_previous)
    updated = camera.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).CopyToVector()
    np.testing.assert_array_equal(updated, geometry.integrate_body_twist(x, V_previous, T))


@pytest.mark.parametrize("latency", [-1e-3, 0.051, np.nan])
def test_free_camera_refuses_a_latency_outside_0_to_the_period(latency):
    with pytest.raises(ValueError, match="latency"):
        FreeCamera_[float](T, np.r_[1.0, 0, 0, 0, 0, 0, 0], latency)


@pytest.mark.parametrize("ratio", [0.0, 0.3, 0.72, 1.0])
def test_free_camera_run_replays_with_the_logged_twists(case2, ratio):
    """The loop's timing: each logged pose is the previous one moved by the twist computed one
    sample earlier for tau, then by the twist computed at that sample for T - tau."""
    scenario = case2.with_overrides({"controller.latency": ratio * T, "duration": 2.0})
    result = simulate(scenario)
    V = result.twists
    V_previous = np.vstack([np.zeros(6), V[:-1]])
    for k in range(len(result.times) - 1):
        np.testing.assert_allclose(
            pose_matrix(result.x_WC[k + 1]),
            expected_step(result.x_WC[k], V_previous[k], V[k], ratio * T),
            atol=1e-12,
            err_msg=f"step {k}",
        )
    if ratio == 1.0:  # the first period moves by the zero held twist
        np.testing.assert_allclose(result.x_WC[1], result.x_WC[0], atol=1e-15)


# ---- the kinematic SCARA ------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    q=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).map(np.array),
    previous=st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4).map(np.array),
    qdot=st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4).map(np.array),
    ratio=st.floats(1e-3, 1.0),
)
def test_latent_joint_integrator_is_the_two_piece_recursion(q, previous, qdot, ratio):
    tau = ratio * T
    integrator = scara.JointIntegrator_[float](T, tau)
    context = integrator.CreateDefaultContext()
    context.get_mutable_discrete_state(0).SetFromVector(q)
    context.get_mutable_discrete_state(1).SetFromVector(previous)
    integrator.GetInputPort("joint_velocity_command").FixValue(context, qdot)
    np.testing.assert_array_equal(integrator.GetOutputPort("joint_positions").Eval(context), q)
    updated = integrator.EvalUniquePeriodicDiscreteUpdate(context)
    np.testing.assert_allclose(
        updated.get_vector(0).CopyToVector(),
        q + tau * previous + (T - tau) * qdot,
        rtol=0,
        atol=1e-15,
    )
    np.testing.assert_array_equal(updated.get_vector(1).CopyToVector(), qdot)


def test_joint_integrator_refuses_a_latency_outside_zero_to_a_period():
    for latency in (-0.01, 0.06):
        with pytest.raises(ValueError, match="latency"):
            scara.JointIntegrator_[float](T, latency)


def test_joint_integrator_without_latency_is_drakes_discrete_time_integrator():
    """tau = 0: q[k+1] = q[k] + T qdot[k], no held command (what DiscreteTimeIntegrator does)."""
    from pydrake.systems.primitives import DiscreteTimeIntegrator

    q, qdot = np.array([0.1, -0.2, 0.05, 1.0]), np.array([0.3, 0.2, -0.1, 0.7])
    ours = scara.JointIntegrator_[float](T, 0.0, q)
    drake = DiscreteTimeIntegrator(4, T)
    for system in (ours, drake):
        context = system.CreateDefaultContext()
        context.get_mutable_discrete_state(0).SetFromVector(q)
        system.get_input_port(0).FixValue(context, qdot)
        updated = system.EvalUniquePeriodicDiscreteUpdate(context)
        np.testing.assert_array_equal(updated.get_vector(0).CopyToVector(), q + T * qdot)
    assert ours.num_discrete_state_groups() == 1


@pytest.mark.parametrize("ratio", [0.0, 0.72, 1.0])
def test_kinematic_scara_run_replays_the_joint_commands(experiment, ratio):
    """q[k+1] = q[k] + tau qdot[k-1] + (T - tau) qdot[k], qdot[k] the command computed at t_k
    from (V_k, q_k) (``Result.joint_velocity_commands``)."""
    scenario = experiment.with_overrides(
        {"robot": "scara_kinematic", "controller.latency": ratio * T, "duration": 2.0}
    )
    result = simulate(scenario)
    q, qdot = result.joint_positions, result.joint_velocity_commands
    previous = np.vstack([np.zeros(4), qdot[:-1]])
    tau = ratio * T
    np.testing.assert_allclose(
        q[1:], q[:-1] + tau * previous[:-1] + (T - tau) * qdot[:-1], rtol=0, atol=1e-14
    )


# ---- the dynamic SCARA --------------------------------------------------------------------------


def _first_moving_step(loop, plant_steps):
    """The first plant step (1-based, ending at j dt) after which a joint moves."""
    simulator = Simulator(loop.diagram)
    context = simulator.get_mutable_context()
    loop.initialize(context)
    simulator.Initialize()
    plant_context = loop.plant.GetMyContextFromRoot(context)
    dt = loop.scenario.scara.plant_time_step
    for j in range(1, plant_steps + 1):
        simulator.AdvanceTo(j * dt)
        if np.max(np.abs(loop.plant.GetVelocities(plant_context))) > 1e-9:
            return j
    return None


@pytest.mark.parametrize("latency, first_step", [(0.036, 37), (0.05, 51), (0.002, 3)])
def test_dynamic_scara_applies_the_first_command_from_the_plant_step_at_tau(
    experiment, latency, first_step
):
    """The arm starts at rest with a zero held command: it stays at rest until the plant step
    that starts at t_0 + tau, the first to receive the command latched at t_0."""
    scenario = experiment.with_overrides({"controller.latency": latency, "duration": 1.0})
    loop = build_loop(scenario, loggers=False)
    assert loop.diagram.GetSubsystemByName("servo_command_latency") is not None
    assert _first_moving_step(loop, first_step + 2) == first_step


def test_dynamic_scara_hold_passes_each_latched_command_on_at_t_k_plus_tau(experiment):
    scenario = experiment.with_overrides({"controller.latency": 0.036, "duration": 1.0})
    loop = build_loop(scenario, loggers=False)
    hold = loop.diagram.GetSubsystemByName("servo_command_latency")
    simulator = Simulator(loop.diagram)
    context = simulator.get_mutable_context()
    loop.initialize(context)
    simulator.Initialize()

    def held_and_latched(t):
        simulator.AdvanceTo(t)
        held = hold.get_output_port().Eval(hold.GetMyContextFromRoot(context))
        latched = loop.robot_controller.GetOutputPort("joint_velocity_command").Eval(
            loop.robot_controller.GetMyContextFromRoot(context)
        )
        return held.copy(), latched.copy()

    dt = scenario.scara.plant_time_step
    for k in (1, 2, 5):
        t_k = k * T
        before, latched_before = held_and_latched(t_k - 0.25 * dt)  # cmd_{k-1} latched
        during, latched = held_and_latched(t_k + 0.036 - dt)  # still cmd_{k-1} at the servo
        after, _ = held_and_latched(t_k + 0.036)  # cmd_k from the plant step at t_k + tau
        np.testing.assert_array_equal(during, latched_before)
        np.testing.assert_array_equal(after, latched)
        assert np.max(np.abs(latched - latched_before)) > 1e-6  # the command did change
        np.testing.assert_array_equal(before, latched_before)  # since t_(k-1) + tau


# ---- the scenario --------------------------------------------------------------------------------


def test_latency_periods_is_the_shorthand_for_0_or_the_period(case1):
    assert case1.latency == 0.0
    assert case1.with_overrides({"controller.latency_periods": 1}).latency == T
    assert case1.with_overrides({"controller.latency": 0.036}).latency == 0.036
    both = {"controller.latency_periods": 1, "controller.latency": T}
    assert case1.with_overrides(both).latency == T


@pytest.mark.parametrize(
    "overrides, message",
    [
        (
            {"controller.latency": -0.01},
            r"controller.latency: must be a finite number in \[0, 10\]",
        ),
        ({"controller.latency": 0.06}, r"controller.latency: must be in \[0, controller.period"),
        ({"controller.latency": float("nan")}, "controller.latency: must be a finite number"),
        (
            {"controller.latency_periods": 1, "controller.latency": 0.02},
            "controller.latency: = 0.02 s disagrees with controller.latency_periods = 1",
        ),
    ],
)
def test_bad_latencies_are_refused_naming_the_field(case1, overrides, message):
    with pytest.raises(ScenarioError, match=message):
        case1.with_overrides(overrides)


def test_dynamic_scara_latency_must_be_a_whole_number_of_plant_steps(experiment):
    with pytest.raises(ScenarioError, match="controller.latency: must be a whole number of scara"):
        experiment.with_overrides({"controller.latency": 0.0365})
    experiment.with_overrides({"controller.latency": 0.0365, "robot": "scara_kinematic"})


def test_the_experiments_use_the_papers_36_ms():
    for name in ("paper-experiment", "paper-experiment-rendered"):
        assert load_scenario(name).latency == pytest.approx(0.036, abs=1e-15)


def test_a_latency_below_one_plant_step_is_none_on_the_dynamic_scara():
    """Validation accepts a latency within 1e-9 of a whole number of plant steps; the dynamic loop
    uses that whole number, so a latency that rounds to no step builds the loop without latency
    (the fuzz found 2.3e-148 s aborting Drake with a negative hold offset)."""
    from drake_ibvs import load_scenario
    from drake_ibvs.loop import build_loop

    base = load_scenario("paper-experiment").with_overrides({"controller.latency": 0.0})
    tiny = base.with_overrides({"controller.latency": 2.3e-148})
    names = {s.get_name() for s in build_loop(tiny).diagram.GetSystems()}
    assert "servo_command_latency" not in names
    assert names == {s.get_name() for s in build_loop(base).diagram.GetSystems()}
