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


# Each monocular law's matrix from the desired and current ones (mono_estimated: the current one,
# at the depths on its point_depths input, which the loop takes from the pose estimator).
MONO_JACOBIANS = {
    "mono_desired": lambda J_d, J_c: J_d,
    "mono_current": lambda J_d, J_c: J_c,
    "mono_mean": lambda J_d, J_c: 0.5 * (J_d + J_c),
    "mono_estimated": lambda J_d, J_c: J_c,
}


@pytest.mark.parametrize("kind", ["mono_desired", "mono_current", "mono_mean", "mono_estimated"])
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
        "mono_estimated": J_current,  # its point_depths input: the estimator's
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


# ---- oracles: parameters, latency, twist selection, caches, failure reasons ----------------------

EPS = np.finfo(float).eps


def law(J, e, gain):
    """-lambda J^+ e with numpy."""
    return -gain * np.linalg.pinv(J) @ e


def close_to(actual, expected, cond=1e3):
    """rtol=0: the SVD's backward error, eps cond relative to the twist's size (|J| ~ 1e-2..1)."""
    scale = max(np.linalg.norm(expected), 1e-300)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=64 * EPS * cond * scale)


def stereo_pair(depth=0.8, offset=(0.1, 0.02)):
    return (
        geometry.stereo_project(square_points(depth=depth, offset=offset), F, D),
        geometry.stereo_project(square_points(), F, D),
    )


def fixed_context(controller, s, s_desired, feature_status=0.0, depths=None):
    context = controller.CreateDefaultContext()
    controller.GetInputPort("features").FixValue(context, s)
    controller.GetInputPort("desired_features").FixValue(context, s_desired)
    controller.GetInputPort("feature_status").FixValue(context, [feature_status])
    if controller.kind.needs_depths:
        controller.GetInputPort("point_depths").FixValue(context, depths)
    return context


def test_parameters_are_keyword_only_frozen_and_default_as_the_scenario_schema():
    import dataclasses

    from drake_ibvs.scenarios import ControllerConfig

    p = IbvsParameters(kind="stereo", num_points=4, period=T, focal_length=F, baseline=D)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.gain = 2.0
    with pytest.raises(TypeError):
        IbvsParameters("stereo", 4, T, F)
    # The controller's defaults are the scenario schema's (one documented default each).
    assert (
        p.gain == ControllerConfig().gain and p.rank_tolerance == ControllerConfig().rank_tolerance
    )
    assert p.max_error_norm == np.inf and not hasattr(p, "latency_periods")


@pytest.mark.parametrize(
    "selection, valid",
    [
        ((0, 1, 2, 3, 4, 5), True),
        ((5, 0), True),
        ((0, 1, 2, 5), True),
        ((0, 0, 1), False),
        ((0, 6), False),
        ((-1, 2), False),
    ],
)
def test_twist_selection_must_be_distinct_indices_0_to_5(selection, valid):
    if valid:
        assert make("stereo", twist_selection=selection).twist_selection == selection
    else:
        with pytest.raises(ValueError, match="twist_selection"):
            make("stereo", twist_selection=selection)


@pytest.mark.parametrize("kind", [k.value for k in JacobianKind])
def test_port_sizes(kind):
    c = make(kind)
    nf = (4 if JacobianKind(kind).is_stereo else 2) * 4
    sizes = {
        c.get_input_port(i).get_name(): c.get_input_port(i).size()
        for i in range(c.num_input_ports())
    }
    expected = {"features": nf, "desired_features": nf, "feature_status": 1}
    if JacobianKind(kind).needs_depths:
        expected["point_depths"] = 4
    assert sizes == expected
    assert c.GetOutputPort("camera_twist").size() == 6 and c.GetOutputPort("status").size() == 1


