"""The monocular pose estimate (geometry.pose_estimation) and its system (PoseEstimator).

Oracles: the package's own projection (``geometry.mono_project`` of ``points_in_camera``-style
transforms, written independently of the estimator's residual) for exact features; the
monocular interaction matrix (docs/conventions.md) for the residual's Jacobian at the seed, and central
differences elsewhere; central second differences of the cost for Newton's model; the
Gauss-Newton covariance ``sigma^2 (J^T J)^-1`` for noisy images, and for a noisy image's
minimiser a refinement run to round-off whose Gauss-Newton correction with the interaction
matrix is at round-off; scipy's rotation vectors for the batched exponential. Batches: each
sample refined alone (the batch must not change its arithmetic), and B estimators of one sample
each for the batched system.
"""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from scipy.spatial.transform import Rotation

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.geometry import pose_estimation as pe
from drake_ibvs.geometry import pose_initialisation, pose_refinement, reprojection
from drake_ibvs.systems.ports import from_batch, to_batch
from drake_ibvs.systems.pose_estimator import EstimatorParameters, PoseEstimator

F = 0.016


def features(p_OP, X_CO: RigidTransform):
    """The image of the model from X_CO, by the package's projection."""
    return geometry.mono_project(X_CO.multiply(np.asarray(p_OP).T).T, F)


def depths(p_OP, X_CO: RigidTransform):
    return X_CO.multiply(np.asarray(p_OP).T).T[:, 2]


def chart_error(estimate, X_true: RigidTransform) -> np.ndarray:
    """(delta, phi) with X_est = (exp([phi]x), delta) X_true: the estimate's error in the chart."""
    R_true, p_true = X_true.rotation().matrix(), X_true.translation()
    R_error = estimate.R_CO @ R_true.T
    return np.concatenate(
        [estimate.p_CO - R_error @ p_true, Rotation.from_matrix(R_error).as_rotvec()]
    )


def pose(rpy, p):
    return RigidTransform(RollPitchYaw(*rpy), list(p))


# ---- strategies ----------------------------------------------------------------------------------

unit = st.floats(-1.0, 1.0)


@st.composite
def targets(draw):
    """(p_OP (n, 3), coplanar): 3..12 points uniform within 0.15 m (numpy, from a drawn seed:
    hypothesis's own floats favour repeated values, degenerate for the closed forms), well spread,
    on a random plane or not."""
    n = draw(st.integers(3, 12))
    coplanar = n == 3 or draw(st.booleans())
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    for _ in range(20):
        p = rng.uniform(-0.15, 0.15, (n, 3))
        if coplanar:
            p[:, 2] = 0.0
            p = p @ RotationMatrix(RollPitchYaw(*rng.uniform(-0.5, 0.5, 3))).matrix().T
        if well_spread(p, coplanar):
            return p, coplanar
    assume(False)


def spread(p) -> np.ndarray:
    return np.linalg.svd(p - p.mean(axis=0), compute_uv=False)


def well_spread(p, coplanar) -> bool:
    """Points 2 cm apart or more, spread in two (coplanar) or three directions, also with any one
    point left out (no DLT-critical set: all but one point on a plane); four coplanar points with
    no three within 1 cm of a line (the homography's condition)."""
    n = len(p)
    if min(np.linalg.norm(p[i] - p[j]) for i in range(n) for j in range(i)) < 0.02:
        return False
    if coplanar and n == 4:
        for k in range(4):
            a, b, c = np.delete(p, k, axis=0)
            u, v = b - a, c - a
            if np.linalg.norm(np.cross(u, v)) / max(np.linalg.norm(u), np.linalg.norm(v)) < 0.01:
                return False
    dims = 2 if coplanar else 3
    subsets = [p] if n == 3 else [np.delete(p, i, axis=0) for i in range(n)]
    return all(spread(q)[dims - 1] > 0.3 * spread(q)[0] for q in subsets)


@st.composite
def views(draw):
    """A pose X_CO with the target 0.4-1 m in front, rotated up to 0.6 rad about each axis."""
    rpy = 0.6 * np.array(draw(st.tuples(unit, unit, unit)))
    p = np.array(draw(st.tuples(unit, unit, st.floats(0.4, 1.0)))) * [0.1, 0.1, 1.0]
    return pose(rpy, p)


def nearby(X: RigidTransform, draw, angle=0.05, distance=0.02) -> RigidTransform:
    """X moved by up to ``angle`` rad and ``distance`` m (a previous sample's estimate)."""
    rpy = angle * np.array(draw(st.tuples(unit, unit, unit)))
    return X @ pose(rpy, distance * np.array(draw(st.tuples(unit, unit, unit))))


