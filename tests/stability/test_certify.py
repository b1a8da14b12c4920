"""Certified regions of attraction (``drake_ibvs.stability.certify``): the validated numerics are
sound, the step map's enclosures contain the loop's own step, the search recovers a region known
in closed form, and a certificate's claims survive sampling (a necessary check, not the proof)."""

import decimal
import json
import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.loop import build_loop
from drake_ibvs.simulation import simulate_batch
from drake_ibvs.stability import certify as cert
from drake_ibvs.stability.certify_affine import Affine
from drake_ibvs.stability.certify_interval import Interval, Jet
from drake_ibvs.stability.certify_linalg import eigenvalue_lower_bound
from drake_ibvs.stability.certify_lyapunov import chart_linearization, verified_inverse
from drake_ibvs.stability.certify_model import (
    FloatStep,
    FreeCameraModel,
    chart_to_pose_vectors,
    pose_vectors_to_chart,
)
from drake_ibvs.stability.certify_quadratic import Quadratic
from drake_ibvs.stability.certify_series import HALF_COS, HALF_SINC, SINE_DEFECT, VERSINE

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-3, 1e3, allow_nan=False, allow_infinity=False)


def _interval_and_point(draw, values=finite):
    a, b, t = draw(values), draw(values), draw(st.floats(0.0, 1.0))
    lo, hi = min(a, b), max(a, b)
    x = min(max(lo + t * (hi - lo), lo), hi)
    return Interval(lo, hi), x


@st.composite
def interval_point(draw, values=finite):
    return _interval_and_point(draw, values)


def _inside(interval: Interval, exact: Fraction) -> bool:
    """Whether the exact value lies in the interval (an infinite bound: overflow, sound; NaN
    bounds: poison, read as "not certified", sound too: 0 / [2e-311, 1] overflows the
    reciprocal to inf and 0 * inf is NaN, found by hypothesis)."""
    lo, hi = float(interval.lo), float(interval.hi)
    if math.isnan(lo) or math.isnan(hi):
        return True
    return (lo == -math.inf or Fraction(lo) <= exact) and (hi == math.inf or exact <= Fraction(hi))


# ---- the interval type ------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(interval_point(), interval_point())
@pytest.mark.filterwarnings("ignore:overflow")
def test_interval_arithmetic_contains_the_exact_result(ax, by):
    (A, x), (B, y) = ax, by
    X, Y = Fraction(x), Fraction(y)
    assert _inside(A + B, X + Y)
    assert _inside(A - B, X - Y)
    assert _inside(A * B, X * Y)
    assert _inside(A.square(), X * X)
    assert _inside(A * 3.7, X * Fraction(3.7))
    assert _inside(-A, -X)
    if B.lo > 0 or B.hi < 0:
        assert _inside(A / B, X / Y)
        assert _inside(B.reciprocal(), 1 / Y)


@settings(max_examples=100, deadline=None)
@given(interval_point(positive))
def test_interval_sqrt_contains_the_exact_root(ax):
    A, x = ax
    root = A.sqrt()
    assert Fraction(float(root.lo)) ** 2 <= Fraction(x) <= Fraction(float(root.hi)) ** 2


def test_interval_rounding_is_outward_and_undefined_operations_are_poison():
    s = Interval(0.1) + Interval(0.2)
    assert s.lo < 0.1 + 0.2 < s.hi  # one ulp each way around the rounded sum
    assert _inside(s, Fraction(0.1) + Fraction(0.2))
    third = Interval.exact(Fraction(1, 3))
    assert third.lo < third.hi and _inside(third, Fraction(1, 3))
    assert np.isnan(Interval(-1.0, 1.0).reciprocal().lo)
    assert np.isnan(Interval(-1.0, 4.0).sqrt().hi)
    values = np.random.default_rng(0).uniform(-1, 1, size=(50, 7))
    total = Interval(values).sum(1)
    exact = [sum(Fraction(v) for v in row) for row in values]
    assert all(_inside(total[i], e) for i, e in enumerate(exact))


