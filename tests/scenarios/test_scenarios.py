"""Scenario loading and validation, and the command line: files, fields, exit codes."""

import numpy as np
import pytest

from drake_ibvs.scenarios import ScenarioError, builtin_scenarios, load_scenario, parse_scenario


def test_builtin_paper_cases_hold_the_papers_values():
    assert {"paper-case1", "paper-case2"} <= set(builtin_scenarios())
    for name, side, error in [
        ("paper-case1", 0.3, [-0.05, -0.05, -0.05]),
        ("paper-case2", 0.2, [-0.15, -0.15, -0.45]),
    ]:
        s = load_scenario(name)
        assert s.camera.focal_length == 0.016 and s.camera.baseline == 0.130
        assert s.controller.period == 0.05 and s.controller.gain == 1.0
        np.testing.assert_allclose(np.ptp(s.p_OP, axis=0), [side, side, 0.0])
        np.testing.assert_allclose(s.X_CO_desired.translation(), [0.1, 0.1, 0.5])
        X_err = s.initial_error.GetDeterministicValue()
        np.testing.assert_allclose(X_err.translation(), error)
        from pydrake.math import RollPitchYaw

        np.testing.assert_allclose(
            RollPitchYaw(X_err.rotation()).vector(), np.radians([20, 20, 20])
        )


def test_initial_pose_convention(valid_yaml):
    """X_OC_initial = X_OC_desired * X_err: the error is a motion of the camera in its goal frame."""
    s = parse_scenario(valid_yaml)
    X_OC_desired = s.X_CO_desired.inverse()
    X_err = s.initial_error.GetDeterministicValue()
    np.testing.assert_allclose(
        s.X_OC_initial.GetAsMatrix4(),
        X_OC_desired.GetAsMatrix4() @ X_err.GetAsMatrix4(),
        rtol=0,
        atol=1e-15,
    )


@pytest.mark.parametrize(
    "change, field",
    [
        (("focal_length: 0.016", "focal_length: -0.016"), "camera.focal_length"),
        (("baseline: 0.130", "baseline: 0.0"), "camera.baseline"),
        (("[-0.1, 0.1, 0.0]]}", "]}"), None),  # still 3 points: valid
        (("[0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]}", "]}"), "target.points"),
        (("translation: [0.1, 0.1, 0.5]", "translation: [0.1, 0.1, -0.5]"), "desired"),
        (("gain: 1.0", "gain: 0.0"), "controller.gain"),
        (("period: 0.05", "period: -1"), "controller.period"),
        (("jacobian: stereo", "jacobian: trinocular"), "controller.jacobian"),
        (("robot: free_camera", "robot: puma560"), "robot"),
        (("duration: 2.0", "duration: 0.01"), "duration"),
        (("duration: 2.0", "duration: 2.0\nfocal: 3"), "focal"),  # unknown key
        (("baseline: 0.130}", "baseline: 0.130, lens: 3}"), "camera.lens"),
        (("focal_length: 0.016", "focal_length: abc"), "camera.focal_length"),
        (("gain: 1.0", "gain: true"), "controller.gain"),
        (
            ("rotation: !Rpy { deg: [20, 20, 20] }", "rotation: !Rpy { deg: [20, 20] }"),
            "initial_error.rotation.deg",
        ),
        (
            ("translation: [-0.15, -0.15, -0.45]", "translation: [-0.15, -0.15]"),
            "initial_error.translation",
        ),
        (("duration: 2.0", "duration: ["), "scenario"),  # not YAML
        (
            ("baseline: 0.130}", "baseline: 0.130, sensor: {width: 64, height: 48}}"),
            "camera.sensor",
        ),
        (("baseline: 0.130}", "baseline: 0.130, sensor: {width: 0}}"), "camera.sensor.width"),
        (("baseline: 0.130}", "baseline: 0.130, sensor: [640, 480]}"), "camera.sensor"),
        (("baseline: 0.130}", "baseline: 0.130, sensor: {width: 6.5}}"), "camera.sensor.width"),
        (("latency_periods: 0", "latency_periods: 3"), "controller.latency_periods"),
        # issue 11: non-finite and absurd numbers, the loader's own readings, duplicates, names
        (("focal_length: 0.016", "focal_length: 16e-3"), None),  # YAML 1.2: 0.016, as Drake
        (("focal_length: 0.016", "focal_length: .nan"), "camera.focal_length"),
        (("focal_length: 0.016", "focal_length: 1.0e+300"), "camera.focal_length"),
        (("[0.1, 0.1, 0.5]", "[.inf, 0.1, 0.5]"), "desired.translation"),
        (("deg: [20, 20, 20]", "deg: [20, .nan, 20]"), "initial_error.rotation.deg"),
        (("gain: 1.0", "gain: 1.0e+160"), "controller.gain"),
        (("duration: 2.0", "duration: 2.01"), "duration"),  # not a whole number of periods
        (("duration: 2.0", "duration: 1.0e+9"), "duration"),  # above the step cap
        (("duration: 2.0", "duration: 2.0\nduration: 3.0"), "duration"),  # a duplicate key
        (("!Rpy { deg: [0, 0, 0] }", "!Rpy { rad: [0, 0, 0] }"), "desired.rotation.rad"),
        (("duration: 2.0", "duration: 2.0\nname: ../../x"), "name"),
        (("duration: 2.0", "duration: 2.0\n1: 2"), "1"),  # an integer key
        (("duration: 2.0", "duration: 2.0\nx: &a [1]\ny: *a"), "scenario"),  # an alias
    ],
)
def test_validation_names_the_field(change, field, valid_yaml):
    text = valid_yaml.replace(*change)
    assert text != valid_yaml
    if field is None:
        parse_scenario(text)
        return
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text)
    assert info.value.field == field
    assert str(info.value).startswith(field + ":")


