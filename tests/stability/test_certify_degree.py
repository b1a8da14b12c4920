"""Degree-4 certificates (``drake_ibvs.stability.certify_degree``, issue 18): on a plane map whose
answer is known in closed form, the validation accepts a correct quartic (one that certifies
states no quadratic certificate can) and rejects wrong ones where they do not decrease; the
linear program finds a quartic reaching beyond the quadratic core; on the kinematic SCARA and on
paper-case2 (stereo) the certified set holds the core and its runs converge (batched simulation)
with V4 decreasing at their first step; certificate.json's V4 is the certificate's; the command
writes degree 4 and refuses other degrees."""

import json

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform

from drake_ibvs import cli
from drake_ibvs.conventions import Status
from drake_ibvs.simulation import simulate_batch
from drake_ibvs.stability import certify as cert
from drake_ibvs.stability import certify_checks, certify_document
from drake_ibvs.stability.certify_degree_certificate import QuarticCertificate
from drake_ibvs.stability.certify_degree_proof import (
    FloatQuartic,
    QuarticEvaluator,
    sampled_quartic_level,
    validate_quartic,
)
from drake_ibvs.stability.certify_degree_search import search_quartic
from drake_ibvs.stability.certify_linalg import value
from drake_ibvs.stability.certify_model import StepEvaluation
from drake_ibvs.stability.certify_polynomial import Polynomial, monomial_exponents
from drake_ibvs.stability.certify_quadratic import Quadratic, stack_any

# ---- a known system ----------------------------------------------------------------------------

A = 0.9  # z+ = A z, defined only where z1 > -1
RHO2 = 0.98  # a quadratic certificate of it: |A z| < |z| on the ball |z|^2 <= 0.98, inside


class HalfPlaneContraction:
    """``z+ = 0.9 z`` in the plane, defined only where ``z1 > -1`` (as the SCARA's quill end
    stop bounds its loop). V = |z|^2 decreases everywhere, so its certified level is exactly
    1, the largest disc in the half-plane. Every quadratic certificate's set is an ellipse
    centred at the goal inside the half-plane: symmetric, so inside ``|z1| < 1``. The quartic
    ``V4 = |z|^2 - 0.5 z1^3 + 0.3 z1^4`` decreases everywhere too (``(1 - a^2) |z|^2 - 0.5 (1 -
    a^3) z1^3 + 0.3 (1 - a^4) z1^4 > 0``: a quadratic in z1 with negative discriminant) and
    ``V4 >= 1.8`` where ``z1 = -1``: the set {V4 < 1.8} lies in the half-plane and holds
    ``(1.3, 0)``, which no quadratic certificate holds."""

    dim = 2

    def step(self, z):
        inside = value(z[:, 0]).lo > -1.0
        reasons = np.where(inside, "", "z1 <= -1")
        return StepEvaluation(stack_any([z[:, 0] * A, z[:, 1] * A], 1), inside, reasons, None)


def float_step(z):
    z = np.atleast_2d(z)
    ok = z[:, 0] > -1.0
    return np.where(ok[:, None], A * z, np.nan), ok


def polynomial(terms):
    return Polynomial.from_dict(terms, 2)


CORRECT = polynomial({(2, 0): 1.0, (0, 2): 1.0, (3, 0): -0.5, (4, 0): 0.3})
# V4 = |z|^2 (1 - z2 / 1.5)^2 along z2: a second zero at (0, 1.5), where runs do not decrease it.
BUMP = polynomial({(2, 0): 1.0, (0, 2): 1.0, (0, 3): -2.0 / 1.5, (0, 4): 1.0 / 2.25})
# V4 = |z|^2 - 0.2 z2^4: falls again beyond |z2| = 1.58, and stops decreasing beyond 1.66.
FALLING = polynomial({(2, 0): 1.0, (0, 2): 1.0, (0, 4): -0.2})


def _validate(V, R=2.0, rho_start=2.0, relative_size=1.0 / 256.0):
    return validate_quartic(
        2, V, RHO2, R, rho_start, evaluate=QuarticEvaluator(HalfPlaneContraction(), V, R),
        float_check=FloatQuartic(float_step, V), relative_size=relative_size, time_budget_s=60.0,
    )  # fmt: skip


def _in_set(V, result, z):
    """S = {|z| <= R, V4 <= rho4} union the core (floats)."""
    r2 = np.sum(z * z, axis=1)
    return ((r2 <= result.radius**2) & (V(z) <= result.rho)) | (r2 <= RHO2)


def _plane(n=200_000, R=2.0, seed=0):
    return np.random.default_rng(seed).uniform(-R, R, size=(n, 2))


