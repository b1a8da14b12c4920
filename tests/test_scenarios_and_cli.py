"""Scenario loading and validation, and the command line: files, fields, exit codes."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from drake_ibvs.cli import main
from drake_ibvs.scenarios import ScenarioError, builtin_scenarios, load_scenario, parse_scenario

VALID = """
camera: {focal_length: 0.016, baseline: 0.130}
target: {points: [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]}
desired: {translation: [0.1, 0.1, 0.5], rotation: !Rpy { deg: [0, 0, 0] }}
initial_error: {translation: [-0.15, -0.15, -0.45], rotation: !Rpy { deg: [20, 20, 20] }}
controller: {jacobian: stereo, gain: 1.0, period: 0.05, latency_periods: 0}
robot: free_camera
duration: 2.0
"""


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


def test_initial_pose_convention():
    """X_OC_initial = X_OC_desired * X_err: the error is a motion of the camera in its goal frame."""
    s = parse_scenario(VALID)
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
    ],
)
def test_validation_names_the_field(change, field):
    text = VALID.replace(*change)
    assert text != VALID
    if field is None:
        parse_scenario(text)
        return
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text)
    assert info.value.field == field
    assert str(info.value).startswith(field + ":")


def test_collinear_points_are_refused():
    text = VALID.replace(
        "points: [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]",
        "points: [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]]",
    )
    with pytest.raises(ScenarioError, match="target.points"):
        parse_scenario(text)


def test_cli_simulate_writes_summary_trajectory_and_plot(tmp_path):
    scenario = tmp_path / "s.yaml"
    scenario.write_text(VALID)
    out = tmp_path / "run"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "scenario",
        "jacobian",
        "status",
        "steps",
        "initial_error_norm",
        "final_error_norm",
        "converged",
    ):
        assert key in summary
    assert summary["jacobian"] == "stereo" and summary["steps"] == 40
    assert summary["status"] == "max_time" and summary["converged"] is False
    assert summary["final_error_norm"] < 0.2 * summary["initial_error_norm"]
    with open(out / "trajectory.csv") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    assert header[:14] == [
        "t",
        "p_OC_x",
        "p_OC_y",
        "p_OC_z",
        "rpy_OC_roll",
        "rpy_OC_pitch",
        "rpy_OC_yaw",
        "v_x",
        "v_y",
        "v_z",
        "w_x",
        "w_y",
        "w_z",
        "error_norm",
    ]
    assert header[14:18] == ["Lx_1", "Rx_1", "Ly_1", "Ry_1"] and len(header) == 14 + 16
    table = np.array(rows[1:], dtype=float)
    assert table.shape[0] == 41
    np.testing.assert_allclose(table[:, 0], 0.05 * np.arange(41), atol=1e-12)
    np.testing.assert_allclose(table[0, 13], summary["initial_error_norm"])
    np.testing.assert_allclose(table[-1, 13], summary["final_error_norm"])
    np.testing.assert_allclose(
        np.linalg.norm(table[:, 14:] - summary["desired_features"], axis=1), table[:, 13]
    )
    assert (out / "run.png").stat().st_size > 10_000


def test_cli_jacobian_override_and_monocular_columns(tmp_path):
    out = tmp_path / "mono"
    assert main(["simulate", "paper-case1", "--jacobian", "mono_desired", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["jacobian"] == "mono_desired" and summary["status"] == "converged"
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[14:] == [f"{c}_{i}" for i in range(1, 5) for c in ("x", "y")]


@pytest.mark.parametrize(
    "change, field",
    [
        (("focal_length: 0.016", "focal_length: -0.016"), "camera.focal_length"),
        (("baseline: 0.130", "baseline: 0"), "camera.baseline"),
        (("[0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]}", "]}"), "target.points"),
        (("translation: [0.1, 0.1, 0.5]", "translation: [0.1, 0.1, -0.5]"), "desired"),
    ],
)
def test_cli_bad_scenario_exits_2_with_one_line_naming_the_field(tmp_path, change, field):
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(VALID.replace(*change))
    process = subprocess.run(
        [
            sys.executable,
            "-m",
            "drake_ibvs.cli",
            "simulate",
            str(scenario),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert process.returncode == 2
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in process.stderr
    assert not (tmp_path / "o").exists()


def test_cli_unknown_scenario_and_bad_option_exit_2(capsys):
    assert main(["simulate", "no-such-scenario"]) == 2
    assert "scenario" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["simulate", "paper-case1", "--jacobian", "quadnocular"])
    assert info.value.code == 2


def test_cli_compare_runs_every_jacobian(tmp_path):
    out = tmp_path / "cmp"
    assert main(["compare", "paper-case1", "--out", str(out)]) == 0
    for kind in ("stereo", "mono_desired", "mono_current", "mono_mean"):
        assert json.loads((out / kind / "summary.json").read_text())["status"] == "converged"
    assert (out / "paper-case1_errors.png").exists()
    assert (out / "paper-case1_image_trajectories.png").exists()


def test_cli_reproduce_writes_report_with_the_numbers(tmp_path):
    out = tmp_path / "repro"
    assert main(["reproduce", "--out", str(out)]) == 0
    data = json.loads((out / "reproduce.json").read_text())
    report = (out / "report.md").read_text()
    case2 = data["cases"]["paper-case2"]
    # The report states the outcome it measured, whatever it is.
    assert data["verdict"]["reproduced"] == (
        case2["stereo"]["status"] == "converged" and case2["mono_desired"]["status"] != "converged"
    )
    assert ("**Reproduced.**" in report) == data["verdict"]["reproduced"]
    assert f"{case2['mono_desired']['final_error_norm'] * 1e3:.3g}" in report
    eig = np.array(data["linearization_at_goal"]["stereo"]["eigenvalues"])
    np.testing.assert_allclose(np.sort(eig[:, 0])[1:], 0.95, atol=1e-9)
    assert (out / "paper-case2_errors.png").exists()


def test_the_readme_scenario_example_is_valid():
    from drake_ibvs.paths import MODELS_DIR

    readme = (MODELS_DIR.parent / "README.md").read_text()
    example = readme.split("```yaml\n", 1)[1].split("```", 1)[0]
    scenario = parse_scenario(example)
    assert scenario.name == "my-case" and scenario.calibration.focal_length == 0.0184
    assert scenario.camera.sensor.width == 1920 and scenario.vision == "geometric"
