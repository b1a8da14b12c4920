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
from drake_ibvs.stability.basins import (
    SweepSpec,
    run_sample,
    run_sweep,
    sample_scenario,
    save_sweep,
)
from drake_ibvs.stability.linearization import state_context, step_map_jacobian


def test_dynamic_scara_step_map_autodiff_matches_finite_differences(experiment):
    loop = build_loop(experiment, loggers=False)
    context = state_context(loop)
    A_ad = linearization.step_map_jacobian_by_simulation(loop, context, 0.05, "autodiff")
    A_fd = linearization.step_map_jacobian_by_simulation(loop, context, 0.05, "fd")
    np.testing.assert_allclose(A_ad, A_fd, atol=1e-6)
    # Four slow modes (the pose through the servo), close to the ideal 1 - lambda T = 0.95.
    slow = np.sort(np.abs(np.linalg.eigvals(A_ad)))[-4:]
    np.testing.assert_allclose(slow, 0.95, atol=2e-3)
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

    from drake_ibvs.reporting.stability_report import servo_poles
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


@pytest.mark.parametrize("latency, closed_form", [(0, 2.0), (1, 1.0)])
def test_largest_stable_gain_matches_the_closed_form(case2, latency, closed_form):
    found = linearization.max_stable_gain(case2, latency, coarse=np.linspace(0.05, 3.0, 15))
    assert found == pytest.approx(closed_form, rel=0.01)


def test_gain_sweep_follows_one_minus_lambda_T(case2):
    gains_T = np.array([0.1, 0.5, 1.0, 1.5, 1.9, 2.1])
    radii = linearization.gain_sweep(case2, gains_T, 0)
    np.testing.assert_allclose(radii, np.abs(1.0 - gains_T), atol=1e-9)
    radii_latency = linearization.gain_sweep(case2, gains_T, 1)
    expected = [max(abs(np.roots([1.0, -1.0, g]))) for g in gains_T]
    np.testing.assert_allclose(radii_latency, expected, atol=1e-8)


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
