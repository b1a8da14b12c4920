"""The kinematic SCARA's certified region of attraction (``certify_scara``): the step map's
enclosures contain the loop's own step, its jets the derivative, its linearisation is
``linearize``'s, and a short certificate's claims survive sampling (a necessary check)."""

import json

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform

from drake_ibvs.conventions import Status
from drake_ibvs.loop import build_loop
from drake_ibvs.simulation import simulate_batch
from drake_ibvs.stability import certify as cert
from drake_ibvs.stability.certify_affine import Affine
from drake_ibvs.stability.certify_certificate import (
    CHART_SCARA,
    _ray_radius,
    _sphere_directions,
    _translations,
    _yaws,
)
from drake_ibvs.stability.certify_interval import Interval, Jet
from drake_ibvs.stability.certify_lyapunov import chart_linearization, verified_inverse
from drake_ibvs.stability.certify_quadratic import Quadratic
from drake_ibvs.stability.certify_scara import (
    FloatScaraStep,
    ScaraModel,
    camera_points,
    goal_joints,
    head_jacobians,
    states_to_pose_vectors,
)
from drake_ibvs.systems import scara
from drake_ibvs.systems.robot_controller import RobotController_

MOUNT = "{translation: [0.004, -0.003, 0.002], rotation: !Rpy { deg: [0, 0, 3] }}"


@pytest.fixture(scope="module")
def kinematic(experiment):
    """The paper's experiment on the kinematic SCARA without latency (certifiable)."""
    return experiment.with_overrides({"robot": "scara_kinematic", "controller.latency": 0.0})


def _variant(kinematic, law="consistent", jacobian="stereo", mount=False):
    overrides = {"scara.law": law, "controller.jacobian": jacobian}
    if mount:
        overrides["calibration.head_mounting_error"] = MOUNT
    return kinematic.with_overrides(overrides)


def _loop_step(scenario, e):
    """The joint states after one discrete update of the loop's own Diagram (B samples)."""
    q = goal_joints(scenario) + e
    # The initial errors at these joints: the loop's divergence bounds scale with them.
    X7 = states_to_pose_vectors(scenario, e)
    X_errs = [RigidTransform(Quaternion(v[:4]), v[4:]) for v in X7]
    loop = build_loop(scenario, loggers=False, X_errs=X_errs)
    context = loop.diagram.CreateDefaultContext()
    loop.set_joint_positions(context, q)
    update = loop.diagram.EvalUniquePeriodicDiscreteUpdate(context)
    assert update.num_groups() == 1 and update.get_vector(0).size() == 4 * len(e)
    return update.get_vector(0).CopyToVector().reshape(4, -1).T - goal_joints(scenario)


def _half(lo, hi):
    m = 0.5 * lo + 0.5 * hi
    return np.maximum(hi - m, m - lo)


def test_float_kinematics_are_the_plants(kinematic):
    scenario = _variant(kinematic, mount=True)
    rng = np.random.default_rng(0)
    q = goal_joints(scenario) + rng.uniform(-0.3, 0.3, size=(5, 4))
    head = scara.HeadKinematics_[float](scenario.head_mounting_error, 1)
    controller = RobotController_[float]("consistent", 0.05)
    p_WP = scenario.X_WO.multiply(scenario.p_OP.T)
    mount = scenario.head_mounting_error
    mounting = (mount.rotation().matrix(), mount.translation())
    for q_b in q:
        x = head.head_poses(q_b[None])[0]
        X_WC = RigidTransform(Quaternion(x[:4] / np.linalg.norm(x[:4])), x[4:])
        expected = X_WC.inverse().multiply(p_WP).T
        np.testing.assert_allclose(camera_points(q_b, p_WP, mounting)[0], expected, atol=1e-14)
        np.testing.assert_allclose(
            head_jacobians(q_b)[0], controller.head_jacobian(q_b), atol=1e-14
        )


