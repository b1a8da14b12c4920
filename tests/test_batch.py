"""The batch loop against its oracle: every sample equals its own single ``simulate`` run.

Each configuration runs one batch of initial errors (seeded random ones and starts chosen to fail:
a point behind the camera, a rank refusal, a feature leaving a finite sensor, divergence with a
large gain, a rotation about the optical axis that drives a point behind a monocular camera) and
compares every sample with ``simulate(scenario.with_initial_error(X_err))``: poses, twists and
features at every step to 1e-9 (mono_estimated, whose pose estimates converge to round-off: 1e-8),
the status, the step at which it stopped; after that step the sample stays where it stopped with a
zero twist. The batch is the single loop's own Diagram built for B samples (``loop.build_loop``
with ``X_errs``), so these tests check that the laws' batched evaluation (vectorised kernels, the
batched solve) equals their one-sample evaluation, and that each sample's measurement draws are
its own.
"""

import dataclasses

import numpy as np
import pytest
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_ibvs import geometry
from drake_ibvs.conventions import JacobianKind, Status
from drake_ibvs.loop import build_loop
from drake_ibvs.scenarios import (
    AdaptiveGainConfig,
    CalibrationConfig,
    MeasurementConfig,
    SensorConfig,
    load_scenario,
)
from drake_ibvs.simulation import simulate, simulate_batch

TOLERANCE = 1e-9
ESTIMATED_TOLERANCE = 1e-8  # mono_estimated: the pose estimates converge to round-off
KINDS = list(JacobianKind)
# mono_estimated's batched pose estimator costs seconds per case: the slow tier runs it.
TIERED_KINDS = [
    pytest.param(k, marks=pytest.mark.slow) if k is JacobianKind.MONO_ESTIMATED else k
    for k in KINDS
]


def random_errors(seed, count, translation=0.15, rotation_deg=25.0):
    rng = np.random.default_rng(seed)
    return [
        RigidTransform(
            RollPitchYaw(np.radians(rng.normal(0.0, rotation_deg, 3))),
            rng.normal(0.0, translation, 3),
        )
        for _ in range(count)
    ]


def error(translation, rpy_deg=(0.0, 0.0, 0.0)):
    return RigidTransform(RollPitchYaw(np.radians(rpy_deg)), translation)


# Starts chosen to fail in the paper's case 2 (X_err in the goal camera frame, target 0.5 m ahead).
PAPER_ERROR = error([-0.15, -0.15, -0.45], [20, 20, 20])
BEHIND_AT_START = error([0.0, 0.0, 0.6])  # the camera moved past the target
SPIN = error([0.0, 0.0, -0.2], [0, 0, 160])  # mono_desired drives a point behind the camera
AT_GOAL = RigidTransform()


def scenario_variant(
    kind,
    *,
    latency=0.0,
    sensor=None,
    calibration=None,
    gain=None,
    rank_tolerance=None,
    duration=8.0,
    measurement=None,
    adaptive_gain=None,
):
    """paper-case2 with these changes; ``latency`` as a fraction of the period T."""
    scenario = load_scenario("paper-case2").with_jacobian(kind)
    controller = dataclasses.replace(
        scenario.controller, latency=latency * scenario.controller.period, latency_periods=0
    )
    if gain is not None:
        controller.gain = gain
    if rank_tolerance is not None:
        controller.rank_tolerance = rank_tolerance
    controller.adaptive_gain = adaptive_gain
    scenario = dataclasses.replace(scenario, controller=controller, duration=duration)
    if sensor is not None:
        scenario.camera = dataclasses.replace(scenario.camera, sensor=sensor)
    if calibration is not None:
        scenario.calibration = calibration
    if measurement is not None:
        scenario.measurement = measurement
    return scenario


# A 24 mm x 20 mm sensor: the goal image spans 0..6.4 mm in x and y, so it is in view; wide
# random starts leave it (at the start or on the way).
SENSOR = SensorConfig(width=2400, height=2000, pixel_size=1e-5)
CALIBRATION = CalibrationConfig(focal_length=0.016 * 1.1, baseline=0.130 * 0.9)

