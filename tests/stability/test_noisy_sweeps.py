"""Noisy sweeps and the noisy 6-D study: each sample's noise is its own, whatever the chunking.

Oracles: a noisy sweep's per-sample results are the same at different batch sizes (statuses and
steps exactly, values to 1e-12: the same draws, the batch's kernels rounding within that);
a noisy run longer than one block of draws (``DRAW_BLOCK`` control steps) is its single run in a
batch; the noisy study's fractions, intervals and counts agree with the sweeps it ran.
"""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.conventions import Status
from drake_ibvs.laws.measurement import DRAW_BLOCK
from drake_ibvs.scenarios import MeasurementConfig, load_scenario
from drake_ibvs.simulation import simulate, simulate_batch
from drake_ibvs.stability.basins import run_sweep
from drake_ibvs.stability.noisy_basins import feasible_starts, noisy_basin_study_6d
from drake_ibvs.stability.sweep_result import wilson_interval
from drake_ibvs.stability.sweep_spec import SweepSpec


def noisy(scenario, noise_std=1e-5, seed=3, **fields):
    measurement = MeasurementConfig(noise_std=noise_std, seed=seed, **fields)
    return dataclasses.replace(scenario, measurement=measurement)


@pytest.mark.parametrize("kind", ["stereo", "mono_estimated"])
def test_a_noisy_sweep_is_the_same_whatever_its_batch(kind):
    base = noisy(load_scenario("paper-case2").with_overrides({"duration": 3.0}))
    spec = SweepSpec(slice="random", samples=7, jacobians=(kind,), sensors=(False,), seed=5)
    results = [run_sweep(base, spec, workers=1, batch=batch) for batch in (7, 3, 1)]
    first = results[0].groups[(kind, False)]
    assert np.any(first["status"] != int(Status.INFEASIBLE_START))  # the samples ran
    for other in results[1:]:
        arrays = other.groups[(kind, False)]
        assert arrays.keys() == first.keys()
        for name, values in first.items():
            if values.dtype.kind == "f":  # the same draws; the batch's arithmetic rounds alike
                np.testing.assert_allclose(arrays[name], values, rtol=1e-12, atol=0, err_msg=name)
            else:
                np.testing.assert_array_equal(arrays[name], values, err_msg=name)


def test_a_noisy_run_longer_than_a_block_of_draws_is_its_single_run():
    """300 steps cross the 256-step block of each sample's draws, with dropped frames."""
    base = noisy(
        load_scenario("paper-case2").with_overrides({"duration": 15.0}),
        noise_std=5e-6,
        dropout_probability=0.1,
    )
    steps = round(base.duration / base.controller.period)
    assert steps > DRAW_BLOCK
    X_errs = [
        RigidTransform(RollPitchYaw(np.radians([5.0, -5.0, 10.0])), [0.05, -0.03, -0.1]),
        base.initial_error.GetDeterministicValue(),
    ]
    seeds = [17, 2**31 + 5]
    batch = simulate_batch(base, X_errs, histories=True, stop_converged=False, seeds=seeds)
    for b, (X_err, seed) in enumerate(zip(X_errs, seeds, strict=True)):
        single = simulate(
            noisy(base.with_initial_error(X_err), 5e-6, seed, dropout_probability=0.1)
        )
        assert single.steps == steps
        assert batch.statuses[b] is single.status
        np.testing.assert_allclose(batch.features[:, b], single.features, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.x_WC[:, b], single.x_WC, rtol=0, atol=1e-9)
    # The second block's noise is not the first's again (a stream, not a 256-step cycle).
    noise = single.features - single.true_features
    assert not np.allclose(noise[1:41], noise[DRAW_BLOCK + 1 : DRAW_BLOCK + 41])


def test_the_noisy_study_reports_its_sweeps():
    base = load_scenario("paper-case2").with_overrides({"duration": 4.0})
    jacobians = ("stereo", "mono_desired")
    study = noisy_basin_study_6d(base, samples=6, jacobians=jacobians, workers=1, seed=2)
    points = feasible_starts(base, 6, jacobians, 2)
    assert points.shape == (6, 6)
    for kind in jacobians:
        spec = SweepSpec(slice="random", samples=6, jacobians=(kind,), sensors=(False,))
        for label, scenario in (("exact", base), ("noisy", noisy(base, 1e-5, 2))):
            codes = run_sweep(scenario, spec, workers=1, points=points).groups[(kind, False)]
            codes = codes["status"]
            entry = study["laws"][kind][label]
            assert sum(entry["counts"].values()) == 6
            converged = int(np.count_nonzero(codes == int(Status.CONVERGED)))
            assert entry["counts"].get("converged", 0) == converged
            feasible = int(np.count_nonzero(codes != int(Status.INFEASIBLE_START)))
            fraction = entry["fraction"]
            assert fraction["feasible"] == feasible
            assert fraction["converged"] == pytest.approx(converged / feasible)
            assert tuple(fraction["interval_95"]) == pytest.approx(
                wilson_interval(converged, feasible)
            )
            low, high = fraction["interval_95"]
            assert low <= fraction["converged"] <= high
            if label == "exact":
                assert entry["at_rest"] is None
            elif converged:
                rest = entry["at_rest"]
                assert rest["predicted_rms"] is not None
                assert 0.0 <= rest["position_error_m"]["median"] <= rest["position_error_m"]["max"]
    counts = study["stereo_vs_mono"]["mono_desired"]
    for label in ("exact", "noisy"):
        assert 0 <= counts[label]["stereo_only"] + counts[label]["mono_only"] <= 6