def assert_exact(estimate, p_OP, X_true, rtol=1e-9):
    np.testing.assert_allclose(estimate.R_CO, X_true.rotation().matrix(), rtol=0, atol=rtol)
    np.testing.assert_allclose(estimate.p_CO, X_true.translation(), rtol=rtol, atol=rtol * 1e-3)
    np.testing.assert_allclose(estimate.depths, depths(p_OP, X_true), rtol=rtol)
    assert estimate.converged and estimate.rms_residual < 1e-12 * F


# ---- (a) exact without noise ---------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(target=targets(), X_true=views(), data=st.data())
def test_exact_pose_and_depths_from_a_nearby_seed(target, X_true, data):
    """From a seed near the truth (a previous sample's estimate), the exact pose. Three points
    have up to four exact poses, which can lie a few degrees apart (hypothesis found two 10 deg
    apart, the seed 3 deg off converging to the other): their seed is ten times nearer. Near the
    three points' singularity cylinder two of those poses merge and the pose is not determined to
    1e-9 (their 6 x 6 interaction matrix is singular there): views where its condition number is
    above 1e3 are left out (hypothesis found one at 8e3 whose seed converged to the pose 0.4 deg
    away)."""
    p_OP, _ = target
    assume(np.all(depths(p_OP, X_true) > 0.2))
    R_true, p_true = X_true.rotation().matrix(), X_true.translation()
    if len(p_OP) == 3:
        assume(np.linalg.cond(reprojection.residual_jacobian(p_OP, R_true, p_true, F)) < 1e3)
    scale = 0.1 if len(p_OP) == 3 else 1.0
    seed = nearby(X_true, data.draw, angle=0.05 * scale, distance=0.02 * scale)
    R, p = seed.rotation().matrix(), seed.translation()
    estimate = pose_refinement.refine_pose(p_OP, features(p_OP, X_true), F, R, p)
    assert_exact(estimate, p_OP, X_true)


@settings(max_examples=60, deadline=None)
@given(target=targets(), X_true=views())
def test_the_closed_form_pose_is_exact_where_the_points_allow_one(target, X_true):
    """Homography (>= 4 coplanar points) or camera-matrix DLT (>= 6 non-coplanar), then refined
    without any seed; None below those counts."""
    p_OP, coplanar = target
    assume(np.all(depths(p_OP, X_true) > 0.2))
    s = features(p_OP, X_true)
    closed_form = pose_initialisation.linear_pose(p_OP, s, F)
    if len(p_OP) < (4 if coplanar else 6):
        assert closed_form is None
        return
    R, p = closed_form
    np.testing.assert_allclose(R, X_true.rotation().matrix(), atol=1e-9)
    np.testing.assert_allclose(p, X_true.translation(), atol=1e-9)
    assert_exact(pe.estimate_pose(p_OP, s, F, [], linear=True), p_OP, X_true)


def test_estimate_pose_keeps_the_lowest_residual_seed():
    """From a seed in the wrong place and the homography, the exact pose (the homography's) wins;
    with neither, it refuses to guess."""
    p_OP = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
    X_true = pose([0.3, -0.2, 0.4], [0.02, 0.05, 0.6])
    s = features(p_OP, X_true)
    bad = pose([0.0, np.pi, 0.0], [0.0, 0.0, -0.6])  # behind the camera, looking away
    estimate = pe.estimate_pose(p_OP, s, F, [(bad.rotation().matrix(), bad.translation())])
    assert_exact(estimate, p_OP, X_true)
    with pytest.raises(ValueError, match="seed"):
        pe.estimate_pose(p_OP[:3], s[:6], F, [], linear=True)


@settings(max_examples=40, deadline=None)
@given(target=targets(), X_true=views(), data=st.data())
def test_the_residual_jacobian_is_minus_the_interaction_matrix_at_the_seed(target, X_true, data):
    """At the centre of the chart at X_CO, d r / d xi = -L(s, Z) (docs/conventions.md's matrix: a camera
    twist V moves the points by -v - w x p); in the chart at a corrected pose (where the solver
    moves its chart) the analytic Jacobian matches central differences of the residual."""
    p_OP, _ = target
    assume(np.all(depths(p_OP, X_true) > 0.2))
    R, p = X_true.rotation().matrix(), X_true.translation()
    s = features(p_OP, X_true)
    L = geometry.mono_interaction_matrix(s, depths(p_OP, X_true), F)
    np.testing.assert_allclose(
        reprojection.residual_jacobian(p_OP, R, p, F), -L, rtol=1e-12, atol=1e-15
    )
    xi = 0.05 * np.array(data.draw(st.tuples(*[unit] * 6)))
    at_truth = reprojection._Refinement(X_true.multiply(p_OP.T).T[None], s[None], F)
    _, (p_moved, *_), _ = at_truth.evaluate(xi[None])
    refinement = reprojection._Refinement(p_moved, s[None], F)

    def residual(x):
        return refinement.residual(x[None])[0]

    h = 1e-6
    columns = [(residual(h * e) - residual(-h * e)) / (2 * h) for e in np.eye(6)]
    J = refinement.jacobian_of(refinement.evaluate_at_centres()[1])[0]
    np.testing.assert_allclose(J, np.column_stack(columns), rtol=0, atol=1e-8)


