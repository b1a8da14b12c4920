"""Measurement models of the geometric feature extraction (scenario section ``measurement``).

Oracles: the noise's sample statistics against its stated sigma (chi-square and normal bounds),
rounding to pixel centres (at most half a pixel, variance pixel^2 / 12), the dropout frequency
against a binomial bound, determinism per (seed, k), a dropped frame's twist equal to the previous
sample's, and the noise-floor rule of the classification (a loop at rest at the goal measures an
error about sigma sqrt(nf)).
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_ibvs import load_scenario, simulate
from drake_ibvs.conventions import Status
from drake_ibvs.geometry import ImageSensor
from drake_ibvs.loop import build_loop
from drake_ibvs.outcome import NOISE_FLOOR_MULTIPLE, classify_history, error_floor, noise_norm
from drake_ibvs.scenarios import ScenarioError
from drake_ibvs.systems.feature_extraction import GeometricFeatureExtractor_, MeasurementModel

T = 0.05
SENSOR = ImageSensor(640, 480, 10e-6)


def measured(model: MeasurementModel, image_points, steps, stereo=True, status=0.0):
    """The extractor's (features, status, dropped) at t_k = k T for k in ``steps``."""
    n = len(image_points) // (4 if stereo else 2)
    extractor = GeometricFeatureExtractor_[float](n, stereo, model)
    context = extractor.CreateDefaultContext()
    extractor.GetInputPort("image_points").FixValue(context, image_points)
    extractor.GetInputPort("image_status").FixValue(context, [status])
    rows = []
    for k in steps:
        context.SetTime(k * T)
        rows.append(extractor.GetOutputPort("features").Eval(context).copy())
    return np.array(rows), extractor


def true_features(extractor, image_points):
    """The features of an exact extractor (same reordering)."""
    exact = GeometricFeatureExtractor_[float](extractor.num_points, extractor.stereo)
    context = exact.CreateDefaultContext()
    exact.GetInputPort("image_points").FixValue(context, image_points)
    exact.GetInputPort("image_status").FixValue(context, [0.0])
    return exact.GetOutputPort("features").Eval(context)


def test_noise_has_the_stated_standard_deviation_and_no_bias():
    """2000 samples of 16 coordinates: the sample variance / sigma^2 is within the chi-square
    99.99 % bounds (normal approximation, 32000 degrees of freedom), the mean within 4 sigma / sqrt
    N, and the lag-1 correlation of the sequence below 4 / sqrt(N)."""
    sigma = 2e-5
    points = np.random.default_rng(0).normal(0, 2e-3, 16)
    rows, extractor = measured(MeasurementModel(noise_std=sigma, period=T), points, range(2000))
    errors = rows - true_features(extractor, points)
    N = errors.size
    ratio = errors.var() / sigma**2
    assert abs(ratio - 1.0) < 4.0 * math.sqrt(2.0 / N)
    assert abs(errors.mean()) < 4.0 * sigma / math.sqrt(N)
    lag = np.corrcoef(errors[1:].ravel(), errors[:-1].ravel())[0, 1]
    assert abs(lag) < 4.0 / math.sqrt(N)


def test_the_draws_depend_on_seed_and_sample_only():
    points = np.random.default_rng(1).normal(0, 2e-3, 8)
    model = MeasurementModel(noise_std=1e-5, dropout_probability=0.3, seed=5, period=T)
    forward, _ = measured(model, points, range(50), stereo=False)
    # The same samples asked in another order give the same values (no generator state).
    backward, _ = measured(model, points, reversed(range(50)), stereo=False)
    np.testing.assert_array_equal(forward, backward[::-1])
    other, _ = measured(
        MeasurementModel(noise_std=1e-5, seed=6, period=T), points, range(50), stereo=False
    )
    assert np.all(np.abs(other - forward).max(axis=1) > 0.0)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.booleans())
def test_quantized_points_sit_at_pixel_centres_within_half_a_pixel(seed, stereo):
    points = np.random.default_rng(seed).uniform(-2e-3, 2e-3, 16 if stereo else 8)
    model = MeasurementModel(sensor=SENSOR, quantize=True, period=T)
    rows, extractor = measured(model, points, [0, 7], stereo=stereo)
    exact = true_features(extractor, points)
    pixels = SENSOR.pixels_of_features(rows[0], stereo)  # the indices of the pixels' centres
    np.testing.assert_allclose(pixels, np.round(pixels), atol=1e-6)
    assert np.abs(rows[0] - exact).max() <= 0.5 * SENSOR.pixel_size * (1 + 1e-9)
    np.testing.assert_array_equal(rows[0], rows[1])  # rounding alone draws nothing


def test_rounding_error_has_the_uniform_variance():
    """Points spread over many pixels: the rounding error's variance is pixel^2 / 12 (uniform over
    a pixel), which is what ``coordinate_std`` and the noise floor use."""
    points = np.random.default_rng(2).uniform(-2e-3, 2e-3, 4000)
    model = MeasurementModel(sensor=SENSOR, quantize=True, period=T)
    rows, extractor = measured(model, points, [0], stereo=False)
    errors = rows[0] - true_features(extractor, points)
    assert errors.var() == pytest.approx(SENSOR.pixel_size**2 / 12.0, rel=0.1)
    assert model.coordinate_std() == pytest.approx(SENSOR.pixel_size / math.sqrt(12.0))