def test_collinear_points_are_refused(valid_yaml):
    text = valid_yaml.replace(
        "points: [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]",
        "points: [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]]",
    )
    with pytest.raises(ScenarioError, match="target.points"):
        parse_scenario(text)


def test_the_readme_scenario_example_is_valid():
    from drake_ibvs.paths import MODELS_DIR

    readme = (MODELS_DIR.parent / "README.md").read_text()
    example = readme.split("```yaml\n", 1)[1].split("```", 1)[0]
    scenario = parse_scenario(example)
    assert scenario.name == "my-case" and scenario.calibration.focal_length == 0.0184
    assert scenario.camera.sensor.width == 1920 and scenario.vision == "geometric"


def test_empty_and_list_documents_name_the_scenario():
    for text, message in [
        ("", "scenario: the file is empty"),
        ("- 1\n", "scenario: must be a mapping of sections"),
    ]:
        with pytest.raises(ScenarioError) as info:
            parse_scenario(text)
        assert str(info.value) == message


def test_load_scenario_reads_utf8_bytes_strictly(tmp_path, valid_yaml):
    path = tmp_path / "latin.yaml"
    path.write_bytes(valid_yaml.encode() + "description: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"^scenario: not UTF-8 text$"):
        load_scenario(str(path))
    path.write_bytes(valid_yaml.encode() + "description: café\n".encode())
    assert load_scenario(str(path)).description == "café"


# ---- every documented range, at both ends: inside accepted, just outside refused ---------------

# (base, field, low, high, open_low, open_high, extra overrides); None: that end is not reachable
# alone (another check refuses it first, e.g. gain * period).
RANGE_ROWS = [
    ("free", "camera.focal_length", 1e-4, 1.0, False, False, {}),
    ("free", "camera.baseline", 1e-3, 10.0, False, False, {}),
    ("free", "camera.min_depth", 1e-6, None, False, False, {}),
    ("free", "calibration.focal_length", 1e-4, 1.0, False, False, {}),
    ("free", "calibration.baseline", 1e-3, 10.0, False, False, {}),
    ("free", "target.disc_radius", 1e-4, 1.0, False, False, {}),
    ("free", "controller.period", 1e-5, 10.0, False, False, {"duration": 10.0}),
    ("free", "controller.gain", 1e-9, None, False, False, {}),
    ("free", "controller.rank_tolerance", 0.0, 1.0, False, True, {}),
    ("free", "convergence_tolerance", 0.0, 1.0, True, True, {}),
    ("free", "divergence_ratio", 1.0, 1e6, True, False, {}),
    ("rendered", "extraction.threshold", 0.0, 1.0, True, True, {}),
    ("rendered", "extraction.search_radius", 1e-6, 1e5, False, False, {}),
    ("rendered", "extraction.epipolar_tolerance", 1e-6, 1e5, False, False, {}),
    ("scara", "scara.plant_time_step", 1e-6, None, False, False, {"duration": 0.05}),
    ("scara", "scara.velocity_gain", 1e-9, None, False, False, {}),
]


def _base(name, valid_yaml):
    if name == "free":
        return parse_scenario(valid_yaml)
    return load_scenario(
        {"rendered": "paper-experiment-rendered", "scara": "paper-experiment"}[name]
    )


@pytest.mark.parametrize("base, field, low, high, open_low, open_high, extra", RANGE_ROWS)
def test_every_range_end_is_where_the_documentation_puts_it(
    base, field, low, high, open_low, open_high, extra, valid_yaml
):
    from drake_ibvs.scenarios import RANGES

    scenario = _base(base, valid_yaml)
    documented_low, documented_high, _ = RANGES[field]
    assert low == documented_low and high in (None, documented_high)

    def accepted(value):
        try:
            scenario.with_overrides({**extra, field: value}, max_steps=10**7)
        except ScenarioError as error:
            assert error.field == field, str(error)
            return False
        return True

    below, above = np.nextafter(low, -np.inf), np.nextafter(low, np.inf)
    assert accepted(low) is not open_low
    assert not accepted(below)
    assert accepted(above)
    if high is not None:
        assert accepted(high) is not open_high
        assert not accepted(np.nextafter(high, np.inf))
        assert accepted(np.nextafter(high, -np.inf))
    for bad in (np.nan, np.inf, -np.inf):
        assert not accepted(bad)
    # The error states the range, its brackets as open or closed as the check.
    with pytest.raises(ScenarioError) as info:
        scenario.with_overrides({**extra, field: below}, max_steps=10**7)
    if info.value.field == field:
        documented = (
            f"{'(' if open_low else '['}{documented_low:g}, {documented_high:g}"
            f"{')' if open_high else ']'}"
        )
        assert f"must be a finite number in {documented}" in str(info.value)


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"controller.gain": 200.0}, None),  # gain * period = 10: the bound, included
        ({"controller.gain": 200.00001}, "controller.gain"),
        ({"controller.period": 0.05, "duration": 0.05}, None),  # one period
        ({"duration": 0.04999}, "duration"),
        ({"controller.latency_periods": 1}, None),
        ({"controller.latency_periods": -1}, "controller.latency_periods"),
        ({"controller.jacobian": "mono_mean"}, None),
        ({"vision": "rendered"}, "camera.sensor"),  # rendered needs a sensor
        ({"camera.sensor.width": 2000, "camera.sensor.height": 2000}, None),
        (
            {
                "camera.sensor.width": 2000,
                "camera.sensor.height": 2000,
                "camera.sensor.pixel_size": 1e-6,
            },
            "camera.sensor",
        ),  # the goal does not fit
        (
            {
                "camera.sensor.width": 2000,
                "camera.sensor.height": 2000,
                "camera.sensor.principal_point": [4000.0, 4000.0],
            },
            "camera.sensor",
        ),  # fits nowhere near
        (
            {
                "camera.sensor.width": 2000,
                "camera.sensor.height": 2000,
                "camera.sensor.principal_point": [4001.0, 1000.0],
            },
            "camera.sensor.principal_point",
        ),
        (
            {
                "camera.sensor.width": 2000,
                "camera.sensor.height": 2000,
                "camera.sensor.principal_point": [1000.0, -2001.0],
            },
            "camera.sensor.principal_point",
        ),
        ({"camera.min_depth": 0.5}, None),  # the goal's points at exactly 0.5 m
        ({"camera.min_depth": 0.50001}, "desired"),
        ({"description": "x" * 10000}, None),
        ({"description": "x" * 10001}, "description"),
        ({"name": "a" * 100}, None),
        ({"name": "a" * 101}, "name"),
        ({"target.points": [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]]}, None),
        ({"target.points": [[0, 0, 0], [100.0, 0, 0], [0, 0.1, 0]]}, None),  # |p| = 100: the bound
        ({"target.points": [[0, 0, 0], [100.001, 0, 0], [0, 0.1, 0]]}, "target.points[1]"),
        ({"target.points": [[0, 0, 0]] * 2}, "target.points"),
        ({"target.points": [[0, 0, 0], [0.1, 0], [0, 0.1, 0]]}, "target.points[1]"),  # 2 numbers
        ({"target.points": [[10**400, 0, 0], [0.1, 0, 0], [0, 0.1, 0]]}, "target.points[0][0]"),
        ({"target.points": [[0, 0, 0], [0.1, 0, 0, 0], [0, 0.1, 0]]}, "target.points[1]"),
        ({"target.points": [[0.0, 0.01 * i, 0.0] for i in range(1001)]}, "target.points"),
    ],
)
def test_cross_field_and_boundary_rows(overrides, field, valid_yaml):
    scenario = parse_scenario(valid_yaml)
    if field is None:
        scenario.with_overrides(overrides)
        return
    with pytest.raises(ScenarioError) as info:
        scenario.with_overrides(overrides)
    assert info.value.field == field, str(info.value)