def _decimal_series(u, name):
    """High-precision references of the exponential's coefficients at u = theta^2 (Decimal)."""
    decimal.getcontext().prec = 50
    theta = decimal.Decimal(u).sqrt()

    def sin(t):
        return sum((-1) ** k * t ** (2 * k + 1) / math.factorial(2 * k + 1) for k in range(40))

    def cos(t):
        return sum((-1) ** k * t ** (2 * k) / math.factorial(2 * k) for k in range(40))

    if name == "half_cos":
        return cos(theta / 2)
    if name == "half_sinc":
        return sin(theta / 2) / theta
    if name == "versine":
        return (1 - cos(theta)) / theta**2
    return (theta - sin(theta)) / theta**3


@settings(max_examples=50, deadline=None)
@given(st.floats(1e-6, 0.9))
def test_series_contain_the_exponential_coefficients(u):
    U = Interval(u)
    for name, fn in (
        ("half_cos", HALF_COS), ("half_sinc", HALF_SINC),
        ("versine", VERSINE), ("sine_defect", SINE_DEFECT),
    ):  # fmt: skip
        value = fn(U)
        exact = _decimal_series(u, name)
        assert decimal.Decimal(float(value.lo)) <= exact <= decimal.Decimal(float(value.hi)), name
    # The derivative of cos(theta/2) in u is -sin(theta/2) / (4 theta) = -half_sinc / 4.
    d = HALF_COS.derivative(U)
    ref = -_decimal_series(u, "half_sinc") / 4
    assert decimal.Decimal(float(d.lo)) <= ref <= decimal.Decimal(float(d.hi))


def test_eigenvalue_lower_bound_is_below_the_smallest_eigenvalue():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(200, 6, 6))
    S = A @ np.swapaxes(A, -1, -2) - 2.0 * np.eye(6)
    bound = eigenvalue_lower_bound(S)
    true = np.linalg.eigvalsh(S)[:, 0]
    assert np.all(bound <= true) and np.all(true - bound < 1e-9 * np.abs(true).max())


# ---- Taylor models ----------------------------------------------------------------------------


def _composite(z):
    """A rational expression with a square root and a series, for any number type."""
    x, y, w = z[:, 0], z[:, 1], z[:, 2]
    if isinstance(z, np.ndarray):
        sqrt = np.sqrt
    else:

        def sqrt(v):
            return v.sqrt()

    u = 0.1 * (x * x + y * y)
    return (x * y + sqrt(2.0 + w)) / (3.0 + w * w) + HALF_COS(u) * x


@pytest.mark.parametrize("kind", [Affine, Quadratic])
def test_taylor_models_contain_the_function_at_points_of_the_box(kind):
    rng = np.random.default_rng(2)
    centre = rng.uniform(-1.0, 1.0, size=(40, 3))
    h = rng.uniform(0.01, 0.4, size=(40, 1))
    lo, hi = centre - h, centre + h
    form = _composite(kind.seeds(lo, hi))
    for _ in range(20):
        delta = rng.uniform(-1.0, 1.0, size=lo.shape)
        value = _composite(0.5 * (lo + hi) + up_half(lo, hi) * delta)
        poly = form.c + np.einsum("bk,bk->b", form.a, delta)
        if kind is Quadratic:
            poly = poly + np.einsum("bkl,bk,bl->b", form.q, delta, delta)
        assert np.all(np.abs(value - poly) <= form.r + 1e-13 * (1 + np.abs(value)))
        assert np.all(form.range().contains(value, 1e-13))


def up_half(lo, hi):
    m = 0.5 * lo + 0.5 * hi
    return np.maximum(hi - m, m - lo)


# ---- the step map's enclosures against the loop's own step -----------------------------------