# Worst differences seen, per configuration (printed with -s; the report quotes them).
WORST = {}


def assert_same_outcome(batch, b, single, label):
    """The batch's classification of sample b is the single run's (outcome.classify)."""
    assert batch.statuses[b] is single.status, (label, b)
    for batched, expected in (
        (batch.contraction_rates[b], single.contraction_rate),
        (batch.times_to_tolerance[b], single.time_to_tolerance),
    ):
        if expected is None:
            assert np.isnan(batched), (label, b)
        else:
            np.testing.assert_allclose(batched, expected, rtol=1e-7, atol=1e-9, err_msg=label)


def with_seed(scenario, seed):
    measurement = dataclasses.replace(scenario.measurement, seed=int(seed))
    return dataclasses.replace(scenario, measurement=measurement)


def assert_batch_equals_single(scenario, X_errs, label, seeds=None):
    """Each sample b of the batch equals ``simulate`` from ``X_errs[b]`` (with ``seeds[b]`` as
    its measurement seed)."""
    tolerance = ESTIMATED_TOLERANCE if scenario.jacobian_kind.estimates_depths else TOLERANCE
    # The whole trajectories: a batch that runs converged samples on, as simulate does.
    batch = simulate_batch(scenario, X_errs, histories=True, stop_converged=False, seeds=seeds)
    # A sweep's batch stops each sample once it has converged: the same outcomes.
    stopping = simulate_batch(scenario, X_errs, seeds=seeds)
    worst = 0.0
    for b, X_err in enumerate(X_errs):
        sample = scenario if seeds is None else with_seed(scenario, seeds[b])
        single = simulate(sample.with_initial_error(X_err))
        k = single.steps
        assert_same_outcome(batch, b, single, label)
        assert_same_outcome(stopping, b, single, label)
        assert batch.steps[b] == k, (label, b)
        if single.status is Status.CONVERGED and not scenario.measurement.is_active:
            assert stopping.steps[b] * scenario.controller.period == single.time_to_tolerance
        else:  # a noisy run converges when it stays at the floor to the end: never stopped early
            assert stopping.steps[b] == k, (label, b)
        for name, batched, expected in (
            ("x_WC", batch.x_WC[: k + 1, b], single.x_WC),
            ("twists", batch.twists[: k + 1, b], single.twists),
            ("features", batch.features[: k + 1, b], single.features),
        ):
            difference = float(np.max(np.abs(batched - expected)))
            assert difference <= tolerance, (label, b, name, difference)
            worst = max(worst, difference)
        if single.joint_positions is not None:
            difference = float(
                np.max(np.abs(batch.joint_positions[: k + 1, b] - single.joint_positions))
            )
            assert difference <= tolerance, (label, b, "joint_positions", difference)
            worst = max(worst, difference)
            assert batch.joint_limit_hits[b] == single.joint_limit_hits, (label, b)
        # Stopped samples stay where they stopped, with a zero twist.
        np.testing.assert_array_equal(
            batch.x_WC[k + 1 :, b], np.broadcast_to(batch.x_WC[k, b], batch.x_WC[k + 1 :, b].shape)
        )
        np.testing.assert_array_equal(batch.twists[k + 1 :, b], 0.0)
        np.testing.assert_allclose(batch.final_x_WC[b], single.x_WC[-1], rtol=0, atol=tolerance)
        np.testing.assert_allclose(
            [batch.initial_error_norms[b], batch.final_error_norms[b]],
            [single.initial_error_norm, single.final_error_norm],
            rtol=1e-9,
            atol=1e-15,
        )
    WORST[label] = worst
    print(f"{label}: worst difference {worst:.2e}, statuses {sorted(set(batch.statuses))}")
    return batch


# Latencies as fractions of T: none, the paper's experiment's 36 ms of 50 ms, one whole period.
LATENCIES = [0.0, 0.72, 1.0]