# ---- the calibration overrides reach the law ----------------------------------------------------


@pytest.mark.parametrize("jacobian", ["stereo", "mono_desired", "mono_current", "mono_mean"])
@pytest.mark.parametrize(
    "calibration",
    [
        {},
        {"calibration.focal_length": 0.018},
        {"calibration.baseline": 0.12},
        {"calibration.focal_length": 0.014, "calibration.baseline": 0.15},
    ],
)
def test_calibration_overrides_reach_the_controller_and_change_the_command(
    jacobian, calibration, valid_yaml
):
    """The assumed f and d (calibration.*, else the camera's) are the controller's parameters, and
    the loop's first command is the law computed with them from the true features."""
    from drake_ibvs import geometry
    from drake_ibvs.loop import build_loop

    scenario = parse_scenario(valid_yaml).with_overrides(
        {"controller.jacobian": jacobian, **calibration}
    )
    f = calibration.get("calibration.focal_length", 0.016)
    d = calibration.get("calibration.baseline", 0.130)
    assert (scenario.assumed_focal_length, scenario.assumed_baseline) == (f, d)
    loop = build_loop(scenario, loggers=False)
    stereo = jacobian == "stereo"
    assert loop.controller.parameters.focal_length == f
    assert loop.controller.parameters.baseline == (d if stereo else None)
    context = loop.diagram.CreateDefaultContext()
    loop.initialize(context)
    controller_context = loop.controller.GetMyContextFromRoot(context)
    assert loop.controller.calibration(controller_context) == (f, d if stereo else 0.0)
    s = loop.controller.GetInputPort("features").Eval(controller_context)
    s_d = loop.desired_features
    # The true features come from the true camera (f = 0.016, d = 0.130).
    p_CP = scenario.X_CO_desired.multiply(scenario.p_OP.T).T
    true_s_d = (
        geometry.stereo_project(p_CP, 0.016, 0.130)
        if stereo
        else geometry.mono_project(p_CP, 0.016)
    )
    np.testing.assert_allclose(s_d, true_s_d, rtol=0, atol=1e-17)
    if stereo:
        J = geometry.stereo_image_jacobian(s, f, d)
    else:
        J_d = geometry.mono_interaction_matrix(s_d, p_CP[:, 2], f)
        depths = (
            loop.controller.GetInputPort("point_depths").Eval(controller_context)
            if jacobian != "mono_desired"
            else None
        )
        J = {
            "mono_desired": lambda: J_d,
            "mono_current": lambda: geometry.mono_interaction_matrix(s, depths, f),
            "mono_mean": lambda: 0.5 * (J_d + geometry.mono_interaction_matrix(s, depths, f)),
        }[jacobian]()
    expected = -1.0 * np.linalg.pinv(J) @ (s - s_d)
    twist = loop.diagram.GetOutputPort("camera_twist").Eval(context)
    np.testing.assert_allclose(twist, expected, rtol=0, atol=1e-11 * np.linalg.norm(expected))
    if calibration and (stereo or "calibration.focal_length" in calibration):
        exact = build_loop(
            parse_scenario(valid_yaml).with_overrides({"controller.jacobian": jacobian}),
            loggers=False,
        )
        exact_context = exact.diagram.CreateDefaultContext()
        assert not np.allclose(
            exact.diagram.GetOutputPort("camera_twist").Eval(exact_context),
            twist,
            rtol=1e-6,
            atol=0,
        )


