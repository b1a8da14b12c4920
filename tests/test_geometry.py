"""Projection, Jacobians, triangulation and the SE(3) exponential against independent oracles."""

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_ibvs import geometry

F = 0.016
D = 0.130

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(float, 3, elements=finite)


def skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def random_pose(rpy, p):
    return geometry.pose_vector(RigidTransform(RollPitchYaw(rpy), p))


def twist_matrix(V):
    """4x4 se(3) matrix of the body twist V = (v, w): the oracle's exponential is scipy's expm."""
    v, w = V[:3], V[3:]
    return np.block([[skew(w), v[:, None]], [np.zeros((1, 4))]])


def points_in_front(rng, n, depth_range=(0.3, 1.5), spread=0.3):
    """n points p_CoP_C well in front of the camera."""
    Z = rng.uniform(*depth_range, n)
    XY = rng.uniform(-spread, spread, (n, 2))
    return np.column_stack([XY, Z])


def test_rotation_from_quaternion_matches_drake():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        expected = RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix()
        np.testing.assert_allclose(geometry.rotation_from_quaternion(q), expected, atol=1e-14)


@settings(max_examples=60, deadline=None)
@given(
    rpy=vec3,
    p=vec3,
    v=vec3,
    w=arrays(float, 3, elements=st.floats(-20, 20)),
    dt=st.floats(1e-4, 0.2),
)
def test_se3_exponential_matches_expm(rpy, p, v, w, dt):
    x = random_pose(rpy, p)
    V = np.concatenate([v, w])
    x_next = geometry.integrate_body_twist(x, V, dt)
    expected = RigidTransform(RollPitchYaw(rpy), p).GetAsMatrix4() @ scipy.linalg.expm(
        dt * twist_matrix(V)
    )
    actual = geometry.transform_from_pose_vector(x_next).GetAsMatrix4()
    np.testing.assert_allclose(actual, expected, atol=1e-12)
    assert abs(np.linalg.norm(x_next[:4]) - 1.0) < 1e-14


def test_se3_exponential_small_angle_branch_is_continuous():
    """The Taylor branch and the closed form agree across the switch."""
    x = random_pose([0.1, -0.2, 0.3], [0.1, 0.2, 0.3])
    for theta in [1e-3, 1e-4, 0.99e-4, 1e-6, 0.0]:
        V = np.array([0.3, -0.1, 0.2, theta, 0.0, 0.0]) / 0.05
        expected = x_matrix = RigidTransform(RollPitchYaw([0.1, -0.2, 0.3]), [0.1, 0.2, 0.3])
        expected = x_matrix.GetAsMatrix4() @ scipy.linalg.expm(0.05 * twist_matrix(V))
        actual = geometry.transform_from_pose_vector(geometry.integrate_body_twist(x, V, 0.05))
        np.testing.assert_allclose(actual.GetAsMatrix4(), expected, atol=1e-15)


def test_stereo_projection_is_paper_eq1():
    p_CP = np.array([[0.1, -0.05, 0.5], [-0.2, 0.1, 1.0]])
    s = geometry.stereo_project(p_CP, F, D)
    X, Y, Z = p_CP.T
    expected = np.column_stack([F * (X + D / 2) / Z, F * (X - D / 2) / Z, F * Y / Z, F * Y / Z])
    np.testing.assert_array_equal(s, expected.reshape(-1))


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8))
def test_triangulation_recovers_points(seed, n):
    rng = np.random.default_rng(seed)
    p_CP = points_in_front(rng, n, depth_range=(0.05, 5.0), spread=1.0)
    s = geometry.stereo_project(p_CP, F, D)
    np.testing.assert_allclose(geometry.stereo_triangulate(s, F, D), p_CP, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(geometry.disparities(s), F * D / p_CP[:, 2], rtol=1e-13)


def finite_difference_feature_rate(project, x_WC, p_WP, V, h=1e-6):
    """ds/dt along the twist V: the camera really moved by the SE(3) exponential, then projected."""
    plus = project(geometry.points_in_camera(geometry.integrate_body_twist(x_WC, V, h), p_WP))
    minus = project(geometry.points_in_camera(geometry.integrate_body_twist(x_WC, V, -h), p_WP))
    return (plus - minus) / (2 * h)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), rpy=vec3, p=vec3)
def test_stereo_jacobian_matches_finite_differences(seed, n, rpy, p):
    rng = np.random.default_rng(seed)
    x_WC = random_pose(rpy, p)
    X_WC = geometry.transform_from_pose_vector(x_WC)
    p_WP = X_WC.multiply(points_in_front(rng, n).T).T
    s = geometry.stereo_project(geometry.points_in_camera(x_WC, p_WP), F, D)
    J = geometry.stereo_image_jacobian(s, F, D)
    for _ in range(3):
        V = rng.normal(size=6)
        rate = finite_difference_feature_rate(
            lambda q: geometry.stereo_project(q, F, D), x_WC, p_WP, V
        )
        np.testing.assert_allclose(J @ V, rate, rtol=1e-6, atol=1e-9)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), rpy=vec3, p=vec3)