@pytest.mark.parametrize("latency", LATENCIES)
@pytest.mark.parametrize("kind", TIERED_KINDS, ids=lambda k: k.value)
def test_batch_equals_single_runs(kind, latency):
    X_errs = [PAPER_ERROR, BEHIND_AT_START, SPIN, AT_GOAL, *random_errors(1, 6)]
    batch = assert_batch_equals_single(
        scenario_variant(kind, latency=latency), X_errs, f"{kind.value}-latency{latency}"
    )
    # A start behind the camera is never run (infeasible_start, no step).
    assert batch.statuses[1] is Status.INFEASIBLE_START and batch.steps[1] == 0
    assert batch.statuses[3] is Status.CONVERGED


@pytest.mark.parametrize("kind", TIERED_KINDS, ids=lambda k: k.value)
def test_batch_equals_single_runs_with_a_finite_sensor(kind):
    # A rotation of 120 deg about the optical axis: in view at the start, mono_desired's path
    # leaves the sensor on the way.
    turn = error([0.0, 0.0, -0.2], [0, 0, 120])
    X_errs = [
        PAPER_ERROR,
        BEHIND_AT_START,
        turn,
        *random_errors(2, 8, translation=0.2, rotation_deg=30),
    ]
    batch = assert_batch_equals_single(
        scenario_variant(kind, sensor=SENSOR), X_errs, f"{kind.value}-sensor"
    )
    # Starts out of the sensor's view are infeasible (never run); the others may leave it later.
    assert Status.INFEASIBLE_START in batch.statuses
    if kind is JacobianKind.MONO_DESIRED:
        assert batch.statuses[2] is Status.FEATURE_OUT_OF_VIEW and batch.steps[2] > 0


@pytest.mark.parametrize("latency", [0.0, 0.3])
@pytest.mark.parametrize("kind", TIERED_KINDS, ids=lambda k: k.value)
def test_batch_equals_single_runs_with_calibration_errors(kind, latency):
    X_errs = [PAPER_ERROR, SPIN, *random_errors(3, 5)]
    assert_batch_equals_single(
        scenario_variant(kind, latency=latency, calibration=CALIBRATION),
        X_errs,
        f"{kind.value}-calibration-latency{latency}",
    )


@pytest.mark.parametrize("kind", [JacobianKind.STEREO, JacobianKind.MONO_DESIRED], ids=str)
def test_batch_equals_single_runs_diverging_with_a_large_gain(kind):
    # lambda T = 2.25: the linearised loop's eigenvalue 1 - lambda T = -1.25 is outside the unit
    # circle. Small initial errors keep the divergence near the linear regime, where round-off
    # grows as the error does (at most divergence_ratio = 100 before the loop stops). Large
    # excursions at this gain are chaotic (twists of 1e3 rad/s and more): there, 1e-16 apart
    # grows to 1e-6 within 30 steps, whatever the implementation, so they are not compared.
    X_errs = [PAPER_ERROR, *random_errors(4, 6, translation=0.002, rotation_deg=0.2)]
    batch = assert_batch_equals_single(
        scenario_variant(kind, gain=45.0), X_errs, f"{kind.value}-gain45"
    )
    assert all(status is not Status.CONVERGED for status in batch.statuses)
    assert Status.DIVERGED in batch.statuses


@pytest.mark.parametrize("kind", [JacobianKind.STEREO, JacobianKind.MONO_CURRENT], ids=str)
def test_batch_equals_single_runs_with_rank_refusals(kind):
    # sigma_min / sigma_max is about 8e-4 for a 2 m retreat and 3e-3 for 1 m: 1e-3 refuses some.
    X_errs = [error([0.0, 0.0, -z]) for z in (1.0, 1.5, 2.0, 3.0)] + random_errors(5, 3)
    batch = assert_batch_equals_single(
        scenario_variant(kind, rank_tolerance=1e-3), X_errs, f"{kind.value}-rank"
    )
    assert Status.SINGULAR_JACOBIAN in batch.statuses


def test_batch_of_mono_camera_with_calibration_and_latency_and_sensor():
    X_errs = [PAPER_ERROR, *random_errors(6, 6, translation=0.2, rotation_deg=30)]
    assert_batch_equals_single(
        scenario_variant(
            JacobianKind.MONO_MEAN, latency=0.5, sensor=SENSOR, calibration=CALIBRATION
        ),
        X_errs,
        "mono_mean-everything",
    )


