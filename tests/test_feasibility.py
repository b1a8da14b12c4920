"""A run stops where its true state fails, whatever the measurement model shows.

Oracle: the depths of the target's points in the camera at every logged pose, computed from the
poses by ``geometry.points_in_camera`` (not by the loop's camera); a run must stop at the first
sample whose smallest depth is below ``camera.min_depth``, and a start there is
``infeasible_start``.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.simulation import simulate, simulate_batch


def smallest_depths(result, scenario):
    p_WP = result.X_WO.multiply(scenario.p_OP.T).T
    return np.array([geometry.points_in_camera(x, p_WP)[:, 2].min() for x in result.x_WC])


@pytest.mark.parametrize("kind", ["stereo", "mono_desired", "mono_estimated"])
def test_a_start_with_a_point_at_depth_zero_is_infeasible(case1, kind):
    """The camera moved onto the target's plane: a point at Z = 0 exactly has no image, and the
    start is refused with the reason, never a division by zero."""
    scenario = case1.with_jacobian(kind)
    depth = scenario.X_CO_desired.multiply(scenario.p_OP.T).T[0, 2]
    start = RigidTransform([0.0, 0.0, depth])
    run = simulate(scenario.with_initial_error(start))
    assert run.status is Status.INFEASIBLE_START and run.steps == 0
    assert "depth Z = 0 m" in run.failure_reason
    assert np.all(np.isfinite(run.features))
    batch = simulate_batch(scenario, [start, RigidTransform([0.01, 0.0, 0.0])])
    assert batch.statuses[0] is Status.INFEASIBLE_START and batch.steps[0] == 0
    assert batch.statuses[1] is Status.CONVERGED


def test_dropped_frames_hide_no_failure_of_the_true_state(case1):
    """With 99 % of the frames dropped the controller holds a stale command and the camera
    passes through the target's plane; the run stops at the first sample with a point behind the
    camera (the measured features, stale, still look fine), in a batch too."""
    start = RigidTransform([0.0, 0.0, 0.2])
    scenario = case1.with_overrides({
        "measurement.dropout_probability": 0.99,
        "measurement.noise_std": 1e-6,
        "duration": 20.0,
    }).with_initial_error(start)  # fmt: skip
    run = simulate(scenario)
    depths = smallest_depths(run, scenario)
    behind = np.flatnonzero(depths < scenario.camera.min_depth)
    assert len(behind) and behind[0] == run.steps
    assert run.status is Status.POINT_BEHIND_CAMERA
    batch = simulate_batch(scenario, [start, start])
    assert batch.statuses == [Status.POINT_BEHIND_CAMERA] * 2
    assert batch.steps.tolist() == [run.steps] * 2


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    kind=st.sampled_from(["stereo", "mono_desired", "mono_current", "mono_mean", "mono_estimated"]),
    point=st.integers(0, 3),
    depth=st.one_of(st.just(0.0), st.just(-0.0), st.floats(-0.5, -1e-12), st.floats(1e-12, 0.01)),
    lateral=st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)),
)
def test_a_degenerate_start_is_infeasible_with_finite_results_and_a_clean_stderr(
    case1, capfd, kind, point, depth, lateral
):
    """The camera moved so that one point is at depth 0, behind the camera or nearer than
    ``camera.min_depth``: ``infeasible_start`` with the reason, every logged value finite, and the
    run's derived figures (the law's Jacobian condition) computed without a warning or a LAPACK
    message on stderr."""
    import warnings

    from drake_ibvs.reporting import derived

    scenario = case1.with_jacobian(kind)
    p_CP = scenario.X_CO_desired.multiply(scenario.p_OP.T).T[point]
    if depth >= scenario.camera.min_depth:
        return
    # The camera translated along its axis (and sideways) so that this point's depth is `depth`.
    start = RigidTransform([lateral[0], lateral[1], p_CP[2] - depth])
    capfd.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = simulate(scenario.with_initial_error(start))
        kappa = derived.jacobian_condition_numbers(run)
    assert run.status is Status.INFEASIBLE_START and run.steps == 0, run.failure_reason
    assert run.failure_reason
    for values in (run.features, run.x_WC, run.twists):
        assert np.all(np.isfinite(values))
    assert kappa.shape == (1,)
    assert capfd.readouterr().err == ""