def test_polynomial_enclosures_hold_its_values_and_differences_and_compose_changes_coordinates():
    rng = np.random.default_rng(0)
    for n in (2, 4, 6):
        E = monomial_exponents(n, (2, 3, 4))
        p = Polynomial(E, rng.normal(size=len(E)))
        lo = rng.normal(size=(40, n))
        hi = lo + rng.uniform(0.0, 0.3, size=(40, n))
        enclosure = p.enclose(Quadratic.seeds(lo, hi)).range()
        for _ in range(50):
            v = p(lo + (hi - lo) * rng.uniform(size=lo.shape))
            assert np.all((enclosure.lo <= v) & (v <= enclosure.hi))
        # p(z + e) - p(z) over z in the boxes and e a second-order model over them.
        B = len(lo)
        c, a = rng.normal(size=(B, n)) * 0.1, rng.normal(size=(B, n, n)) * 0.02
        q = rng.normal(size=(B, n, n, n)) * 0.01
        q = 0.5 * (q + np.swapaxes(q, -1, -2))
        difference = p.enclose_difference(Quadratic.seeds(lo, hi), Quadratic(c, a, q, 0 * c))
        difference = difference.range()
        m, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
        for _ in range(50):
            delta = rng.uniform(-1.0, 1.0, size=(B, n))
            z = m + h * delta
            e = c + np.einsum("bik,bk->bi", a, delta) + np.einsum("bikl,bk,bl->bi", q, delta, delta)
            v = p(z + e) - p(z)
            assert np.all((difference.lo <= v) & (v <= difference.hi))
        N = rng.normal(size=(n, n))
        x = rng.normal(size=(20, n))
        np.testing.assert_allclose(p.compose(N)(x), p(x @ N.T), rtol=1e-9, atol=1e-9)


def test_a_correct_quartic_certifies_states_no_quadratic_certificate_holds():
    result = _validate(CORRECT)
    assert 1.7 < result.rho < 1.8  # the closed form: 1.8 (the half-plane's edge at (-1, 0))
    assert _in_set(CORRECT, result, np.array([[1.3, 0.0], [0.0, 1.25]])).all()
    z = _plane()
    inside = _in_set(CORRECT, result, z)
    assert np.all(z[inside, 0] > -1.0)  # sound: defined, and decreasing outside the core
    outer = inside & (np.sum(z * z, axis=1) > RHO2)
    assert FloatQuartic(float_step, CORRECT)(z[outer]).all()


@pytest.mark.parametrize("V, level", [(BUMP, 0.0), (FALLING, 0.8)])
def test_a_quartic_that_does_not_decrease_somewhere_does_not_certify_it(V, level):
    result = _validate(V)
    z = _plane()
    decreasing = FloatQuartic(float_step, V)(z)
    outer = np.sum(z * z, axis=1) > RHO2
    assert np.any(outer & ~decreasing & (V(z) < 1.5))  # the wrong region is there...
    assert not np.any(_in_set(V, result, z) & outer & ~decreasing)  # ...and not certified
    assert result.rho < level  # below V4 at (0, 1.5) (BUMP) or at (0, 2) on D's sphere
    assert not _in_set(V, result, np.array([[0.0, 1.5], [0.0, 1.8]])).any()


def test_the_linear_program_finds_a_quartic_beyond_the_core_and_the_proof_sizes_it():
    found = search_quartic(float_step, RHO2, 2, 1.0 - A * A)
    assert found.V is not None and found.scale >= 1.5
    R = 1.25 * found.scale * np.sqrt(RHO2)
    start = sampled_quartic_level(found.V, float_step, RHO2, R)
    result = _validate(found.V, R, start, 1.0 / 64.0)
    z = _plane(R=R)
    inside = _in_set(found.V, result, z)
    r = np.sqrt(np.sum(z[inside] ** 2, axis=1))
    assert r.max() > 1.3 * np.sqrt(RHO2)  # beyond the core
    assert np.all(z[inside, 0] > -1.0)
    outer = inside & (np.sum(z * z, axis=1) > RHO2)
    assert FloatQuartic(float_step, found.V)(z[outer]).all()


def test_degrees_other_than_2_and_4_are_refused(case2):
    with pytest.raises(ValueError, match="^degree: 2 .* or 4 .* only \\(got 3\\)"):
        cert.certify(case2, degree=3, max_boxes=10)


