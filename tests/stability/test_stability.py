"""Stability analysis: step maps, gain limits against closed forms, eq. 18, basin sweeps."""

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.conventions import Status
from drake_ibvs.loop import build_loop
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate
from drake_ibvs.stability import condition, linearization
from drake_ibvs.stability.basins import run_sample, run_sweep
from drake_ibvs.stability.linearization import state_context, step_map_jacobian
from drake_ibvs.stability.sweep_result import save_sweep
from drake_ibvs.stability.sweep_spec import SweepSpec, sample_scenario


def test_dynamic_scara_step_map_autodiff_matches_finite_differences(experiment):
    loop = build_loop(experiment, loggers=False)
    context = state_context(loop)
    A_ad = linearization.step_map_jacobian_by_simulation(loop, context, 0.05, "autodiff")
    A_fd = linearization.step_map_jacobian_by_simulation(loop, context, 0.05, "fd")
    np.testing.assert_allclose(A_ad, A_fd, atol=1e-6)
    # Four slow modes (the pose through the servo), close to the ideal servo's: with the paper's
    # latency tau = 36 ms, the larger root of z^2 - (1 - lambda (T - tau)) z + lambda tau.
    T, tau = experiment.controller.period, experiment.latency
    gain_T = experiment.controller.gain * T
    ideal = max(np.roots([1.0, -(1.0 - gain_T * (1.0 - tau / T)), gain_T * tau / T]))
    slow = np.sort(np.abs(np.linalg.eigvals(A_ad)))[-4:]
    np.testing.assert_allclose(slow, ideal, atol=2e-3)
    assert np.max(slow) < 1.0


def test_dynamic_scara_step_map_off_the_goal_agrees_too(experiment):
    loop = build_loop(experiment, loggers=False)
    context = state_context(loop)
    loop.initialize(context)  # the start, away from the goal
    A_ad = linearization.step_map_jacobian_by_simulation(loop, context, 0.05, "autodiff")
    A_fd = linearization.step_map_jacobian_by_simulation(loop, context, 0.05, "fd")
    np.testing.assert_allclose(A_ad, A_fd, atol=1e-6)


def test_servo_poles_are_those_of_sap_implicit_joint_damping(experiment):
    """The dynamic SCARA's 1 ms step at the goal, between control samples, against a closed form.

    The servo commands ``tau = ID(q, v, a)``, ``a = Kv (qdot_cmd - v)``: inverse dynamics with the
    joint damping D v at the current v (``CalcForceElementsContribution``). Drake's SAP family
    (kLagged, the SCARA's) steps ``(M + dt D)(v+ - v) = dt (tau - C v + g - D v)``: damping
    implicit, the rest explicit (``CompliantContactManager::
    CalcAccelerationsDueToNonConstraintForcesCache``); the joint limits are constraints only within
    two steps' travel of a limit (``SapDriver::AddLimitConstraints``), none at the goal. So
    ``v+ = (I - Kv dt (M + dt D)^-1 M) v`` (at rest, a = 0: no q-derivative of M(q) a), and
    ``q+ = q + dt v+``: the velocity poles are ``1 - Kv dt / (1 + dt lambda_i)``, lambda_i the
    eigenvalues of ``M^-1 D`` (TAMSI's explicit damping gave exactly ``1 - Kv dt``); positions and
    the held command, 1. M from the plant at the goal, D from the URDF's text.
    """
    import xml.etree.ElementTree as ET

    from drake_ibvs.studies.stability_study import servo_poles
    from drake_ibvs.systems import scara

    poles = np.sort(np.abs(servo_poles(experiment)))
    kv, dt = experiment.scara.velocity_gain, experiment.scara.plant_time_step
    loop = build_loop(experiment, loggers=False)
    plant_context = loop.plant.GetMyContextFromRoot(state_context(loop))
    M = loop.plant.CalcMassMatrix(plant_context)
    joints = ET.parse(scara.SCARA_URDF).getroot().findall("joint")
    D = np.diag(
        [float(j.find("dynamics").get("damping")) for j in joints if j.get("type") != "fixed"]
    )
    lam = np.linalg.eigvals(np.linalg.solve(M, D)).real
    expected = np.sort(1.0 - kv * dt / (1.0 + dt * lam))
    np.testing.assert_allclose(poles[:4], expected, rtol=0, atol=1e-9)  # the velocity loops
    np.testing.assert_allclose(poles[4:], 1.0, atol=1e-9)  # positions and held command
    # The damping's share: the wrist's 0.02 N m s on about 3e-3 kg m^2 moves its pole most.
    assert np.all(expected > 1.0 - kv * dt) and expected[-1] - (1.0 - kv * dt) > 5e-4


