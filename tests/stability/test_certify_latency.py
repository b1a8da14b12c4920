"""The kinematic SCARA's certificate with its latency states (``certify_latency``): the 8-D step
map is the loop's (float and enclosed), its linearisation the closed form and ``linearize``'s, the
modal V makes it normal, and a short certificate's claims survive sampling (a necessary check)."""

import json

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform

from drake_ibvs.conventions import Status
from drake_ibvs.loop import build_loop
from drake_ibvs.simulation import simulate_batch
from drake_ibvs.stability import certify as cert
from drake_ibvs.stability import certify_checks
from drake_ibvs.stability.certify_certificate import CHART_SCARA_LATENCY
from drake_ibvs.stability.certify_interval import Interval, Jet
from drake_ibvs.stability.certify_latency import (
    FloatScaraLatencyStep,
    LatencySearchModel,
    ScaraLatencyModel,
    closed_form_linearization,
    lyapunov_factor,
    modes,
    rest_states,
    run_held_starts,
)
from drake_ibvs.stability.certify_lyapunov import (
    chart_linearization,
    lyapunov_weight,
    verified_inverse,
)
from drake_ibvs.stability.certify_quadratic import Quadratic
from drake_ibvs.stability.certify_scara import goal_joints, states_to_pose_vectors
from drake_ibvs.stability.linearization import linearize
from drake_ibvs.systems import scara
from drake_ibvs.systems.ports import from_batch, to_batch

GOOD = (Status.CONVERGED, Status.CONVERGING)


@pytest.fixture(scope="module")
def delayed(experiment):
    """The paper's experiment on the kinematic SCARA with its own latency (36 ms)."""
    scenario = experiment.with_overrides({"robot": "scara_kinematic"})
    assert scenario.latency == pytest.approx(0.036)
    return scenario


@pytest.fixture(scope="module")
def held_period(experiment):
    """The same with latency = T: the new command waits for the next period."""
    return experiment.with_overrides({"robot": "scara_kinematic", "controller.latency": 0.05})


def _loop_step(scenario, x):
    """The states (e, w) after one discrete update of the loop's own Diagram (B samples)."""
    q = goal_joints(scenario) + x[:, :4]
    X7 = states_to_pose_vectors(scenario, x[:, :4])
    loop = build_loop(
        scenario, loggers=False, X_errs=[RigidTransform(Quaternion(v[:4]), v[4:]) for v in X7]
    )
    context = loop.diagram.CreateDefaultContext()
    loop.set_joint_positions(context, q)
    plant_context = loop.plant.GetMyContextFromRoot(context)
    plant_context.get_mutable_discrete_state(1).SetFromVector(from_batch(x[:, 4:]))
    update = loop.diagram.EvalUniquePeriodicDiscreteUpdate(context)
    assert update.num_groups() == 2
    q_next = to_batch(update.get_vector(0).CopyToVector(), 4)
    w_next = to_batch(update.get_vector(1).CopyToVector(), 4)
    return np.column_stack([q_next - goal_joints(scenario), w_next])


def _half(lo, hi):
    m = 0.5 * lo + 0.5 * hi
    return np.maximum(hi - m, m - lo)


# ---- the step map ------------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["delayed", "held_period"])
def test_the_linearisation_is_the_closed_form_and_linearizes(case, request):
    scenario = request.getfixturevalue(case)
    T, tau, lam = 0.05, scenario.latency, scenario.controller.gain
    A = chart_linearization(ScaraLatencyModel(scenario))
    np.testing.assert_allclose(A, closed_form_linearization(scenario), atol=1e-12)
    eye = np.eye(4)  # every exact Jacobian: K = du/de = -lambda I at the goal
    closed = np.block([[(1 - lam * (T - tau)) * eye, tau * eye], [-lam * eye, 0 * eye]])
    np.testing.assert_allclose(A, closed, atol=1e-9)
    # The loop's own state is (q, the held command): the same coordinates, less q*.
    theirs = linearize(scenario)
    assert theirs.method == "step_map_autodiff"
    np.testing.assert_allclose(A, theirs.A, atol=1e-9)
    cert._check_against_linearize(scenario, tuple(np.linalg.eigvals(A)))
    kappa, (slow, fast) = modes(A)
    assert kappa == pytest.approx(-lam) and abs(fast) < abs(slow) < 1.0
    # z^2 - (1 - lambda (T - tau)) z + lambda tau = 0 (linearize's two poles per joint).
    poles = np.roots([1.0, -(1.0 - lam * (T - tau)), lam * tau])
    np.testing.assert_allclose(sorted([slow, fast]), sorted(poles))


