"""ViSP's adaptive gain (``controller.adaptive_gain``) against its closed form and the loop.

Oracles: lambda(0), lambda(inf) and lambda'(0) of ``AdaptiveGain`` (limits and a central
difference); an independent transcription of ViSP's ``vpServo::computeControlLaw`` (lambda at
||J^+ e||_inf) for one step of every Jacobian choice and for whole runs of the free camera; the
``image_error`` argument's twist equal to the constant-gain law's at lambda(||e||_inf / f); the
linearisation at the goal (eigenvalue 1 - lambda(0) T); the per-sample contraction of an exact
Jacobian loop (e_{k+1} = (1 - lambda_k T) e_k near the goal); and the batched law equal to the
single one.
"""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pydrake.autodiffutils import AutoDiffXd

from drake_ibvs import geometry, linearize, load_scenario, simulate
from drake_ibvs.conventions import Status
from drake_ibvs.loop import controller_parameters
from drake_ibvs.scenarios import ScenarioError
from drake_ibvs.simulation import simulate_batch
from drake_ibvs.systems.controller import AdaptiveGain, IbvsController_

VISP = {"at_zero": 4.0, "at_infinity": 0.4, "slope_at_zero": 30.0}
KINDS = ["stereo", "mono_desired", "mono_current", "mono_mean", "mono_estimated"]


@settings(max_examples=60, deadline=None)
@given(
    st.floats(0.1, 100.0),
    st.floats(0.01, 1.0),
    st.floats(0.0, 1000.0),
)
@example(1.0, 1.0, 1.0)  # equal ends: constant (found by hypothesis in CI)
@example(1.0, 0.99999, 0.125)  # a close to 0: the step must follow a / slope
def test_the_gain_has_the_stated_value_limit_and_slope(at_zero, fraction, slope):
    at_infinity = fraction * at_zero
    gain = AdaptiveGain(at_zero, at_infinity, slope)
    assert gain(0.0) == pytest.approx(at_zero, rel=1e-12)
    a = at_zero - at_infinity
    # lambda'(0) by AutoDiffXd through the same expression, and by a central difference at a
    # step well inside the exponential's scale a / slope.
    derivative = gain(AutoDiffXd(0.0, [1.0])).derivatives()[0]
    # ViSP's rule: equal ends (a within machine epsilon of 0) make a constant gain.
    expected = -slope if abs(a) > np.finfo(float).eps else 0.0
    assert derivative == pytest.approx(expected, rel=1e-12, abs=1e-12)
    if a > 1e-3 * at_zero and slope > 1e-3:
        assert gain(50.0 * a / slope) == pytest.approx(at_infinity, rel=1e-9, abs=1e-12)
        h = 1e-4 * a / slope
        difference = (gain(h) - gain(-h)) / (2 * h)
        assert difference == pytest.approx(-slope, rel=1e-5)
    # Monotone: more error, less gain.
    x = np.linspace(0.0, 1.0, 50)
    assert np.all(np.diff(gain(x)) <= 1e-12)


def test_equal_ends_give_a_constant_gain_as_visp():
    gain = AdaptiveGain(2.0, 2.0, 30.0)
    assert gain(0.0) == gain(0.3) == gain(1e6) == 2.0


def test_visp_example_values():
    """The issue's settings: a = 3.6, b = 30 / 3.6, so lambda(0.1) = 3.6 e^{-0.8333} + 0.4."""
    gain = AdaptiveGain(**VISP)
    assert gain(0.1) == pytest.approx(3.6 * math.exp(-30.0 / 3.6 * 0.1) + 0.4, rel=1e-14)


# ---- an independent transcription of ViSP's vpServo::computeControlLaw --------------------------
#
# ViSP (modules/vs/src/vpServo.cpp, eye-in-hand, no joint-limit avoidance): with the interaction
# matrix L of the chosen kind (CURRENT, DESIRED, MEAN = (L + L*) / 2) of normalised point
# features x = X / Z, ``J1p = L^+`` (SVD), ``e1 = J1p (s - s*)``, and ``v = -lambda(e1) e1`` where
# ``vpAdaptiveGain::operator()(vpColVector x)`` is ``value(x.infinityNorm())`` and
# ``value(x) = a exp(-b x) + c`` (``initStandard``: a = at_zero - at_infinity, b = slope / a, or 0
# when |a| is below machine epsilon, c = at_infinity). Written here from that description, with
# numpy's pinv and the textbook point interaction matrix, not with the package's law.