def test_the_twist_is_direct_feedthrough_with_no_state():
    """The law has no state and no periodic event (the latency is the robot's, tests/systems/
    test_latency.py): the twist follows the features at once."""
    s, s_d = stereo_pair()
    c = make("stereo")
    context = fixed_context(c, s, s_d)
    assert context.num_discrete_state_groups() == 0 and context.num_total_states() == 0
    assert c.HasDirectFeedthrough(c.GetInputPort("features").get_index(), 0)
    close_to(
        c.GetOutputPort("camera_twist").Eval(context),
        law(geometry.stereo_image_jacobian(s, F, D), s - s_d, GAIN),
    )
    s_new = stereo_pair(depth=0.7)[0]
    c.GetInputPort("features").FixValue(context, s_new)
    close_to(
        c.GetOutputPort("camera_twist").Eval(context),
        law(geometry.stereo_image_jacobian(s_new, F, D), s_new - s_d, GAIN),
    )


@pytest.mark.parametrize("selection", [(0, 1, 2, 5), (2, 3), (5, 1, 0)])
@pytest.mark.parametrize("kind", [k.value for k in JacobianKind])
def test_twist_selection_is_the_law_on_the_selected_columns_and_zero_elsewhere(selection, kind):
    stereo = JacobianKind(kind).is_stereo
    p, p_d = square_points(depth=0.8, offset=(0.1, 0.02)), square_points()
    project = (
        (lambda q: geometry.stereo_project(q, F, D))
        if stereo
        else (lambda q: geometry.mono_project(q, F))
    )
    s, s_d = project(p), project(p_d)
    if stereo:
        J = geometry.stereo_image_jacobian(s, F, D)
    else:
        J_d = geometry.mono_interaction_matrix(s_d, p_d[:, 2], F)
        J_c = geometry.mono_interaction_matrix(s, p[:, 2], F)
        J = MONO_JACOBIANS[kind](J_d, J_c)
    c = make(kind, twist_selection=selection)
    context = fixed_context(c, s, s_d, depths=p[:, 2])
    twist = c.GetOutputPort("camera_twist").Eval(context)
    others = [i for i in range(6) if i not in selection]
    assert np.all(twist[others] == 0.0)
    close_to(twist[list(selection)], law(J[:, list(selection)], s - s_d, GAIN))
    assert c.GetOutputPort("status").Eval(context)[0] == 0.0


@pytest.mark.parametrize("kind", [k.value for k in JacobianKind])
def test_gain_and_calibration_parameters_change_the_command_in_one_context(kind):
    """set_gain / set_calibration in one context: the cached command follows (no rebuild), and
    equals the law computed with the new values."""
    stereo = JacobianKind(kind).is_stereo
    p, p_d = square_points(depth=0.8, offset=(0.1, 0.02)), square_points()
    project = (
        (lambda q: geometry.stereo_project(q, F, D))
        if stereo
        else (lambda q: geometry.mono_project(q, F))
    )
    s, s_d = project(p), project(p_d)

    def expected_J(f, d):
        if stereo:
            return geometry.stereo_image_jacobian(s, f, d)
        J_d = geometry.mono_interaction_matrix(s_d, p_d[:, 2], f)
        J_c = geometry.mono_interaction_matrix(s, p[:, 2], f)
        return MONO_JACOBIANS[kind](J_d, J_c)

    c = make(kind)
    context = fixed_context(c, s, s_d, depths=p[:, 2])
    twist = c.GetOutputPort("camera_twist")
    assert c.gain(context) == GAIN and c.calibration(context) == (F, D if stereo else 0.0)
    close_to(twist.Eval(context), law(expected_J(F, D), s - s_d, GAIN))
    c.set_gain(context, 0.7)
    assert c.gain(context) == 0.7
    close_to(twist.Eval(context), law(expected_J(F, D), s - s_d, 0.7))
    c.set_calibration(context, 0.02, 0.1)
    assert c.calibration(context) == (0.02, 0.1 if stereo else 0.1)
    close_to(twist.Eval(context), law(expected_J(0.02, 0.1), s - s_d, 0.7))
    c.set_calibration(context, 0.018)  # the baseline kept
    assert c.calibration(context) == (0.018, 0.1)
    close_to(twist.Eval(context), law(expected_J(0.018, 0.1), s - s_d, 0.7))
    # The public jacobian(): the built calibration by default, the given one otherwise.
    np.testing.assert_array_equal(c.jacobian(s, s_d, p[:, 2]), expected_J(F, D))
    np.testing.assert_array_equal(c.jacobian(s, s_d, p[:, 2], 0.018, 0.1), expected_J(0.018, 0.1))
    if stereo:
        np.testing.assert_array_equal(c.jacobian(s, s_d, None, None, 0.1), expected_J(F, 0.1))
        np.testing.assert_array_equal(c.jacobian(s, s_d, None, 0.018), expected_J(0.018, D))