def test_batch_stops_when_every_sample_has_stopped():
    scenario = scenario_variant(JacobianKind.STEREO, sensor=SENSOR, duration=20.0)
    X_errs = [BEHIND_AT_START, error([0.6, 0.0, 0.0])]  # behind; out of view at the start
    result = simulate_batch(scenario, X_errs, histories=True)
    # Behind the camera, or out of view, at the start: infeasible starts, never run.
    assert result.statuses == [Status.INFEASIBLE_START, Status.INFEASIBLE_START]
    assert result.steps.tolist() == [0, 0]
    assert len(result.times) == 1
    # One sample stops at the start, one diverges later: the run ends where the last one stops.
    diverging = scenario_variant(JacobianKind.STEREO, gain=45.0, duration=20.0)
    result = simulate_batch(diverging, [BEHIND_AT_START, error([0.001, 0.0, 0.0])], histories=True)
    assert result.statuses == [Status.INFEASIBLE_START, Status.DIVERGED]
    assert 0 < result.steps[1] < 400
    assert len(result.times) == result.steps[1] + 1


def test_batch_result_without_histories_matches_with():
    scenario = scenario_variant(JacobianKind.STEREO)
    X_errs = random_errors(7, 4)
    with_histories = simulate_batch(scenario, X_errs, histories=True)
    without = simulate_batch(scenario, X_errs)
    assert without.x_WC is None
    np.testing.assert_array_equal(without.final_x_WC, with_histories.final_x_WC)
    np.testing.assert_array_equal(without.status_codes, with_histories.status_codes)
    assert without.trajectory_steps == with_histories.steps.sum()


def test_batch_loop_refuses_the_dynamic_scara_and_rendered_vision():
    for name in ("paper-experiment", "paper-experiment-rendered"):
        with pytest.raises(NotImplementedError):
            build_loop(load_scenario(name), X_errs=[RigidTransform(), RigidTransform()])
        # One sample is the single loop itself.
        assert build_loop(load_scenario(name), X_errs=[RigidTransform()]).batch_size == 1


def test_initial_errors_as_homogeneous_matrices():
    scenario = scenario_variant(JacobianKind.MONO_CURRENT, duration=1.0)
    X_errs = [PAPER_ERROR, *random_errors(9, 3)]
    from_transforms = simulate_batch(scenario, X_errs)
    from_matrices = simulate_batch(scenario, np.array([X.GetAsMatrix4() for X in X_errs]))
    np.testing.assert_array_equal(from_matrices.final_x_WC, from_transforms.final_x_WC)


# ---- measurement models and the adaptive gain --------------------------------------------------------

NOISE = MeasurementConfig(noise_std=5e-6, seed=11)
QUANTIZED = MeasurementConfig(noise_std=2e-6, quantize=True, seed=12)
DROPPED = MeasurementConfig(noise_std=1e-6, dropout_probability=0.2, seed=13)
ADAPTIVE = AdaptiveGainConfig(at_zero=4.0, at_infinity=0.4, slope_at_zero=30.0)
ADAPTIVE_IMAGE = AdaptiveGainConfig(
    at_zero=4.0, at_infinity=0.4, slope_at_zero=30.0, argument="image_error"
)


@pytest.mark.parametrize("kind", TIERED_KINDS, ids=lambda k: k.value)
def test_batch_equals_single_runs_with_measurement_noise(kind):
    X_errs = [PAPER_ERROR, SPIN, AT_GOAL, *random_errors(13, 4)]
    assert_batch_equals_single(
        scenario_variant(kind, measurement=NOISE), X_errs, f"{kind.value}-noise"
    )


