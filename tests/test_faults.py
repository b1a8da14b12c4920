"""Fault injection: the command line on a full disk.

A stale output folder and two runs into one folder are tested in tests/test_cli.py
(``test_cli_replaces_the_previous_run_in_a_folder``, ``test_cli_refuses_an_output_folder_in_use``).
"""

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parent.parent


@contextlib.contextmanager
def small_tmpfs(directory: Path, size="200k"):
    """A tmpfs of ``size`` mounted on ``directory`` (root only), unmounted afterwards."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("a full disk needs a tmpfs mount, which needs root")
    directory.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(directory)],
        capture_output=True,
        text=True,
    )
    if mounted.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here: {mounted.stderr.strip()}")
    try:
        yield directory
    finally:
        subprocess.run(["umount", str(directory)], check=True)


def run_cli(*args, cwd):
    env = dict(
        os.environ, PYTHONPATH=str(REPOSITORY) + os.pathsep + os.environ.get("PYTHONPATH", "")
    )
    return subprocess.run(
        [sys.executable, "-m", "drake_ibvs", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=600,
    )


@pytest.mark.parametrize("size", ["200k", "100k", "20k"])
def test_a_full_disk_exits_1_in_one_line_and_leaves_no_cut_file(tmp_path, size):
    """The run's files do not fit: exit 1 with one line naming the file, no summary.json (the
    completion marker), no temporary file left, and every file under its real name complete."""
    with small_tmpfs(tmp_path / "disk", size) as disk:
        out = disk / "run"
        done = run_cli("simulate", "paper-case2", "--out", str(out), cwd=tmp_path)
        assert done.returncode == 1, done.stderr
        lines = done.stderr.splitlines()
        assert len(lines) == 1, done.stderr
        assert lines[0].startswith("drake-ibvs: error: No space left on device: "), lines[0]
        assert "None" not in lines[0] and "Traceback" not in done.stderr
        assert str(out) in lines[0]  # the file that did not fit
        names = sorted(p.name for p in out.iterdir())
        assert "summary.json" not in names
        assert not [n for n in names if "partial" in n], names
        # What is there under a real name is complete.
        if "scenario.yaml" in names:
            text = (out / "scenario.yaml").read_text()
            assert text.endswith("\n") and "duration:" in text
        if "trajectory.csv" in names:
            rows = (out / "trajectory.csv").read_text().splitlines()
            assert len(rows) > 1 and len({len(r.split(",")) for r in rows}) == 1
        if "run.png" in names:
            data = (out / "run.png").read_bytes()
            assert data.startswith(b"\x89PNG") and data.endswith(b"IEND\xaeB`\x82")
        for leftover in names:
            assert leftover in {".drake-ibvs.lock", "scenario.yaml", "trajectory.csv", "run.png"}


def test_the_same_run_completes_where_there_is_room(tmp_path):
    """The control: the same command into a roomy folder exits 0 and writes the summary."""
    with small_tmpfs(tmp_path / "disk", "8m") as disk:
        done = run_cli("simulate", "paper-case2", "--out", str(disk / "run"), cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        names = {p.name for p in (disk / "run").iterdir()}
        assert {"summary.json", "trajectory.csv", "scenario.yaml", "run.png"} <= names
        assert not [n for n in names if "partial" in n]