# ---- the documented defaults, the caps' boundaries, the error messages' forms ------------------


def test_the_schemas_defaults_are_the_readmes_example_values():
    """The README's scenario example writes out the defaults for every field it does not mean to
    change (its name, sensor size, calibration and initial error): a default changed in the code
    but not in the documentation fails here."""
    import dataclasses

    from drake_ibvs.paths import MODELS_DIR
    from drake_ibvs.scenarios import Scenario, SensorConfig

    readme = (MODELS_DIR.parent / "README.md").read_text()
    example = parse_scenario(readme.split("```yaml\n", 1)[1].split("```", 1)[0])
    default = Scenario()
    for section in ("controller", "scara", "extraction"):
        assert dataclasses.asdict(getattr(default, section)) == dataclasses.asdict(
            getattr(example, section)
        ), section
    for field in ("focal_length", "baseline", "min_depth"):
        assert getattr(default.camera, field) == getattr(example.camera, field), field
    assert SensorConfig().pixel_size == example.camera.sensor.pixel_size
    np.testing.assert_array_equal(default.p_OP, example.p_OP)
    assert default.target.disc_radius == example.target.disc_radius
    assert default.X_WO.IsExactlyIdentity() and example.X_WO.IsExactlyIdentity()
    np.testing.assert_array_equal(
        default.X_CO_desired.GetAsMatrix4(), example.X_CO_desired.GetAsMatrix4()
    )
    for field in ("robot", "vision", "duration", "convergence_tolerance", "divergence_ratio"):
        assert getattr(default, field) == getattr(example, field), field