LATENCY_RATIOS = [0.0, 0.25, 0.5, 0.72, 1.0]  # tau / T; 0.72: the paper's 36 ms of 50 ms


def jury_limit(r):
    """The largest stable lambda T for latency tau = r T, derived here from the characteristic
    polynomial, independently of the library's closed form.

    Near the goal an exact Jacobian decouples the loop into modes e[k+1] = e[k] + tau u[k-1] +
    (T - tau) u[k] with u[k] = -lambda e[k]; with the held command h[k] = u[k-1] the mode's matrix
    is [[1 - lambda (T - tau), tau], [-lambda, 0]], of characteristic polynomial
    p(z) = z^2 + a1 z + a0, a1 = -(1 - g (1 - r)), a0 = g r (g = lambda T). Jury's conditions for
    a second-order polynomial: |a0| < 1 gives g < 1 / r; p(1) = g > 0 always; p(-1) =
    2 - g (1 - 2 r) > 0 gives g < 2 / (1 - 2 r) when r < 1/2 (no bound otherwise). So
    g_max = min(1 / r, 2 / (1 - 2 r) if r < 1/2): 2 at r = 0, 4 at r = 1/4 (where both bind, a
    double pole at -1), 2 at r = 1/2, 1 at r = 1.
    """
    bounds = [np.inf if r == 0.0 else 1.0 / r]
    if r < 0.5:
        bounds.append(2.0 / (1.0 - 2.0 * r))
    return min(bounds)


@pytest.mark.parametrize("ratio", LATENCY_RATIOS)
def test_largest_stable_gain_matches_the_jury_closed_form(case2, ratio):
    expected = jury_limit(ratio)
    assert linearization.max_stable_gain_closed_form(ratio) == pytest.approx(expected, rel=1e-15)
    found = linearization.max_stable_gain(
        case2,
        latency=ratio * case2.controller.period,
        coarse=np.linspace(0.05, 6.0, 30),
        tolerance=1e-5,
    )
    assert found == pytest.approx(expected, abs=2e-5)


@pytest.mark.parametrize("ratio", LATENCY_RATIOS)
@pytest.mark.parametrize("gain_T", [0.05, 0.3, 0.9, 1.7])
def test_free_camera_poles_at_the_goal_are_the_latency_polynomials_roots(case2, ratio, gain_T):
    """Each of the six pose modes has the two roots of z^2 - (1 - lambda (T - tau)) z +
    lambda tau (see jury_limit), the quaternion's norm one pole at 0; without latency there is
    no held twist: 1 - lambda T six times and the 0."""
    T = case2.controller.period
    scenario = case2.with_overrides(
        {"controller.latency": ratio * T, "controller.gain": gain_T / T}
    )
    linear = linearization.linearize(scenario)
    if ratio == 0.0:
        expected = [1.0 - gain_T] * 6 + [0.0]
        assert linear.method == "Linearize"
    else:
        roots = np.roots([1.0, -(1.0 - gain_T * (1.0 - ratio)), gain_T * ratio])
        # A double root (zero discriminant) is ill-conditioned: none of these parameters has one.
        assert abs(roots[0] - roots[1]) > 1e-3
        expected = [*roots] * 6 + [0.0]
        assert linear.method == "step_map_autodiff"
    eigenvalues = linear.eigenvalues
    assert len(eigenvalues) == len(expected)
    for root in set(np.round(expected, 12)):
        count = int(np.sum(np.isclose(np.round(expected, 12), root)))
        assert int(np.sum(np.abs(eigenvalues - root) < 1e-8)) == count, (root, eigenvalues)