def test_dropped_frames_occur_at_the_stated_rate_never_first_and_deliver_nothing_new():
    p = 0.25
    model = MeasurementModel(noise_std=1e-5, dropout_probability=p, seed=9, period=T)
    dropped = np.array([model.draws(k, 8)[0] for k in range(4000)])
    assert not dropped[0]
    n = len(dropped) - 1
    assert abs(dropped[1:].mean() - p) < 4.0 * math.sqrt(p * (1 - p) / n)


def test_a_dropped_frame_holds_the_previous_command_in_the_loop():
    """paper-case1 with 30 % dropped frames: at every dropped sample the logged twist equals the
    previous sample's exactly, and the logged features repeat; elsewhere the law runs."""
    scenario = load_scenario("paper-case1").with_overrides(
        {"measurement.noise_std": 1e-6, "measurement.dropout_probability": 0.3, "duration": 5.0}
    )
    result = simulate(scenario)
    model = build_loop(scenario).feature_extraction.measurement
    dropped = np.array([model.draws(k, 1)[0] for k in range(result.steps + 1)])
    assert 0.2 < dropped.mean() < 0.4
    ks = np.flatnonzero(dropped)
    np.testing.assert_array_equal(result.twists[ks], result.twists[ks - 1])
    np.testing.assert_array_equal(result.features[ks], result.features[ks - 1])
    kept = np.flatnonzero(~dropped)[1:]
    assert np.all(np.abs(result.twists[kept] - result.twists[kept - 1]).max(axis=1) > 0.0)


def test_a_noisy_loop_settles_at_the_noise_floor():
    """Stereo at the paper's case 1 with 10 um noise on 16 coordinates: it converges (settles under
    3 sigma sqrt(nf)), and at rest the measured error's mean norm is the noise's expected norm
    sigma sqrt(nf - 1/2) (chi distribution) within 10 %; the true error is well below it (the loop
    filters the noise: lambda T = 0.05)."""
    sigma = 1e-5
    scenario = load_scenario("paper-case1").with_overrides({"measurement.noise_std": sigma})
    result = simulate(scenario)
    assert result.status is Status.CONVERGED
    nf = result.features.shape[1]
    assert noise_norm(scenario) == pytest.approx(sigma * math.sqrt(nf))
    assert error_floor(scenario) == pytest.approx(NOISE_FLOOR_MULTIPLE * sigma * math.sqrt(nf))
    steady = result.steady_state()
    assert steady["error_norm"]["mean"] == pytest.approx(sigma * math.sqrt(nf - 0.5), rel=0.1)
    assert steady["error_norm"]["max"] <= error_floor(scenario)
    tail = result.true_error_norms[-100:]
    assert np.sqrt(np.mean(tail**2)) < 0.5 * sigma * math.sqrt(nf)
    # The same scenario without noise converges at its tolerance, long after the noisy run
    # settled: noise is judged at the floor, not at 1e-6 of the initial error.
    exact = simulate(load_scenario("paper-case1"))
    assert exact.time_to_tolerance > result.time_to_tolerance


def test_settling_ignores_a_dip_below_the_floor_on_the_way():
    errors = np.array([1.0, 0.5, 0.05, 0.3, 0.2, 0.08, 0.07, 0.09])
    first = classify_history(Status.RUNNING, errors, T, 7, 0.1)
    settled = classify_history(Status.RUNNING, errors, T, 7, 0.1, settle=True)
    assert (first.status, first.end_step) == (Status.CONVERGED, 2)
    assert (settled.status, settled.end_step) == (Status.CONVERGED, 5)
    back_up = np.append(errors, 0.2)
    assert classify_history(Status.RUNNING, back_up, T, 8, 0.1, settle=True).status is not (
        Status.CONVERGED
    )


def test_the_same_seed_gives_the_same_run_and_the_summary_records_the_model():
    scenario = load_scenario("paper-case1").with_overrides(
        {"measurement.noise_std": 5e-6, "measurement.seed": 11, "duration": 2.0}
    )
    a, b = simulate(scenario), simulate(scenario)
    np.testing.assert_array_equal(a.x_WC, b.x_WC)
    summary = a.summary()
    assert summary["measurement"]["seed"] == 11 and summary["measurement"]["noise_std"] == 5e-6
    assert summary["steady_state"]["noise_norm"] == pytest.approx(5e-6 * 4.0)


def test_linearize_ignores_the_measurement_model():
    from drake_ibvs import linearize

    base = load_scenario("paper-case2")
    noisy = base.with_overrides({
        "measurement.noise_std": 1e-5,
        "measurement.dropout_probability": 0.2,
    })  # fmt: skip
    np.testing.assert_allclose(linearize(noisy).A, linearize(base).A, atol=1e-15)


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"measurement.noise_std": -1e-6}, "measurement.noise_std"),
        ({"measurement.noise_std": 1.0}, "measurement.noise_std"),
        ({"measurement.dropout_probability": 1.0}, "measurement.dropout_probability"),
        ({"measurement.pixel_noise_std": 0.5}, "measurement.pixel_noise_std"),  # no sensor
        ({"measurement.quantize": True}, "measurement.quantize"),  # no sensor
        ({"measurement.quantize": "yes"}, "measurement.quantize"),
        ({"measurement.seed": -1}, "measurement.seed"),
    ],
)
def test_bad_measurement_values_name_the_field(overrides, field):
    with pytest.raises(ScenarioError) as error:
        load_scenario("paper-case1").with_overrides(overrides)
    assert error.value.field == field


def test_rendered_vision_refuses_a_measurement_model():
    with pytest.raises(ScenarioError) as error:
        load_scenario("paper-experiment-rendered").with_overrides({"measurement.noise_std": 1e-6})
    assert error.value.field == "measurement"