def test_the_batched_exponential_per_sample():
    """exp([phi]x) is scipy's rotation of phi, for angles from 0 and the small-angle series to
    3 rad in one batch."""
    rng = np.random.default_rng(7)
    directions = rng.standard_normal((8, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    phi = directions * np.array([0.0, 1e-9, 1e-5, 1e-4, 0.1, 1.0, 2.5, 3.0])[:, None]
    np.testing.assert_allclose(
        reprojection._exp_batch(phi), Rotation.from_rotvec(phi).as_matrix(), rtol=0, atol=1e-15
    )


def test_three_points_have_several_exact_poses_and_tracking_keeps_the_nearest():
    """P3P: the paper's three points reproject exactly from more than one pose (at most four);
    each refinement ends on the solution whose basin holds its seed, and a seed near the truth
    ends on the truth."""
    side = 0.087
    p_OP = side * np.array(
        [[0.0, 1 / np.sqrt(3), 0.0], [-0.5, -0.5 / np.sqrt(3), 0.0], [0.5, -0.5 / np.sqrt(3), 0.0]]
    )
    X_true = pose([0.35, -0.25, 0.3], [0.03, -0.02, 0.5])
    s = features(p_OP, X_true)
    rng = np.random.default_rng(3)
    solutions = []
    for _ in range(60):
        seed = X_true @ pose(rng.uniform(-1.2, 1.2, 3), rng.uniform(-0.1, 0.1, 3))
        estimate = pose_refinement.refine_pose(
            p_OP, s, F, seed.rotation().matrix(), seed.translation()
        )
        if estimate.converged and estimate.rms_residual < 1e-12 * F and min(estimate.depths) > 0:
            np.testing.assert_allclose(features(p_OP, estimate.X_CO), s, atol=1e-14)
            if not any(np.allclose(estimate.p_CO, q, atol=1e-7) for q in solutions):
                solutions.append(estimate.p_CO)
    assert 2 <= len(solutions) <= 4
    tracked = X_true @ pose([0.02, -0.01, 0.02], [0.005, 0.0, -0.005])
    estimate = pose_refinement.refine_pose(
        p_OP, s, F, tracked.rotation().matrix(), tracked.translation()
    )
    assert_exact(estimate, p_OP, X_true)


# ---- (b) noise -----------------------------------------------------------------------------------

SQUARE = np.array([[-0.15, -0.15, 0.0], [0.15, -0.15, 0.0], [0.15, 0.15, 0.0], [-0.15, 0.15, 0.0]])
TRIANGLE = 0.087 * np.array(
    [[0.0, 1 / np.sqrt(3), 0.0], [-0.5, -0.5 / np.sqrt(3), 0.0], [0.5, -0.5 / np.sqrt(3), 0.0]]
)
SIGMA = 1e-6  # m on the image plane: a tenth of a 10 um pixel
# Six points off one plane (the camera-matrix DLT's case).
SIX = np.array(
    [
        [-0.12, -0.1, 0.0],
        [0.1, -0.13, 0.05],
        [0.14, 0.1, -0.04],
        [-0.1, 0.12, 0.06],
        [0.0, 0.02, -0.1],
        [0.05, -0.02, 0.12],
    ]
)


@pytest.mark.parametrize("p_OP", [SQUARE, SIX], ids=["square", "six points"])
def test_newtons_model_is_the_costs_hessian(p_OP):
    """J^T J + S (the residuals' curvature) is the Hessian of the cost 1/2 |r|^2 at the chart's
    centre, by central second differences (Richardson-extrapolated), for an image with 1 mm of
    noise (where S is a few percent of J^T J: the Gauss-Newton model alone is off by it)."""
    X_true = pose([0.2, -0.15, 0.1], [0.05, 0.08, 0.55])
    noise = np.random.default_rng(4).standard_normal(2 * len(p_OP))
    s = features(p_OP, X_true) + 1e-3 * noise
    refinement = reprojection._Refinement(X_true.multiply(p_OP.T).T[None], s[None], F)
    residual, parts = refinement.evaluate_at_centres()
    H, g, S = refinement.normal_equations(residual, parts, np.array([True]))

    def cost(x):
        return 0.5 * np.sum(refinement.residual(x[None])[0] ** 2)

    def second_differences(h):
        E = h * np.eye(6)
        return np.array(
            [
                [
                    cost(E[i] + E[j]) - cost(E[i] - E[j]) - cost(E[j] - E[i]) + cost(-E[i] - E[j])
                    for j in range(6)
                ]
                for i in range(6)
            ]
        ) / (4 * h * h)

    hessian = (4 * second_differences(5e-5) - second_differences(1e-4)) / 3  # Richardson: O(h^4)
    np.testing.assert_allclose(H[0] + S[0], hessian, rtol=0, atol=1e-6 * np.abs(S).max())
    assert np.abs(H[0] - hessian).max() > 1e-2 * np.abs(S).max()
    np.testing.assert_allclose(S[0], S[0].T, rtol=0, atol=1e-20)


def noisy_errors(p_OP, X_true, sigma, noise):
    """The chart errors of the estimates from the exact image plus ``sigma`` times each row of
    ``noise`` (seeded at the truth, as tracking is)."""
    s = features(p_OP, X_true)
    R, p = X_true.rotation().matrix(), X_true.translation()
    return np.array(
        [
            chart_error(pose_refinement.refine_pose(p_OP, s + sigma * e, F, R, p), X_true)
            for e in noise
        ]
    )


@pytest.mark.parametrize("p_OP", [SQUARE, TRIANGLE], ids=["square", "triangle"])
def test_the_pose_error_covariance_is_the_gauss_newton_prediction(p_OP):
    """With independent image noise sigma per coordinate, the chart error's covariance is
    sigma^2 (L^T L)^-1 to first order (L: the interaction matrix at the truth). Whitened by the
    prediction, 400 errors have a mean Mahalanobis norm 6 +- 5 sqrt(12 / 400), a covariance within
    5 standard errors of I and a mean within 5 standard errors of 0."""
    X_true = pose([0.2, -0.15, 0.1], [0.05, 0.08, 0.55])
    L = geometry.mono_interaction_matrix(features(p_OP, X_true), depths(p_OP, X_true), F)
    predicted = SIGMA**2 * np.linalg.inv(L.T @ L)
    N = 400
    noise = np.random.default_rng(12).standard_normal((N, 2 * len(p_OP)))
    errors = noisy_errors(p_OP, X_true, SIGMA, noise)
    whitened = np.linalg.solve(np.linalg.cholesky(predicted), errors.T).T
    mahalanobis = np.mean(np.sum(whitened**2, axis=1))
    assert abs(mahalanobis - 6.0) < 5 * np.sqrt(12.0 / N)
    np.testing.assert_allclose(np.cov(whitened.T), np.eye(6), atol=5 * np.sqrt(2.0 / N))
    np.testing.assert_allclose(whitened.mean(axis=0), 0.0, atol=5 / np.sqrt(N))


@pytest.mark.parametrize("sigma", [1e-6, 1e-5, 1e-4])
@pytest.mark.parametrize("p_OP", [SQUARE, SIX], ids=["square", "six points"])
def test_a_noisy_image_is_refined_to_its_least_squares_minimiser(p_OP, sigma, monkeypatch):
    """With noise the residual at the minimum is not zero and the refinement stops by its
    orthogonality rule: tracked from a previous sample's estimate (the truth moved by up to 1 cm
    and 0.02 rad), its chart distance from a refinement of the same image run to round-off
    (ORTHOGONALITY_TOLERANCE = 0, seeded at the estimate) is below 1e-10 of the noise-induced
    error (the latter's distance from the truth), plus round-off; that tight refinement is the
    minimiser (the oracle's Gauss-Newton correction, with the interaction matrix at its
    features and depths, is at round-off). A tracking refinement takes at most 8 evaluations
    (Newton's model from the third step; Gauss-Newton alone, linear here, took up to 16)."""
    X_true = pose([0.2, -0.15, 0.1], [0.05, 0.08, 0.55])
    rng = np.random.default_rng(21)
    tight_tolerance = []
    for _ in range(20):
        s = features(p_OP, X_true) + sigma * rng.standard_normal(2 * len(p_OP))
        seed = X_true @ pose(rng.uniform(-0.02, 0.02, 3), rng.uniform(-0.01, 0.01, 3))
        estimate = pose_refinement.refine_pose(
            p_OP, s, F, seed.rotation().matrix(), seed.translation()
        )
        assert estimate.converged and estimate.evaluations <= 8
        with monkeypatch.context() as patch:
            patch.setattr(pose_refinement, "ORTHOGONALITY_TOLERANCE", 0.0)
            tight = pose_refinement.refine_pose(p_OP, s, F, estimate.R_CO, estimate.p_CO)
        assert tight.converged
        noise_error = np.abs(chart_error(tight, X_true)).max()
        r = features(p_OP, tight.X_CO) - s
        L = geometry.mono_interaction_matrix(features(p_OP, tight.X_CO), tight.depths, F)
        correction = np.linalg.lstsq(L, r, rcond=None)[0]  # -(J^T J)^-1 J^T r, J = -L
        assert np.abs(correction).max() < 1e-12 * noise_error + 1e-15
        distance = np.abs(chart_error(estimate, tight.X_CO)).max()
        tight_tolerance.append(distance / noise_error)
        assert distance < 1e-10 * noise_error + 1e-14
    assert max(tight_tolerance) > 0.0  # the estimate is not the tight one: the rule stopped it


@pytest.mark.parametrize("p_OP", [SQUARE, TRIANGLE], ids=["square", "triangle"])
def test_the_pose_error_scales_linearly_with_the_noise(p_OP):
    """error(sigma e) = sigma J^+ e + O(sigma^2): the same noise draws at sigma and 10 sigma give
    errors ten times larger, and the relative departure from that, O(sigma), is ten times
    smaller at sigma / 10 (the triangle's is ten times the square's: its pose is worse fixed)."""
    X_true = pose([0.2, -0.15, 0.1], [0.05, 0.08, 0.55])
    noise = np.random.default_rng(5).standard_normal((30, 2 * len(p_OP)))

    def departure(sigma):
        small = noisy_errors(p_OP, X_true, sigma, noise)
        large = noisy_errors(p_OP, X_true, 10 * sigma, noise)
        return np.abs(large - 10 * small).max() / np.abs(10 * small).max()

    coarse, fine = departure(1e-7), departure(1e-8)
    assert coarse < 1e-2
    assert 8.0 < coarse / fine < 12.0


# ---- the system ----------------------------------------------------------------------------------

X_PRIOR = pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.5])
T = 0.05