@pytest.mark.parametrize(
    ("law", "jacobian", "mount"),
    [
        ("consistent", "stereo", False),
        ("naive", "stereo", False),
        ("consistent", "mono_desired", False),
        ("naive", "mono_mean", False),
        ("consistent", "stereo", True),
    ],
)
def test_enclosures_contain_the_loops_step(kinematic, law, jacobian, mount):
    scenario = _variant(kinematic, law, jacobian, mount)
    M = np.diag([0.8, 1.2, 0.5, 1.5])
    model = ScaraModel(scenario, M, verified_inverse(M))
    rng = np.random.default_rng(1)
    centres = rng.normal(size=(3, 4)) * 0.03
    h, points = 0.004, 12
    deltas = rng.uniform(-1, 1, size=(3, points, 4))
    e = np.concatenate([(centres[b] + h * deltas[b]) @ M.T for b in range(3)])
    e_next = _loop_step(scenario, e)
    z_next = np.linalg.solve(M, e_next.T).T.reshape(3, points, 4)
    # The float step is the loop's step.
    float_next, status = FloatScaraStep(scenario)(e)
    assert np.all(status == 0)
    np.testing.assert_allclose(float_next, e_next, atol=1e-13)
    for seeds in (Quadratic, Affine):
        evaluation = model.step(seeds.seeds(centres - h, centres + h))
        assert evaluation.valid.all(), evaluation.reasons
        G = evaluation.z_next
        for b in range(3):
            d = deltas[b] * (h / _half(centres - h, centres + h)[b])
            poly = G.c[b] + d @ G.a[b].T
            if seeds is Quadratic:
                poly = poly + np.einsum("ikl,pk,pl->pi", G.q[b], d, d)
            assert np.all(np.abs(z_next[b] - poly) <= G.r[b] + 1e-12), seeds
    thin = model.step(Interval(centres))
    step = np.linalg.solve(M, _loop_step(scenario, centres @ M.T).T).T
    assert np.all(thin.z_next.contains(step, 1e-13))
    assert np.max(thin.z_next.hi - thin.z_next.lo) < 1e-10


def test_jets_contain_the_step_maps_derivative(kinematic):
    scenario = _variant(kinematic, "naive", "stereo")
    model = ScaraModel(scenario)
    step = FloatScaraStep(scenario)
    centre, h = np.array([[0.02, -0.03, 0.01, 0.04]]), 1e-6
    D = model.step(Jet.seeds(centre - h, centre + h)).z_next.d[0]
    eps = 1e-7
    fd = np.column_stack(
        [(step(centre + eps * u)[0] - step(centre - eps * u)[0])[0] / (2 * eps) for u in np.eye(4)]
    )
    assert np.all(D.contains(fd, 1e-6))


def test_invalid_boxes_say_why(kinematic):
    # The goal near the stretched arm (q2* about 0.54 rad), so q2 = 0 is within the series.
    far = kinematic.with_overrides(
        {"target.X_WO.translation": [0.53, 0.0, -0.4], "initial_error.translation": [0, 0, 0]}
    )
    model = ScaraModel(far)
    q2 = goal_joints(far)[1]
    assert 0.3 < q2 < 0.7
    # The elbow stretched inside the box; the quill beyond its travel; a box beyond the series.
    lo = np.array([[0.0, -q2 - 0.01, 0.0, 0.0], [0.0, 0.0, 10.0, 0.0], [-1.2, 0, 0, 0]])
    hi = np.array([[0.0, -q2 + 0.01, 0.0, 0.0], [0.0, 0.0, 10.1, 0.0], [1.2, 0, 0, 0]])
    evaluation = model.step(Quadratic.seeds(lo, hi))
    assert not evaluation.valid.any()
    assert "rank tolerance" in evaluation.reasons[0]
    assert "limits" in evaluation.reasons[1] and "series" in evaluation.reasons[2]
    # The float step agrees: the arm refuses the stretched elbow.
    _, status = FloatScaraStep(far)(np.array([[0.0, -q2, 0.0, 0.0]]))
    assert status[0] == Status.ARM_SINGULARITY


@pytest.mark.parametrize("law", ["consistent", "naive"])
def test_the_charts_linearisation_is_linearizes(kinematic, law):
    scenario = _variant(kinematic, law)
    A = chart_linearization(ScaraModel(scenario))
    np.testing.assert_allclose(A, 0.95 * np.eye(4), atol=1e-9)
    cert._check_against_linearize(scenario, tuple(np.linalg.eigvals(A)))
    wrong = scenario.with_overrides({"calibration.focal_length": 0.018, "scara.law": law})
    A = chart_linearization(ScaraModel(wrong))
    assert not np.allclose(A, 0.95 * np.eye(4), atol=1e-3)
    cert._check_against_linearize(wrong, tuple(np.linalg.eigvals(A)))