@pytest.mark.parametrize("kind", [JacobianKind.STEREO, JacobianKind.MONO_ESTIMATED], ids=str)
def test_batch_equals_single_runs_with_quantisation_and_dropped_frames(kind):
    X_errs = [PAPER_ERROR, *random_errors(14, 4, translation=0.1, rotation_deg=15)]
    assert_batch_equals_single(
        scenario_variant(kind, sensor=SENSOR, measurement=QUANTIZED),
        X_errs,
        f"{kind.value}-quantized",
    )
    assert_batch_equals_single(
        scenario_variant(kind, latency=0.72, measurement=DROPPED),
        X_errs,
        f"{kind.value}-dropped-latency",
    )


@pytest.mark.parametrize("adaptive", [ADAPTIVE, ADAPTIVE_IMAGE], ids=["twist", "image_error"])
@pytest.mark.parametrize("kind", TIERED_KINDS, ids=lambda k: k.value)
def test_batch_equals_single_runs_with_an_adaptive_gain(kind, adaptive):
    X_errs = [PAPER_ERROR, AT_GOAL, *random_errors(15, 4)]
    assert_batch_equals_single(
        scenario_variant(kind, adaptive_gain=adaptive, latency=0.3),
        X_errs,
        f"{kind.value}-adaptive-{adaptive.argument}",
    )


def test_each_sample_draws_from_its_own_seed_whatever_the_batch():
    """Sample b with seed s_b equals its single run with measurement.seed = s_b, and the same
    sample in another batch (another size, order, chunk) draws the same noise."""
    scenario = scenario_variant(JacobianKind.STEREO, measurement=DROPPED, duration=3.0)
    X_errs = random_errors(16, 5)
    seeds = [7, 123456789, 2**32 - 1, 0, 42]
    whole = assert_batch_equals_single(scenario, X_errs, "seeds", seeds=seeds)
    reordered = simulate_batch(
        scenario, X_errs[::-1][:3], histories=True, stop_converged=False, seeds=seeds[::-1][:3]
    )
    for j, b in enumerate((4, 3, 2)):
        np.testing.assert_array_equal(reordered.features[:, j], whole.features[:, b])
    # Distinct seeds give distinct noise (the samples are not copies of one draw).
    same_start = simulate_batch(
        scenario, [PAPER_ERROR] * 3, histories=True, stop_converged=False, seeds=[1, 2, 1]
    )
    assert np.array_equal(same_start.features[:, 0], same_start.features[:, 2])
    assert not np.array_equal(same_start.features[:, 0], same_start.features[:, 1])


# ---- the kinematic SCARA ----------------------------------------------------------------------------


def scara_variant(kind, *, law="consistent", latency=0.0, gain=3.0, calibration=None):
    """paper-experiment on the kinematic SCARA; ``latency`` as a fraction of the period T."""
    base = load_scenario("paper-experiment").with_jacobian(kind)
    period = base.controller.period
    scenario = dataclasses.replace(
        base,
        robot="scara_kinematic",
        duration=5.0,
        scara=dataclasses.replace(base.scara, law=law),
        controller=dataclasses.replace(
            base.controller, gain=gain, latency=latency * period, latency_periods=0
        ),
    )
    if calibration is not None:
        scenario.calibration = calibration
    return scenario


def scara_errors(seed, count):
    """Reachable starts of the paper's experiment: x, y, z within 5 cm, yaw within 30 deg."""
    rng = np.random.default_rng(seed)
    return [
        RigidTransform(RollPitchYaw(0.0, 0.0, rng.uniform(-0.5, 0.5)), rng.uniform(-0.05, 0.05, 3))
        for _ in range(count)
    ]


# Starts of the experiment (X_err in the goal camera frame; the quill's range is 0..0.33 m, 0.18 m
# at the scenario's start): a stretched arm, and large rotations about the optical axis that drive
# the quill into its upper limit on the way (stereo and mono_desired retreat and come back).
SCARA_STARTS = [
    error([0.15, 0.0, 0.0]),  # the arm stretched: its Jacobian is singular at the start
    error([0.0, 0.0, -0.12], [0, 0, 160]),
    error([0.0, 0.0, -0.12], [0, 0, 172]),
    error([0.0, 0.0, 0.14]),
]
SCARA_CALIBRATION = CalibrationConfig(
    focal_length=0.016 * 1.15,
    baseline=0.130 * 0.85,
    head_mounting_error=Transform(
        translation=[0.004, -0.003, 0.002], rotation=Rotation(RollPitchYaw(0, 0, 0.05))
    ),
)