@pytest.mark.parametrize("kind", ["mono_desired", "mono_mean"])
def test_two_desired_vectors_on_one_controller(kind):
    """The fixed desired Jacobian is recomputed for new desired features (and a new f), in one
    controller, in one context or another: never the first vector's."""
    p = square_points(depth=0.8, offset=(0.1, 0.02))
    s = geometry.mono_project(p, F)
    c = make(kind)
    context = fixed_context(c, s, s, depths=p[:, 2])
    for p_d, f in [
        (square_points(), F),
        (square_points(depth=0.5, offset=(-0.05, 0.0)), F),
        (square_points(), F),
        (square_points(), 0.02),
    ]:
        s_d = geometry.mono_project(p_d, F)
        c.GetInputPort("desired_features").FixValue(context, s_d)
        c.set_calibration(context, f)
        J_d = geometry.mono_interaction_matrix(s_d, square_points()[:, 2], f)
        J = (
            J_d
            if kind == "mono_desired"
            else 0.5 * (J_d + geometry.mono_interaction_matrix(s, p[:, 2], f))
        )
        close_to(c.GetOutputPort("camera_twist").Eval(context), law(J, s - s_d, GAIN))
        np.testing.assert_array_equal(c.jacobian(s, s_d, p[:, 2], f), J)


@pytest.mark.parametrize("s_value", [0.0, 1e-3])
@pytest.mark.parametrize("code", [Status.POINT_BEHIND_CAMERA, Status.FEATURE_OUT_OF_VIEW])
def test_a_refused_sample_gives_exactly_zero_and_the_status_code(code, s_value):
    """Whatever the features (zeros included), a refused sample's twist is exactly zero and the
    status port holds the code exactly; a running one holds exactly 0 however large V is."""
    c = make("stereo")
    s = np.full(16, s_value)
    context = fixed_context(c, s, s + 1e-3, feature_status=float(code))
    twist = c.GetOutputPort("camera_twist").Eval(context)
    assert np.all(twist == 0.0) and not np.any(np.isnan(twist))
    assert c.GetOutputPort("status").Eval(context)[0] == float(code)
    s, s_d = stereo_pair()
    running = fixed_context(c, s, s_d)
    assert np.all(c.GetOutputPort("camera_twist").Eval(running) != 0.0)
    assert c.GetOutputPort("status").Eval(running)[0] == 0.0


def test_divergence_is_strictly_above_max_error_norm():
    s, s_d = stereo_pair()
    s_d = np.round(s_d * 2.0**20) / 2.0**20  # dyadic: s_d + 0.5 and its difference are exact
    s = s_d.copy()
    s[0] += 0.5  # e @ e = 0.25 exactly
    assert evaluate(make("stereo", max_error_norm=0.5), s, s_d)[1] is not Status.DIVERGED
    assert evaluate(make("stereo", max_error_norm=0.4999), s, s_d)[1] is Status.DIVERGED