def test_the_float_step_is_the_loops(delayed, held_period):
    rng = np.random.default_rng(0)
    for scenario in (delayed, held_period, delayed.with_overrides({"scara.law": "naive"})):
        x = np.column_stack([rng.normal(size=(6, 4)) * 0.02, rng.normal(size=(6, 4)) * 0.05])
        x_next, status = FloatScaraLatencyStep(scenario)(x)
        assert np.all(status == 0)
        np.testing.assert_allclose(x_next, _loop_step(scenario, x), atol=1e-13)


@pytest.mark.parametrize("jacobian", ["stereo", "mono_mean"])
def test_enclosures_contain_the_loops_step(delayed, jacobian):
    scenario = delayed.with_overrides({"controller.jacobian": jacobian})
    rng = np.random.default_rng(1)
    M = np.linalg.qr(rng.normal(size=(8, 8)))[0] @ np.diag([0.02] * 4 + [0.1] * 4)
    model = ScaraLatencyModel(scenario, M, verified_inverse(M))
    centres = rng.normal(size=(3, 8)) * 0.5
    h, points = 0.05, 12
    deltas = rng.uniform(-1, 1, size=(3, points, 8))
    x = np.concatenate([(centres[b] + h * deltas[b]) @ M.T for b in range(3)])
    z_next = np.linalg.solve(M, _loop_step(scenario, x).T).T.reshape(3, points, 8)
    evaluation = model.step(Quadratic.seeds(centres - h, centres + h))
    assert evaluation.valid.all(), evaluation.reasons
    G = evaluation.z_next
    for b in range(3):
        d = deltas[b] * (h / _half(centres - h, centres + h)[b])
        poly = G.c[b] + d @ G.a[b].T + np.einsum("ikl,pk,pl->pi", G.q[b], d, d)
        assert np.all(np.abs(z_next[b] - poly) <= G.r[b] + 1e-12)
    thin = model.step(Interval(centres))
    step = np.linalg.solve(M, _loop_step(scenario, centres @ M.T).T).T
    assert np.all(thin.z_next.contains(step, 1e-13))
    # The jets contain the float step's derivative.
    centre, eps = centres[:1] * 0.1, 1e-7
    D = model.step(Jet.seeds(centre - 1e-6, centre + 1e-6)).z_next.d[0]
    step = FloatScaraLatencyStep(scenario)

    def z_step(z):
        return np.linalg.solve(M, step(z @ M.T)[0][0])

    fd = np.column_stack(
        [(z_step(centre + eps * u) - z_step(centre - eps * u)) / (2 * eps) for u in np.eye(8)]
    )
    assert np.all(D.contains(fd, 1e-6))


def test_a_joint_limit_is_checked_at_the_breakpoint_and_the_next_joints(delayed):
    model = ScaraLatencyModel(delayed)
    q3 = goal_joints(delayed)[2]  # the quill's travel from its end stop (q3 >= 0)
    tau = delayed.latency
    # e inside, but the held command takes the quill past its end stop by t_k + tau.
    w3 = -(q3 + 0.01) / tau
    boxes = np.array([[0, 0, 0, 0, 0, 0, w3, 0], [0, 0, -q3 - 1e-4, 0, 0, 0, 0, 0]])
    evaluation = model.step(Quadratic.seeds(boxes - 1e-6, boxes + 1e-6))
    assert not evaluation.valid.any()
    assert "held command's end" in evaluation.reasons[0]
    assert "position limits" in evaluation.reasons[1]
    _, status = FloatScaraLatencyStep(delayed)(boxes)
    assert np.all(status == Status.JOINT_LIMIT)


