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
EPS = np.finfo(float).eps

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
        np.testing.assert_allclose(
            geometry.rotation_from_quaternion(q), expected, rtol=0, atol=1e-15
        )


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
    np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-12)
    assert abs(np.linalg.norm(x_next[:4]) - 1.0) < 1e-14


def closed_form_cancellation(theta, v_dt):
    """The closed form's round-off above the small-angle switch (theta^2 >= 1e-8): 1 - cos(theta)
    is exact only to eps / 2 (cos theta rounds near 1), so a = (1 - cos theta) / theta^2 carries
    eps / (2 theta^2), times |phi x v dt| <= theta |v dt| in the step: eps |v dt| / (2 theta), up
    to 1e-12 m just above the switch. (theta - sin theta is exact to eps theta: b's share is eps.)
    Writing a = 2 (sin(theta/2) / theta)^2 would remove it (see the mutation note)."""
    return 0.0 if theta * theta < 1e-8 else 0.5 * EPS * v_dt / theta * 1.01


def test_se3_exponential_small_angle_branch_is_continuous():
    """The Taylor branch and the closed form agree across the switch."""
    x = random_pose([0.1, -0.2, 0.3], [0.1, 0.2, 0.3])
    for theta in [1e-3, 1e-4, 0.99e-4, 1e-6, 0.0]:
        V = np.array([0.3, -0.1, 0.2, theta, 0.0, 0.0]) / 0.05
        expected = x_matrix = RigidTransform(RollPitchYaw([0.1, -0.2, 0.3]), [0.1, 0.2, 0.3])
        expected = x_matrix.GetAsMatrix4() @ scipy.linalg.expm(0.05 * twist_matrix(V))
        actual = geometry.transform_from_pose_vector(geometry.integrate_body_twist(x, V, 0.05))
        # Round-off: each entry (<= 1 in size) is a few O(1) products on either side (expm's
        # Pade approximant included): 16 eps; plus the closed form's cancellation (below).
        atol = 16 * EPS + closed_form_cancellation(theta, np.linalg.norm(V[:3]) * 0.05)
        np.testing.assert_allclose(actual.GetAsMatrix4(), expected, rtol=0, atol=atol)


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
        np.testing.assert_allclose(J_stereo[:, rows[0]], J_cam[:, 0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(J_stereo[:, rows[1]], J_cam[:, 1], rtol=0, atol=1e-15)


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


# ---- oracles: the SE(3) step, its series, quaternion normalisation, the pseudo-inverse ----------


def _exact_screw_coefficients(theta2, terms=30):
    """The four screw coefficients at theta^2 (a float), by their full Taylor series summed in
    exact rational arithmetic (30 terms: the remainder is far below one ulp for theta^2 <= 1):
    cos(theta/2), sin(theta/2)/theta, (1 - cos theta)/theta^2, (theta - sin theta)/theta^3."""
    from fractions import Fraction
    from math import factorial

    t = Fraction(theta2)
    half_cos = sum((-1) ** k * (t / 4) ** k / factorial(2 * k) for k in range(terms))
    half_sinc = sum(
        (-1) ** k * t**k / (2 ** (2 * k + 1) * factorial(2 * k + 1)) for k in range(terms)
    )
    a = sum((-1) ** k * t**k / factorial(2 * k + 2) for k in range(terms))
    b = sum((-1) ** k * t**k / factorial(2 * k + 3) for k in range(terms))
    return [float(c) for c in (half_cos, half_sinc, a, b)]


# The first omitted term of each series, |c_3| theta^6: cos(theta/2) -> 1/(4^3 6!),
# sin(theta/2)/theta -> 1/(2^7 7!), (1 - cos)/theta^2 -> 1/8!, (theta - sin)/theta^3 -> 1/9!.
_NEXT_TERM = np.array([1 / (64 * 720), 1 / (128 * 5040), 1 / 40320, 1 / 362880])


def test_exact_screw_coefficients_oracle_matches_the_closed_forms():
    """The rational-series oracle itself, against libm's closed forms where they are accurate."""
    from drake_ibvs.geometry.se3 import _screw_closed_form

    for theta2 in [0.25, 0.5, 1.0]:
        theta = np.sqrt(theta2)
        closed = _screw_closed_form(theta2, theta, np.cos, np.sin)
        np.testing.assert_allclose(closed, _exact_screw_coefficients(theta2), rtol=0, atol=1e-15)


@pytest.mark.parametrize("theta2", [0.99e-8, 1e-6, 1e-4, 1e-3, 1e-2])
def test_small_angle_series_is_exact_to_theta_6(theta2):
    """Each Taylor coefficient: the series differs from the exact value by at most the first
    omitted term (alternating series), plus round-off of values <= 1 (2 eps). Any change of a
    theta^2 or theta^4 coefficient breaks this at one of these angles."""
    from drake_ibvs.geometry.se3 import _screw_coefficients, _screw_series

    exact = np.array(_exact_screw_coefficients(theta2))
    series = np.array(_screw_series(theta2))
    assert np.all(np.abs(series - exact) <= _NEXT_TERM * theta2**3 + 2 * EPS)
    # Below the switch, the step uses exactly this series (float and batch forms alike).
    if theta2 < 1e-8:
        np.testing.assert_allclose(_screw_coefficients(theta2), exact, rtol=0, atol=2 * EPS)


@pytest.mark.parametrize("theta", np.concatenate([np.geomspace(1e-9, 1.0, 19), [2.0, 3.0, np.pi]]))
def test_se3_step_matches_expm_from_1e_9_rad_to_pi(theta):
    """X exp([V] dt) against scipy's expm of the 4x4 twist matrix, rtol=0, on both sides of the
    small-angle switch (theta^2 = 1e-8) and up to a half turn; float, batch and AutoDiffXd forms.
    Round-off: O(1) entries built from a few dozen operations each, expm's included: 32 eps, plus
    the closed form's cancellation just above the switch (closed_form_cancellation)."""
    rng = np.random.default_rng(int(theta * 1e9) % 2**32)
    dt = 0.05
    for _ in range(4):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        V = np.concatenate([rng.uniform(-1, 1, 3), theta * axis]) / dt
        rpy, p = rng.uniform(-np.pi, np.pi, 3), rng.uniform(-1, 1, 3)
        X = RigidTransform(RollPitchYaw(rpy), p)
        x = geometry.pose_vector(X)
        expected = X.GetAsMatrix4() @ scipy.linalg.expm(dt * twist_matrix(V))
        x_next = geometry.integrate_body_twist(x, V, dt)
        actual = geometry.transform_from_pose_vector(x_next).GetAsMatrix4()
        atol = 32 * EPS + closed_form_cancellation(theta, np.linalg.norm(V[:3]) * dt)
        np.testing.assert_allclose(actual, expected, rtol=0, atol=atol)
        batch = geometry.integrate_body_twist_batch(np.stack([x, x]), np.stack([V, 1e-6 * V]), dt)
        np.testing.assert_allclose(batch[0], x_next, rtol=0, atol=4 * EPS)
        from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, InitializeAutoDiff

        x_ad = geometry.integrate_body_twist(
            np.array([AutoDiffXd(v) for v in x]), InitializeAutoDiff(V)[:, 0], dt
        )
        np.testing.assert_allclose([v.value() for v in x_ad], x_next, rtol=0, atol=4 * EPS)
        # The derivatives with respect to V: central differences (h^2 truncation, eps / h noise).
        h = 1e-6 / dt
        central = np.column_stack(
            [
                (
                    geometry.integrate_body_twist(x, V + h * np.eye(6)[i], dt)
                    - geometry.integrate_body_twist(x, V - h * np.eye(6)[i], dt)
                )
                / (2 * h)
                for i in range(6)
            ]
        )
        # Central differences' error: the step's round-off divided by the difference h dt, and
        # h^2 truncation (1e-12 relative: below 1e-9 for these twists).
        noise = (64 * EPS + 2 * closed_form_cancellation(theta, np.linalg.norm(V[:3]) * dt)) / (
            h * dt
        )
        np.testing.assert_allclose(ExtractGradient(x_ad), central, rtol=0, atol=1e-9 + noise)


@settings(max_examples=100, deadline=None)
@given(
    scale=st.floats(0.5, 2.0),
    q=arrays(float, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1),
    V=arrays(float, 6, elements=st.floats(-5, 5)),
    p=vec3,
)
def test_quaternion_is_renormalised_whatever_the_input_norm(scale, q, V, p):
    """An input quaternion of norm 0.5..2 gives a unit output quaternion (to 1e-15) and the same
    pose as the normalised input (the rotation normalises too)."""
    q_unit = q / np.linalg.norm(q)
    x_unit = np.concatenate([q_unit, p])
    x_scaled = np.concatenate([scale * q_unit, p])
    out = geometry.integrate_body_twist(x_scaled, V, 0.05)
    assert abs(np.linalg.norm(out[:4]) - 1.0) <= 1e-15
    reference = geometry.integrate_body_twist(x_unit, V, 0.05)
    np.testing.assert_allclose(out, reference, rtol=0, atol=32 * EPS)
    batch = geometry.integrate_body_twist_batch(x_scaled[None], V[None], 0.05)[0]
    assert abs(np.linalg.norm(batch[:4]) - 1.0) <= 1e-15
    np.testing.assert_allclose(
        geometry.rotation_from_quaternion(scale * q_unit),
        RotationMatrix(Quaternion(q_unit)).matrix(),
        rtol=0,
        atol=8 * EPS,
    )
    p_WP = np.array([[0.3, -0.2, 1.0], [-1.0, 0.5, 0.2]])
    expected = (p_WP - p) @ RotationMatrix(Quaternion(q_unit)).matrix()  # R^T (p_W - p_WC)
    np.testing.assert_allclose(
        geometry.points_in_camera(x_scaled, p_WP), expected, rtol=0, atol=16 * EPS
    )
    np.testing.assert_allclose(
        geometry.points_in_camera_batch(x_scaled[None], p_WP)[0], expected, rtol=0, atol=16 * EPS
    )


def _matrix_with_singular_values(rng, m, sigma):
    U, _ = np.linalg.qr(rng.normal(size=(m, len(sigma))))
    V, _ = np.linalg.qr(rng.normal(size=(len(sigma), len(sigma))))
    return U @ np.diag(sigma) @ V.T


def _autodiff(a):
    from pydrake.autodiffutils import InitializeAutoDiff

    return InitializeAutoDiff(np.asarray(a).reshape(-1))[:, 0].reshape(np.shape(a))


@pytest.mark.parametrize(
    "ratio, tolerance, accepted",
    [
        (1e-3, 1e-6, True),
        (2e-6, 1e-6, True),
        (0.5e-6, 1e-6, False),  # below the tolerance, far above the rank floor
        (1e-3, 0.5, False),
        (1e-17, 0.0, False),  # below the numerical-rank floor: refused even with tolerance 0
        (1e-15, 0.0, False),  # below the floor (12 eps) times sigma_max, above it times sigma_2
        (1e-12, 0.0, True),
    ],
)
def test_pseudo_inverse_rank_refusal_float_autodiff_and_batch(ratio, tolerance, accepted):
    """The float, AutoDiffXd and batch forms accept and refuse the same J (singular values
    chosen), and where they accept they equal numpy's pinv; AutoDiffXd's derivatives with respect
    to e are J^+ itself."""
    from pydrake.autodiffutils import ExtractGradient, ExtractValue

    rng = np.random.default_rng(5)
    # sigma_max = 1e-3 (not 1: sigma_min / sigma_max is then not sigma_min * sigma_max), and
    # sigma_2 well below it (the tests compare with sigma_max, not another singular value).
    sigma_max = 1e-3
    J = _matrix_with_singular_values(
        rng, 12, sigma_max * np.array([1.0, 0.1, 0.05, 0.04, 0.03, ratio])
    )
    e = rng.normal(size=12)
    assert geometry.singular_value_ratio(J) == pytest.approx(ratio, rel=1e-3, abs=1e-15)
    assert geometry.singular_value_ratio(_autodiff(J)) == geometry.singular_value_ratio(J)
    E = geometry.pseudo_inverse_apply(J, e, tolerance)
    E_ad = geometry.pseudo_inverse_apply(J.astype(object) * 1.0, _autodiff(e), tolerance)
    # An AutoDiffXd J with a float e, and the reverse: the same decision.
    E_mixed = geometry.pseudo_inverse_apply(_autodiff(J), e, tolerance)
    assert (E_mixed is None) == (not accepted)
    E_batch, ok = geometry.pseudo_inverse_apply_batch(np.stack([J, J]), np.stack([e, e]), tolerance)
    assert ok.tolist() == [accepted, accepted]
    if not accepted:
        assert E is None and E_ad is None
        np.testing.assert_array_equal(E_batch, 0.0)
        return
    expected = np.linalg.pinv(J, rcond=1e-20) @ e
    # The least-squares perturbation bound (sigma_max = 1): eps (cond |x| + cond^2 |r|), where
    # r = e - J x is the residual (not zero: e is not in J's range); the normal equations of the
    # AutoDiff form: eps cond^2 (|x| + |r|).
    cond = 1.0 / ratio
    x_norm, r_norm = np.linalg.norm(expected), np.linalg.norm(e - J @ expected) / sigma_max
    bound = 16 * EPS * (cond * x_norm + cond**2 * r_norm)
    np.testing.assert_allclose(E, expected, rtol=0, atol=bound)
    np.testing.assert_allclose(E_batch[0], expected, rtol=0, atol=bound)
    if cond < 1e4:
        np.testing.assert_allclose(
            ExtractValue(E_ad).ravel(),
            expected,
            rtol=0,
            atol=16 * EPS * cond**2 * (x_norm + r_norm),
        )
        np.testing.assert_allclose(
            ExtractGradient(E_ad), np.linalg.pinv(J), rtol=0, atol=16 * EPS * cond**3 / sigma_max
        )  # cond^2 eps relative, on entries up to |J^+| = cond / sigma_max


def test_pseudo_inverse_autodiff_refuses_by_the_values_of_j():
    """An AutoDiffXd J whose values are rank-deficient is refused, whatever its derivatives."""
    rng = np.random.default_rng(6)
    J = rng.normal(size=(8, 6))
    J[:, 3] = 2.0 * J[:, 1]
    J_ad = _autodiff(J)  # derivatives: the identity on J's 48 entries (full rank)
    assert geometry.pseudo_inverse_apply(J_ad, _autodiff(rng.normal(size=8)), 0.0) is None
    assert geometry.singular_value_ratio(J_ad) == geometry.singular_value_ratio(J)
    assert geometry.singular_value_ratio(np.zeros((8, 6))) == 0.0


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), tolerance=st.sampled_from([0.0, 1e-9, 1e-6, 1e-3]))
def test_pseudo_inverse_batch_equals_single(seed, tolerance):
    """A batch mixing well- and ill-conditioned, near-tolerance and rank-deficient problems:
    each sample accepted or refused as the single form decides, with the same J^+ e."""
    rng = np.random.default_rng(seed)
    ratios = [1.0, 1e-1, 1e-3, 1e-5, 1e-7, 2e-6, 0.9e-6, 1e-3 * 1.01, 0.0, 1e-17]
    Js = [
        _matrix_with_singular_values(rng, 10, np.array([1.0, 0.8, 0.5, 0.3, 0.2, r]) * 10**k)
        for r in ratios
        for k in (-3, 0, 3)
    ]
    es = rng.normal(size=(len(Js), 10))
    E, ok = geometry.pseudo_inverse_apply_batch(np.stack(Js), es, tolerance)
    for J, e, Eb, okb in zip(Js, es, E, ok, strict=True):
        single = geometry.pseudo_inverse_apply(J, e, tolerance)
        ratio = geometry.singular_value_ratio(J)
        if abs(ratio - tolerance) <= 1e-9 * tolerance:
            # Exactly at the tolerance: two SVD implementations (LAPACK's gesdd called directly,
            # numpy's batched svd) may round sigma_min / sigma_max to either side of it.
            continue
        assert okb == (single is not None)
        if single is None:
            np.testing.assert_array_equal(Eb, 0.0)
        else:
            # Two backward-stable least-squares solves differ by the perturbation bound
            # eps (cond |x| + cond^2 |r|) (sigma_max-scaled residual: e is not in J's range).
            cond, sigma_max = 1.0 / ratio, np.linalg.norm(J, 2)
            r_norm = np.linalg.norm(e - J @ single) / sigma_max
            bound = 64 * EPS * (cond * np.linalg.norm(single) + cond**2 * r_norm)
            np.testing.assert_allclose(Eb, single, rtol=0, atol=bound)
    empty, ok0 = geometry.pseudo_inverse_apply_batch(np.zeros((0, 10, 6)), np.zeros((0, 10)), 1e-6)
    assert empty.shape == (0, 6) and ok0.shape == (0,)


