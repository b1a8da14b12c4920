"""How a run's outcome is judged: the error floors, the thresholds, and ``classify``.

One rule for every run, single or batched (``simulation``): a run's status comes from the
failure it stopped on (if any) and its history of image error norms e_k = ||s_k - s*||, judged
against the floor below which the loop cannot resolve the error (round-off, the measurement
noise's norm, the rendered features' resolution) and against the scenario's tolerance.
"""

import dataclasses
import math

import numpy as np

from drake_ibvs.conventions import Status, Vision
from drake_ibvs.laws.measurement import MeasurementModel
from drake_ibvs.scenarios import Scenario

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


def divergence_threshold(scenario: Scenario, initial_error_norm):
    """The error norm above which the loop stops as diverged: ``divergence_ratio`` times the
    initial error, or times the error floor for a start at the goal (float or array)."""
    return scenario.divergence_ratio * np.maximum(initial_error_norm, error_floor(scenario))


# The classification rule (documented in docs/reference/statuses.md; tests/stability/
# test_classification.py checks it against closed forms).
RATE_WINDOW_FRACTION = 0.25  # the contraction rate is fitted over the last quarter of the horizon
STALL_RATE = 0.01  # 1/s: slower than this (an e-fold in 100 s) is no progress
INFEASIBLE_AT_START = (
    Status.POINT_BEHIND_CAMERA,
    Status.FEATURE_OUT_OF_VIEW,
    Status.INVALID_DISPARITY,
)


@dataclasses.dataclass(frozen=True)
class Outcome:
    """How a run ended (``classify``).

    Attributes:
        status: the run's status.
        end_step: the sample k at which it was classified: the first sample at which it converged,
            the one it failed at, or the horizon N.
        final_error_ratio: e_k / e_0 at ``end_step`` (1 for a zero initial error).
        contraction_rate: the least-squares slope of log e_k against t_k over the rate window
            ending at ``end_step`` (1/s; negative when contracting); None before two samples.
        time_to_tolerance: when the error reaches the tolerance (s): measured (``end_step`` T)
            when converged, extrapolated at ``contraction_rate`` when converging, else None.
    """

    status: Status
    end_step: int
    final_error_ratio: float
    contraction_rate: float | None
    time_to_tolerance: float | None


def rate_window(horizon_steps: int) -> int:
    """W: the contraction rate is fitted over the samples end_step - W .. end_step (the last quarter
    of the horizon N, at least one step)."""
    return max(1, math.ceil(RATE_WINDOW_FRACTION * horizon_steps))


def convergence_threshold(initial_error: float, tolerance: float, floor: float) -> float:
    """The error norm at or below which a run has converged: ``tolerance`` of the initial error, or
    the floor (round-off, or the rendered features' resolution)."""
    return max(tolerance * initial_error, floor)


def _slope(t: np.ndarray, y: np.ndarray) -> float | None:
    if len(t) < 2:
        return None
    t = t - t.mean()
    return float(np.dot(t, y - y.mean()) / np.dot(t, t))