def _search_model(scenario):
    import scipy.linalg

    A = chart_linearization(ScaraLatencyModel(scenario))
    Q, _ = lyapunov_weight(scenario, "blend")
    P = scipy.linalg.solve_discrete_lyapunov(A.T, Q)
    M = lyapunov_factor(P / np.linalg.eigvalsh(P)[-1])
    return A, P, M, LatencySearchModel(scenario, M, verified_inverse(M))


def test_the_modal_weight_and_the_factor(delayed):
    A, P, M, _ = _search_model(delayed)
    Q, name = lyapunov_weight(delayed, "blend")
    assert name == "blend" and Q.shape == (8, 8) and np.all(np.linalg.eigvalsh(Q) > 0)
    P_n = np.linalg.inv(P / np.linalg.eigvalsh(P)[-1])
    np.testing.assert_allclose(M @ M.T, P_n, rtol=1e-9, atol=1e-12 * np.abs(P_n).max())
    assert np.all(M[:4, 4:] == 0.0)  # e = M_ee zeta, exactly
    # A Kronecker product: every joint's 2 x 2 block (e_i, w_i) proportional.
    blocks = M[[0, 4]][:, [0, 4]], M[[2, 6]][:, [2, 6]]
    ratio = [b[1, 0] / b[0, 0] for b in blocks] + [b[1, 1] / b[0, 0] for b in blocks]
    np.testing.assert_allclose(ratio[:2], ratio[0], rtol=1e-9)
    # The modal V: in the poles' eigenvectors' coordinates A is diag(mu_s I, mu_f I).
    kappa, (slow, fast) = modes(A)
    E = [np.vstack([np.eye(4), kappa / mu * np.eye(4)]) for mu in (slow, fast)]
    np.testing.assert_allclose(E[0].T @ P @ E[1], 0.0, atol=1e-9 * np.abs(P).max())
    # A calibration error: K is no longer a multiple of I, no modal form (T^2 Q_e for w).
    wrong = delayed.with_overrides({"calibration.focal_length": 0.018})
    assert modes(closed_form_linearization(wrong)) is None
    Q_wrong, _ = lyapunov_weight(wrong, "blend")
    np.testing.assert_allclose(Q_wrong[4:, 4:], 0.05**2 * Q_wrong[:4, :4])


def test_the_completed_square_bounds_every_held_command(delayed):
    _, _, M, model = _search_model(delayed)
    assert 0.05 < model.kappa < 0.2 and model.level_cap > 0.0
    rng = np.random.default_rng(11)
    zeta = rng.normal(size=(400, 4)) * np.sqrt(model.level_cap) * 0.3
    y = rng.normal(size=(400, 4)) * np.sqrt(model.level_cap) * 0.3
    step = FloatScaraLatencyStep(delayed)
    G = np.linalg.solve(M, step(np.column_stack([zeta, y]) @ M.T)[0].T).T
    a = np.linalg.solve(M, step(np.column_stack([zeta, 0 * y]) @ M.T)[0].T).T
    lhs = np.sum(G**2, axis=1) - np.sum(y**2, axis=1)
    assert np.all(lhs <= np.sum((a @ model.B.T) ** 2, axis=1) + 1e-15)
    # The search's enclosures contain G~ = B a(zeta); its linear part is a multiple of I.
    h = 0.002
    centres = zeta[:3] * 0.2
    evaluation = model.step(Quadratic.seeds(centres - h, centres + h))
    assert evaluation.valid.all(), evaluation.reasons
    deltas = rng.uniform(-1, 1, size=(3, 10, 4))
    for b in range(3):
        points = centres[b] + h * deltas[b]
        x = np.column_stack([points, 0 * points]) @ M.T
        g = np.linalg.solve(M, step(x)[0].T).T @ model.B.T
        G = evaluation.z_next
        d = deltas[b] * (h / _half(centres - h, centres + h)[b])
        poly = G.c[b] + d @ G.a[b].T + np.einsum("ikl,pk,pl->pi", G.q[b], d, d)
        assert np.all(np.abs(g - poly) <= G.r[b] + 1e-12)
    D = chart_linearization(model)
    np.testing.assert_allclose(D.T @ D, (1 - model.kappa) * np.eye(4), atol=1e-9)
    # The fibre: where the set allows a held command that takes the quill past its end stop by
    # t_k + tau, the box fails (a wide w-range: M = diag(0.05 I, I), C = diag(0.72 I, 0)).
    wide = np.diag([0.05] * 4 + [1.0] * 4)
    model = LatencySearchModel(delayed, wide, verified_inverse(wide))
    assert model.level_cap == pytest.approx((0.13 / 0.05) ** 2)
    near = np.array([[0.0, 0.0, -2.0, 0.0], [0.0, 0.0, -0.2, 0.0]])  # e3 = -0.10 m, -0.01 m
    evaluation = model.step(Quadratic.seeds(near - 1e-5, near + 1e-5))
    assert list(evaluation.valid) == [False, True]
    assert "held command's end" in evaluation.reasons[0]