def estimator_context(p_OP=SQUARE, parameters=None):
    system = PoseEstimator(p_OP, F, X_PRIOR, T, parameters)
    return system, system.CreateDefaultContext()


def fix(system, context, s, status=Status.RUNNING):
    system.GetInputPort("features").FixValue(context, s)
    system.GetInputPort("feature_status").FixValue(context, [float(status)])


def test_the_estimator_outputs_the_depths_of_the_image_and_tracks_its_estimate():
    """The outputs at t_k are those of the image at t_k; the update stores the estimate and marks
    it as one (the next sample refines from it)."""
    system, context = estimator_context()
    attribute = system.GetUniquePeriodicDiscreteUpdateAttribute()
    assert attribute.period_sec() == T and attribute.offset_sec() == 0.0
    X_true = pose([0.3, -0.2, 0.25], [0.04, -0.03, 0.7])
    fix(system, context, features(SQUARE, X_true))
    np.testing.assert_allclose(
        system.GetOutputPort("point_depths").Eval(context), depths(SQUARE, X_true), rtol=1e-9
    )
    assert system.GetOutputPort("status").Eval(context)[0] == 0.0
    assert system.failure_reason(context) is None
    x = system.GetOutputPort("X_CO_estimate").Eval(context)
    np.testing.assert_allclose(
        geometry.transform_from_pose_vector(x).GetAsMatrix4(), X_true.GetAsMatrix4(), atol=1e-9
    )
    updated = system.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).CopyToVector()
    np.testing.assert_allclose(updated, np.concatenate([x, [1.0]]))
    context.SetDiscreteState(updated)
    X_next = X_true @ pose([0.01, 0.0, -0.01], [0.002, 0.001, 0.0])
    fix(system, context, features(SQUARE, X_next))
    np.testing.assert_allclose(
        system.GetOutputPort("point_depths").Eval(context), depths(SQUARE, X_next), rtol=1e-9
    )