def classify(
    failure: Status,
    initial_error: float,
    tail: np.ndarray,
    end_step: int,
    period: float,
    horizon_steps: int,
    tolerance: float,
    goal_reachable: bool = True,
    joint_limit_hits: int = 0,
    floor: float = ROUND_OFF_FLOOR,
) -> Outcome:
    """A run's outcome from its measured behaviour (one rule for ``simulate`` and for batches).

    Args:
        failure: the failure status the loop stopped on at ``end_step``, or ``RUNNING``.
        initial_error: e_0, the initial error norm (m).
        tail: the error norms e_k of the samples ``end_step - len(tail) + 1 .. end_step``, at least
            the rate window (``rate_window(horizon_steps) + 1`` samples, fewer near the start).
        end_step: the sample at which the run is classified: the first sample whose error is at
            most ``convergence_threshold`` (a converged run; ``simulate`` runs on, a batch stops
            it), the sample a failure stopped it at, or the horizon N.
        period: T (s).
        horizon_steps: N, the scenario's duration in samples.
        tolerance, floor: see ``convergence_threshold``.
        goal_reachable: False when the SCARA cannot hold its head at the goal.
        joint_limit_hits: samples at which a joint was stopped at a position limit.

    The rule, in order:

    1. a failure at sample 0 that concerns the start's view (a point behind the camera, a feature
       out of a finite sensor, a non-positive disparity): ``infeasible_start``; any other failure:
       itself;
    2. the SCARA cannot hold its head at the goal: ``unreachable``;
    3. e_end at most the threshold: ``converged`` (time to tolerance: end_step T, measured);
    4. a joint stopped at a position limit on the way: ``joint_limit``;
    5. e_end above max(e_0, floor): ``diverged``;
    6. the rate r (least-squares slope of log e_k against t_k over the last W = ceil(N / 4)
       samples up to end_step) and the rate over the last half of that window both at most
       -``STALL_RATE``: ``converging``, with the time to tolerance t_end + log(threshold / e_end) / r
       (extrapolated); otherwise ``stalled`` (no steady progress).
    """
    tail = np.asarray(tail, dtype=float)
    final = float(tail[-1])
    ratio = final / initial_error if initial_error > 0 else 1.0
    window = rate_window(horizon_steps)
    ks = np.arange(end_step - len(tail) + 1, end_step + 1)
    keep = ks >= end_step - window
    ks, logs = ks[keep], np.log(np.maximum(tail[keep], 1e-300))
    rate = _slope(ks * period, logs)
    threshold = convergence_threshold(initial_error, tolerance, floor)

    def outcome(status, time_to_tolerance=None):
        return Outcome(status, int(end_step), float(ratio), rate, time_to_tolerance)

    if failure is not Status.RUNNING:
        if end_step == 0 and failure in INFEASIBLE_AT_START:
            return outcome(Status.INFEASIBLE_START)
        return outcome(failure)
    if not goal_reachable:
        return outcome(Status.UNREACHABLE)
    if final <= threshold:
        return outcome(Status.CONVERGED, end_step * period)
    if joint_limit_hits:
        return outcome(Status.JOINT_LIMIT)
    if final > max(initial_error, floor):
        return outcome(Status.DIVERGED)
    half = ks >= end_step - window // 2
    recent = _slope(ks[half] * period, logs[half])
    if rate is not None and recent is not None and max(rate, recent) <= -STALL_RATE:
        return outcome(Status.CONVERGING, end_step * period + math.log(threshold / final) / rate)
    return outcome(Status.STALLED)


def classify_history(
    failure: Status,
    error_norms: np.ndarray,
    period: float,
    horizon_steps: int,
    tolerance: float,
    goal_reachable: bool = True,
    joint_limit_hits: int = 0,
    floor: float = ROUND_OFF_FLOOR,
    settle: bool = False,
) -> Outcome:
    """``classify`` of a whole run's error history e_0..e_K (``simulate``'s): it ends at the first
    sample at or below the threshold (before any failure), else at its last sample K (the failure's,
    or the horizon).

    With ``settle`` (a run with measurement noise, whose error hovers at the noise floor): it ends
    at the first sample from which the error stays at or below the threshold to the end of the
    run (K included), so that a noise dip below the floor on the way does not count."""
    error_norms = np.asarray(error_norms, dtype=float)
    threshold = convergence_threshold(error_norms[0], tolerance, floor)
    # A failure is detected at the last sample; the same sample cannot also count as converged.
    searched = error_norms[:-1] if failure is not Status.RUNNING else error_norms
    if settle:
        above = np.flatnonzero(error_norms > threshold)
        first_settled = 0 if len(above) == 0 else int(above[-1]) + 1
        reached = np.arange(first_settled, len(searched))[:1]
    else:
        reached = np.flatnonzero(searched <= threshold)
    end_step = int(reached[0]) if len(reached) else len(error_norms) - 1
    if len(reached):
        failure = Status.RUNNING
    start = max(0, end_step - rate_window(horizon_steps))
    return classify(
        failure,
        float(error_norms[0]),
        error_norms[start : end_step + 1],
        end_step,
        period,
        horizon_steps,
        tolerance,
        goal_reachable,
        joint_limit_hits,
        floor,
    )


def horizon_steps(scenario: Scenario) -> int:
    """N: the scenario's duration in control samples."""
    return int(round(scenario.duration / scenario.controller.period))