def test_refusals_name_the_field(experiment, case2):
    with pytest.raises(ValueError, match="^robot: scara_dynamic"):
        cert.check_supported(experiment)
    free = case2.with_overrides({"controller.latency": 0.02})
    with pytest.raises(ValueError, match=r"^controller.latency: .*531,440 boxes"):
        cert.check_supported(free)
    cert.check_supported(experiment.with_overrides({"robot": "scara_kinematic"}))


# ---- a certificate --------------------------------------------------------------------------

BOXES = 4000  # a box budget: the same certificate on any machine


@pytest.fixture(scope="module")
def certificate(delayed):
    return cert.certify(delayed, time_budget_s=900.0, max_boxes=BOXES)


def test_the_certificate(certificate):
    c = certificate
    assert c.dimension == 8 and c.holds_command and c.chart == CHART_SCARA_LATENCY
    assert c.state_names[6] == "w3 [m/s]" and len(c.state_names) == 8
    assert 0.0 < c.rho < c.sampled_rho and c.boxes_checked == BOXES
    assert c.limited_by == "the box budget"
    record = json.loads(json.dumps(c.to_dict()))
    assert record["dimension"] == 8 and record["radii_method"].count("validated") == 2
    assert "at rest" in record["radii_method"]
    assert c.translation_radius_m > 0.0 and c.rotation_radius_deg > 0.0


def test_the_radii_are_of_starts_at_rest(certificate):
    c = certificate
    r, theta = c.translation_radius_m, c.rotation_radius_deg
    u = np.random.default_rng(4).normal(size=(50, 3))
    t = 0.98 * r * u / np.linalg.norm(u, axis=1, keepdims=True)
    X7 = np.column_stack([np.ones(50), np.zeros((50, 3)), t])
    states, ok = c.pose_vectors_to_states(X7)
    assert ok.all() and states.shape == (50, 8) and np.all(states[:, 4:] == 0.0)
    assert c.contains_errors(X7).all()
    half = np.radians(0.49 * theta)
    assert c.contains_errors(np.array([[np.cos(half), 0, 0, np.sin(half), 0, 0, 0]])).all()
    half = np.radians(0.51 * theta)
    assert not c.contains_errors(np.array([[np.cos(half), 0, 0, np.sin(half), 0, 0, 0]])).any()
    np.testing.assert_allclose(c.states_to_pose_vectors(states), X7, atol=1e-9)


def _inside(c, n, seed):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 8))
    u *= (rng.uniform(size=(n, 1)) ** (1 / 8)) / np.linalg.norm(u, axis=1, keepdims=True)
    return np.sqrt(c.rho) * u @ c.M.T


def test_v_decreases_at_the_first_float_step_inside(certificate, delayed):
    c = certificate
    x = _inside(c, 10_000, 5)
    assert np.any(np.abs(x[:, 4:]) > 0.0)
    x_next, status = FloatScaraLatencyStep(delayed)(x)
    assert np.all(status == 0) and np.all(c.V(x_next) < c.V(x))
    assert c.first_step_decreases(x).all()


