"""Feasible starts, basin fractions with intervals, the sweep.json contract, the SCARA slices and
the 6-D basin study."""

import dataclasses
import json

import numpy as np
import pytest

from drake_ibvs.conventions import Status
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate, simulate_batch
from drake_ibvs.stability.basins import run_sweep, start_statuses
from drake_ibvs.stability.sweep_result import STATUS_ORDER, save_sweep, wilson_interval
from drake_ibvs.stability.sweep_spec import SweepSpec, error_from_point, group_scenario
from drake_ibvs.studies.basins_6d import basin_study_6d, save_basin_study


def test_wilson_interval_matches_tabulated_values():
    # Values from the closed form (Wilson 1927), z = 1.96: 0/10, 5/10, 10/10.
    np.testing.assert_allclose(wilson_interval(0, 10), [0.0, 0.27753], atol=1e-5)
    np.testing.assert_allclose(wilson_interval(5, 10), [0.23659, 0.76341], atol=1e-5)
    np.testing.assert_allclose(wilson_interval(10, 10), [0.72247, 1.0], atol=1e-5)
    # Its defining property: each bound p solves |p_hat - p| = z sqrt(p (1 - p) / n).
    for successes, n in ((81, 100), (3, 7), (999, 1000)):
        p_hat = successes / n
        for p in wilson_interval(successes, n):
            np.testing.assert_allclose(
                abs(p_hat - p), 1.959964 * np.sqrt(p * (1 - p) / n), atol=1e-7
            )
    assert wilson_interval(0, 0) == [0.0, 1.0]
    # All successes (failures) contain the observed proportion exactly, whatever the round-off
    # of centre +- half (30 of 30 gave hi = 1 - 1e-16 before).
    for n in range(1, 200):
        assert wilson_interval(n, n)[1] == 1.0 and wilson_interval(0, n)[0] == 0.0


def test_the_start_check_is_the_loops_own_rule(case2):
    # Random starts of the 6-D box: the cheap pre-check says infeasible exactly where the batch
    # loop stops at step 0 with infeasible_start.
    rng = np.random.default_rng(4)
    box = np.array([0.3, 0.3, 0.4, 45.0, 45.0, 180.0])
    points = rng.uniform(-box, box, (60, 6))
    X = np.array([error_from_point(p).GetAsMatrix4() for p in points])
    for kind in ("stereo", "mono_desired"):
        for sensor in (False, True):
            scenario = dataclasses.replace(
                group_scenario(case2, SweepSpec(), kind, sensor), duration=0.1
            )
            pre = start_statuses(scenario, X) != 0
            batch = simulate_batch(scenario, X)
            infeasible = batch.status_codes == Status.INFEASIBLE_START
            np.testing.assert_array_equal(pre, infeasible)
            assert np.all(batch.steps[infeasible] == 0)
            if sensor:
                assert pre.any() and not pre.all()


def test_sweep_json_holds_the_contract(case2, tmp_path):
    spec = SweepSpec(slice="depth_roll", grid=4, jacobians=("stereo",), sensors=(False, True))
    result = run_sweep(case2, dataclasses.replace(spec, duration=15.0), workers=1, batch=7)
    save_sweep(result, tmp_path)
    meta = json.loads((tmp_path / "sweep.json").read_text())
    assert meta["complete"] is True and meta["elapsed_s"] > 0
    assert meta["trajectory_steps"] == sum(r["steps"] for r in result.rows) > 0
    for sensor in ("unbounded", "sensor"):
        counts = meta["counts"]["stereo"][sensor]
        assert set(counts) == set(STATUS_ORDER) and sum(counts.values()) == 16
        fraction = meta["fractions"]["stereo"][sensor]
        feasible = 16 - counts["infeasible_start"]
        assert fraction["feasible"] == feasible
        assert fraction["converged"] == counts["converged"] / feasible
        assert fraction["interval_95"] == wilson_interval(counts["converged"], feasible)
    # Starts out of the fitted sensor's view are infeasible, with their reason, and not counted.
    assert meta["counts"]["stereo"]["sensor"]["infeasible_start"] > 0
    assert meta["infeasible_reasons"]["stereo"]["sensor"]["out_of_view"] > 0
    header = (tmp_path / "sweep.csv").read_text().splitlines()[0].split(",")
    assert {"status", "steps", "final_error_ratio", "contraction_rate"} <= set(header)


def test_scara_slices_and_unreachable_starts_are_infeasible():
    scenario = dataclasses.replace(
        load_scenario("paper-experiment"), robot="scara_kinematic", duration=6.0
    )
    spec = SweepSpec(slice="planar", grid=3, jacobians=("stereo",), sensors=(False,))
    result = run_sweep(scenario, spec, workers=1)
    assert {r["status"] for r in result.rows} <= {s.label for s in Status}
    assert result.points.shape == (9, 2)
    # A start far beyond the arm's reach: infeasible, never run, its reason kept.
    far = SweepSpec(slice="planar", grid=2, jacobians=("stereo",), sensors=(False,))
    far_result = run_sweep(scenario, far, workers=1, points=np.array([[0.0, 0.0], [5.0, 5.0]]))
    rows = far_result.rows
    assert rows[1]["status"] == "infeasible_start" and rows[1]["steps"] == 0
    assert rows[1]["infeasible_reason"] == "unreachable_by_the_arm"
    assert far_result.fractions()["stereo"]["unbounded"]["feasible"] == 1
    scara_random = SweepSpec(slice="random_scara", samples=5)
    assert np.all(scara_random.points()[:, 3:5] == 0.0)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    data = basin_study_6d(
        load_scenario("paper-case2"), samples=40, jacobians=("stereo", "mono_desired"), workers=1
    )
    return data, out, save_basin_study(data, out)


def test_the_6d_study_runs_the_feasible_starts_asked_for(study):
    data, _, _ = study
    for kind in ("stereo", "mono_desired"):
        for image in ("unbounded", "sensor"):
            group = data["groups"][kind][image]
            fraction = group["fraction"]
            assert fraction["feasible"] == 40 and group["counts"]["infeasible_start"] == 0
            assert 0 < group["feasible_fraction"] <= 1 and group["drawn"] >= 40
            assert sum(b["feasible"] for b in group["by_rotation"]) == 40
            assert sum(b["feasible"] for b in group["by_translation"]) == 40
    # The finite sensor rejects more starts than the unbounded image.
    stereo = data["groups"]["stereo"]
    assert stereo["sensor"]["feasible_fraction"] < stereo["unbounded"]["feasible_fraction"]


def test_the_6d_study_examples_rerun_to_their_saved_outcome(study):
    data, out, paths = study
    saved = json.loads(paths[0].read_text())
    examples = [
        e
        for d in saved["stereo_vs_mono_desired"].values()
        for key in ("stereo_only_examples", "mono_desired_only_examples")
        for e in d[key]
    ]
    assert examples, "no disagreement in 40 starts"
    for e in examples[:3]:
        scenario = load_scenario(str(out / e["scenario_file"]))
        other = "mono_desired" if e["converges_with"] == "stereo" else "stereo"
        assert simulate(scenario).status.label == e[other]
        assert simulate(scenario.with_jacobian(e["converges_with"])).status is Status.CONVERGED