def test_mono_interaction_matrix_matches_finite_differences(seed, n, rpy, p):
    rng = np.random.default_rng(seed)
    x_WC = random_pose(rpy, p)
    X_WC = geometry.transform_from_pose_vector(x_WC)
    p_CP = points_in_front(rng, n)
    p_WP = X_WC.multiply(p_CP.T).T
    s = geometry.mono_project(p_CP, F)
    J = geometry.mono_interaction_matrix(s, p_CP[:, 2], F)
    for _ in range(3):
        V = rng.normal(size=6)
        rate = finite_difference_feature_rate(lambda q: geometry.mono_project(q, F), x_WC, p_WP, V)
        np.testing.assert_allclose(J @ V, rate, rtol=1e-6, atol=1e-9)


def test_stereo_jacobian_rows_are_the_monocular_rows_of_each_camera():
    """Each camera's rows equal the monocular matrix of that camera, moved by the lever arm."""
    rng = np.random.default_rng(3)
    p_CP = points_in_front(rng, 4)
    s = geometry.stereo_project(p_CP, F, D)
    J = geometry.stereo_image_jacobian(s, F, D)
    for sign, rows in ((-1, [0, 2]), (+1, [1, 3])):  # left camera at x = -d/2, right at +d/2
        p_camera = p_CP - np.array([sign * D / 2, 0, 0])
        L = geometry.mono_interaction_matrix(geometry.mono_project(p_camera, F), p_camera[:, 2], F)
        # Twist of the head at C seen at the camera centre: v_cam = v + w x p_C_cam.
        lever = np.array([sign * D / 2, 0, 0])
        adjoint = np.block([[np.eye(3), -skew(lever)], [np.zeros((3, 3)), np.eye(3)]])
        J_cam = (L @ adjoint).reshape(-1, 2, 6)
        J_stereo = J.reshape(-1, 4, 6)
        np.testing.assert_allclose(J_stereo[:, rows[0]], J_cam[:, 0], atol=1e-15)
        np.testing.assert_allclose(J_stereo[:, rows[1]], J_cam[:, 1], atol=1e-15)


def test_pseudo_inverse_apply_is_moore_penrose():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(16, 6))
    e = rng.normal(size=16)
    np.testing.assert_allclose(
        geometry.pseudo_inverse_apply(J, e, 1e-9), np.linalg.pinv(J) @ e, rtol=1e-12
    )


@pytest.mark.parametrize("rank", [0, 3, 5])
def test_pseudo_inverse_apply_refuses_rank_deficient(rank):
    rng = np.random.default_rng(2)
    J = rng.normal(size=(16, rank)) @ rng.normal(size=(rank, 6)) if rank else np.zeros((16, 6))
    assert geometry.pseudo_inverse_apply(J, rng.normal(size=16), 1e-6) is None
    assert geometry.singular_value_ratio(J) < 1e-12


@pytest.mark.parametrize("stereo", [True, False])
def test_image_points_split_the_feature_order_and_invert(stereo):
    rng = np.random.default_rng(4)
    p_CP = points_in_front(rng, 5)
    s = geometry.stereo_project(p_CP, F, D) if stereo else geometry.mono_project(p_CP, F)
    x, y = geometry.image_points(s, stereo)
    cameras = 2 if stereo else 1
    assert x.shape == y.shape == (cameras, 5)
    np.testing.assert_array_equal(x[0], (s.reshape(5, -1)[:, 0]))  # Lx (or x) of each point
    np.testing.assert_array_equal(geometry.features_from_image_points(x, y, stereo), s)
    rows = np.vstack([s, 2 * s])  # leading dimensions are kept
    np.testing.assert_array_equal(geometry.image_points(rows, stereo)[1][1], 2 * y)


@pytest.mark.parametrize("rank_tolerance", [0.0, 1e-6])
def test_an_exactly_singular_jacobian_is_refused_even_with_a_zero_tolerance(rank_tolerance):
    """sigma_min >= 0 * sigma_max holds for a singular J: the refusal also needs sigma_min > 0,
    else J^+ e would divide by a zero singular value (inf, NaN)."""
    rng = np.random.default_rng(4)
    J = rng.normal(size=(8, 6))
    J[:, 5] = J[:, 0]  # rank 5, exactly
    e = rng.normal(size=8)
    assert geometry.pseudo_inverse_apply(J, e, rank_tolerance) is None
    from pydrake.autodiffutils import AutoDiffXd

    J_ad = np.array([[AutoDiffXd(v) for v in row] for row in J])
    assert geometry.pseudo_inverse_apply(J_ad, e.astype(object), rank_tolerance) is None
    from drake_ibvs.geometry.pseudo_inverse import pseudo_inverse_apply_batch

    E, ok = pseudo_inverse_apply_batch(
        np.stack([J, rng.normal(size=(8, 6))]), np.stack([e, e]), rank_tolerance
    )
    assert ok.tolist() == [False, True] and np.all(np.isfinite(E)) and np.all(E[0] == 0.0)
