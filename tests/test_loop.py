"""System tests: whole closed-loop diagrams built from scenarios, simulated and linearised."""

import dataclasses
import re

import numpy as np
import pytest
import scipy.linalg
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs import geometry
from drake_ibvs.conventions import JacobianKind, Status
from drake_ibvs.loop import batches, build_loop
from drake_ibvs.scenarios import SensorConfig, load_scenario
from drake_ibvs.simulation import simulate
from drake_ibvs.stability.linearization import (
    discrete_state,
    linearize,
    linearize_loop,
    state_context,
    step_map,
    step_map_jacobian,
)

# mono_estimated's loop is float only (tests/test_mono_estimated.py linearises it).
KINDS = [k.value for k in JacobianKind if not k.estimates_depths]


def with_error(scenario, translation, rpy_deg, **changes):
    error = Transform(translation=translation, rotation=Rotation(RollPitchYaw(np.radians(rpy_deg))))
    return dataclasses.replace(scenario, initial_error=error, **changes)


def near_goal_ratios(result, low=1e-9, high=1e-3):
    """e[k+1] / e[k] while the error is small (linear regime) but above round-off."""
    e = result.error_norms / result.error_norms[0]
    ratios = e[1:] / e[:-1]
    window = (e[:-1] < high) & (e[1:] > low)
    assert window.sum() >= 10, "too few samples in the linear regime"
    return ratios[window]


