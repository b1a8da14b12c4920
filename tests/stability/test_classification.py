"""The run-length-free classification (``outcome.classify``) against outcomes known in closed
form, for ``simulate`` and for batches (one rule).

Oracles: in the linear regime (a small initial error) every pose mode of the sampled loop decays
as (1 - lambda T)^k, so the error's contraction rate is log(1 - lambda T) / T and it first reaches
the tolerance at k = ceil(log(tolerance) / log(1 - lambda T)); a run cut short on its way extrapolates
that time; a gain so small that the error cannot move is ``stalled``; sequences with a known shape
(geometric, constant, down then flat, growing) give their statuses exactly.
"""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.conventions import Status
from drake_ibvs.outcome import STALL_RATE, classify, classify_history, rate_window
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate, simulate_batch

PERIOD = 0.05
TOLERANCE = 1e-6
SMALL = RigidTransform(RollPitchYaw(np.radians([0.05, -0.03, 0.04])), [1e-3, -2e-3, 1.5e-3])


def case1(gain, duration=20.0, X_err=SMALL):
    scenario = load_scenario("paper-case1").with_initial_error(X_err)
    controller = dataclasses.replace(scenario.controller, gain=gain)
    return dataclasses.replace(scenario, controller=controller, duration=duration)


def linear_rate(gain):
    return math.log(1.0 - gain * PERIOD) / PERIOD


@pytest.mark.parametrize("gain", [0.5, 1.0, 2.0, 5.0])
def test_linear_regime_rate_and_time_to_tolerance_are_the_closed_forms(gain):
    scenario = case1(gain, duration=40.0)
    result = simulate(scenario)
    assert result.status is Status.CONVERGED
    np.testing.assert_allclose(result.contraction_rate, linear_rate(gain), rtol=2e-3)
    # The first sample at the tolerance, from the closed-form decay (one step of slack for the
    # nonlinear residual at the start).
    k = math.ceil(math.log(TOLERANCE) / math.log(1.0 - gain * PERIOD))
    assert abs(result.time_to_tolerance - k * PERIOD) <= PERIOD + 1e-12
    # The batch classifies identically, stopping the sample where it converged.
    batch = simulate_batch(scenario, [SMALL])
    assert batch.statuses == [Status.CONVERGED]
    assert batch.steps[0] * PERIOD == pytest.approx(result.time_to_tolerance, abs=1e-12)
    np.testing.assert_allclose(batch.contraction_rates[0], result.contraction_rate, rtol=1e-7)


@pytest.mark.parametrize("gain", [0.5, 1.0, 2.0])
def test_a_run_cut_short_is_converging_and_extrapolates_the_true_time(gain):
    full = simulate(case1(gain, duration=60.0))
    cut = simulate(case1(gain, duration=PERIOD * round(0.4 * full.time_to_tolerance / PERIOD)))
    assert full.status is Status.CONVERGED and cut.status is Status.CONVERGING
    np.testing.assert_allclose(cut.contraction_rate, linear_rate(gain), rtol=2e-3)
    # Extrapolated from the last quarter of the short run, within a step of the measured time.
    assert abs(cut.time_to_tolerance - full.time_to_tolerance) <= PERIOD
    assert cut.summary()["time_to_tolerance"] == cut.time_to_tolerance
    batch = simulate_batch(cut.scenario, [SMALL])
    assert batch.statuses == [Status.CONVERGING]
    np.testing.assert_allclose(batch.times_to_tolerance[0], cut.time_to_tolerance, rtol=1e-7)


def test_a_loop_that_makes_no_progress_is_stalled():
    # lambda = 1e-3 /s: the error shrinks by 2 % in 20 s, a rate ten times below STALL_RATE.
    scenario = case1(1e-3)
    result = simulate(scenario)
    assert result.status is Status.STALLED
    assert -STALL_RATE < result.contraction_rate < 0
    assert result.time_to_tolerance is None
    assert "no steady progress" in result.failure_reason
    assert simulate_batch(scenario, [SMALL]).statuses == [Status.STALLED]


