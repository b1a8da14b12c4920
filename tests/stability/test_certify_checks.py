"""A certificate against the loop it certifies (issue 18): no counterexample among 10^4 runs
from inside each certified set (batched simulation) and V decreasing at each one's first step; no
sampled failure inside the certified boundary in a slice; certificate.json's V is the
certificate's V; the command writes it, refuses what it cannot certify, and reports rho = 0 and
a solver failure as statuses."""

import json
import math

import numpy as np
import pytest

from drake_ibvs import cli, geometry
from drake_ibvs.stability import certify as cert
from drake_ibvs.stability import certify_checks, certify_document


@pytest.fixture(scope="module")
def free_camera(case2):
    scenario = case2.with_jacobian("mono_desired")
    return cert.certify(scenario, time_budget_s=900.0, max_boxes=4000), scenario


@pytest.fixture(scope="module")
def scara(experiment):
    scenario = experiment.with_overrides({"robot": "scara_kinematic", "controller.latency": 0.0})
    return cert.certify(scenario, time_budget_s=900.0, max_boxes=4000), scenario


@pytest.mark.slow
@pytest.mark.parametrize("which", ["free_camera", "scara"])
def test_ten_thousand_runs_from_inside_converge_and_decrease_v_at_once(which, request):
    certificate, scenario = request.getfixturevalue(which)
    assert certificate.rho > 0
    states = certify_checks.inside_states(certificate, 10_000, seed=3)
    assert np.all(certificate.V(states) <= certificate.rho * (1 + 1e-12))
    check = certify_checks.check_inside(certificate, scenario, 10_000, seed=3)
    assert check["samples"] == 10_000
    assert check["failed"] == 0 and check["not_decreasing"] == 0
    assert check["statuses"].get("converged", 0) + check["statuses"].get("converging", 0) == 10_000


def test_inside_states_are_uniform_in_the_ellipsoid(free_camera):
    certificate, _ = free_camera
    states = certify_checks.inside_states(certificate, 20_000, seed=1)
    ratio = certificate.V(states) / certificate.rho
    # Uniform in a 6-ball: P(V <= rho / 4) = (1/2)^6. Five standard deviations of a binomial.
    p = 0.5**6
    sigma = math.sqrt(p * (1 - p) / len(ratio))
    assert abs(np.mean(ratio <= 0.25) - p) < 5 * sigma


