"""The IBVS controller as a Drake system: the law, its statuses, scalar types and invariances."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.autodiffutils import AutoDiffXd, ExtractValue, InitializeAutoDiff

from drake_ibvs import geometry
from drake_ibvs.conventions import JacobianKind, Status
from drake_ibvs.systems.controller import IbvsController_, IbvsParameters

F, D, GAIN, T = 0.016, 0.130, 1.3, 0.05


def square_points(side=0.2, depth=0.6, offset=(0.05, -0.03)):
    h = side / 2
    return np.array(
        [[offset[0] + x, offset[1] + y, depth] for x, y in [(-h, -h), (h, -h), (h, h), (-h, h)]]
    )


def evaluate(controller, s, s_desired, feature_status=0.0, depths=None, gain=None):
    context = controller.CreateDefaultContext()
    controller.GetInputPort("features").FixValue(context, s)
    controller.GetInputPort("desired_features").FixValue(context, s_desired)
    controller.GetInputPort("feature_status").FixValue(context, [feature_status])
    if controller.kind.needs_depths:
        controller.GetInputPort("point_depths").FixValue(context, depths)
    if gain is not None:
        context.get_mutable_numeric_parameter(0).SetAtIndex(0, gain)
    twist = controller.GetOutputPort("camera_twist").Eval(context)
    status = Status.from_code(controller.GetOutputPort("status").Eval(context)[0])
    return twist, status


def make(kind, T_scalar=float, **kwargs):
    desired_depths = kwargs.pop("desired_depths", square_points()[:, 2])
    stereo = JacobianKind(kind).is_stereo
    return IbvsController_[T_scalar](
        IbvsParameters(
            kind=kind,
            num_points=4,
            period=T,
            gain=GAIN,
            focal_length=F,
            baseline=D if stereo else None,
            desired_depths=None if stereo else desired_depths,
            **kwargs,
        )
    )


def test_stereo_law_is_minus_gain_pinv_error():
    p_desired = square_points()
    p_current = square_points(depth=0.8, offset=(0.1, 0.02))
    s_d = geometry.stereo_project(p_desired, F, D)
    s = geometry.stereo_project(p_current, F, D)
    twist, status = evaluate(make("stereo"), s, s_d)
    J = geometry.stereo_image_jacobian(s, F, D)
    assert status is Status.RUNNING
    np.testing.assert_allclose(twist, -GAIN * np.linalg.pinv(J) @ (s - s_d), rtol=1e-12, atol=1e-14)


def test_gain_is_a_parameter():
    s_d = geometry.stereo_project(square_points(), F, D)
    s = geometry.stereo_project(square_points(depth=0.7), F, D)
    controller = make("stereo")
    twist_1, _ = evaluate(controller, s, s_d)
    twist_2, _ = evaluate(controller, s, s_d, gain=2 * GAIN)
    np.testing.assert_allclose(twist_2, 2 * twist_1, rtol=1e-14)


@pytest.mark.parametrize("kind", ["mono_desired", "mono_current", "mono_mean"])
def test_monocular_jacobian_choices(kind):
    p_desired = square_points()
    p_current = square_points(depth=0.9, offset=(-0.05, 0.04))
    s_d = geometry.mono_project(p_desired, F)
    s = geometry.mono_project(p_current, F)
    J_desired = geometry.mono_interaction_matrix(s_d, p_desired[:, 2], F)
    J_current = geometry.mono_interaction_matrix(s, p_current[:, 2], F)
    expected_J = {
        "mono_desired": J_desired,
        "mono_current": J_current,
        "mono_mean": 0.5 * (J_desired + J_current),
    }[kind]
    twist, status = evaluate(make(kind), s, s_d, depths=p_current[:, 2])
    assert status is Status.RUNNING
    np.testing.assert_allclose(
        twist, -GAIN * np.linalg.pinv(expected_J) @ (s - s_d), rtol=1e-12, atol=1e-14
    )


def test_zero_error_gives_zero_twist():
    s_d = geometry.stereo_project(square_points(), F, D)
    twist, status = evaluate(make("stereo"), s_d, s_d)
    assert status is Status.RUNNING
    np.testing.assert_array_equal(twist, np.zeros(6))


def test_rank_deficient_jacobian_stops_with_status():
    # Four coincident points: the stacked Jacobian has rank 4 < 6 (stereo) and 2 < 6 (mono).
    p = np.repeat(square_points()[:1], 4, axis=0)
    s = geometry.stereo_project(p, F, D)
    twist, status = evaluate(make("stereo"), s, s + 1e-3)
    assert status is Status.SINGULAR_JACOBIAN
    np.testing.assert_array_equal(twist, np.zeros(6))
    s_mono = geometry.mono_project(p, F)
    twist, status = evaluate(make("mono_current"), s_mono, s_mono + 1e-3, depths=p[:, 2])
    assert status is Status.SINGULAR_JACOBIAN
    np.testing.assert_array_equal(twist, np.zeros(6))


def test_nonpositive_disparity_stops_with_status():
    s_d = geometry.stereo_project(square_points(), F, D)
    s = s_d.copy()
    s[1] = s[0]  # Rx1 = Lx1: zero disparity, a point at infinity
    twist, status = evaluate(make("stereo"), s, s_d)
    assert status is Status.INVALID_DISPARITY
    np.testing.assert_array_equal(twist, np.zeros(6))
    s[1] = s[0] + 1e-4  # negative: behind the head
    assert evaluate(make("stereo"), s, s_d)[1] is Status.INVALID_DISPARITY


@pytest.mark.parametrize("code", [Status.POINT_BEHIND_CAMERA, Status.FEATURE_OUT_OF_VIEW])
def test_feature_status_is_passed_on_and_the_twist_is_zero(code):
    s_d = geometry.stereo_project(square_points(), F, D)
    twist, status = evaluate(make("stereo"), s_d + 1e-3, s_d, feature_status=float(code))
    assert status is code
    np.testing.assert_array_equal(twist, np.zeros(6))


def test_divergence_threshold():
    s_d = geometry.stereo_project(square_points(), F, D)
    s = s_d + 1e-3
    e_norm = np.linalg.norm(s - s_d)
    assert evaluate(make("stereo", max_error_norm=2 * e_norm), s, s_d)[1] is Status.RUNNING
    assert evaluate(make("stereo", max_error_norm=0.5 * e_norm), s, s_d)[1] is Status.DIVERGED


@settings(max_examples=40, deadline=None)
@given(scale=st.floats(1e-3, 1e5), seed=st.integers(0, 2**32 - 1))
def test_twist_is_invariant_to_image_units(scale, seed):
    """Image coordinates and f scaled together (metres to pixels, say) leave V unchanged."""
    rng = np.random.default_rng(seed)
    p_current = square_points(depth=rng.uniform(0.4, 1.2), offset=rng.uniform(-0.1, 0.1, 2))
    s_d = geometry.stereo_project(square_points(), F, D)
    s = geometry.stereo_project(p_current, F, D)
    twist, _ = evaluate(make("stereo"), s, s_d)
    scaled = IbvsController_[float](
        IbvsParameters(
            kind="stereo", num_points=4, period=T, gain=GAIN, focal_length=F * scale, baseline=D
        )
    )
    twist_scaled, _ = evaluate(scaled, s * scale, s_d * scale)
    np.testing.assert_allclose(twist_scaled, twist, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("kind", [k.value for k in JacobianKind])
def test_autodiff_controller_agrees_with_float(kind):
    p_desired = square_points()
    p_current = square_points(depth=0.75, offset=(0.08, 0.01))
    stereo = JacobianKind(kind).is_stereo
    project = (
        (lambda p: geometry.stereo_project(p, F, D))
        if stereo
        else (lambda p: geometry.mono_project(p, F))
    )
    s_d, s = project(p_desired), project(p_current)
    twist, _ = evaluate(make(kind), s, s_d, depths=p_current[:, 2])
    controller_ad = make(kind).ToAutoDiffXd()
    s_ad = InitializeAutoDiff(s)[:, 0]
    twist_ad, status = evaluate(
        controller_ad,
        s_ad,
        np.array([AutoDiffXd(v) for v in s_d]),
        depths=np.array([AutoDiffXd(z) for z in p_current[:, 2]]),
    )
    assert status is Status.RUNNING
    np.testing.assert_allclose(
        ExtractValue(twist_ad).ravel(), twist, rtol=1e-10, atol=1e-12
    )  # normal equations: eps cond^2