def test_batch_kernels_against_numpy_and_the_certified_shortcut():
    """The batch form's Cholesky kernels against numpy, and its certified shortcut: a batch of
    well-conditioned problems is solved without any SVD (the bound c = tr(G) tr(G^-1) is
    cond(J)^2 within a factor k, so every sample passes it)."""
    from drake_ibvs.geometry import pseudo_inverse as pi

    rng = np.random.default_rng(9)
    J = rng.normal(size=(5, 12, 6)) * np.array([1.0, 1e-3, 1e2, 1.0, 1.0])[:, None, None]
    G = np.einsum("bmi,bmj->bij", J, J)
    G_rows = np.ascontiguousarray(G.transpose(1, 2, 0))
    np.testing.assert_allclose(
        pi._gram(np.ascontiguousarray(J.transpose(1, 2, 0))), G_rows, rtol=1e-15, atol=0
    )
    L_inv = pi._cholesky_inverse(G_rows)
    expected = np.linalg.inv(np.linalg.cholesky(G))
    for actual_b, expected_b in zip(L_inv.transpose(2, 0, 1), expected, strict=True):
        # cond(G) eps, relative to the largest entry (numpy's inverse leaves 1e-19 above the
        # diagonal of a triangular matrix)
        np.testing.assert_allclose(
            actual_b, expected_b, rtol=0, atol=1e-12 * np.abs(expected_b).max()
        )
    g = rng.normal(size=(6, 5))
    np.testing.assert_allclose(
        pi._gram_solve(L_inv, g).T, np.linalg.solve(G, g.T[..., None])[..., 0], rtol=1e-11
    )
    e = rng.normal(size=(5, 12))
    calls = []
    svd = np.linalg.svd

    def counting_svd(*args, **kwargs):
        calls.append(1)
        return svd(*args, **kwargs)

    np.linalg.svd = counting_svd
    try:
        E, ok = geometry.pseudo_inverse_apply_batch(J, e, 1e-6)
    finally:
        np.linalg.svd = svd
    assert ok.all() and calls == []
    for Ji, ei, Ei in zip(J, e, E, strict=True):
        np.testing.assert_allclose(Ei, np.linalg.pinv(Ji) @ ei, rtol=1e-12, atol=0)