def test_the_verdict_does_not_depend_on_the_run_length():
    # paper-case1 from its own (large) initial error: converging at 5 s and 10 s, converged at
    # 20 s and 80 s, with the same time to tolerance.
    scenario = load_scenario("paper-case1")
    times = {}
    for duration in (5.0, 10.0, 20.0, 80.0):
        result = simulate(dataclasses.replace(scenario, duration=duration))
        assert result.status in (Status.CONVERGING, Status.CONVERGED), duration
        times[duration] = result.time_to_tolerance
    assert abs(times[10.0] - times[80.0]) <= 2 * PERIOD
    assert times[20.0] == times[80.0]


# ---- the rule on sequences of known shape --------------------------------------------------------


def judge(errors, horizon=None, failure=Status.RUNNING):
    errors = np.asarray(errors, dtype=float)
    horizon = len(errors) - 1 if horizon is None else horizon
    return classify_history(failure, errors, PERIOD, horizon, TOLERANCE)


def test_geometric_decay_gives_its_rate_and_the_time_it_needs():
    rho = 0.9
    errors = 0.01 * rho ** np.arange(101)
    outcome = judge(errors)
    assert outcome.status is Status.CONVERGING
    np.testing.assert_allclose(outcome.contraction_rate, math.log(rho) / PERIOD, rtol=1e-12)
    expected = 100 * PERIOD + math.log(TOLERANCE / rho**100) / (math.log(rho) / PERIOD)
    np.testing.assert_allclose(outcome.time_to_tolerance, expected, rtol=1e-12)
    np.testing.assert_allclose(outcome.final_error_ratio, rho**100, rtol=1e-12)
    # Longer: it converges at the first sample below the tolerance, and the time is measured.
    errors = 0.01 * rho ** np.arange(201)
    outcome = judge(errors)
    k = math.ceil(math.log(TOLERANCE) / math.log(rho))
    assert outcome.status is Status.CONVERGED and outcome.end_step == k
    assert outcome.time_to_tolerance == k * PERIOD


def test_flat_and_down_then_flat_errors_are_stalled_and_growth_is_diverged():
    assert judge(np.full(101, 0.01)).status is Status.STALLED
    down_then_flat = np.concatenate([0.01 * 0.9 ** np.arange(80), np.full(21, 0.01 * 0.9**79)])
    outcome = judge(down_then_flat)
    # The window's slope is negative, but its last half shows no progress.
    assert outcome.contraction_rate < -STALL_RATE and outcome.status is Status.STALLED
    assert judge(0.01 * 1.01 ** np.arange(101)).status is Status.DIVERGED


def test_failures_at_the_start_are_infeasible_starts_and_later_ones_stay_failures():
    for failure in (
        Status.POINT_BEHIND_CAMERA,
        Status.FEATURE_OUT_OF_VIEW,
        Status.INVALID_DISPARITY,
    ):
        assert judge([0.01], horizon=400, failure=failure).status is Status.INFEASIBLE_START
        assert judge([0.01, 0.009], horizon=400, failure=failure).status is failure
    assert judge([0.01], horizon=400, failure=Status.SINGULAR_JACOBIAN).status is (
        Status.SINGULAR_JACOBIAN
    )


def test_the_window_is_the_last_quarter_of_the_horizon():
    assert [rate_window(n) for n in (1, 4, 5, 400)] == [1, 1, 2, 100]
    # Only the window counts: a fast start followed by a steady slow decay gives the slow rate.
    errors = np.concatenate(
        [0.01 * 0.5 ** np.arange(50), 0.01 * 0.5**49 * 0.99 ** np.arange(1, 151)]
    )
    outcome = classify(
        Status.RUNNING, errors[0], errors[-101:], len(errors) - 1, PERIOD, 200, TOLERANCE
    )
    np.testing.assert_allclose(outcome.contraction_rate, math.log(0.99) / PERIOD, rtol=1e-9)


def test_every_status_is_a_stop_code_or_an_outcome():
    from drake_ibvs.conventions import OUTCOMES, STOP_CODES

    assert STOP_CODES | OUTCOMES | {Status.RUNNING} == set(Status)
    assert Status.RUNNING not in STOP_CODES | OUTCOMES
    # Both kinds only where a run can end either way: a blown-up error, a converged batch sample.
    assert STOP_CODES & OUTCOMES == {Status.CONVERGED, Status.DIVERGED}