def test_the_estimator_passes_a_failure_of_the_features_on_without_estimating():
    system, context = estimator_context()
    fix(system, context, np.full(8, 1e3), Status.FEATURE_OUT_OF_VIEW)
    assert (
        Status.from_code(system.GetOutputPort("status").Eval(context)[0])
        is Status.FEATURE_OUT_OF_VIEW
    )
    np.testing.assert_allclose(
        system.GetOutputPort("point_depths").Eval(context), depths(SQUARE, X_PRIOR)
    )
    assert system.failure_reason(context) is None  # the camera explains it
    state = context.get_discrete_state(0).CopyToVector()
    np.testing.assert_array_equal(
        system.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).CopyToVector(), state
    )


@pytest.mark.parametrize(
    "parameters, image, words",
    [
        # Two points swapped: no pose reprojects the model onto this image (rms 0.2 f).
        (None, "swapped", "rms reprojection residual"),
        (EstimatorParameters(max_evaluations=1), "exact", "did not converge in"),
        (EstimatorParameters(min_depth=0.65), "exact", "nearer than camera.min_depth"),
    ],
)
def test_a_refused_estimate_stops_with_pose_estimation_failed_and_a_reason(
    parameters, image, words
):
    system, context = estimator_context(parameters=parameters)
    # Tracking from the prior (the first sample's closed-form seed would be exact here).
    context.SetDiscreteState(np.concatenate([geometry.pose_vector(X_PRIOR), [1.0]]))
    X_true = pose([0.3, -0.2, 0.25], [0.04, -0.03, 0.7])
    s = features(SQUARE, X_true)
    if image == "swapped":
        s = s.reshape(4, 2)[[1, 0, 2, 3]].reshape(-1)
    fix(system, context, s)
    assert (
        Status.from_code(system.GetOutputPort("status").Eval(context)[0])
        is Status.POSE_ESTIMATION_FAILED
    )
    assert words in system.failure_reason(context)
    # The depths stay the last good ones (finite), and the state is not updated.
    np.testing.assert_allclose(
        system.GetOutputPort("point_depths").Eval(context), depths(SQUARE, X_PRIOR)
    )
    state = context.get_discrete_state(0).CopyToVector()
    np.testing.assert_array_equal(
        system.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).CopyToVector(), state
    )