@pytest.mark.parametrize("degree", ["3", "5", "6"])
def test_the_command_refuses_other_degrees_in_one_line(degree, tmp_path, capsys):
    argv = ["certify", "paper-case2", "--degree", degree, "--out", str(tmp_path / "c")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("drake-ibvs: error: --degree: 2 ")
    assert not (tmp_path / "c").exists()


# ---- the loops -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scara(experiment):
    """The kinematic SCARA (paper-experiment-kinematic, stereo): a box budget the quadratic
    core finishes within (its quill end stop sets it), the rest for the quartic."""
    scenario = experiment.with_overrides({"robot": "scara_kinematic", "controller.latency": 0.0})
    return cert.certify(scenario, time_budget_s=900.0, max_boxes=60_000, degree=4), scenario


@pytest.fixture(scope="module")
def stereo(case2):
    """paper-case2 (stereo) with a small budget and one scale: a legitimate answer either way."""
    scenario = case2.with_jacobian("stereo")
    c = cert.certify(scenario, time_budget_s=900.0, max_boxes=3000, degree=4,
                     quartic={"scales": (1.25,), "samples": 1500})  # fmt: skip
    return c, scenario


@pytest.mark.slow
@pytest.mark.parametrize("which", ["scara", "stereo"])
def test_the_quartic_set_holds_the_core_and_runs_from_it_converge(which, request):
    c, scenario = request.getfixturevalue(which)
    assert isinstance(c, QuarticCertificate) and c.core.rho > 0
    core = certify_checks.inside_states(c.core, 2000, seed=1)
    assert c.contains(core).all()
    states = certify_checks.inside_states(c, 1000, seed=2)
    assert c.contains(states).all() and len(states) == 1000
    assert c.first_step_decreases(states).all()  # the claim: V4 outside the core, |z|^2 in it
    assert c.V4_decreases(states).all()  # and V4 itself at every start (sampled)
    X7 = c.states_to_pose_vectors(states)
    X_errs = [RigidTransform(Quaternion(v[:4] / np.linalg.norm(v[:4])), v[4:]) for v in X7]
    result = simulate_batch(scenario, X_errs)
    assert all(s in (Status.CONVERGED, Status.CONVERGING) for s in result.statuses)
    assert c.translation_radius_m >= c.core.translation_radius_m
    assert c.rotation_radius_deg >= c.core.rotation_radius_deg
    # The sampled checks run even where S is only the core (rho4 <= 0, the core stands).
    checked = certify_checks.check_inside(c, scenario, samples=200, seed=3)
    assert checked["samples"] == 200 and checked["failed"] == 0
    assert checked["not_decreasing"] == 0
    if c.extends_core:
        assert "quadratic certificate stands" not in c.limited_by
    else:
        assert "quadratic certificate stands" in c.limited_by


@pytest.mark.slow
def test_the_scaras_quartic_reaches_past_its_quill_limited_core(scara):
    c, _ = scara
    assert c.extends_core and c.reach["max"] > 1.1 and c.reach["fraction_beyond_core"] > 0.3
    assert c.rotation_radius_deg > c.core.rotation_radius_deg  # the yaw: validated
    assert c.volume > 1.1 * certify_document.ellipsoid_volume(c.P, c.core.rho)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["scara", "stereo"])
def test_the_documents_v4_is_the_certificates(which, request):
    c, _ = request.getfixturevalue(which)
    data = certify_document.document(c)
    json.dumps(data, allow_nan=False)
    f = data["lyapunov_function"]
    assert f["degree"] == 4 and f["core"]["rho"] == c.core.rho and f["radius_z"] == c.radius
    x = certify_checks.inside_states(c, 50, seed=4)
    V = sum(
        t["coefficient"] * np.prod(x ** np.array(t["exponents"]), axis=1) for t in f["monomials"]
    )
    np.testing.assert_allclose(V, c.V(x), rtol=1e-7, atol=1e-12 * np.max(np.abs(c.V(x))))
    core = sum(t["coefficient"] * np.prod(x ** np.array(t["exponents"]), axis=1)
               for t in f["core"]["monomials"])  # fmt: skip
    np.testing.assert_allclose(core, c.core.V(x), rtol=1e-9)
    assert data["certificate"]["degree"] == 4 and data["status"] == "certified"


@pytest.mark.slow
def test_the_command_writes_a_degree_4_certificate(tmp_path, capsys):
    out = tmp_path / "c"
    argv = ["certify", "paper-experiment", "--set", "robot=scara_kinematic", "--set",
            "controller.latency=0", "--degree", "4", "--max-boxes", "6000", "--check-samples",
            "200", "--grid", "3", "--out", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    data = json.loads((out / "certificate.json").read_text())
    assert data["status"] == "certified" and data["lyapunov_function"]["degree"] == 4
    assert data["certificate"]["core_rho"] > 0 and data["checks"]["inside"]["failed"] == 0
    assert data["checks"]["inside"]["not_decreasing"] == 0
    assert all(s["failures_inside"] == 0 for s in data["checks"]["slices"])
    assert "degree 4, over the quadratic core's rho" in capsys.readouterr().out


def test_degree_4_with_a_latency_is_refused_naming_the_degree():
    import dataclasses

    from drake_ibvs.scenarios import load_scenario
    from drake_ibvs.stability.certify import certify

    base = load_scenario("paper-experiment")
    scenario = dataclasses.replace(base, robot="scara_kinematic")
    assert scenario.latency > 0.0
    with pytest.raises(ValueError, match="^degree: only 2 with controller.latency"):
        certify(scenario, degree=4, max_boxes=10)