@pytest.mark.parametrize("latency", LATENCIES)
@pytest.mark.parametrize("kind", TIERED_KINDS, ids=lambda k: k.value)
def test_kinematic_scara_batch_equals_single_runs(kind, latency):
    batch = assert_batch_equals_single(
        scara_variant(kind, latency=latency),
        [*SCARA_STARTS, *scara_errors(10, 4)],
        f"scara-{kind.value}-latency{latency}",
    )
    assert batch.statuses[0] is Status.ARM_SINGULARITY and batch.steps[0] == 0


def test_kinematic_scara_batch_hits_joint_limits_as_single_runs_do():
    batch = assert_batch_equals_single(
        scara_variant(JacobianKind.MONO_DESIRED), SCARA_STARTS, "scara-mono_desired-limits"
    )
    assert Status.JOINT_LIMIT in batch.statuses
    assert batch.joint_limit_hits.max() > 0


@pytest.mark.parametrize("kind", [JacobianKind.STEREO, JacobianKind.MONO_CURRENT], ids=str)
def test_kinematic_scara_batch_with_calibration_and_mounting_errors(kind):
    assert_batch_equals_single(
        scara_variant(kind, calibration=SCARA_CALIBRATION),
        [*SCARA_STARTS[1:], *scara_errors(11, 4)],
        f"scara-{kind.value}-calibration",
    )


# Not mono_estimated here: the experiment's three points fit any noisy image exactly (P3P), and the
# estimate's sensitivity to its input amplifies the batched solve's round-off (a 4e-11 m/s twist
# difference at the first step grows to 3e-4 m within 25 steps, measured); its noise-free SCARA
# runs and its noisy four-point runs are compared above.
@pytest.mark.parametrize("kind", [JacobianKind.STEREO, JacobianKind.MONO_CURRENT], ids=str)
def test_kinematic_scara_batch_with_noise_and_an_adaptive_gain(kind):
    scenario = dataclasses.replace(
        scara_variant(kind, latency=0.72), measurement=dataclasses.replace(NOISE)
    )
    scenario.controller = dataclasses.replace(scenario.controller, adaptive_gain=ADAPTIVE)
    assert_batch_equals_single(
        scenario, [*SCARA_STARTS[1:], *scara_errors(17, 3)], f"scara-{kind.value}-noise-adaptive"
    )


def test_kinematic_scara_batch_with_the_naive_law():
    # The naive law's large rotations (with its velocity scaling and joint stops) amplify
    # round-off about 1e5-fold within 40 steps (two SVD implementations end 2e-7 apart), so its
    # starts here are the moderate ones.
    assert_batch_equals_single(
        scara_variant(JacobianKind.STEREO, law="naive"),
        [SCARA_STARTS[0], SCARA_STARTS[3], *scara_errors(12, 5)],
        "scara-naive",
    )


def test_kinematic_scara_batch_with_an_unreachable_goal():
    tilt = RotationMatrix.MakeXRotation(np.radians(8.0))
    scenario = dataclasses.replace(
        scara_variant(JacobianKind.STEREO),
        desired=Transform(translation=[0.0, 0.0, 0.5], rotation=Rotation(RollPitchYaw(tilt))),
    )
    # Starts untilted (reachable): each error undoes the goal's tilt.
    X_errs = [
        RigidTransform(tilt @ RotationMatrix.MakeZRotation(yaw), translation)
        for yaw, translation in [(0.0, [0.02, 0.02, 0.03]), (0.3, [-0.03, 0.01, 0.0])]
    ]
    batch = assert_batch_equals_single(scenario, X_errs, "scara-unreachable")
    assert batch.statuses == [Status.UNREACHABLE, Status.UNREACHABLE]


# ---- the geometry's batch forms against the single forms ----------------------------------------