def _loop_step(scenario, x):
    """The chart state after one discrete update of the loop's own Diagram (B samples)."""
    x7 = chart_to_pose_vectors(x)
    X_errs = [RigidTransform(Quaternion(v[:4]), v[4:]) for v in x7]
    loop = build_loop(scenario, loggers=False, X_errs=X_errs)
    context = loop.diagram.CreateDefaultContext()
    update = loop.diagram.EvalUniquePeriodicDiscreteUpdate(context)
    x_WC = update.get_vector(0).CopyToVector().reshape(7, -1).T
    X_WCd = scenario.X_WO @ scenario.X_CO_desired.inverse()
    x7_next = [
        geometry.pose_vector(X_WCd.inverse() @ geometry.transform_from_pose_vector(v)) for v in x_WC
    ]
    return pose_vectors_to_chart(np.array(x7_next))


@pytest.mark.parametrize("kind", ["stereo", "mono_desired", "mono_current", "mono_mean"])
def test_enclosures_contain_the_loops_step(case2, kind):
    scenario = case2.with_jacobian(kind)
    M = np.diag([1.0, 0.8, 1.2, 1.5, 2.0, 1.0])
    model = FreeCameraModel(scenario, M, verified_inverse(M))
    rng = np.random.default_rng(3)
    centres = rng.normal(size=(3, 6)) * 0.05
    h = 0.004
    points = 20
    deltas = rng.uniform(-1, 1, size=(3, points, 6))
    x = np.concatenate([(centres[b] + h * deltas[b]) @ M.T for b in range(3)])
    z_next = np.linalg.solve(M, _loop_step(scenario, x).T).T.reshape(3, points, 6)
    for seeds in (Quadratic, Affine):
        evaluation = model.step(seeds.seeds(centres - h, centres + h))
        assert evaluation.valid.all()
        G = evaluation.z_next
        for b in range(3):
            d = deltas[b] * (h / up_half(centres - h, centres + h)[b])
            poly = G.c[b] + d @ G.a[b].T
            if seeds is Quadratic:
                poly = poly + np.einsum("ikl,pk,pl->pi", G.q[b], d, d)
            assert np.all(np.abs(z_next[b] - poly) <= G.r[b] + 1e-12), (kind, seeds)
    # Thin boxes: the enclosure of the exact step at a point, within rounding of the float step.
    thin = model.step(Interval(centres))
    step = np.linalg.solve(M, _loop_step(scenario, centres @ M.T).T).T
    assert np.all(thin.z_next.contains(step, 1e-14))
    assert np.max(thin.z_next.hi - thin.z_next.lo) < 1e-10


def test_jets_contain_the_step_maps_derivative(case2):
    scenario = case2.with_jacobian("stereo")
    model = FreeCameraModel(scenario)
    step = FloatStep(scenario)
    centre, h = np.array([[0.01, -0.02, 0.01, 0.02, 0.01, -0.01]]), 1e-6
    D = model.step(Jet.seeds(centre - h, centre + h)).z_next.d[0]
    eps = 1e-7
    fd = np.column_stack(
        [(step(centre + eps * e)[0] - step(centre - eps * e)[0])[0] / (2 * eps) for e in np.eye(6)]
    )
    assert np.all(D.contains(fd, 1e-6))


def test_the_charts_linearisation_is_linearizes(case1):
    for kind in ("stereo", "mono_desired"):
        scenario = case1.with_jacobian(kind)
        A = chart_linearization(FreeCameraModel(scenario))
        assert np.allclose(A, 0.95 * np.eye(6), atol=1e-9)
        cert._check_against_linearize(scenario, tuple(np.linalg.eigvals(A)))
    wrong = case1.with_overrides({"calibration.focal_length": 0.018})
    A = chart_linearization(FreeCameraModel(wrong))
    cert._check_against_linearize(wrong, tuple(np.linalg.eigvals(A)))


# ---- a certificate --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def certificate(case2):
    return cert.certify(case2.with_jacobian("mono_desired"), time_budget_s=900.0, max_boxes=6000)


@pytest.mark.slow
def test_certificate_is_sound_against_sampling(certificate):
    c = certificate
    assert 0.0 < c.rho < c.sampled_rho
    assert c.boxes_checked > 0 and c.translation_radius_m > 0.005
    json.dumps(c.to_dict())
    # The float step decreases V at sampled states inside, and the loop runs on there.
    rng = np.random.default_rng(4)
    u = rng.normal(size=(2000, 6))
    u *= (rng.uniform(0, 1, size=(2000, 1)) ** (1 / 6)) / np.linalg.norm(u, axis=1, keepdims=True)
    x = math.sqrt(c.rho) * u @ c.M.T
    x_next, status = FloatStep(certificate_scenario(c))(x)
    assert np.all(status == 0) and np.all(c.V(x_next) < c.V(x))