# ---- a certificate --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def certificate(kinematic):
    return cert.certify(kinematic, time_budget_s=900.0, max_boxes=4000)


@pytest.mark.slow
def test_certificate_is_sound_against_sampling(certificate, kinematic):
    c = certificate
    assert c.dimension == 4 and c.P.shape == (4, 4) and len(c.state_names) == 4
    assert c.state_names[2] == "q3 [m]" and c.chart == CHART_SCARA
    assert 0.0 < c.rho < c.sampled_rho and c.boxes_checked > 0
    record = json.loads(json.dumps(c.to_dict()))
    assert record["dimension"] == 4 and record["radii_method"].count("validated") == 2
    rng = np.random.default_rng(2)
    u = rng.normal(size=(1000, 4))
    u *= (rng.uniform(0, 1, size=(1000, 1)) ** 0.25) / np.linalg.norm(u, axis=1, keepdims=True)
    e = np.sqrt(c.rho) * u @ c.M.T
    e_next, status = FloatScaraStep(kinematic)(e)
    assert np.all(status == 0) and np.all(c.V(e_next) < c.V(e))
    assert c.first_step_decreases(e).all()


def test_runs_from_the_certified_boundary_converge(certificate, kinematic):
    e = certificate.boundary(60, seed=3)
    assert certificate.first_step_decreases(e).all()
    X7 = certificate.states_to_pose_vectors(e)
    states, ok = certificate.pose_vectors_to_states(X7)
    assert ok.all() and np.max(np.abs(states - e)) < 1e-9
    X_errs = [RigidTransform(Quaternion(v[:4]), v[4:]) for v in X7]
    result = simulate_batch(kinematic.with_overrides({"duration": 10.0}), X_errs)
    assert all(s in (Status.CONVERGED, Status.CONVERGING) for s in result.statuses)


def test_pose_errors_and_radii(certificate):
    c = certificate
    r, theta = c.translation_radius_m, c.rotation_radius_deg
    assert 0.005 < r < 0.5 and 0.5 < theta < 90.0
    u = np.random.default_rng(4).normal(size=(50, 3))
    t = 0.98 * r * u / np.linalg.norm(u, axis=1, keepdims=True)
    inside = np.column_stack([np.ones(50), np.zeros((50, 3)), t])
    assert c.contains_errors(inside).all()
    half = np.radians(0.49 * theta)
    yaw = np.array([[np.cos(half), 0, 0, np.sin(half), 0, 0, 0]])
    assert c.contains_errors(yaw).all() and c.contains_error(RigidTransform([0.001, 0, 0]))
    # A tilt cannot be held by the arm (ok False); a far error is outside.
    far = np.array([[np.cos(0.05), np.sin(0.05), 0, 0, 0, 0, 0], [1, 0, 0, 0, 0.0, 0, 0.15]])
    states, ok = c.pose_vectors_to_states(far)
    assert not ok[0] and ok[1] and not c.contains_errors(far).any()


def test_the_validated_radii_are_below_the_sampled_ones(certificate):
    c = certificate
    u = _sphere_directions(100)
    sampled = _ray_radius(lambda r: c.contains_errors(_translations(r[:, None] * u)), len(u), 1.0)
    assert c.translation_radius_m <= sampled <= 1.03 * c.translation_radius_m
    sense = np.array([1.0, -1.0])
    yaw = _ray_radius(lambda r: c.contains_errors(_yaws(sense * r)), 2, np.pi)
    assert abs(np.degrees(yaw) - c.rotation_radius_deg) < 1e-6 * c.rotation_radius_deg


def test_a_mounted_head_is_certified(kinematic):
    scenario = _variant(kinematic, "naive", "stereo", mount=True)
    c = cert.certify(scenario, time_budget_s=900.0, max_boxes=1000)  # a small budget
    assert c.rho > 0.0 and c.translation_radius_m > 0.0 and c.rotation_radius_deg > 0.0
    assert "yaw: float inverse kinematics" in c.radii_method
    assert c.first_step_decreases(c.boundary(20, seed=7)).all()


def test_scara_dynamic_is_refused_by_name(experiment):
    with pytest.raises(ValueError, match="^robot: scara_dynamic"):
        cert.check_supported(experiment)
    # Its latency states are certified (test_certify_latency).
    cert.check_supported(experiment.with_overrides({"robot": "scara_kinematic"}))