@pytest.mark.parametrize("ratio", [0.3, 0.72, 1.0])
def test_kinematic_scara_poles_at_the_goal_are_the_latency_polynomials_roots(experiment, ratio):
    """The arm's four modes (vx, vy, vz, wz through an exact arm Jacobian), each with the two
    roots, at the experiment's lambda T = 0.05 and at 1.2."""
    T = experiment.controller.period
    for gain_T in (0.05, 1.2):
        scenario = experiment.with_overrides(
            {
                "robot": "scara_kinematic",
                "controller.latency": ratio * T,
                "controller.gain": gain_T / T,
            }
        )
        eigenvalues = linearization.linearize(scenario).eigenvalues
        roots = np.roots([1.0, -(1.0 - gain_T * (1.0 - ratio)), gain_T * ratio])
        assert len(eigenvalues) == 8
        for root in roots:
            assert int(np.sum(np.abs(eigenvalues - root) < 1e-8)) == 4, (root, eigenvalues)


def test_latency_step_map_matches_finite_differences_off_the_goal(case2):
    """The exact (AutoDiffXd) Jacobian of one step with tau = 0.72 T against central differences
    of the float step, at a pose and a held twist away from the goal."""
    scenario = case2.with_overrides({"controller.latency": 0.036})
    loop = build_loop(scenario, loggers=False)
    context = state_context(loop, "initial")
    x = linearization.discrete_state(context)
    x[7:] = [0.01, -0.02, 0.015, 0.05, -0.03, 0.02]  # a held twist
    linearization.set_discrete_state(context, x)
    A = step_map_jacobian(loop, context)
    h = 1e-6
    A_fd = np.column_stack(
        [
            (
                linearization.step_map(loop, context, x + h * e)
                - linearization.step_map(loop, context, x - h * e)
            )
            / (2 * h)
            for e in np.eye(len(x))
        ]
    )
    np.testing.assert_allclose(A, A_fd, atol=1e-6)


def test_gain_sweep_follows_the_closed_form_spectral_radius(case2):
    gains_T = np.array([0.1, 0.5, 1.0, 1.5, 1.9, 2.1])
    radii = linearization.gain_sweep(case2, gains_T, latency=0.0)
    np.testing.assert_allclose(radii, np.abs(1.0 - gains_T), atol=1e-9)
    for ratio in (0.72, 1.0):
        radii = linearization.gain_sweep(case2, gains_T, latency=ratio * 0.05)
        expected = [
            max(abs(np.roots([1.0, -(1.0 - g * (1.0 - ratio)), g * ratio]))) for g in gains_T
        ]
        np.testing.assert_allclose(radii, expected, atol=1e-7)


@settings(max_examples=40, deadline=None)
@given(
    t=st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-0.8, 0.3)),
    rpy=st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-3.1, 3.1)),
)
def test_stereo_condition_eigenvalues_are_exactly_one_with_exact_calibration(t, rpy):
    scenario = load_scenario("paper-case2")
    X_CO = (scenario.X_CO_desired.inverse() @ RigidTransform(RollPitchYaw(*rpy), list(t))).inverse()
    # J_true is central differences of the projection (stability.condition): its error grows as a
    # point nears the camera (1.3e-6 at 2.4 mm). Poses with every point at least 5 cm in front
    # keep it below 1e-7; the analytic stereo Jacobian must match to that.
    p_CP = X_CO.multiply(scenario.p_OP.T).T
    assume(p_CP[:, 2].min() >= 0.05)
    eigenvalues = condition.condition_eigenvalues(scenario, X_CO)
    np.testing.assert_allclose(eigenvalues, 1.0, rtol=0, atol=1e-7)