def test_rows_are_samples_and_the_twist_at_tk_moves_the_camera_over_the_period(case1):
    scenario = dataclasses.replace(case1, duration=1.0)
    loop = build_loop(scenario)
    result = simulate(scenario, loop)
    T = scenario.controller.period
    assert result.steps == 20
    np.testing.assert_allclose(result.times, T * np.arange(21), atol=1e-12)
    for k in range(result.steps):
        V, status = loop.controller.compute_twist(
            result.features[k], result.desired_features, Status.RUNNING, None, 1.0
        )
        np.testing.assert_allclose(result.twists[k], V, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(
            result.x_WC[k + 1],
            geometry.integrate_body_twist(result.x_WC[k], V, T),
            rtol=0,
            atol=1e-15,
        )
    # The features at t_k are the projection of the pose at t_k.
    p_CP = geometry.points_in_camera(result.x_WC[7], scenario.p_OP)
    np.testing.assert_allclose(result.features[7], geometry.stereo_project(p_CP, 0.016, 0.13))


@pytest.mark.parametrize("name", ["paper-case1", "paper-case2"])
def test_stereo_converges_at_rate_one_minus_lambda_T(name):
    scenario = load_scenario(name)
    result = simulate(scenario)
    assert result.status is Status.CONVERGED
    assert result.final_error_norm <= 1e-6 * result.initial_error_norm
    lam_T = scenario.controller.gain * scenario.controller.period
    # Near the goal the loop is linear: the image error shrinks by (1 - lambda T) each sample.
    np.testing.assert_allclose(near_goal_ratios(result), 1.0 - lam_T, atol=1e-5)
    # The camera ends at the goal pose.
    X_OC_goal = scenario.X_CO_desired.inverse()
    np.testing.assert_allclose(result.p_OC[-1], X_OC_goal.translation(), atol=1e-9)
    np.testing.assert_allclose(result.rpy_OC[-1], [0.0, 0.0, 0.0], atol=1e-9)


def test_stereo_rate_with_another_gain(case1):
    scenario = dataclasses.replace(case1, duration=8.0)
    scenario.controller = dataclasses.replace(scenario.controller, gain=4.0)
    result = simulate(scenario)
    np.testing.assert_allclose(near_goal_ratios(result), 1.0 - 4.0 * 0.05, atol=1e-5)


def numpy_mono_current_loop(scenario, steps):
    """An independent, straightforward integration of the mono_current law: scipy's expm for the
    motion, numpy's pinv, the projection and interaction matrix written out here."""
    f, lam, T = scenario.camera.focal_length, scenario.controller.gain, scenario.controller.period
    p_OP = scenario.p_OP
    X_OC = scenario.X_OC_initial.GetAsMatrix4()
    X_CO_goal = scenario.X_CO_desired.GetAsMatrix4()
    P_h = np.column_stack([p_OP, np.ones(len(p_OP))])

    def features_and_L(X_CO):
        p = (X_CO @ P_h.T).T[:, :3]
        x, y, Z = f * p[:, 0] / p[:, 2], f * p[:, 1] / p[:, 2], p[:, 2]
        L = []
        for xi, yi, Zi in zip(x, y, Z, strict=True):
            L.append([-f / Zi, 0, xi / Zi, xi * yi / f, -(f**2 + xi**2) / f, yi])
            L.append([0, -f / Zi, yi / Zi, (f**2 + yi**2) / f, -xi * yi / f, -xi])
        return np.column_stack([x, y]).ravel(), np.array(L)

    s_d, _ = features_and_L(X_CO_goal)
    poses = [X_OC]
    for _ in range(steps):
        s, L = features_and_L(np.linalg.inv(X_OC))
        V = -lam * np.linalg.pinv(L) @ (s - s_d)
        twist = np.zeros((4, 4))
        twist[:3, :3] = [[0, -V[5], V[4]], [V[5], 0, -V[3]], [-V[4], V[3], 0]]
        twist[:3, 3] = V[:3]
        X_OC = X_OC @ scipy.linalg.expm(T * twist)
        poses.append(X_OC)
    return np.array(poses)


def test_mono_current_matches_an_independent_numpy_integration(case2):
    scenario = dataclasses.replace(case2.with_jacobian("mono_current"), duration=10.0)
    result = simulate(scenario)
    expected = numpy_mono_current_loop(scenario, result.steps)
    actual = np.array([result.X_OC(k).GetAsMatrix4() for k in range(result.steps + 1)])
    assert np.abs(actual - expected).max() < 1e-9


@pytest.mark.parametrize("kind", KINDS)
def test_closed_loop_converts_to_autodiff_and_linearizes_to_one_minus_lambda_T(case2, kind):
    scenario = case2.with_jacobian(kind)
    scenario.controller = dataclasses.replace(scenario.controller, gain=1.7)
    loop = build_loop(scenario)
    assert loop.diagram.ToAutoDiffXd() is not None
    linear = linearize(scenario)
    assert linear.method == "Linearize"
    assert linear.period == pytest.approx(0.05)
    eigenvalues = np.sort(np.abs(linear.eigenvalues))
    # Six modes of the pose at 1 - lambda T; the seventh is the quaternion's norm, which the plant
    # renormalises (eigenvalue 0).
    np.testing.assert_allclose(eigenvalues[1:], 1.0 - 1.7 * 0.05, atol=1e-9)
    assert eigenvalues[0] < 1e-9
    assert np.abs(linear.eigenvalues.imag).max() < 1e-9


def test_step_map_jacobian_agrees_with_linearize_and_finite_differences(case1):
    loop = build_loop(case1, loggers=False)
    context = state_context(loop)
    linear = linearize_loop(loop, context)
    assert linear.method == "Linearize"
    A_linearize = linear.A
    A_autodiff = step_map_jacobian(loop, context)
    np.testing.assert_allclose(A_autodiff, A_linearize, atol=1e-10)
    # Off the goal too, against central differences of the float step map.
    x = discrete_state(context)
    x_off = geometry.integrate_body_twist(x, np.array([0.02, -0.01, 0.03, 0.1, -0.2, 0.05]), 1.0)
    context.get_mutable_discrete_state(0).SetFromVector(x_off)
    A = step_map_jacobian(loop, context)
    h = 1e-6
    A_fd = np.column_stack(
        [
            (step_map(loop, context, x_off + h * e) - step_map(loop, context, x_off - h * e))
            / (2 * h)
            for e in np.eye(len(x_off))
        ]
    )
    np.testing.assert_allclose(A, A_fd, atol=1e-6)


def test_one_sample_latency_poles_are_roots_of_z2_minus_z_plus_lambda_T(case1):
    scenario = dataclasses.replace(case1)
    scenario.controller = dataclasses.replace(case1.controller, latency_periods=1, gain=3.0)
    linear = linearize(scenario)
    assert linear.method == "step_map_autodiff"
    roots = np.roots([1.0, -1.0, 3.0 * 0.05])
    eigenvalues = np.sort_complex(linear.eigenvalues)
    assert np.sum(np.abs(eigenvalues) < 1e-9) == 1  # the quaternion norm
    for root in roots:
        assert np.sum(np.abs(eigenvalues - root) < 1e-8) == 6


def test_one_sample_latency_simulation_still_converges(case1):
    scenario = dataclasses.replace(case1)
    scenario.controller = dataclasses.replace(case1.controller, latency_periods=1)
    result = simulate(scenario)
    assert result.status is Status.CONVERGED
    # The twist computed from the image at t_k (logged at t_k) acts over [t_k+1, t_k+2): over the
    # first period the camera holds the zero twist, then each step is the previous twist's.
    np.testing.assert_array_equal(
        result.x_WC[1], geometry.integrate_body_twist(result.x_WC[0], np.zeros(6), 0.05)
    )
    for k in (1, 2, 10):
        np.testing.assert_array_equal(
            result.x_WC[k + 1],
            geometry.integrate_body_twist(result.x_WC[k], result.twists[k - 1], 0.05),
        )
    dominant_pole = max(np.abs(np.roots([1, -1, 0.05])))
    np.testing.assert_allclose(near_goal_ratios(result), dominant_pole, atol=1e-4)


def test_point_behind_camera_at_start_stops_at_once(case2):
    scenario = with_error(case2, [0.225, 0.225, 0.675], [20, 20, 20])  # camera past the target
    result = simulate(scenario)
    # A start behind the camera is infeasible (issue 10 item 3): never run, the reason kept.
    assert result.status is Status.INFEASIBLE_START
    assert "nearer than camera.min_depth" in result.failure_reason
    assert result.steps == 0
    assert np.all(np.isfinite(result.features))


def test_feature_leaving_a_finite_sensor_stops_the_loop(case1):
    # A 24 mm x 18 mm sensor: case 1's goal image spans |x| <= 10.1 mm, |y| <= 8.0 mm, its
    # initial image reaches |y| = 17.2 mm.
    sensor = SensorConfig(width=2400, height=1800, pixel_size=1e-5)
    camera = dataclasses.replace(case1.camera, sensor=sensor)
    at_goal = dataclasses.replace(case1, camera=camera, initial_error=Transform())
    assert simulate(dataclasses.replace(at_goal, duration=0.5)).status is Status.CONVERGED
    result = simulate(dataclasses.replace(case1, camera=camera))
    # Out of view at the start: an infeasible start (issue 10 item 3), not a failure of the law.
    assert result.status is Status.INFEASIBLE_START
    assert " left " in result.failure_reason
    assert result.steps == 0


def test_unbounded_sensor_never_reports_out_of_view(case2):
    assert case2.camera.sensor is None
    assert simulate(case2).status is Status.CONVERGED


def test_too_high_gain_diverges_and_stops(case1):
    scenario = dataclasses.replace(case1)
    scenario.controller = dataclasses.replace(case1.controller, gain=45.0)  # lambda T = 2.25 > 2
    result = simulate(scenario)
    assert result.status in (Status.DIVERGED, Status.POINT_BEHIND_CAMERA)
    assert result.steps < 400
    assert np.all(np.isfinite(result.features))


def test_error_stops_short_of_tolerance_is_converging(case1):
    # max_time is gone (issue 10 item 2): a run cut short on its way, at a steady rate, is
    # converging, with the time it would need.
    result = simulate(dataclasses.replace(case1, duration=2.0))
    assert result.status is Status.CONVERGING
    assert not result.converged
    assert 10.0 < result.time_to_tolerance < 20.0


def test_object_frame_placement_does_not_change_the_relative_motion(case1):
    """Invariance: moving the world (the target and the camera together) changes nothing seen."""
    scenario = dataclasses.replace(case1, duration=3.0)
    base = simulate(scenario)
    X_WO = RigidTransform(RollPitchYaw(0.3, -0.2, 1.9), [1.0, -2.0, 0.3])
    moved = simulate(scenario, build_loop(scenario, X_WO=X_WO))
    np.testing.assert_allclose(moved.features, base.features, atol=1e-12)
    np.testing.assert_allclose(moved.p_OC, base.p_OC, atol=1e-12)


def test_a_start_at_the_goal_is_converged(case1):
    from pydrake.common.schema import Transform

    result = simulate(dataclasses.replace(case1, initial_error=Transform(), duration=1.0))
    assert result.status is Status.CONVERGED
    assert result.final_error_norm < 1e-12
    np.testing.assert_allclose(result.twists, 0.0, atol=1e-12)


def test_camera_reports_which_features_are_in_view(case1):
    from drake_ibvs.systems.camera import ImageSensor, StereoCamera

    # A 12.8 x 9.6 mm sensor; points straight ahead, one far to the side, one behind.
    camera = StereoCamera(
        [[0.0, 0.0, 0.5], [0.02, 0.01, 0.6], [0.3, 0.0, 0.5], [0.0, 0.0, -0.5]],
        0.016,
        0.13,
        ImageSensor(640, 480, 20e-6),
    )
    context = camera.CreateDefaultContext()
    camera.GetInputPort("X_WC").FixValue(context, [1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(camera.GetOutputPort("in_view").Eval(context), [1, 1, 0, 0])
    assert (
        Status.from_code(camera.GetOutputPort("image_status").Eval(context)[0])
        is Status.POINT_BEHIND_CAMERA
    )


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("paper-case1", {}),
        ("paper-case1", {"controller.jacobian": "mono_current"}),
        ("paper-case1", {"controller.jacobian": "mono_estimated"}),
        ("paper-experiment", {"robot": "scara_kinematic"}),
        ("paper-experiment", {}),
        ("paper-experiment-rendered", {}),
    ],
)
def test_the_readme_pictures_name_every_system_of_each_loop(name, overrides):
    from pathlib import Path

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    section = readme.split("\n## The loops\n", 1)[1].split("\n## ", 1)[0]
    words = set(re.findall(r"[a-z_]+", section))
    loop = build_loop(load_scenario(name).with_overrides(overrides), loggers=False)
    names = {system.get_name() for system in loop.diagram.GetSystems()}
    assert names - words == set()
    # The chain camera -> feature extraction -> controller, in every loop.
    extractor = loop.feature_extraction
    assert extractor.get_name() == "feature_extraction"
    assert loop.camera.get_name() in ("stereo_camera", "mono_camera")


def _pydrake_frees_python_systems() -> bool:
    """Whether this pydrake can free a Diagram that holds a Python system at all (1.51 cannot:
    every such Diagram lives until the process ends; later releases can)."""
    import gc
    import weakref

    from pydrake.systems.framework import DiagramBuilder, LeafSystem

    class Empty(LeafSystem):
        pass

    builder = DiagramBuilder()
    builder.AddSystem(Empty())
    diagram = weakref.ref(builder.Build())
    del builder
    gc.collect()
    return diagram() is None


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("paper-case2", {}),
        ("paper-case2", {"controller.jacobian": "mono_estimated"}),
        (
            "paper-case2",
            {"camera.sensor": {"width": 1920, "height": 1440}, "measurement.pixel_noise_std": 0.5},
        ),
        ("paper-experiment", {"robot": "scara_kinematic", "controller.latency": 0.0}),
        ("paper-experiment", {}),
    ],
    ids=["free_camera", "mono_estimated", "noise", "scara_kinematic", "scara_dynamic"],
)
def test_a_dropped_loop_is_freed(name, overrides):
    """Nothing of ours keeps a built loop alive once dropped (systems.cache: no cache entry
    makes its system immortal), so a long sweep in one process does not grow."""
    import gc
    import weakref

    if not _pydrake_frees_python_systems():
        pytest.skip("this pydrake never frees a Diagram holding a Python system")
    scenario = load_scenario(name).with_overrides(overrides)
    X_errs = [RigidTransform()] * 3 if batches(scenario) else None
    loop = build_loop(scenario, X_errs=X_errs)
    systems = [weakref.ref(system) for system in loop.diagram.GetSystems()]
    del loop
    gc.collect()
    assert [s().get_name() for s in systems if s() is not None] == []
