"""What a user of the command line sees (issue 21): a start-up that imports no simulation stack
for --help and --version, -q and --progress before or after the command, Drake's own log behind
-q, progress on a single run, and --json results a script can read from stdout."""

import json
import subprocess
import sys

import numpy as np
import pytest

from drake_ibvs.cli import main
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate

HEAVY = ("pydrake", "scipy", "numpy", "matplotlib")


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_help_and_version_import_no_simulation_stack():
    code = (
        "import sys\n"
        "from drake_ibvs.cli import main\n"
        "for argv in (['--version'], ['--help'], ['simulate', '--help']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        f"print([m for m in {HEAVY!r} if m in sys.modules])\n"
    )
    process = _python(code)
    assert process.returncode == 0, process.stderr
    assert process.stdout.strip().splitlines()[-1] == "[]"


def test_quiet_and_progress_before_or_after_the_command(capsys):
    for argv in (["-q", "scenarios"], ["scenarios", "-q"], ["--no-progress", "-q", "scenarios"]):
        assert main(argv) == 0
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err == ""
    assert main(["scenarios"]) == 0
    assert "paper-case2" in capsys.readouterr().out


@pytest.mark.slow
def test_json_puts_one_object_on_stdout_and_the_lines_on_stderr(tmp_path, capsys):
    assert main(["scenarios", "--json"]) == 0
    captured = capsys.readouterr()
    listed = json.loads(captured.out)
    assert {"name": "paper-case2", "description": load_scenario("paper-case2").description} in (
        listed
    )
    assert "paper-case2" in captured.err
    out = tmp_path / "lin"
    assert main(["linearize", "paper-case2", "--json", "--out", str(out)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data == json.loads((out / "linearization.json").read_text())
    out = tmp_path / "sim"
    argv = ["-q", "simulate", "paper-case2", "--set", "duration=0.5", "--json", "--out", str(out)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out) == json.loads((out / "summary.json").read_text())
    assert captured.err == ""  # -q silences the human lines, not the asked-for result
    out = tmp_path / "sweep"
    argv = ["sweep", "paper-case2", "--grid", "2", "--jacobians", "stereo", "--sensor", "off",
            "--workers", "1", "--json", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out) == json.loads((out / "sweep.json").read_text())


@pytest.mark.slow
def test_quiet_silences_drakes_own_log(tmp_path):
    out, html = tmp_path / "run", tmp_path / "replay.html"
    process = subprocess.run(
        [sys.executable, "-m", "drake_ibvs", "-q", "simulate", "paper-case2", "--set",
         "duration=0.2", "--out", str(out), "--meshcat-html", str(html)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert process.returncode == 0, process.stderr
    assert html.exists() and process.stdout == "" and process.stderr == ""


@pytest.mark.slow
def test_a_single_run_shows_progress_on_request(tmp_path):
    process = subprocess.run(
        [sys.executable, "-m", "drake_ibvs", "simulate", "paper-case2", "--set", "duration=1",
         "--progress", "--out", str(tmp_path / "run")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert process.returncode == 0, process.stderr
    assert "step" in process.stderr and "/20 [" in process.stderr  # tqdm's bar over 20 steps


def test_progress_does_not_change_the_run():
    scenario = load_scenario("paper-case2").with_overrides({"duration": 2.0})
    told = []
    plain = simulate(scenario)
    watched = simulate(scenario, progress=lambda t, horizon: told.append((t, horizon)))
    np.testing.assert_array_equal(plain.x_WC, watched.x_WC)
    assert plain.status is watched.status
    assert told[-1] == (2.0, 2.0) and all(
        a[0] <= b[0] for a, b in zip(told, told[1:], strict=False)
    )


def _complete(script: str, words: list) -> list:
    """COMPREPLY of the generated bash function for the command line ``words`` (the last one the
    word being completed)."""
    line = " ".join(f"'{w}'" for w in words)
    code = (
        f"{script}\nCOMP_WORDS=({line}); COMP_CWORD={len(words) - 1}; _drake_ibvs; "
        'printf "%s\\n" "${COMPREPLY[@]}"'
    )
    process = subprocess.run(["bash", "-c", code], capture_output=True, text=True)
    assert process.returncode == 0, process.stderr
    return process.stdout.split()


def test_bash_completion_knows_the_commands_options_and_values(capsys, tmp_path, monkeypatch):
    assert main(["completion", "bash"]) == 0
    script = capsys.readouterr().out
    assert _complete(script, ["drake-ibvs", "cert"]) == ["certify"]
    assert _complete(script, ["drake-ibvs", "completion", ""]) == ["bash", "zsh"]  # its choices
    assert "--time-budget" in _complete(script, ["drake-ibvs", "certify", "x", "--time"])
    kinds = _complete(script, ["drake-ibvs", "simulate", "x", "--jacobian", "mono_"])
    assert kinds == ["mono_current", "mono_desired", "mono_estimated", "mono_mean"]
    monkeypatch.chdir(tmp_path)  # file names complete too; none start with "paper-c" here
    assert _complete(script, ["drake-ibvs", "simulate", "paper-c"]) == [
        "paper-case1", "paper-case2",
    ]  # fmt: skip
    assert main(["completion", "zsh"]) == 0
    assert "bashcompinit" in capsys.readouterr().out


@pytest.mark.slow
def test_compare_shows_one_bar_over_every_run(tmp_path):
    process = subprocess.run(
        [sys.executable, "-m", "drake_ibvs", "compare", "paper-case2", "--set", "duration=1",
         "--progress", "--out", str(tmp_path / "cmp")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert process.returncode == 0, process.stderr
    assert "compare paper-case2" in process.stderr and "/100 [" in process.stderr  # 5 x 20 steps