def test_image_model_batch_and_autodiff_forms_equal_the_float_forms():
    """Every image-model function: its batch form row by row, and its AutoDiffXd evaluation (the
    values), equal the float single form (the same kernels: round-off only, 4 eps relative)."""
    from pydrake.autodiffutils import ExtractValue

    rng = np.random.default_rng(10)
    B, n = 6, 5
    p_CP = np.stack([points_in_front(rng, n) for _ in range(B)])

    def same(actual, expected):
        expected = np.asarray(expected, dtype=float)
        np.testing.assert_allclose(
            np.asarray(actual, dtype=float),
            expected,
            rtol=0,
            atol=4 * EPS * np.abs(expected).max(),
        )

    def ad_values(a):
        return ExtractValue(np.asarray(a).reshape(-1)).reshape(np.shape(a))

    s = geometry.stereo_project_batch(p_CP, F, D)
    m = geometry.mono_project_batch(p_CP, F)
    J = geometry.stereo_image_jacobian_batch(s, F, D)
    Z = p_CP[:, :, 2]
    L = geometry.mono_interaction_matrix_batch(m, Z, F)
    assert s.shape == (B, 4 * n) and J.shape == (B, 4 * n, 6) and L.shape == (B, 2 * n, 6)
    same(geometry.disparities(s), F * D / Z)
    for b in range(B):
        same(s[b], geometry.stereo_project(p_CP[b], F, D))
        same(m[b], geometry.mono_project(p_CP[b], F))
        same(J[b], geometry.stereo_image_jacobian(s[b], F, D))
        same(L[b], geometry.mono_interaction_matrix(m[b], Z[b], F))
        same(geometry.disparities(s[b]), F * D / Z[b])
        # AutoDiffXd scalars through the same functions.
        p_ad = _autodiff(p_CP[b])
        s_ad = geometry.stereo_project(p_ad, F, D)
        same(ad_values(s_ad), s[b])
        same(ad_values(geometry.mono_project(p_ad, F)), m[b])
        same(ad_values(geometry.stereo_image_jacobian(s_ad, F, D)), J[b])
        same(ad_values(geometry.mono_interaction_matrix(_autodiff(m[b]), Z[b], F)), L[b])
        same(ad_values(geometry.mono_interaction_matrix(m[b], _autodiff(Z[b]), F)), L[b])
        same(ad_values(geometry.stereo_triangulate(s_ad, F, D)), p_CP[b])
    # One feature vector with per-sample depths (the depths' leading dimensions), and shared
    # depths with per-sample features.
    L_depths = geometry.mono_interaction_matrix(m[0], Z, F)
    assert L_depths.shape == (B, 2 * n, 6)
    L_shared = geometry.mono_interaction_matrix(m, Z[0], F)
    for b in range(B):
        same(L_depths[b], geometry.mono_interaction_matrix(m[0], Z[b], F))
        same(L_shared[b], geometry.mono_interaction_matrix(m[b], Z[0], F))
    # Two leading dimensions of features over per-sample depths.
    m3 = np.stack([m, 0.5 * m])
    L3 = geometry.mono_interaction_matrix(m3, Z, F)
    assert L3.shape == (2, B, 2 * n, 6)
    for a in range(2):
        for b in range(B):
            same(L3[a, b], geometry.mono_interaction_matrix(m3[a, b], Z[b], F))
