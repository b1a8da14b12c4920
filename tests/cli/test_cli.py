"""The command line: files and fields written, exit codes, one-line errors naming the field."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from drake_ibvs.cli import main
from drake_ibvs.scenarios import load_scenario


@pytest.mark.slow
def test_cli_simulate_writes_summary_trajectory_and_plot(tmp_path, valid_yaml):
    scenario = tmp_path / "s.yaml"
    scenario.write_text(valid_yaml)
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
    # Cut short on its way (max_time is gone, issue 10 item 2): converging, with its rate.
    assert summary["status"] == "converging" and summary["converged"] is False
    assert summary["contraction_rate"] < 0 and summary["time_to_tolerance"] > 2.0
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
@pytest.mark.slow
def test_cli_bad_scenario_exits_2_with_one_line_naming_the_field(
    tmp_path, change, field, valid_yaml
):
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(valid_yaml.replace(*change))
    process = subprocess.run(
        [
            sys.executable,
            "-m",
            "drake_ibvs",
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


@pytest.mark.slow
def test_cli_compare_runs_every_jacobian(tmp_path):
    out = tmp_path / "cmp"
    assert main(["compare", "paper-case1", "--out", str(out)]) == 0
    for kind in ("stereo", "mono_desired", "mono_current", "mono_mean", "mono_estimated"):
        assert json.loads((out / kind / "summary.json").read_text())["status"] == "converged"
    assert (out / "paper-case1_errors.png").exists()
    assert (out / "paper-case1_image_trajectories.png").exists()
    assert_replaceable(out)


@pytest.mark.slow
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
    # Noise and the paper's timing: the experiment's 36 ms, and the claim under each condition.
    realism = data["noise_and_timing"]
    assert realism["latency"] == pytest.approx(0.036)
    noisy_stereo = realism["runs"]["paper-case2"][realism["conditions"][2]["label"]]["stereo"]
    assert noisy_stereo["measurement"]["noise_std"] == realism["noise_std"]
    assert "## Noise and the paper's timing" in report
    held = sum(realism["case2_reproduced"].values())
    assert f"({held} of {len(realism['conditions'])})" in report
    assert_replaceable(out)


@pytest.mark.slow
def test_cli_simulate_experiment_with_joint_columns_and_meshcat(tmp_path):
    out = tmp_path / "exp"
    html = tmp_path / "view.html"
    assert (
        main(["simulate", "paper-experiment", "--out", str(out), "--meshcat-html", str(html)]) == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "converged" and summary["joint_limit_hits"] == 0
    assert summary["robot"] == "scara_dynamic"
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[-8:] == [f"q_{i}" for i in range(4)] + [f"qdot_cmd_{i}" for i in range(4)]
    text = html.read_text()
    assert html.stat().st_size > 100_000 and "meshcat" in text.lower()
    # The SCARA's joints figure, beside the others.
    assert "joints.png" in summary["files"] and (out / "joints.png").exists()
    # Free-camera runs have a replay too (the camera frame, its path, the target); in the run's
    # folder, it is one of the run's files.
    free = tmp_path / "f" / "free.html"
    argv = ["simulate", "paper-case1", "--set", "duration=0.5", "--out", str(tmp_path / "f")]
    assert main([*argv, "--meshcat-html", str(free)]) == 0
    assert free.stat().st_size > 100_000 and "meshcat" in free.read_text().lower()
    assert "free.html" in json.loads((tmp_path / "f" / "summary.json").read_text())["files"]
    assert_replaceable(tmp_path / "f")
    assert_replaceable(out)


def test_cli_sweep_and_bad_arguments(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert (
        main(
            [
                "sweep",
                "paper-case1",
                "--grid",
                "2",
                "--jacobians",
                "stereo",
                "--sensor",
                "off",
                "--workers",
                "1",
                "--out",
                str(out),
                "--format",
                "svg",
            ]
        )
        == 0
    )
    assert (out / "sweep.csv").exists() and _is_a("svg", (out / "sweep.svg").read_bytes())
    rerun = load_scenario(str(out / "scenario.yaml"))  # the base scenario, resolved
    assert (
        rerun.name == "paper-case1" and rerun.controller == load_scenario("paper-case1").controller
    )
    assert main(["sweep", "paper-case1", "--grid", "0"]) == 2
    assert "--grid" in capsys.readouterr().err
    assert_replaceable(out)


@pytest.mark.slow
def test_cli_analyse_writes_the_documented_keys(tmp_path):
    out = tmp_path / "analysis"
    assert (
        main(
            [
                "analyse",
                "--out",
                str(out),
                "--grid",
                "3",
                "--samples",
                "4",
                "--samples-6d",
                "50",
                "--samples-6d-noisy",
                "30",
                "--quick",
                "--workers",
                "2",
                "--format",
                "pdf",
            ]
        )
        == 0
    )
    data = json.loads((out / "analysis.json").read_text())
    assert data["figures"] and all(name.endswith(".pdf") for name in data["figures"])
    for name in data["figures"]:
        assert _is_a("pdf", (out / name).read_bytes()), name
    for key in (
        "free_camera/stereo",
        "free_camera/mono_desired",
        "scara_kinematic/stereo",
        "scara_dynamic/stereo",
    ):
        loop = data["loops"][key]
        assert {"eigenvalues_at_goal", "spectral_radius_at_goal", "max_stable_gain_T"} <= set(loop)
        assert all(len(pair) == 2 for pair in loop["eigenvalues_at_goal"])
    assert data["loops"]["free_camera/stereo"]["max_stable_gain_T"]["1"] == pytest.approx(
        1.0, rel=0.01
    )
    for sweep in data["sweeps"].values():
        assert set(sweep["fraction_converged"]) == {"stereo", "mono_desired", "mono_mean"}
        assert set(sweep["stereo_vs_mono_desired"]) == {"unbounded", "sensor"}
    assert (out / "report.md").read_text().count("| ") > 20
    assert len(data["claims"]) == 5
    # The 6-D basin study: every Jacobian choice and image, 50 feasible starts each, intervals.
    study = data["basins_6d"]
    assert set(study["groups"]) == {"stereo", "mono_desired", "mono_current", "mono_mean"}
    for by_image in study["groups"].values():
        for group in by_image.values():
            assert group["fraction"]["feasible"] == 50
            lo, hi = group["fraction"]["interval_95"]
            assert lo <= group["fraction"]["converged"] <= hi
    assert "Basins of attraction in 6-D" in (out / "report.md").read_text()
    # The noisy 6-D study: stereo, mono_desired and mono_estimated, with and without noise, the
    # same 30 starts, each converged fraction inside its interval; the at-rest errors of the
    # noisy converged runs, beside the linearised prediction.
    noisy = data["basins_6d_noisy"]
    assert set(noisy["laws"]) == {"stereo", "mono_desired", "mono_estimated"}
    assert json.loads((out / "basins_6d_noisy.json").read_text()) == noisy
    for entry in noisy["laws"].values():
        for label in ("exact", "noisy"):
            fraction = entry[label]["fraction"]
            assert fraction["feasible"] == 30
            lo, hi = fraction["interval_95"]
            assert lo <= fraction["converged"] <= hi
        assert entry["exact"]["at_rest"] is None
    rest = noisy["laws"]["stereo"]["noisy"]["at_rest"]
    assert rest["predicted_rms"]["position_rms"] > 0.0
    assert 0.0 < rest["position_error_m"]["median"] <= rest["position_error_m"]["max"]
    assert "image noise" in (out / "report.md").read_text()
    assert (out / "basins_6d_examples").is_dir()
    assert_replaceable(out)


def test_cli_version_module_entry_point_and_help_with_defaults():
    version = subprocess.run(
        [sys.executable, "-m", "drake_ibvs", "--version"], capture_output=True, text=True
    )
    from drake_ibvs import __version__

    assert version.returncode == 0 and version.stdout.strip() == f"drake-ibvs {__version__}"
    helped = subprocess.run(
        [sys.executable, "-m", "drake_ibvs", "sweep", "--help"], capture_output=True, text=True
    )
    assert helped.returncode == 0
    text = " ".join(helped.stdout.split())
    assert "(default: 13)" in text and "(default: depth_roll)" in text
    assert "(default: None)" not in text
    top = subprocess.run(
        [sys.executable, "-m", "drake_ibvs", "--help"], capture_output=True, text=True
    )
    assert "``" not in top.stdout and "linearize" in top.stdout


@pytest.mark.slow
def test_cli_set_overrides_values_and_names_a_bad_key(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["simulate", "paper-case1", "--set", "duration=0.5", "--set", "controller.gain=2.0"]
    assert main([*argv, "--out", str(out), "-q"]) == 0
    assert capsys.readouterr().out == ""  # --quiet
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 10
    assert "gain: 2.0" in (out / "scenario.yaml").read_text()
    assert main(["simulate", "paper-case1", "--set", "controller.gian=2", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip().startswith("drake-ibvs: error: controller.gian: ")
    assert main(["simulate", "paper-case1", "--set", "nonsense", "--out", str(out)]) == 2
    assert "--set" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_rerun_of_a_run_folder_gives_the_same_numbers(tmp_path):
    first, again = tmp_path / "first", tmp_path / "again"
    assert main(["simulate", "paper-case2", "--set", "duration=2", "--out", str(first), "-q"]) == 0
    assert main(["simulate", str(first / "scenario.yaml"), "--out", str(again), "-q"]) == 0
    a, b = (json.loads((d / "summary.json").read_text()) for d in (first, again))
    for key in (
        "status",
        "steps",
        "initial_error_norm",
        "final_error_norm",
        "final_p_OC",
        "final_rpy_OC",
    ):
        assert a[key] == b[key], key


@pytest.mark.parametrize(
    "name, method, radius",
    [
        ("paper-case2", "Linearize", 0.95),
        ("paper-experiment", "step_map_simulated", None),  # the multi-rate dynamic SCARA
    ],
)
def test_cli_linearize_writes_eigenvalues_and_method(tmp_path, capsys, name, method, radius):
    out = tmp_path / "linear"
    assert main(["linearize", name, "--out", str(out)]) == 0
    data = json.loads((out / "linearization.json").read_text())
    assert data["method"] == method and data["at"] == "goal"
    eigenvalues = np.array(data["eigenvalues"])
    assert eigenvalues.shape[1] == 2
    assert data["spectral_radius"] == pytest.approx(np.abs(eigenvalues @ [1, 1j]).max())
    if radius is not None:
        assert data["spectral_radius"] == pytest.approx(radius, abs=1e-9)
    else:
        assert data["spectral_radius"] < 1.0
    assert f"spectral radius {data['spectral_radius']:.6g}" in capsys.readouterr().out


def test_cli_linearize_refuses_rendered_vision_in_one_line(tmp_path, capsys):
    code = main(["linearize", "paper-experiment-rendered", "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "rendered" in err


def test_cli_internal_error_is_one_line_and_exit_1(tmp_path, capsys, monkeypatch):
    import drake_ibvs.simulation

    def broken(scenario, loop=None, max_steps=None, progress=None):
        raise RuntimeError("something deep\nfailed")

    monkeypatch.setattr(drake_ibvs.simulation, "simulate", broken)
    assert main(["simulate", "paper-case1", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [
        "drake-ibvs: internal error: RuntimeError: something deep failed (--debug shows where)"
    ]
    with pytest.raises(RuntimeError):
        main(["simulate", "paper-case1", "--out", str(tmp_path), "--debug"])


@pytest.mark.slow
def test_cli_progress_goes_to_stderr_only(tmp_path):
    process = subprocess.run(
        [sys.executable, "-m", "drake_ibvs", "sweep", "paper-case1", "--grid", "2", "--jacobians",
         "stereo", "--sensor", "off", "--workers", "1", "--progress", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )  # fmt: skip
    assert process.returncode == 0
    assert "run/s" in process.stderr or "it/s" in process.stderr  # tqdm's bar
    assert "converged" in process.stdout and "\r" not in process.stdout


@pytest.mark.slow
def test_cli_refuses_an_output_folder_in_use(tmp_path, capsys):
    import fcntl

    from drake_ibvs.cli import LOCK_FILE

    out = tmp_path / "busy"
    out.mkdir()
    with open(out / LOCK_FILE, "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # another command holds it
        assert main(["simulate", "paper-case1", "--set", "duration=0.1", "--out", str(out)]) == 2
        assert "in use by another drake-ibvs command" in capsys.readouterr().err
    assert not (out / "summary.json").exists()
    assert main(["simulate", "paper-case1", "--set", "duration=0.1", "--out", str(out)]) == 0


@pytest.mark.slow
def test_cli_replaces_only_the_previous_run_it_wrote(tmp_path, capsys):
    out = tmp_path / "stale"
    out.mkdir()
    stale = {"files": ["old_figure.png", "trajectory.csv", "../outside.txt", "summary.json"]}
    (out / "summary.json").write_text(json.dumps(stale))
    (out / "old_figure.png").write_text("old")
    (tmp_path / "outside.txt").write_text("not ours")
    argv = ["simulate", "paper-case1", "--set", "duration=0.1", "--out", str(out), "-q"]
    # A summary.json drake-ibvs did not write (no manifest): refused in one line, nothing deleted.
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drake-ibvs: error: --out: ") and "did not write" in err
    assert (out / "old_figure.png").read_text() == "old" and (tmp_path / "outside.txt").exists()
    for path in out.iterdir():
        path.unlink()  # moved away by its owner
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 2 and sorted(summary["files"]) == sorted(
        p.name for p in out.iterdir() if not p.name.startswith(".")
    )
    manifest = json.loads((out / ".drake-ibvs.json").read_text())
    assert manifest["written_by"] == "drake-ibvs" and manifest["files"][-1] == "summary.json"
    assert sorted(manifest["files"]) == sorted(summary["files"])
    assert main([*argv[:3], "duration=0.05", *argv[4:]]) == 0  # its own files: replaced
    assert json.loads((out / "summary.json").read_text())["steps"] == 1
    assert (tmp_path / "outside.txt").read_text() == "not ours"


def assert_replaceable(out):
    """Every file a command wrote into ``out`` is listed in its manifests under a name drake-ibvs
    writes: the next command into the folder replaces them all, and nothing else is left."""
    assert main(["linearize", "paper-case2", "-q", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        ".drake-ibvs.json",  # the manifest; a finished command keeps no lock file
        "linearization.json",
    ]


RUN_FIGURES = (
    "run",
    "feature_errors",
    "error_norm",
    "twist",
    "pose",
    "jacobian_condition",
    "camera_path",
)


def _is_a(figure_format, data: bytes) -> bool:
    return {
        "png": data[:8] == b"\x89PNG\r\n\x1a\n",
        "svg": data.lstrip().startswith(b"<?xml") and b"<svg" in data[:1000],
        "pdf": data[:5] == b"%PDF-",
    }[figure_format]


@pytest.mark.slow
def test_cli_simulate_writes_every_run_figure_in_the_format_asked(tmp_path):
    out = tmp_path / "fmt"
    argv = ["simulate", "paper-case1", "--set", "duration=0.5", "--out", str(out), "-q"]
    assert main([*argv, "--format", "svg"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    expected = [f"{name}.svg" for name in RUN_FIGURES]
    assert [f for f in summary["files"] if f.endswith(".svg")] == expected
    for name in expected:
        assert _is_a("svg", (out / name).read_bytes()), name
    # The next run into the folder removes the previous run's figures (summary.json lists them).
    assert main([*argv, "--format", "pdf"]) == 0
    assert not list(out.glob("*.svg")) and not list(out.glob("*.png"))
    for name in RUN_FIGURES:
        assert _is_a("pdf", (out / f"{name}.pdf").read_bytes()), name


def test_cli_format_is_one_of_the_choices_on_every_figure_command(tmp_path, capsys):
    from drake_ibvs.cli import FIGURE_FORMATS, SLICE_NAMES
    from drake_ibvs.reporting.figure_style import FORMATS
    from drake_ibvs.stability.sweep_spec import ALL_SLICES

    # The parser's copies (--help imports neither plotting nor sweep_spec) are the originals.
    assert FIGURE_FORMATS == FORMATS
    assert SLICE_NAMES == tuple(ALL_SLICES)
    for command in (["simulate", "paper-case1"], ["compare", "paper-case1"], ["reproduce"],
                    ["analyse"], ["sweep", "paper-case1"]):  # fmt: skip
        with pytest.raises(SystemExit) as info:
            main([*command, "--format", "bmp", "--out", str(tmp_path / "x")])
        assert info.value.code == 2
        assert "--format" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_cli_compare_overlays_the_error_norms_in_the_format_asked(tmp_path):
    out = tmp_path / "cmp"
    argv = ["compare", "paper-case1", "--set", "duration=0.5", "--out", str(out), "-q"]
    assert main([*argv, "--format", "pdf"]) == 0
    for kind in ("errors", "image_trajectories", "error_norms"):
        assert _is_a("pdf", (out / f"paper-case1_{kind}.pdf").read_bytes()), kind


def test_cli_refuses_bad_counts_before_any_work(tmp_path, capsys):
    for argv in (
        ["sweep", "paper-case1", "--workers", "0"],
        ["sweep", "paper-case1", "--workers", "100000"],
        ["sweep", "paper-case1", "--grid", "1"],
        ["sweep", "paper-case1", "--batch", "0"],
        ["sweep", "paper-case1", "--scheduler", "localhost"],  # not an address: tcp://HOST:PORT
        ["sweep", "paper-case1", "--scheduler", "foo://localhost:8786"],
        ["sweep", "paper-case1", "--scheduler", "tcp://localhost:99999"],
        ["sweep", "paper-case1", "--scheduler", "tcp://:::"],
        ["sweep", "paper-case1", "--seed", "-1"],
        ["sweep", "paper-case1", "--focal-factor", "inf"],
        ["sweep", "paper-case1", "--focal-factor", "nan"],
        ["sweep", "paper-case1", "--focal-factor", "0"],
        ["sweep", "paper-case1", "--focal-factor", "900"],  # f x 900 is no camera
        ["sweep", "paper-case1", "--baseline-factor", "1e-9"],
        ["sweep", "paper-case1", "--samples", "0"],
        ["sweep", "paper-case1", "--max-steps", "0"],
        ["sweep", "paper-case1", "--scheduler", "tcp://127.0.0.1:1", "--max-steps", "2000000"],
        ["simulate", "paper-case1", "--max-steps", "-5"],
        ["analyse", "--grid", "0"],
        ["analyse", "--samples", "-1"],
        ["analyse", "--workers", "65"],
        ["analyse", "--samples-6d", "0"],
        ["analyse", "--samples-6d-noisy", "-3"],
    ):
        out = tmp_path / argv[0] / argv[-2].strip("-")
        assert main([*argv, "--out", str(out)]) == 2, argv
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and argv[-2] in lines[0], (argv, lines)
        assert not out.exists()  # refused before the folder was made


@pytest.mark.slow
def test_cli_caps_the_steps_and_max_steps_moves_the_cap(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "paper-case1", "--set", "duration=1.0e+9", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("drake-ibvs: error: duration: ") and "--max-steps" in err
    # The same plumbing lowers it: the 400 steps of paper-case1 are over a cap of 10.
    assert main(["simulate", "paper-case1", "--max-steps", "10", "--out", str(out)]) == 2
    assert "duration" in capsys.readouterr().err
    assert main(["simulate", "paper-case1", "--max-steps", "400", "--out", str(out), "-q"]) == 0


@pytest.mark.slow
def test_cli_sweep_max_steps_lifts_the_cap_in_its_workers_too(tmp_path, capsys):
    """--max-steps reaches the sweep's validation, in this process and in its pool's workers."""
    argv = ["sweep", "paper-case1", "--grid", "2", "--jacobians", "stereo", "--sensor", "off"]
    argv += ["--set", "duration=60000", "-q"]  # 1.2e6 steps: above the default cap
    assert main([*argv, "--workers", "1", "--out", str(tmp_path / "a")]) == 2
    assert "--max-steps" in capsys.readouterr().err
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}"
        assert main([*argv, "--max-steps", "1300000", "--workers", workers, "--out", str(out)]) == 0
        assert json.loads((out / "sweep.json").read_text())["complete"] is True


def test_cli_help_states_each_range_from_the_shared_table():
    from drake_ibvs import arguments
    from drake_ibvs.cli import make_parser

    text = " ".join(
        make_parser()._subparsers._group_actions[0].choices["sweep"].format_help().split()
    )
    for name in ("grid", "samples", "seed", "batch", "focal_factor", "baseline_factor", "workers"):
        assert arguments.range_text(name) in text, name