def certificate_scenario(c):
    from drake_ibvs.scenarios import load_scenario

    return load_scenario(c.scenario).with_jacobian(c.jacobian)


def test_runs_from_the_certified_boundary_converge(certificate):
    scenario = certificate_scenario(certificate)
    x7 = chart_to_pose_vectors(certificate.boundary(200, seed=5))
    X_errs = [RigidTransform(Quaternion(v[:4]), v[4:]) for v in x7]
    result = simulate_batch(scenario, X_errs)
    assert all(s in (Status.CONVERGED, Status.CONVERGING) for s in result.statuses)


def test_states_where_the_loop_fails_are_never_inside(certificate, case2):
    scenario = certificate_scenario(certificate)
    # A point behind the camera: the camera 0.6 m forward along its axis (the target at 0.5 m).
    behind = pose_vectors_to_chart(geometry.pose_vector(RigidTransform([0.0, 0.0, 0.6])))
    assert not certificate.contains(behind)[0]
    # Random states where the loop stops, or where V does not decrease: none inside.
    rng = np.random.default_rng(6)
    x = rng.normal(size=(20000, 6)) * [0.2, 0.2, 0.3, 0.6, 0.6, 1.0]
    x = x[np.sum(x[:, 3:] ** 2, axis=1) < 3.9]
    x_next, status = FloatStep(scenario)(x)
    bad = (status != 0) | (certificate.V(x_next) >= certificate.V(x))
    assert bad.any() and not certificate.contains(x[bad]).any()


def test_an_initial_error_inside_is_reported(certificate):
    small = RigidTransform([0.002, -0.001, 0.001])
    assert certificate.contains_error(small)
    assert not certificate.contains_error(RigidTransform([0.0, 0.0, -0.45]))


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ({"controller.latency_periods": 1}, "controller.latency"),
        ({"controller.adaptive_gain": "{at_zero: 4.0, at_infinity: 0.4, slope_at_zero: 30.0}"},
         "controller.adaptive_gain"),
        ({"measurement.noise_std": 1e-6}, "measurement"),
        ({"controller.jacobian": "mono_estimated"}, "controller.jacobian"),
        ({"robot": "scara_dynamic"}, "robot"),
    ],
)  # fmt: skip
def test_unsupported_fields_are_refused_by_name(case2, override, field):
    scenario = case2.with_overrides(override) if "robot" not in override else None
    if (
        scenario is None
    ):  # the dynamic SCARA (the kinematic one: tests/stability/test_certify_scara)
        from drake_ibvs.scenarios import load_scenario

        scenario = load_scenario("paper-experiment")
    with pytest.raises(ValueError, match=f"^{field}"):
        cert.check_supported(scenario)
    with pytest.raises(ValueError, match="^method"):
        cert.certify(case2, method="sos")


@pytest.mark.slow
def test_the_analysis_script_runs_its_quick_mode(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")]),
    }
    script = repo / "analysis" / "certify.py"
    usage = subprocess.run(
        [sys.executable, str(script), "--help"], capture_output=True, text=True, env=env
    )
    assert usage.returncode == 0 and usage.stdout.startswith("usage:") and "--quick" in usage.stdout
    out = tmp_path / "certify"
    run = subprocess.run(
        [sys.executable, str(script), "--quick", "--out", str(out)],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    rows = json.loads((out / "certificates.json").read_text())
    assert {r["jacobian"] for r in rows} == {"stereo", "mono_desired"}
    assert all(r["rho"] > 0 and r["inside"]["failed"] == 0 for r in rows)
    assert all(r["largest_converging_scale"] >= 1.0 for r in rows)
    assert (out / "certify.md").read_text().startswith("# Certified regions of attraction")