def test_monocular_condition_is_exact_at_the_goal_and_not_away(case2):
    X_CO_goal = case2.X_CO_desired
    start = (case2.X_CO_desired.inverse() @ case2.initial_error.GetDeterministicValue()).inverse()
    for kind in ("mono_desired", "mono_mean"):
        np.testing.assert_allclose(
            condition.condition_eigenvalues(case2.with_jacobian(kind), X_CO_goal), 1.0, atol=1e-9
        )
    assert (
        condition.condition_eigenvalues(case2.with_jacobian("mono_desired"), start)[0] < 1.0 - 1e-3
    )


def test_taylor_approximation_off_the_goal_matches_the_step_map(case2):
    loop = build_loop(case2, loggers=False)
    context = loop.diagram.CreateDefaultContext()  # the initial pose: far from the goal
    linear = linearization.linearize_loop(loop, context)
    assert linear.method == "FirstOrderTaylorApproximation"
    np.testing.assert_allclose(linear.A, step_map_jacobian(loop, context), atol=1e-10)


def test_spectral_radius_along_a_run_ends_at_the_goals(case2):
    scenario = dataclasses.replace(case2, duration=10.0)
    loop = build_loop(scenario)
    result = simulate(scenario, loop)
    times, radii = linearization.spectral_radius_along(loop, result, stride=20)
    assert times[0] == 0.0 and len(times) == len(result.times[::20])
    assert radii[-1] == pytest.approx(0.95, abs=1e-6)


def test_one_sweep_sample_equals_a_single_simulate(case2):
    spec = SweepSpec(slice="depth_roll", grid=3, jacobians=("mono_desired",), sensors=(True,))
    point = spec.points()[4]
    outcome = run_sample(case2, spec, point, "mono_desired", True)
    direct = simulate(sample_scenario(case2, spec, point, "mono_desired", True))
    # A sweep runs each sample as a batch, which stops a sample once it has converged: its steps
    # are the first sample at the tolerance (simulate runs on to the horizon), same outcome.
    assert outcome["status"] == direct.status.label == "converged"
    k = round(direct.time_to_tolerance / direct.scenario.controller.period)
    assert outcome["steps"] == k < direct.steps
    np.testing.assert_allclose(
        outcome["final_error_ratio"], direct.error_norms[k] / direct.initial_error_norm, rtol=1e-9
    )
    np.testing.assert_allclose(outcome["contraction_rate"], direct.contraction_rate, rtol=1e-7)
    assert outcome["time_to_tolerance"] == direct.time_to_tolerance
    assert direct.scenario.camera.sensor is not None


def test_parallel_and_serial_sweeps_agree_and_save(case2, tmp_path):
    spec = SweepSpec(
        slice="depth_roll",
        grid=3,
        jacobians=("stereo", "mono_desired"),
        sensors=(False,),
        duration=4.0,
    )
    serial = run_sweep(case2, spec, workers=1, progress=False)
    parallel = run_sweep(case2, spec, workers=2, progress=False)
    assert [(r["index"], r["jacobian"], r["status"], r["steps"]) for r in serial.rows] == [
        (r["index"], r["jacobian"], r["status"], r["steps"]) for r in parallel.rows
    ]
    csv_path, npz_path, json_path = save_sweep(serial, tmp_path)
    assert len(csv_path.read_text().splitlines()) == 1 + 2 * 9
    meta = json.loads(json_path.read_text())
    assert set(meta["fraction_converged"]) == {"stereo", "mono_desired"}
    assert meta["num_runs"] == 18 and meta["runs_per_second"] > 0
    grids = np.load(npz_path)
    assert grids["status_stereo_unbounded"].shape == (3, 3)
    assert set(np.unique(grids["status_stereo_unbounded"])) <= {s.value for s in Status}


def test_random_sweep_is_reproducible(case2):
    spec = SweepSpec(
        slice="random", samples=4, seed=3, jacobians=("stereo",), sensors=(False,), duration=2.0
    )
    a = run_sweep(case2, spec, workers=1, progress=False)
    b = run_sweep(case2, spec, workers=1, progress=False)
    assert [r["point"] for r in a.rows] == [r["point"] for r in b.rows]
    assert [r["status"] for r in a.rows] == [r["status"] for r in b.rows]