def test_runs_from_rest_inside_converge(certificate, delayed):
    c = certificate
    starts = rest_states(c, 1000, seed=6)
    assert np.all(c.V(starts) <= c.rho) and np.all(starts[:, 4:] == 0.0)
    X7 = c.states_to_pose_vectors(starts)
    X_errs = [RigidTransform(Quaternion(v[:4] / np.linalg.norm(v[:4])), v[4:]) for v in X7]
    result = simulate_batch(delayed.with_overrides({"duration": 10.0}), X_errs)
    assert all(s in GOOD for s in result.statuses)


def test_runs_from_a_held_command_inside_converge(certificate, delayed):
    c = certificate
    x = _inside(c, 200, 7)
    statuses = run_held_starts(delayed.with_overrides({"duration": 10.0}), x)
    assert np.all(np.isin(statuses, [int(s) for s in GOOD]))


def _beyond_every_limit_is_outside(c, scenario):
    """The nearest state of the certified set's V beyond each joint limit (by 1e-9) is outside,
    and so are random states around it; the loop's float step stops at each."""
    limits, q_star = scara.joint_limits(), goal_joints(scenario)
    P_inverse = np.linalg.inv(c.P)
    rng = np.random.default_rng(8)
    for i in range(4):
        for bound in (limits.lower[i], limits.upper[i]):
            b = bound - q_star[i] + np.sign(bound - q_star[i]) * 1e-9
            nearest = b * P_inverse[:, i] / P_inverse[i, i]  # min V on {x_i = b}
            x = nearest + rng.normal(size=(20, 8)) * np.sqrt(c.rho) * 0.05
            x[:, i] = b
            x = np.vstack([nearest, x])
            assert not c.contains(x).any()
            assert np.all(FloatScaraLatencyStep(scenario)(x)[1] != 0)


def test_a_state_outside_a_joint_limit_is_never_inside(certificate, delayed):
    _beyond_every_limit_is_outside(certificate, delayed)


def test_the_sampled_checks(certificate, delayed):
    inside = certify_checks.check_inside(certificate, delayed, 300, seed=2)
    assert inside["failed"] == 0 and inside["not_decreasing"] == 0
    assert inside["runs_start"].startswith("at rest")


@pytest.mark.slow
def test_ten_thousand_runs_from_rest_inside_converge(certificate, delayed):
    inside = certify_checks.check_inside(certificate, delayed, 10_000, seed=9)
    assert inside["samples"] == 10_000 and inside["failed"] == 0
    assert inside["not_decreasing"] == 0


@pytest.mark.slow
def test_the_whole_certificate(delayed):
    """Without a budget the search ends at the quill's end stop (``level_cap``)."""
    c = cert.certify(delayed, time_budget_s=900.0, max_boxes=200_000, workers=2)
    assert c.limited_by == "a box at the smallest size" and c.boxes_checked < 200_000
    assert 0.95 * c.sampled_rho < c.rho < c.sampled_rho
    assert 0.06 < c.translation_radius_m < 0.083 and 10.0 < c.rotation_radius_deg < 14.9
    _beyond_every_limit_is_outside(c, delayed)
    inside = certify_checks.check_inside(c, delayed, 2000, seed=12, workers=2)
    assert inside["failed"] == 0 and inside["not_decreasing"] == 0
    statuses = run_held_starts(delayed.with_overrides({"duration": 10.0}), _inside(c, 1000, 13))
    assert np.all(np.isin(statuses, [int(s) for s in GOOD]))
    e = rest_states(c, 200, seed=14, boundary=True)
    assert c.first_step_decreases(e).all()


def test_latency_of_a_whole_period(held_period):
    c = cert.certify(held_period, time_budget_s=900.0, max_boxes=1500)
    assert c.dimension == 8 and 0.0 < c.rho < c.sampled_rho
    x = _inside(c, 2000, 10)
    assert c.first_step_decreases(x).all()
    assert certify_checks.check_inside(c, held_period, 100)["failed"] == 0
