"""SIGINT (Ctrl-C, to the process group) and SIGTERM (to the command alone) stop ``sweep`` and
``analyse`` within seconds: no worker process or resource tracker survives (checked by pid), what
finished is saved marked ``"complete": false``, one line on stderr, exit status 130 / 143.

Each command runs in its own process group (a session) with SIGINT reset to its default: a child
of a non-interactive shell's background job would inherit it ignored (DRAKE_NOTES).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

psutil = pytest.importorskip("psutil")

ROOT = Path(__file__).resolve().parents[2]


def start(args, tmp_path):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return subprocess.Popen(
        [sys.executable, "-m", "drake_ibvs", *args],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def wait_for_workers(process, count, timeout=120.0):
    """The command's descendants once ``count`` of them exist (the pool's workers and the
    resource tracker), after they have had time to finish a chunk or two."""
    parent = psutil.Process(process.pid)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        children = parent.children(recursive=True)
        if len(children) >= count:
            return children
        time.sleep(0.2)
    raise AssertionError("the workers did not start")


def assert_gone(children, timeout=10.0):
    deadline = time.monotonic() + timeout
    alive = children
    while time.monotonic() < deadline:
        alive = [c for c in alive if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
        if not alive:
            return
        time.sleep(0.2)
    raise AssertionError(f"left running: {[(c.pid, c.cmdline()) for c in alive]}")


@pytest.mark.slow
@pytest.mark.parametrize(
    "signum, to_group, code",
    [(signal.SIGINT, True, 130), (signal.SIGTERM, False, 143)],
    ids=["sigint-to-group", "sigterm-to-command"],
)
def test_an_interrupted_sweep_stops_its_workers_and_saves_what_finished(
    tmp_path, signum, to_group, code
):
    out = tmp_path / "sweep"
    args = ["sweep", "paper-case2", "--slice", "random", "--samples", "4000", "--workers", "2"]
    process = start([*args, "--batch", "40", "--sensor", "off", "--out", str(out)], tmp_path)
    try:
        children = wait_for_workers(process, 3)  # two workers and the resource tracker
        time.sleep(8.0)  # a few chunks finish
        sent = time.monotonic()
        if to_group:
            os.killpg(process.pid, signum)
        else:
            process.send_signal(signum)
        _, stderr = process.communicate(timeout=30)
        assert time.monotonic() - sent < 10.0
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == code, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("drake-ibvs: interrupted"), stderr
    assert_gone(children)
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["complete"] is False
    assert 0 < meta["num_runs"] < 3 * 4000
    assert meta["counts"]["stereo"]["unbounded"]["not_run"] > 0


@pytest.mark.slow
@pytest.mark.parametrize(
    "signum, to_group, code",
    [(signal.SIGINT, True, 130), (signal.SIGTERM, False, 143)],
    ids=["sigint-to-group", "sigterm-to-command"],
)
def test_an_interrupted_analysis_stops_its_workers(tmp_path, signum, to_group, code):
    out = tmp_path / "analysis"
    args = ["analyse", "--grid", "9", "--samples", "400", "--quick", "--workers", "2"]
    process = start([*args, "--out", str(out)], tmp_path)
    try:
        children = wait_for_workers(process, 3, timeout=300.0)
        time.sleep(2.0)
        sent = time.monotonic()
        if to_group:
            os.killpg(process.pid, signum)
        else:
            process.send_signal(signum)
        _, stderr = process.communicate(timeout=30)
        assert time.monotonic() - sent < 10.0
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == code, stderr
    lines = [line for line in stderr.splitlines() if line.startswith("drake-ibvs:")]
    assert len(lines) == 1 and lines[0].startswith("drake-ibvs: interrupted"), stderr
    assert_gone(children)
    assert json.loads((out / "analysis.json").read_text())["complete"] is False