def test_geometry_batch_forms_equal_the_single_forms():
    rng = np.random.default_rng(8)
    B, n, f, d = 40, 5, 0.016, 0.13
    x = rng.normal(size=(B, 7))
    x[:, :4] /= np.linalg.norm(x[:, :4], axis=1, keepdims=True)
    V = rng.normal(size=(B, 6))
    V[: B // 2, 3:] *= 1e-5  # the small-angle series for half the samples
    p_WP = rng.normal(size=(n, 3))

    def check(batched, singles):
        np.testing.assert_allclose(batched, np.array(singles), rtol=1e-14, atol=1e-15)

    check(
        geometry.integrate_body_twist_batch(x, V, 0.05),
        [geometry.integrate_body_twist(a, b, 0.05) for a, b in zip(x, V, strict=True)],
    )
    p_CP = geometry.points_in_camera_batch(x, p_WP)
    check(p_CP, [geometry.points_in_camera(a, p_WP) for a in x])
    p_CP[:, :, 2] += 5.0  # in front
    s = geometry.stereo_project_batch(p_CP, f, d)
    check(s, [geometry.stereo_project(p, f, d) for p in p_CP])
    check(
        geometry.stereo_image_jacobian_batch(s, f, d),
        [geometry.stereo_image_jacobian(si, f, d) for si in s],
    )
    m = geometry.mono_project_batch(p_CP, f)
    check(m, [geometry.mono_project(p, f) for p in p_CP])
    Z = p_CP[:, :, 2]
    check(
        geometry.mono_interaction_matrix_batch(m, Z, f),
        [geometry.mono_interaction_matrix(mi, zi, f) for mi, zi in zip(m, Z, strict=True)],
    )
    J = np.array(geometry.stereo_image_jacobian_batch(s, f, d))
    J[0, :, 2] = 0.0  # rank deficient: refused
    J[1, :, 0] *= 1e-3  # ill-conditioned (cond > 1e4): solved by the SVD, not the normal equations
    e = rng.normal(size=(B, 4 * n)) * 1e-3
    E, ok = geometry.pseudo_inverse_apply_batch(J, e, 1e-6)
    assert not ok[0] and ok[1:].all()
    np.testing.assert_array_equal(E[0], 0.0)
    assert geometry.pseudo_inverse_apply(J[0], e[0], 1e-6) is None
    singles = [
        geometry.pseudo_inverse_apply(Ji, ei, 1e-6) for Ji, ei in zip(J[1:], e[1:], strict=True)
    ]
    np.testing.assert_allclose(E[1:], np.array(singles), rtol=1e-10, atol=1e-14)


def test_a_batch_start_at_the_goal_converges_as_the_single_run_does(case1):
    """Both loops take the divergence threshold from ``outcome.divergence_threshold`` (a start at
    the goal has a zero initial error: the floor keeps the threshold above zero)."""
    from pydrake.common.schema import Transform

    scenario = dataclasses.replace(case1, initial_error=Transform(), duration=1.0)
    single = simulate(scenario)
    batch = simulate_batch(scenario, [RigidTransform()])
    assert single.status is Status.CONVERGED
    assert batch.status_codes[0] == Status.CONVERGED


@pytest.mark.parametrize("name", ["paper-case1", "paper-experiment"])
def test_a_batch_of_one_sample_keeps_its_histories(name):
    """B = 1 with histories (the dynamic SCARA's only batch): its logs are Drake's read-only
    views, which the batch copies before it zeroes the twists after a stop."""
    scenario = dataclasses.replace(load_scenario(name), duration=2.0)
    X_err = scenario.initial_error.GetDeterministicValue()
    single = simulate(scenario.with_initial_error(X_err))
    for stop_converged in (True, False):
        batch = simulate_batch(scenario, [X_err], histories=True, stop_converged=stop_converged)
        assert batch.statuses == [single.status] and batch.steps[0] == single.steps
        for batched, expected in (
            (batch.x_WC[:, 0], single.x_WC),
            (batch.twists[:, 0], single.twists),
            (batch.features[:, 0], single.features),
        ):
            np.testing.assert_allclose(batched, expected, rtol=0, atol=1e-12)