@pytest.mark.parametrize("per_period, field", [(10, None), (11, "duration")])
def test_the_plant_step_cap_is_ten_times_the_step_cap(per_period, field):
    """scara_dynamic: at most LIMITS.plant_steps_per_step (10) plant steps per control step of the
    cap: 100 steps (max_steps=100) allow 1000 plant steps, not 1100."""
    from drake_ibvs.scenarios import LIMITS

    assert LIMITS.plant_steps_per_step == 10
    scenario = load_scenario("paper-experiment")
    # No latency: the experiment's 36 ms is not a whole number of these plant steps.
    overrides = {
        "duration": 5.0,
        "scara.plant_time_step": 0.05 / per_period,
        "controller.latency": 0.0,
    }
    if field is None:
        scenario.with_overrides(overrides, max_steps=100)
        return
    with pytest.raises(ScenarioError) as info:
        scenario.with_overrides(overrides, max_steps=100)
    assert info.value.field == field and "1100 plant steps" in str(info.value)
    assert "cap of 1000" in str(info.value)


def test_nesting_is_counted_from_the_root_up_to_16_levels(valid_yaml):
    """A document 16 nodes deep passes the loader's precheck (and fails later, on the unknown
    key), one 17 deep is refused as nested."""

    def error(levels):  # the mapping, then levels - 1 nested lists
        with pytest.raises(ScenarioError) as info:
            parse_scenario("x: " + "[" * (levels - 1) + "]" * (levels - 1) + "\n")
        return info.value

    assert error(16).field == "x"
    refused = error(17)
    assert refused.field == "scenario" and "nested more than 16 levels deep" in str(refused)


def test_error_messages_show_a_few_items_of_a_value():
    """_short: at most 8 items of a collection (then ...), lists nested 3 deep, at most `limit`
    characters; a non-plain key is quoted in the field path within 40 characters."""
    from drake_ibvs.scenarios.messages import _child, _short

    assert _short(list(range(100))) == "[0, 1, 2, 3, 4, 5, 6, 7, ...]"
    assert _short(list(range(8))) == "[0, 1, 2, 3, 4, 5, 6, 7]"
    assert _short(np.arange(100.0)) == "[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, ...]"
    assert _short([[[1]]]) == "[[[1]]]" and _short([[[[1]]]]) == "[[[[...]]]]"
    assert _short({"a": 1}) == "{...}" and _short({}) == "{}"
    assert len(_short("x" * 500)) == 80 and _short("x" * 500).endswith("...")
    assert _short(10**40) == str(10**40) + "..." and _short(10**29) == str(10**29)
    key = "a b " * 30
    field = _child("camera", key)
    assert field.startswith("camera.'a b") and len(field) == len("camera.") + 40
    assert _child("camera", "lens") == "camera.lens" and _child("", 3) == "3"
    assert _child("camera", None) == "camera.null"


def test_a_fifo_as_the_scenario_is_refused_at_once_and_a_folder_leaves_the_name_builtin(
    tmp_path, monkeypatch
):
    """A FIFO would block the read forever: refused as not a regular file. A folder named like a
    built-in scenario (a run's output folder, in the working directory) does not hide it."""
    import os

    from drake_ibvs.scenarios import ScenarioError, load_scenario

    fifo = tmp_path / "scenario.yaml"
    os.mkfifo(fifo)
    with pytest.raises(ScenarioError, match="not a regular file") as error:
        load_scenario(fifo)
    assert error.value.field == "scenario"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper-case1").mkdir()
    assert load_scenario("paper-case1").name == "paper-case1"
