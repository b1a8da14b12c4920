"""jacobian: mono_estimated in the whole loop: the monocular law with the pose estimator's depths.

Oracles: without image noise the estimated depths are the true ones, so the loop is mono_current's
(the same trajectory to round-off); at the goal its linearisation is mono_current's (the depth
estimate multiplies e = 0 to first order) plus the estimator's state, whose modes are 0.
"""

import dataclasses
import functools

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform, RollPitchYaw

import drake_ibvs.loop as loop_module
from drake_ibvs.conventions import JacobianKind, Status
from drake_ibvs.loop import build_loop
from drake_ibvs.simulation import simulate
from drake_ibvs.stability.basins import run_chunk
from drake_ibvs.stability.linearization import linearize
from drake_ibvs.systems.pose_estimator import EstimatorParameters


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("paper-case1", {}),
        ("paper-case2", {"duration": 10.0}),
        # Three points (P3P): tracking stays on the true solution from the goal's prior.
        ("paper-experiment", {"robot": "scara_kinematic"}),
    ],
)
@pytest.mark.slow
def test_without_noise_the_loop_is_mono_currents(name, overrides):
    from drake_ibvs.scenarios import load_scenario

    scenario = load_scenario(name).with_overrides(overrides)
    oracle = simulate(scenario.with_jacobian("mono_current"))
    estimated = simulate(scenario.with_jacobian("mono_estimated"))
    assert estimated.status is oracle.status
    assert oracle.status in (Status.CONVERGED, Status.CONVERGING)
    assert estimated.steps == oracle.steps
    np.testing.assert_allclose(estimated.x_WC, oracle.x_WC, rtol=0, atol=1e-8)
    np.testing.assert_allclose(estimated.twists, oracle.twists, rtol=0, atol=1e-8)
    summary = estimated.summary()
    assert summary["jacobian"] == "mono_estimated"
    assert summary["failure_reason"] == oracle.summary()["failure_reason"]


def test_the_loop_feeds_the_estimators_depths_and_status_to_the_law(case1):
    loop = build_loop(case1.with_jacobian("mono_estimated"), loggers=False)
    estimator = loop.pose_estimator
    assert estimator is not None and estimator.get_name() == "pose_estimator"
    assert build_loop(case1.with_jacobian("mono_current"), loggers=False).pose_estimator is None
    controller = loop.controller
    sources = {
        name: loop.diagram.connection_map()[(controller, controller.GetInputPort(name).get_index())]
        for name in ("point_depths", "feature_status")
    }
    assert sources["point_depths"] == (
        estimator,
        estimator.GetOutputPort("point_depths").get_index(),
    )
    assert sources["feature_status"] == (estimator, estimator.GetOutputPort("status").get_index())
    # Float only (an iterative solver): linearize differentiates the simulated step instead.
    with pytest.raises(RuntimeError):
        loop.diagram.ToAutoDiffXd()
    # The law's assumed f is the estimator's too.
    context = loop.diagram.CreateDefaultContext()
    loop.set_assumed_calibration(context, 0.02)
    assert estimator.focal_length(estimator.GetMyContextFromRoot(context)) == 0.02


def test_a_refused_estimate_stops_the_loop_with_its_status_and_reason(case1, monkeypatch):
    """With a strict residual bound (1e-3 f), the image of a camera whose f is 30 % off the one
    assumed is refused at the first sample (rms 0.0055 f): the loop stops, zero twist, no NaN."""
    strict = functools.partial(EstimatorParameters, max_rms_residual_angle=1e-3)
    monkeypatch.setattr(loop_module, "EstimatorParameters", strict)
    scenario = case1.with_jacobian("mono_estimated").with_overrides(
        {"calibration.focal_length": 1.3 * case1.camera.focal_length}
    )
    result = simulate(scenario)
    assert result.status is Status.POSE_ESTIMATION_FAILED and result.steps == 0
    assert "rms reprojection residual" in result.failure_reason
    assert "above the bound" in result.failure_reason
    np.testing.assert_array_equal(result.twists[-1], np.zeros(6))
    assert np.all(np.isfinite(result.x_WC)) and np.all(np.isfinite(result.features))


def test_with_the_default_bound_a_miscalibrated_f_still_converges_to_the_taught_goal(case1):
    """f + 30 %: biased depths (a gain error on the law), the same end point (the features are
    taught)."""
    scenario = case1.with_jacobian("mono_estimated").with_overrides(
        {"calibration.focal_length": 1.3 * case1.camera.focal_length}
    )
    result = simulate(scenario)
    assert result.status is Status.CONVERGED
    np.testing.assert_allclose(
        result.X_OC(result.steps).translation(),
        case1.X_CO_desired.inverse().translation(),
        atol=1e-6,
    )


def test_at_the_goal_the_linearisation_is_mono_currents(case1):
    """The step map's Jacobian by central differences of the simulated step (the loop is not
    scalar-convertible): the camera's block is mono_current's (Drake's Linearize) to the
    differences' accuracy, the estimator's state does not act on the camera (zero columns), and
    the eigenvalues are mono_current's with the estimator's eight zeros."""
    oracle = linearize(case1.with_jacobian("mono_current"))
    estimated = linearize(case1.with_jacobian("mono_estimated"))
    assert estimated.method == "step_map_finite_differences"
    m = oracle.A.shape[0]
    assert estimated.A.shape == (m + 8, m + 8)  # the estimator's state first: [q; p; tracking]
    np.testing.assert_allclose(estimated.A[8:, 8:], oracle.A, rtol=0, atol=1e-7)
    np.testing.assert_allclose(estimated.A[:, :8], 0.0, atol=1e-7)
    np.testing.assert_allclose(
        np.sort(np.abs(estimated.eigenvalues)),
        np.sort(np.abs(np.concatenate([oracle.eigenvalues, np.zeros(8)]))),
        atol=1e-6,
    )
    gain_T = case1.controller.gain * case1.controller.period
    assert estimated.spectral_radius == pytest.approx(1.0 - gain_T, abs=1e-7)


def test_sweeps_run_mono_estimated_as_one_batch(case1):
    """A sweep's chunk runs mono_estimated as one batch (``loop.batches``), with the batched pose
    estimator, not the true depths: its outcomes are the single runs'."""
    scenario = case1.with_jacobian("mono_estimated").with_overrides({"duration": 5.0})
    assert loop_module.batches(scenario)
    X_errs = [
        RigidTransform(RollPitchYaw(0.1, 0.0, 0.3), [0.02, -0.03, 0.05]),
        RigidTransform(RollPitchYaw(0.0, 0.0, 3.0), [0.0, 0.0, 0.0]),
    ]
    chunk = run_chunk(yaml_dump_typed(scenario), [X.GetAsMatrix4() for X in X_errs])
    batch = build_loop(scenario, X_errs=X_errs)
    assert batch.pose_estimator.batch_size == 2 and not scenario.jacobian_kind.reads_true_depths
    for i, X in enumerate(X_errs):
        run = simulate(scenario.with_initial_error(X))
        assert chunk["status"][i] == int(run.status)


def test_mono_estimated_is_a_jacobian_choice_everywhere_it_is_listed():
    kind = JacobianKind("mono_estimated")
    assert kind.needs_depths and kind.estimates_depths and not kind.reads_true_depths
    assert not kind.is_stereo
    assert [k for k in JacobianKind if k.estimates_depths] == [kind]
    assert Status.POSE_ESTIMATION_FAILED.label == "pose_estimation_failed"
    assert dataclasses.is_dataclass(EstimatorParameters)
