"""The points-against-noise study: its point sets, its closed form against whole-loop runs, and its
report section.

Oracles: the stationary covariance of the linearised loop under white noise, lambda T / (2 -
lambda T) sigma^2 (J^T J)^-1 (position and rotation RMS errors), and the true image error's RMS
sigma sqrt(6 lambda T / (2 - lambda T)), against measured runs at rest at the goal (a statistical
bound: 1200 samples, correlation time 1 / (lambda T) = 4 samples); the same draws scaled by two
give errors twice as large (the loop is linear at that scale).
"""

import dataclasses

import numpy as np
import pytest

from drake_ibvs import load_scenario
from drake_ibvs.reporting.analysis_figures import plot_points_noise
from drake_ibvs.reporting.stability_report import _points_noise_lines
from drake_ibvs.stability import points_noise as pn

KEYS = ("position_rms", "rotation_rms", "true_image_rms")


@pytest.fixture(scope="module")
def fast_base():
    # lambda T = 0.25: a short correlation time, so 60 s give tight statistics.
    return load_scenario("paper-case1").with_overrides({"controller.gain": 5.0})


@pytest.mark.parametrize("n", [3, 4, 6, 12])
def test_point_sets(n):
    coplanar = np.array(pn.point_set(n, True))
    assert coplanar.shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(coplanar[:, :2], axis=1), pn.RADIUS)
    np.testing.assert_array_equal(coplanar[:, 2], 0.0)
    if n == 3:
        with pytest.raises(ValueError, match="plane"):
            pn.point_set(3, False)
        return
    relief = np.array(pn.point_set(n, False))
    centred = relief - relief.mean(axis=0)
    assert np.linalg.matrix_rank(centred, tol=1e-9) == 3
    np.testing.assert_allclose(np.abs(relief[:, 2]), pn.RELIEF)
    if n == 4:  # a square, axis-aligned as the paper's
        np.testing.assert_allclose(np.abs(coplanar[:, :2]), pn.RADIUS / np.sqrt(2))


@pytest.mark.parametrize(
    "n, coplanar, kind",
    [(4, True, "stereo"), (6, False, "mono_desired"), (12, True, "stereo"), (3, True, "stereo")],
)
def test_the_loop_at_rest_matches_the_stationary_covariance(fast_base, n, coplanar, kind):
    scenario = dataclasses.replace(
        pn.study_scenario(fast_base, n, coplanar, kind, 1e-5, seed=n), duration=60.0
    )
    measured = pn.measured_steady_state(scenario)
    predicted = pn.predicted_steady_state(scenario, 1e-5)
    assert measured["status"] == "converged"
    for key in KEYS:
        assert measured[key] == pytest.approx(predicted[key], rel=0.15), key


def test_errors_scale_linearly_with_the_noise(fast_base):
    """The same seed draws the same standard normals: twice sigma, twice every RMS error (to the
    second-order terms of the projection: at most 1.1 % measured at 10 um)."""
    runs = [
        pn.measured_steady_state(
            dataclasses.replace(
                pn.study_scenario(fast_base, 4, True, "stereo", sigma, seed=3), duration=10.0
            )
        )
        for sigma in (5e-6, 1e-5)
    ]
    for key in KEYS:
        assert runs[1][key] / runs[0][key] == pytest.approx(2.0, rel=2e-2), key


def test_three_points_on_the_goal_cameras_cylinder_are_singular_for_one_camera(fast_base):
    """The singularity cylinder of three-point IBVS: a camera on the cylinder through the points
    (perpendicular to their plane) has a singular monocular interaction matrix. paper-case1's goal
    camera is 141 mm off the target's axis: three points on a circle of that radius are singular
    there (no prediction), on the study's 100 mm circle they are not."""
    offset = np.linalg.norm(fast_base.X_CO_desired.inverse().translation()[:2])
    assert offset == pytest.approx(0.1 * np.sqrt(2))
    on_cylinder = dataclasses.replace(
        fast_base.with_jacobian("mono_desired"),
        target=dataclasses.replace(
            fast_base.target,
            points=(np.array(pn.point_set(3, True)) * offset / pn.RADIUS).tolist(),
        ),
    )
    assert np.linalg.cond(pn.goal_jacobian(on_cylinder)) > 1e12
    assert pn.predicted_steady_state(on_cylinder, 1e-5) is None
    study = pn.study_scenario(fast_base, 3, True, "mono_desired")
    assert np.linalg.cond(pn.goal_jacobian(study)) < 1e4


def test_more_points_shrink_the_predicted_pose_error_not_the_image_error(fast_base):
    predictions = [
        pn.predicted_steady_state(pn.study_scenario(fast_base, n, True, "stereo"), 1e-5)
        for n in (4, 8, 12)
    ]
    positions = [p["position_rms"] for p in predictions]
    assert positions[0] > positions[1] > positions[2]
    assert len({round(p["true_image_rms"], 15) for p in predictions}) == 1


def test_the_report_section_states_the_studys_numbers():
    row = {
        "points": 4,
        "coplanar": True,
        "jacobian": "stereo",
        "noise_std": 1e-5,
        "quantize": False,
        "measured": {"position_rms": 1.1e-3, "rotation_rms": 2e-3, "true_image_rms": 4e-6},
        "predicted": {"position_rms": 1e-3, "rotation_rms": 2e-3, "true_image_rms": 4e-6},
    }
    other = {**row, "points": 8, "measured": {**row["measured"], "position_rms": 0.7e-3}}
    study = {
        "gain_T": 0.05,
        "radius": 0.1,
        "relief": 0.05,
        "steady_state_duration": 60.0,
        "steady_state": [row, other],
        "basin_samples": 10,
        "basins": [
            {
                "points": 4,
                "coplanar": True,
                "noise_std": 0.0,
                "fractions": {
                    kind: {"converged": 0.5, "interval_95": [0.2, 0.8], "feasible": 10}
                    for kind in pn.JACOBIANS
                },
            }
        ],
    }
    text = "\n".join(_points_noise_lines(study))
    assert "0.70 to 1.10 times the prediction (6 comparisons)" in text
    assert "1.1 mm at n = 4 to 0.7 mm at n = 8" in text
    assert "50 % [20, 80] of 10" in text
    plot_points_noise(study)  # draws from the same rows