def visp_point_interaction_matrix(x, y, Z):
    """vpFeaturePoint::interaction: one normalised point's 2 x 6 rows."""
    return np.array([
        [-1.0 / Z, 0.0, x / Z, x * y, -(1.0 + x * x), y],
        [0.0, -1.0 / Z, y / Z, 1.0 + y * y, -x * y, -x],
    ])  # fmt: skip


def visp_interaction_matrix(s, Z, f):
    """L (2n x 6) of metric monocular features s = (x1, y1, ...) (m) at depths Z, in ViSP's
    normalised coordinates s / f."""
    xy = np.asarray(s).reshape(-1, 2) / f
    return np.vstack(
        [visp_point_interaction_matrix(x, y, z) for (x, y), z in zip(xy, Z, strict=True)]
    )


def visp_value(x, at_zero, at_infinity, slope_at_zero):
    a = at_zero - at_infinity
    b = 0.0 if abs(a) < np.finfo(float).eps else slope_at_zero / a
    return a * math.exp(-b * x) + at_infinity


def point_velocity_rows(p):
    """d p / d (v, w) (3 x 6) of a point p fixed in the world seen from a frame moving with the
    body twist (v, w): p' = -v - w x p."""
    X, Y, Z = p
    return np.array([
        [-1.0, 0.0, 0.0, 0.0, -Z, Y],
        [0.0, -1.0, 0.0, Z, 0.0, -X],
        [0.0, 0.0, -1.0, -Y, X, 0.0],
    ])  # fmt: skip


def stereo_interaction_matrix(s, f, d):
    """The exact stereo Jacobian (4n x 6) written from its definition, not from the package's
    entries: each point triangulated from its disparity (Z = f d / (Lx - Rx), X from the mean of
    Lx and Rx, Y from Ly), and each image coordinate u = f num / Z (num = X + d/2, X - d/2, Y, Y
    for Lx, Rx, Ly, Ry) differentiated along p' (``point_velocity_rows``), with the measured
    coordinate itself in the perspective term: du = (f dnum - u dZ) / Z."""
    rows = []
    for Lx, Rx, Ly, Ry in np.asarray(s, dtype=float).reshape(-1, 4):
        Z = f * d / (Lx - Rx)
        p = np.array([0.5 * (Lx + Rx) * Z / f, Ly * Z / f, Z])
        dX, dY, dZ = point_velocity_rows(p)
        rows += [
            (f * numerator - u * dZ) / Z
            for u, numerator in ((Lx, dX), (Rx, dX), (Ly, dY), (Ry, dY))
        ]
    return np.array(rows)


def visp_control_law(kind, s, s_desired, Z, Z_desired, f, d=None, gain=VISP):
    """v = -lambda(e1) e1 for features s (stereo: the exact stereo Jacobian over f, the one image
    Jacobian ViSP has no class for, in the same normalised units; mono_estimated: ViSP's CURRENT,
    the estimated depths being exact without noise)."""
    if kind == "stereo":
        L = stereo_interaction_matrix(s, f, d) / f
    else:
        L_current = visp_interaction_matrix(s, Z, f)
        L_desired = visp_interaction_matrix(s_desired, Z_desired, f)
        L = {
            "mono_current": L_current,
            "mono_estimated": L_current,
            "mono_desired": L_desired,
            "mono_mean": 0.5 * (L_current + L_desired),
        }[kind]
    error = (np.asarray(s) - s_desired) / f  # ViSP's features are normalised
    e1 = np.linalg.pinv(L) @ error
    return -visp_value(np.max(np.abs(e1)), **gain) * e1