def test_failure_reasons_state_the_numbers():
    s, s_d = stereo_pair()
    c = make("stereo", max_error_norm=1e-6)
    context = fixed_context(c, s, s_d)
    assert c.failure_reason(context) == (
        f"||s - s*|| = {np.linalg.norm(s - s_d):.4g} m, above divergence_ratio times the initial "
        "error (1e-06 m)"
    )
    bad = s.copy()
    bad[5] = bad[4] + 1e-4  # point 2: Rx > Lx
    plain = make("stereo")
    reason = plain.failure_reason(fixed_context(plain, bad, s_d))
    assert reason == f"target point 2's disparity Lx - Rx = {bad[4] - bad[5]:.4g} m <= 0"
    assert plain.failure_reason(fixed_context(plain, s, s_d)) is None
    assert c.failure_reason(fixed_context(c, s, s_d, feature_status=1.0)) is None
    # Singular: the ratio of the Jacobian the law used (the selected columns), with the
    # calibration of the context.
    p = np.repeat(square_points()[:1], 4, axis=0)
    p[:, 0] += [0.0, 1e-9, 0.0, 0.0]
    s_mono = geometry.mono_project(p, F)
    s_mono_d = s_mono + 1e-3
    for selection in (None, (0, 1, 2, 5)):
        c = make("mono_current", twist_selection=selection)
        context = fixed_context(c, s_mono, s_mono_d, depths=p[:, 2])
        c.set_calibration(context, 0.02)
        J = geometry.mono_interaction_matrix(s_mono, p[:, 2], 0.02)
        if selection is not None:
            J = J[:, list(selection)]
        assert c.GetOutputPort("status").Eval(context)[0] == float(Status.SINGULAR_JACOBIAN)
        assert c.failure_reason(context) == (
            f"the image Jacobian's sigma_min / sigma_max = {geometry.singular_value_ratio(J):.3g}"
            " is below controller.rank_tolerance = 1e-06"
        )


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    kind=st.sampled_from([k.value for k in JacobianKind]),
    selection=st.sampled_from([None, (0, 1, 2, 5), (1, 3, 4)]),
    max_error_norm=st.sampled_from([np.inf, 1e-3]),
    rank_tolerance=st.sampled_from([1e-6, 0.5]),
)
def test_autodiff_copy_equals_the_float_system_on_random_inputs(
    seed, kind, selection, max_error_norm, rank_tolerance
):
    """The AutoDiffXd copy keeps every parameter (IbvsParameters): on random inputs its outputs
    (twist, status) equal the float system's."""
    rng = np.random.default_rng(seed)
    stereo = JacobianKind(kind).is_stereo
    p = square_points(depth=rng.uniform(0.5, 1.0), offset=rng.uniform(-0.1, 0.1, 2))
    project = (
        (lambda q: geometry.stereo_project(q, F, D))
        if stereo
        else (lambda q: geometry.mono_project(q, F))
    )
    s, s_d = project(p), project(square_points())
    kwargs = dict(
        twist_selection=selection,
        max_error_norm=max_error_norm,
        rank_tolerance=rank_tolerance,
    )
    c = make(kind, **kwargs)
    c_ad = c.ToAutoDiffXd()
    assert c_ad.parameters == c.parameters
    gain, f = rng.uniform(0.5, 2.0), rng.uniform(0.012, 0.02)
    outputs = []
    for system, convert in (
        (c, np.asarray),
        (c_ad, lambda a: np.array([AutoDiffXd(v) for v in a])),
    ):
        context = fixed_context(system, convert(s), convert(s_d), depths=convert(p[:, 2]))
        system.set_gain(context, gain)
        system.set_calibration(context, f)
        twist = ExtractValue(system.GetOutputPort("camera_twist").Eval(context)).ravel()
        status = ExtractValue(system.GetOutputPort("status").Eval(context)).ravel()
        outputs.append((twist.astype(float), status.astype(float)))
    (twist, status), (twist_ad, status_ad) = outputs
    np.testing.assert_array_equal(status_ad, status)
    close_to(twist_ad, twist, cond=1e6)  # normal equations: eps cond^2


def test_desired_features_is_a_parameter_and_does_not_depend_on_time():
    from drake_ibvs.systems.controller import DesiredFeatures, DesiredFeatures_

    value = np.array([0.1, -0.2, 0.3])
    for system in (DesiredFeatures(value), DesiredFeatures_[AutoDiffXd](value)):
        context = system.CreateDefaultContext()
        port = system.GetOutputPort("desired_features")
        np.testing.assert_array_equal(ExtractValue(port.Eval(context)).ravel(), value)
        prerequisites = port.cache_entry().prerequisites()
        assert system.time_ticket() not in prerequisites
        assert system.all_parameters_ticket() in prerequisites
        port.Eval(context)
        context.SetTime(1.0)
        assert not port.cache_entry().is_out_of_date(context)
        context.get_mutable_numeric_parameter(0).SetAtIndex(1, 0.5)
        assert port.cache_entry().is_out_of_date(context)
        np.testing.assert_array_equal(ExtractValue(port.Eval(context)).ravel(), [0.1, 0.5, 0.3])
    copy = DesiredFeatures(value).ToAutoDiffXd()
    np.testing.assert_array_equal(copy.value, value)