def test_the_estimator_uses_the_focal_length_of_its_parameter():
    """With f set to the image's true one, exact; with the wrong one in the parameter, not."""
    system, context = estimator_context()
    X_true = pose([0.3, -0.2, 0.25], [0.04, -0.03, 0.7])
    fix(system, context, features(SQUARE, X_true))
    system.set_focal_length(context, 1.3 * F)
    assert system.focal_length(context) == 1.3 * F
    wrong = system.GetOutputPort("point_depths").Eval(context)
    assert np.max(np.abs(wrong - depths(SQUARE, X_true))) > 1e-3
    system.set_focal_length(context, F)
    np.testing.assert_allclose(
        system.GetOutputPort("point_depths").Eval(context), depths(SQUARE, X_true), rtol=1e-9
    )


# ---- batches -------------------------------------------------------------------------------------

SEED_KINDS = ("nearby", "nearby", "far", "behind", "point_at_z_zero")  # tracking twice as often


@st.composite
def batches(draw):
    """(p_OP, images (B, 2n), seeds R (B, 3, 3), p (B, 3), max_evaluations): 1..6 views of one
    target, each seeded near its pose, far from it, behind the camera or with a point at Z = 0
    (refused at once), with image noise of 0, 1e-6 or 1e-4 m, and a budget that some runs
    exhaust."""
    p_OP, _ = draw(targets())
    B = draw(st.integers(1, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    images, Rs, ps = [], [], []
    for _ in range(B):
        X_true = draw(views())
        kind = draw(st.sampled_from(SEED_KINDS))
        if kind == "nearby":
            seed = nearby(X_true, draw)
        elif kind == "far":
            seed = X_true @ pose(rng.uniform(-1.2, 1.2, 3), rng.uniform(-0.1, 0.1, 3))
        elif kind == "behind":
            seed = pose([0.0, np.pi, 0.0], [0.0, 0.0, -0.6])
        else:  # R = I: point 1's depth is p_OP[0, 2] + p_z = 0 exactly
            seed = RigidTransform([0.05, 0.02, -p_OP[0, 2]])
        sigma = draw(st.sampled_from([0.0, 1e-6, 1e-4]))
        images.append(features(p_OP, X_true) + sigma * rng.standard_normal(2 * len(p_OP)))
        Rs.append(seed.rotation().matrix())
        ps.append(seed.translation())
    budget = draw(
        st.sampled_from([4, pose_refinement.MAX_EVALUATIONS, pose_refinement.MAX_EVALUATIONS])
    )
    return p_OP, np.array(images), np.array(Rs), np.array(ps), budget


def assert_same_estimate(batch_sample, single, atol=1e-12):
    np.testing.assert_allclose(batch_sample.R_CO, single.R_CO, rtol=0, atol=atol)
    np.testing.assert_allclose(batch_sample.p_CO, single.p_CO, rtol=0, atol=atol)
    np.testing.assert_allclose(batch_sample.depths, single.depths, rtol=0, atol=atol)
    assert batch_sample.rms_residual == pytest.approx(single.rms_residual, rel=0, abs=atol * F)
    assert batch_sample.converged == single.converged
    assert batch_sample.evaluations == single.evaluations


@settings(max_examples=60, deadline=None)
@given(batch=batches())
def test_a_batch_refines_every_sample_as_it_would_be_alone(batch):
    """refine_pose_batch's sample b is refine_pose of that sample (the active set and the other
    samples do not change its iterates), converging or not; its pose vector is the single
    estimate's, its refusal the single rule's sentence. No estimate is NaN; a seed with a point
    at Z = 0 is not refined (not converged, rms inf)."""
    p_OP, images, Rs, ps, budget = batch
    estimates = pose_refinement.refine_pose_batch(p_OP, images, F, Rs, ps, budget)
    assert len(estimates) == len(images)
    ok, reasons = estimates.failures(1e-3, 1e-2 * F)
    for b in range(len(images)):
        single = pose_refinement.refine_pose(p_OP, images[b], F, Rs[b], ps[b], budget)
        assert_same_estimate(estimates[b], single)
        assert np.all(np.isfinite(estimates.R_CO[b])) and np.all(np.isfinite(estimates.p_CO[b]))
        np.testing.assert_allclose(estimates.pose_vectors[b], single.pose_vector, atol=1e-15)
        assert reasons[b] == single.failure(1e-3, 1e-2 * F)
        assert ok[b] == (reasons[b] is None)
        if not np.isfinite(single.rms_residual):
            assert not single.converged
            np.testing.assert_array_equal(single.R_CO, Rs[b])
            np.testing.assert_array_equal(single.p_CO, ps[b])


@settings(max_examples=30, deadline=None)
@given(batch=batches(), data=st.data())
def test_estimate_pose_batch_is_estimate_pose_per_sample(batch, data):
    """With the closed form where ``linear`` says so (a mask), the batch's sample b is the single
    estimate from that sample's seed: the same choice of seed, the same pose."""
    p_OP, images, Rs, ps, budget = batch
    linear = np.array(
        data.draw(st.lists(st.booleans(), min_size=len(images), max_size=len(images)))
    )
    estimates = pe.estimate_pose_batch(p_OP, images, F, Rs, ps, linear, budget)
    for b in range(len(images)):
        single = pe.estimate_pose(
            p_OP, images[b], F, [(Rs[b], ps[b])], linear=bool(linear[b]), max_evaluations=budget
        )
        assert_same_estimate(estimates[b], single)


def test_a_seed_with_a_point_at_zero_depth_is_refused_without_nan():
    """The residual at the seed is not finite: no refinement (rms inf, not converged, the seed
    returned), and the batch's other samples are refined as usual."""
    s = features(SQUARE, X_PRIOR)
    R = np.array([np.eye(3), X_PRIOR.rotation().matrix()])
    p = np.array([[0.0, 0.0, 0.0], X_PRIOR.translation() + [0.01, 0.0, 0.02]])  # Z = 0: p_OP z
    estimates = pose_refinement.refine_pose_batch(SQUARE, np.array([s, s]), F, R, p)
    assert not estimates.converged[0] and estimates.rms_residual[0] == np.inf
    np.testing.assert_array_equal(estimates.R_CO[0], np.eye(3))
    np.testing.assert_array_equal(estimates.p_CO[0], 0.0)
    assert estimates.evaluations[0] == 1
    assert_exact(estimates[1], SQUARE, X_PRIOR)
    ok, reasons = estimates.failures(1e-3, 1e-2 * F)
    assert ok.tolist() == [False, True] and "did not converge in 1 evaluations" in reasons[0]


def test_a_singular_system_in_a_batch_leaves_the_others_solved_as_alone():
    """The damped normal equations of a degenerate sample (a singular matrix) get the
    least-squares solution; the other samples' solutions are those of their matrices alone."""
    rng = np.random.default_rng(3)
    M = rng.standard_normal((3, 6, 6))
    A = M @ M.transpose(0, 2, 1) + np.eye(6)
    A[1] = 0.0
    b = rng.standard_normal((3, 6))
    x = pose_refinement._solve(A, b)
    for k in (0, 2):
        np.testing.assert_array_equal(x[k], pose_refinement._solve(A[k : k + 1], b[k : k + 1])[0])
        np.testing.assert_allclose(A[k] @ x[k], b[k], atol=1e-12)
    np.testing.assert_array_equal(x[1], 0.0)


# ---- the batched system --------------------------------------------------------------------------


def fix_batch(system, context, images, statuses):
    """Fixes B samples' features (B, 2n) and statuses (B) on the component-major ports."""
    system.GetInputPort("features").FixValue(context, from_batch(np.asarray(images)))
    system.GetInputPort("feature_status").FixValue(context, np.asarray(statuses, dtype=float))


def estimator_runs():
    """Three samples' images and statuses over four sample times: a smooth path each; sample 1's
    features fail at t_1 (out of view), sample 2's image has two points swapped at t_2."""
    starts = [
        pose([0.3, -0.2, 0.25], [0.04, -0.03, 0.7]),
        pose([-0.1, 0.2, 0.0], [0.0, 0.05, 0.6]),
        pose([0.0, 0.1, -0.3], [-0.05, 0.0, 0.55]),
    ]
    step = pose([0.01, -0.005, 0.01], [0.002, 0.001, -0.003])
    images = np.zeros((4, 3, 8))
    statuses = np.zeros((4, 3))
    for b, X in enumerate(starts):
        for k in range(4):
            images[k, b] = features(SQUARE, X)
            X = X @ step
    statuses[1, 1] = float(Status.FEATURE_OUT_OF_VIEW)
    images[2, 2] = images[2, 2].reshape(4, 2)[[1, 0, 2, 3]].reshape(-1)
    return images, statuses


def test_a_batched_estimator_is_b_single_estimators():
    """B = 3 over four updates: every output and the state, per sample, are those of a B = 1
    estimator fed that sample alone (the first estimate from the prior and the closed form, then
    tracking; a feature failure passed on; a refusal keeping the last good estimate)."""
    images, statuses = estimator_runs()
    batched = PoseEstimator(SQUARE, F, X_PRIOR, T, batch_size=3)
    batched_context = batched.CreateDefaultContext()
    singles = [estimator_context() for _ in range(3)]
    for k in range(4):
        fix_batch(batched, batched_context, images[k], statuses[k])
        for b, (system, context) in enumerate(singles):
            fix(system, context, images[k, b], Status(int(statuses[k, b])))
        for name, width in (("point_depths", 4), ("X_CO_estimate", 7), ("status", 1)):
            out = to_batch(batched.GetOutputPort(name).Eval(batched_context), width)
            for b, (system, context) in enumerate(singles):
                np.testing.assert_allclose(
                    out[b], system.GetOutputPort(name).Eval(context), rtol=0, atol=1e-12
                )
        reasons = [system.failure_reason(context) for system, context in singles]
        assert batched.failure_reason(batched_context) == next(filter(None, reasons), None)
        state = to_batch(
            batched.EvalUniquePeriodicDiscreteUpdate(batched_context).get_vector(0).CopyToVector(),
            8,
        )
        for b, (system, context) in enumerate(singles):
            updated = system.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0)
            np.testing.assert_allclose(state[b], updated.CopyToVector(), rtol=0, atol=1e-12)
            context.SetDiscreteState(updated.CopyToVector())
        batched_context.SetDiscreteState(from_batch(state))
    flags = to_batch(batched_context.get_discrete_state(0).CopyToVector(), 8)[:, 7]
    np.testing.assert_array_equal(flags, 1.0)  # every sample has had an accepted estimate


def test_a_batched_estimator_refuses_per_sample():
    """One sample tracked, one with swapped points (refused: POSE_ESTIMATION_FAILED, its seed's
    depths), one whose features failed (their status passed on): the update stores the first
    only, and ``failure_reason`` is the refused sample's."""
    system = PoseEstimator(SQUARE, F, X_PRIOR, T, batch_size=3)
    context = system.CreateDefaultContext()
    tracking = np.concatenate([geometry.pose_vector(X_PRIOR), [1.0]])
    context.SetDiscreteState(from_batch(np.tile(tracking, (3, 1))))
    X_true = pose([0.3, -0.2, 0.25], [0.04, -0.03, 0.7])
    s = features(SQUARE, X_true)
    swapped = s.reshape(4, 2)[[1, 0, 2, 3]].reshape(-1)
    fix_batch(system, context, [s, swapped, s], [0, 0, float(Status.FEATURE_OUT_OF_VIEW)])
    status = system.GetOutputPort("status").Eval(context)
    assert [Status.from_code(c) for c in status] == [
        Status.RUNNING,
        Status.POSE_ESTIMATION_FAILED,
        Status.FEATURE_OUT_OF_VIEW,
    ]
    out = to_batch(system.GetOutputPort("point_depths").Eval(context), 4)
    np.testing.assert_allclose(out[0], depths(SQUARE, X_true), rtol=1e-9)
    np.testing.assert_allclose(out[1:], np.tile(depths(SQUARE, X_PRIOR), (2, 1)))
    assert "rms reprojection residual" in system.failure_reason(context)
    assert system.evaluate(context)[1].reason == system.failure_reason(context)
    assert system.evaluate(context)[0].reason is None and system.evaluate(context)[2].reason is None
    state = to_batch(
        system.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).CopyToVector(), 8
    )
    x = to_batch(system.GetOutputPort("X_CO_estimate").Eval(context), 7)
    np.testing.assert_array_equal(state[0], np.concatenate([x[0], [1.0]]))
    np.testing.assert_array_equal(state[1:], np.tile(tracking, (2, 1)))
