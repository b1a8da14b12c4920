"""The ``analysis/`` scripts: each prints its usage with ``--help`` and runs in its quick mode,
writing where ``--out`` says."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPTS = (
    "reproduce_paper.py",
    "stability_analysis.py",
    "basins.py",
    "basins_6d.py",
    "benchmark.py",
    "certify.py",
)


def _run(script, *args, cwd):
    # The scripts import the package of this checkout, as the tests do.
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    return subprocess.run(
        [sys.executable, str(REPO / "analysis" / script), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.slow
@pytest.mark.parametrize("script", SCRIPTS)
def test_script_help_prints_its_usage(script, tmp_path):
    process = _run(script, "--help", cwd=tmp_path)
    assert process.returncode == 0, process.stderr
    assert process.stdout.startswith("usage:") and "--out" in process.stdout
    assert "--quick" in process.stdout
    assert not list(tmp_path.iterdir())  # --help writes nothing


@pytest.mark.slow
def test_reproduce_paper_quick_writes_the_report(tmp_path):
    out = tmp_path / "reproduce"
    process = _run("reproduce_paper.py", "--quick", "--out", str(out), cwd=tmp_path)
    assert process.returncode == 0, process.stderr
    data = json.loads((out / "reproduce.json").read_text())
    assert data["model"]["duration_override"] == 1.0
    # 1 s runs do not converge: the report says what it measured.
    # (max_time is gone, issue 10 item 2: on its way at a steady rate is converging.)
    assert data["cases"]["paper-case2"]["stereo"]["status"] == "converging"
    assert data["verdict"]["reproduced"] is False
    report = (out / "report.md").read_text()
    assert "**Smoke run:**" in report and "end of the 1 s run" in report
    assert (out / "paper-case2_errors.png").exists()


@pytest.mark.slow
def test_stability_analysis_quick_writes_the_report(tmp_path):
    out = tmp_path / "analysis"
    process = _run("stability_analysis.py", "--quick", "--out", str(out), cwd=tmp_path)
    assert process.returncode == 0, process.stderr
    data = json.loads((out / "analysis.json").read_text())
    assert data["grid"] == 2 and data["samples"] == 6 and data["quick"] is True
    assert len(data["claims"]) == 5
    for claim in data["claims"]:
        assert f"[{claim['verdict']}] {claim['claim']}" in process.stdout
    assert (out / "report.md").exists() and (out / "poles_and_gains.png").exists()


@pytest.mark.slow
def test_basins_quick_writes_one_sweep(tmp_path):
    out = tmp_path / "sweep"
    process = _run("basins.py", "--quick", "--out", str(out), cwd=tmp_path)
    assert process.returncode == 0, process.stderr
    sweep = json.loads((out / "sweep.json").read_text())
    assert sweep["num_runs"] == 3 * 3 * 2
    assert set(sweep["fraction_converged"]) == {"stereo", "mono_desired"}
    assert (out / "sweep.csv").exists() and (out / "sweep.png").exists()


def test_benchmark_quick_writes_its_table(tmp_path):
    out = tmp_path / "bench"
    process = _run(
        "benchmark.py",
        "--steps",
        "20",
        "--repeats",
        "1",
        "--calls",
        "50",
        "--out",
        str(out),
        cwd=tmp_path,
    )
    assert process.returncode == 0, process.stderr
    table = json.loads((out / "benchmark.json").read_text())
    assert table["steps"] == 20
    assert "free/stereo" in table["loops"] and "dynamic/stereo" in table["loops"]
    for figures in table["loops"].values():
        assert figures["seconds_per_step_median"] > 0 and figures["controller_update_s"] > 0
