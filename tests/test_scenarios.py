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