def random_state(kind, rng, nf, n, scale):
    s_desired = rng.normal(0, 2e-3, nf)
    if kind == "stereo":  # positive disparities Lx - Rx (order Lx, Rx, Ly, Ry per point)
        s_desired[1::4] = s_desired[0::4] - 1e-2
        s_desired[3::4] = s_desired[2::4]
    return s_desired, s_desired + rng.normal(0, scale, nf), rng.uniform(0.4, 0.6, n)


@pytest.mark.parametrize("kind", KINDS)
def test_the_law_is_visps_control_law(kind):
    """One step of the law: the twist ViSP computes, with lambda at ||J^+ e||_inf (the default
    ``argument: twist``), for errors from round-off to the exponential's scale."""
    scenario = load_scenario("paper-case2").with_jacobian(kind)
    adaptive = scenario.with_overrides({"controller.adaptive_gain": VISP})
    law = IbvsController_[float](controller_parameters(adaptive))
    rng = np.random.default_rng(4)
    f, d = scenario.assumed_focal_length, scenario.assumed_baseline
    desired_depths = np.array(law.parameters.desired_depths or [0.5] * law.num_points)
    for scale in (1e-7, 1e-5, 3e-4, 1e-3, 3e-3):
        s_desired, s, depths = random_state(kind, rng, law.num_features, law.num_points, scale)
        V, status = law.compute_twist(s, s_desired, 0.0, depths, 1.0)
        expected = visp_control_law(kind, s, s_desired, depths, desired_depths, f, d)
        assert status is Status.RUNNING
        np.testing.assert_allclose(V, expected, rtol=1e-9, atol=1e-15 * np.max(np.abs(expected)))


@pytest.mark.parametrize("kind", KINDS)
def test_the_image_error_argument_is_the_constant_law_at_lambda_of_the_image_error(kind):
    """``argument: image_error``: lambda at ||s - s*||_inf / f (the documented alternative)."""
    scenario = load_scenario("paper-case2").with_jacobian(kind)
    adaptive = scenario.with_overrides(
        {"controller.adaptive_gain": {**VISP, "argument": "image_error"}}
    )
    law = IbvsController_[float](controller_parameters(adaptive))
    constant = IbvsController_[float](controller_parameters(scenario))
    rng = np.random.default_rng(5)
    f = scenario.assumed_focal_length
    for scale in (1e-5, 3e-4, 1e-3):
        s_desired, s, depths = random_state(kind, rng, law.num_features, law.num_points, scale)
        V, status = law.compute_twist(s, s_desired, 0.0, depths, 1.0)
        lam = AdaptiveGain(**VISP)(np.max(np.abs(s - s_desired)) / f)
        V_constant, _ = constant.compute_twist(s, s_desired, 0.0, depths, lam)
        assert status is Status.RUNNING
        np.testing.assert_allclose(V, V_constant, rtol=1e-13, atol=1e-16)