@pytest.mark.parametrize("which", ["free_camera", "scara"])
def test_no_sampled_failure_inside_the_certified_boundary_of_a_slice(which, request):
    certificate, scenario = request.getfixturevalue(which)
    name = certify_checks.slices_for(scenario)[0]
    check = certify_checks.slice_check(certificate, scenario, name, grid=9, fine=61)
    assert check.samples_inside > 0  # the zoom window's grid samples the certified set
    assert check.failures_inside == 0
    assert 0.0 < check.area_ratio < 1.0  # a certificate is an inner estimate of the basin
    # The window is a few times the set: its edge is outside, the goal inside.
    assert np.all(check.ratio_zoom[[0, -1], :] > 1.0) or np.all(check.ratio_zoom[:, [0, -1]] > 1.0)
    assert check.ratio_zoom[check.fine // 2, check.fine // 2] <= 1e-9
    json.dumps(check.to_dict(), allow_nan=False)


def test_the_slice_ratio_is_v_over_rho_of_the_slices_pose(free_camera):
    certificate, _ = free_camera
    from drake_ibvs.stability.sweep_spec import ALL_SLICES

    a, b = 0.01, 1.5
    X = ALL_SLICES["lateral_tilt"].error(a, b)
    states, ok = certificate.pose_vectors_to_states(geometry.pose_vector(X)[None])
    assert ok[0]
    expected = certificate.V(states)[0] / certificate.rho
    assert certify_checks.slice_ratio(certificate, "lateral_tilt", [(a, b)])[0] == expected


@pytest.mark.parametrize("which", ["free_camera", "scara"])
def test_the_documents_monomials_are_v(which, request):
    certificate, _ = request.getfixturevalue(which)
    data = certify_document.document(certificate)
    json.dumps(data, allow_nan=False)
    terms = data["lyapunov_function"]["monomials"]
    n = certificate.dimension
    assert len(terms) == n * (n + 1) // 2
    x = np.random.default_rng(0).normal(size=(50, n)) * 0.01
    V = sum(t["coefficient"] * np.prod(x ** np.array(t["exponents"]), axis=1) for t in terms)
    np.testing.assert_allclose(V, certificate.V(x), rtol=1e-9)
    assert data["state_names"] == list(certificate.state_names)
    assert data["status"] == "certified" and data["rho"] == certificate.rho


def test_the_ellipsoids_volume_is_the_closed_form():
    # {x : x^T P x <= rho}, P = diag(1, 4, 9): the unit ball's volume rho^(3/2) / (1 * 2 * 3).
    P = np.diag([1.0, 4.0, 9.0])
    assert certify_document.ellipsoid_volume(P, 2.0) == pytest.approx(
        4.0 / 3.0 * math.pi * 2.0**1.5 / 6.0, rel=1e-12
    )
    assert certify_document.ellipsoid_volume(P, 0.0) == 0.0


@pytest.mark.slow
def test_the_command_writes_the_certificate_and_its_figures(tmp_path, capsys):
    out = tmp_path / "c"
    argv = ["certify", "paper-case2", "--jacobian", "mono_desired", "--time-budget", "900", "--max-boxes", "3000",
            "--check-samples", "300", "--grid", "5", "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    data = json.loads((out / "certificate.json").read_text())
    for key in ("status", "lyapunov_function", "rho", "method", "solver", "translation_radius_m",
                "rotation_radius_deg", "volume", "versions", "checks", "state_names"):  # fmt: skip
        assert key in data
    assert data["status"] == "certified" and data["rho"] > 0
    assert data["checks"]["inside"]["samples"] == 300 and data["checks"]["inside"]["failed"] == 0
    slices = [s["slice"] for s in data["checks"]["slices"]]
    assert slices == ["depth_roll", "lateral_tilt"]
    assert all(s["failures_inside"] == 0 for s in data["checks"]["slices"])
    for name in slices:
        assert (out / f"certificate_{name}.png").stat().st_size > 0
    line = capsys.readouterr().out
    assert "certified, rho" in line and "0 failed" in line


@pytest.mark.slow
def test_an_unstable_goal_is_rho_zero_not_an_error(tmp_path):
    out = tmp_path / "c"
    argv = ["certify", "paper-case2", "--set", "controller.gain=45", "--check-samples", "10",
            "--grid", "3", "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    data = json.loads((out / "certificate.json").read_text())
    assert data["status"] == "rho_zero" and data["rho"] == 0.0
    assert "not asymptotically stable" in data["solver"]["limited_by"]
    assert data["lyapunov_function"] is None and data["volume"] == 0.0


def test_a_solver_failure_is_a_status_with_its_message(tmp_path, monkeypatch, capsys):
    def fails(*args, **kwargs):
        raise np.linalg.LinAlgError("the Lyapunov equation has no solution")

    monkeypatch.setattr(cert, "certify", fails)
    out = tmp_path / "c"
    assert cli.main(["certify", "paper-case2", "--out", str(out)]) == 1  # no certificate
    data = json.loads((out / "certificate.json").read_text())
    assert data["status"] == "solver_failed" and data["rho"] == 0.0
    assert data["solver"]["status"] == "LinAlgError: the Lyapunov equation has no solution"
    last = capsys.readouterr().err.strip().splitlines()[-1]  # after the progress lines
    assert last.startswith("drake-ibvs: error: ") and "solver_failed" in last


def test_a_failure_that_is_not_the_proofs_is_not_a_solver_status(tmp_path, monkeypatch, capsys):
    def bug(*args, **kwargs):
        raise TypeError("a bug, not the proof")

    monkeypatch.setattr(cert, "certify", bug)
    out = tmp_path / "c"
    assert cli.main(["certify", "paper-case2", "--out", str(out)]) == 1
    assert "internal error: TypeError" in capsys.readouterr().err
    assert not (out / "certificate.json").exists()


def test_a_marginal_goal_is_rho_zero_and_says_so(case2):
    # lambda T = 2: eigenvalues 1 - lambda T = -1, on the unit circle.
    c = cert.certify(case2.with_overrides({"controller.gain": 40.0}), max_boxes=10)
    assert c.rho == 0.0 and "marginal" in c.limited_by


def test_the_cost_of_a_proof_is_estimated_before_any_work(tmp_path, capsys):
    argv = ["certify", "paper-case2", "--time-budget", "86400", "--out", str(tmp_path / "c")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("drake-ibvs: error: --accept-cost:") and "this proof" in err
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--set", "controller.latency=0.036"], "controller.latency"),
        (["--set", "measurement.noise_std=1e-5"], "measurement"),
        (["--jacobian", "mono_estimated"], "controller.jacobian"),
        (["--degree", "3"], "--degree"),
        (["--time-budget", "0"], "--time-budget"),
    ],
)
def test_what_cannot_be_certified_is_refused_in_one_line(argv, field, tmp_path, capsys):
    assert cli.main(["certify", "paper-case2", *argv, "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith(f"drake-ibvs: error: {field}")
    assert not (tmp_path / "c" / "certificate.json").exists()


@pytest.mark.parametrize(
    "scenario, field",
    [("paper-experiment", "robot: scara_dynamic"), ("paper-experiment-rendered", "vision")],
)
def test_the_dynamic_scara_and_rendered_vision_are_refused_by_name(
    scenario, field, tmp_path, capsys
):
    assert cli.main(["certify", scenario, "--out", str(tmp_path / "c")]) == 2
    assert capsys.readouterr().err.startswith(f"drake-ibvs: error: {field}")