def visp_free_camera_run(scenario, steps):
    """The paper's free-camera loop with ViSP's law, written independently of the package: the
    camera's pose X_WC (4 x 4), the points projected by hand, v from ``visp_control_law``, and
    X_WC <- X_WC expm(T [v]) (scipy's matrix exponential). Returns the camera positions (K+1, 3)
    and the image error norms (K+1,)."""
    from scipy.linalg import expm

    kind = scenario.controller.jacobian
    f, d = scenario.camera.focal_length, scenario.camera.baseline
    p_OP = scenario.p_OP
    X_WC = (scenario.X_WO @ scenario.X_OC_initial).GetAsMatrix4()
    X_CO_desired = scenario.X_CO_desired.GetAsMatrix4()
    p_CP_desired = (X_CO_desired[:3, :3] @ p_OP.T).T + X_CO_desired[:3, 3]
    X_WO = scenario.X_WO.GetAsMatrix4()

    def features(p_CP):
        X, Y, Z = p_CP.T
        if kind == "stereo":  # (Lx, Rx, Ly, Ry) per point, paper eq. 1
            return np.column_stack(
                [f * (X + d / 2) / Z, f * (X - d / 2) / Z, f * Y / Z, f * Y / Z]
            ).reshape(-1)
        return np.column_stack([f * X / Z, f * Y / Z]).reshape(-1)

    s_desired = features(p_CP_desired)
    positions, norms = [], []
    T = scenario.controller.period
    for _ in range(steps + 1):
        X_CW = np.linalg.inv(X_WC)
        p_WP = (X_WO[:3, :3] @ p_OP.T).T + X_WO[:3, 3]
        p_CP = (X_CW[:3, :3] @ p_WP.T).T + X_CW[:3, 3]
        s = features(p_CP)
        positions.append(X_WC[:3, 3].copy())
        norms.append(np.linalg.norm(s - s_desired))
        v = visp_control_law(kind, s, s_desired, p_CP[:, 2], p_CP_desired[:, 2], f, d)
        twist = np.zeros((4, 4))
        w = v[3:]
        twist[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
        twist[:3, 3] = v[:3]
        X_WC = X_WC @ expm(T * twist)
    return np.array(positions), np.array(norms)


@pytest.mark.parametrize("start", ["issue", "paper"])
@pytest.mark.parametrize("kind", KINDS)
def test_a_whole_run_is_visps(kind, start):
    """The issue's case-2-like start and the paper's case 2 itself (where the Jacobian choices
    reach 1e-6 of the initial error at different times, 4.65 to 4.85 s): the camera path and the
    time to 1e-6 of the initial error from the ViSP transcription, and the package's run on them
    (to 1e-9 m)."""
    from pydrake.math import RigidTransform, RollPitchYaw

    scenario = (
        load_scenario("paper-case2")
        .with_jacobian(kind)
        .with_overrides({"controller.adaptive_gain": VISP, "duration": 8.0})
    )
    if start == "issue":
        scenario = scenario.with_initial_error(
            RigidTransform(RollPitchYaw(np.radians([10.0, 10.0, 15.0])), [-0.1, -0.1, -0.3])
        )
    steps = 160
    positions, norms = visp_free_camera_run(scenario, steps)
    run = simulate(scenario)
    np.testing.assert_allclose(run.x_WC[: steps + 1, 4:], positions, rtol=0, atol=1e-9)
    reached = np.flatnonzero(norms <= 1e-6 * norms[0])
    ours = np.flatnonzero(run.error_norms <= 1e-6 * run.error_norms[0])
    assert len(reached) and reached[0] == ours[0]


def test_linearisation_at_the_goal_uses_the_gain_at_zero():
    scenario = load_scenario("paper-case2").with_overrides({"controller.adaptive_gain": VISP})
    eigenvalues = linearize(scenario).eigenvalues
    T = scenario.controller.period
    moving = eigenvalues[np.abs(eigenvalues) > 1e-9]
    np.testing.assert_allclose(moving, 1.0 - VISP["at_zero"] * T, atol=1e-9)


def test_the_exact_jacobian_loop_contracts_at_one_minus_lambda_k_t_near_the_goal():
    """Stereo, free camera, a small start: the error's one-step ratio is 1 - lambda(x_k) T, with
    x_k = ||J^+ e_k||_inf (J the stereo Jacobian at s_k, by numpy's pinv), to second order in the
    error."""
    scenario = load_scenario("paper-case1").with_overrides({
        "controller.adaptive_gain": VISP,
        "initial_error.translation": [0.002, -0.001, 0.003],
        "duration": 2.0,
    })  # fmt: skip
    result = simulate(scenario)
    e = result.features - result.desired_features
    norms = np.linalg.norm(e, axis=1)
    f, d = scenario.assumed_focal_length, scenario.assumed_baseline
    x = np.array([
        np.max(np.abs(np.linalg.pinv(geometry.stereo_image_jacobian(s, f, d)) @ e_k))
        for s, e_k in zip(result.features, e, strict=True)
    ])  # fmt: skip
    predicted = 1.0 - AdaptiveGain(**VISP)(x[:-1]) * scenario.controller.period
    valid = norms[:-1] > 1e-10
    np.testing.assert_allclose(norms[1:][valid] / norms[:-1][valid], predicted[valid], atol=2e-3)


def test_adaptive_gain_converges_sooner_than_its_asymptotic_constant_gain():
    """From the paper's case 2: lambda >= at_infinity everywhere, so the adaptive loop reaches
    the tolerance no later than the constant loop at lambda = at_infinity, and, with lambda(0) =
    4, sooner than the constant lambda = 1 of the paper."""
    base = load_scenario("paper-case2")
    adaptive = simulate(base.with_overrides({"controller.adaptive_gain": VISP}))
    slow = simulate(base.with_overrides({"controller.gain": 0.4, "duration": 60.0}))
    paper = simulate(base)
    assert adaptive.status is Status.CONVERGED
    assert adaptive.time_to_tolerance < paper.time_to_tolerance < slow.time_to_tolerance


def test_the_batched_law_equals_the_single_law():
    scenario = load_scenario("paper-case2").with_overrides(
        {"controller.adaptive_gain": VISP, "duration": 4.0}
    )
    from pydrake.math import RigidTransform, RollPitchYaw

    rng = np.random.default_rng(8)
    X_errs = [
        RigidTransform(RollPitchYaw(rng.normal(0, 0.3, 3)), rng.normal(0, 0.1, 3)) for _ in range(4)
    ]
    batch = simulate_batch(scenario, X_errs, histories=True, stop_converged=False)
    for b, X_err in enumerate(X_errs):
        single = simulate(scenario.with_initial_error(X_err))
        k = single.steps
        assert batch.statuses[b] is single.status
        np.testing.assert_allclose(batch.x_WC[: k + 1, b], single.x_WC, rtol=0, atol=1e-9)
        np.testing.assert_allclose(batch.twists[: k + 1, b], single.twists, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "adaptive, field",
    [
        ({"at_zero": 1.0, "at_infinity": 2.0}, "controller.adaptive_gain.at_infinity"),
        ({"at_zero": 300.0}, "controller.adaptive_gain.at_zero"),  # times T = 15 > 10
        ({"at_zero": -1.0}, "controller.adaptive_gain.at_zero"),
        ({"slope_at_zero": -1.0}, "controller.adaptive_gain.slope_at_zero"),
        ({"at_infinity": math.inf}, "controller.adaptive_gain.at_infinity"),
    ],
)
def test_bad_adaptive_gains_name_the_field(adaptive, field):
    with pytest.raises(ScenarioError) as error:
        load_scenario("paper-case2").with_overrides({"controller.adaptive_gain": adaptive})
    assert error.value.field == field


@pytest.mark.slow
def test_compare_runs_constant_and_adaptive_gain_side_by_side(tmp_path, capsys):
    """With ``controller.adaptive_gain`` set, ``compare`` runs each Jacobian twice; the adaptive
    runs' summaries hold their gain, and each reaches the tolerance sooner here (lambda >= 1)."""
    import json

    from drake_ibvs.cli import main

    out = tmp_path / "cmp"
    settings = ["--set", "controller.adaptive_gain={at_zero: 4.0, at_infinity: 1.0}"]
    assert main(["compare", "paper-case1", "--out", str(out), *settings]) == 0
    for kind in ("stereo", "mono_desired"):
        constant = json.loads((out / kind / "summary.json").read_text())
        adaptive = json.loads((out / f"{kind}-adaptive_gain" / "summary.json").read_text())
        assert constant["adaptive_gain"] is None
        assert adaptive["adaptive_gain"]["at_zero"] == 4.0
        assert adaptive["time_to_tolerance"] < constant["time_to_tolerance"]
    printed = capsys.readouterr().out
    assert "stereo-adaptive_gain" in printed and "tolerance at" in printed


def test_a_gain_study_refuses_an_adaptive_scenario():
    """The gain study sets controller.gain, which the adaptive law does not read: refused, not a
    flat curve."""
    from drake_ibvs.stability.linearization import LinearizationError, gain_sweep

    scenario = load_scenario("paper-case2").with_overrides({"controller.adaptive_gain": VISP})
    with pytest.raises(LinearizationError, match="controller.adaptive_gain"):
        gain_sweep(scenario, [0.1, 0.5])
