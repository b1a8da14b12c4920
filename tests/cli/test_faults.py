"""Fault injection: every command under every signal (at start-up and at random moments), and
on a full disk.

Each case asserts its outcome: an interrupted command exits 128 + the signal's number (130, 143,
129) with one line on stderr, ``drake-ibvs: interrupted (SIG...)``, no traceback, no temporary
file left, every descendant gone (checked by pid), and its folder either untouched since its
claim, holding a complete result, or (sweep, analyse) what finished marked ``complete: false``.
A command the signal reached after it had finished exits 0 with its result complete. The moments
are drawn from a seeded generator (the seed is in each case's id), scaled to this machine's
measured start-up; the tests poll for states (the handlers installed, a line printed) and never
sleep a fixed time to wait for one. The planted links, FIFOs, stray files, read-only and full file
systems and nested folders are in tests/files/test_output_folders.py; the pool's workers under SIGHUP,
SIGKILL and Dask in tests/stability/test_interrupts.py.
"""

import json
import os
import random
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from faultlib import (
    Command,
    assert_gone,
    descendants,
    fault_case,
    handlers_installed,
    leftovers,
    slowness,
    tally_text,
    tmpfs,
    visible,
    wait_for,
)

REPOSITORY = Path(__file__).resolve().parents[2]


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


@pytest.mark.slow
@pytest.mark.parametrize("size", ["200k", "100k", "20k"])
def test_a_full_disk_exits_1_in_one_line_and_leaves_no_cut_file(tmp_path, size):
    """The run's files do not fit: exit 1 with one line naming the file, no summary.json (the
    completion marker), no temporary file left, and every file under its real name complete."""
    with tmpfs(tmp_path / "disk", size) as disk:
        out = disk / "run"
        done = run_cli("simulate", "paper-case2", "--out", str(out), cwd=tmp_path)
        assert done.returncode == 1, done.stderr
        lines = done.stderr.splitlines()
        assert len(lines) == 1, done.stderr
        assert lines[0].startswith("drake-ibvs: error: No space left on device: "), lines[0]
        assert "None" not in lines[0] and "Traceback" not in done.stderr
        assert str(out) in lines[0]  # the file that did not fit
        # The folder this command made is gone with its failure (or holds only its lock).
        names = sorted(p.name for p in out.iterdir()) if out.exists() else []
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


@pytest.mark.slow
def test_the_same_run_completes_where_there_is_room(tmp_path):
    """The control: the same command into a roomy folder exits 0 and writes the summary."""
    with tmpfs(tmp_path / "disk", "8m") as disk:
        done = run_cli("simulate", "paper-case2", "--out", str(disk / "run"), cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        names = {p.name for p in (disk / "run").iterdir()}
        assert {"summary.json", "trajectory.csv", "scenario.yaml", "run.png"} <= names
        assert not [n for n in names if "partial" in n]


# ---- signals to every command ------------------------------------------------------------------

psutil = pytest.importorskip("psutil")

# Each command, small enough to finish in seconds if a signal comes late, long enough that most
# moments fall inside its work; (arguments, the file that marks its result complete).
COMMANDS = {
    "simulate": (["simulate", "paper-case1", "--set", "duration=4"], "summary.json"),
    "compare": (["compare", "paper-case1", "--set", "duration=2"], ".drake-ibvs.json"),
    "linearize": (["linearize", "paper-experiment"], "linearization.json"),
    "reproduce": (["reproduce"], "reproduce.json"),
    "sweep": (
        [
            "sweep",
            "paper-case1",
            "--grid",
            "6",
            "--jacobians",
            "stereo",
            "--sensor",
            "off",
            "--workers",
            "2",
            "--batch",
            "4",
        ],
        "sweep.json",
    ),  # fmt: skip
    "analyse": (
        [
            "analyse",
            "--quick",
            "--grid",
            "3",
            "--samples",
            "4",
            "--samples-6d",
            "20",
            "--samples-6d-noisy",
            "10",
            "--workers",
            "2",
        ],
        "analysis.json",
    ),  # fmt: skip
    "certify": (
        ["certify", "paper-case2", "--max-boxes", "300", "--check-samples", "20", "--grid", "3"],
        "certificate.json",
    ),
    "scenarios": (["scenarios"], None),
}
SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM, "SIGHUP": signal.SIGHUP}
CODES = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGHUP: 129}
SAVES_WHAT_FINISHED = ("sweep", "analyse")
NOT_OURS = re.compile(r"Warning|warnings\.warn|leaked|Error|Exception|\*\* On entry")


@pytest.fixture(scope="module", autouse=True)
def report_tally():
    yield
    print(tally_text("signals"))


def send(process, signum):
    """Ctrl-C reaches the whole process group (a terminal's); SIGTERM and SIGHUP the command."""
    if signum == signal.SIGINT:
        os.killpg(process.pid, signum)
    else:
        process.send_signal(signum)


def interrupt(tmp_path, command, signum, delay):
    """Starts ``command``, sends ``signum`` ``delay`` s (scaled) after its handlers are in
    place, and checks the outcome; returns (exit status, the command)."""
    args, marker = COMMANDS[command]
    out = tmp_path / "out"
    process = Command([*args, *(["--out", out] if marker else [])], cwd=tmp_path)
    try:
        wait_for(lambda: handlers_installed(process.pid), 30, "the handlers", process)
        time.sleep(delay * slowness())  # the moment of the signal (not a wait for a state)
        children = descendants(process.pid)
        send(process, signum)
        code = process.finish(120)
    finally:
        if process.poll() is None:
            process.kill_group()
    children += [c for c in descendants(process.pid) if c not in children]
    assert "Traceback" not in process.err, process.err
    assert_gone(children)
    assert not leftovers(tmp_path), leftovers(tmp_path)
    lines = process.tool_lines()
    # No warning or error from a library or a child process besides the one line (the resource
    # tracker's leaked-semaphore warning once followed it; LAPACK prints "** On entry ...").
    others = [line for line in process.err.splitlines() if NOT_OURS.search(line)]
    assert others == [], process.err
    if code == 0:  # the signal came after the command had finished
        assert lines == [], process.err
        if marker:
            assert (out / marker).exists()
        return code, process
    assert code == CODES[signum], (code, process.err)
    name = signal.Signals(signum).name
    assert len(lines) == 1 and lines[0].startswith(f"drake-ibvs: interrupted ({name})"), lines
    if not marker or not out.exists():
        return code, process
    if "(complete: false)" in lines[0]:
        assert command in SAVES_WHAT_FINISHED, lines
        assert json.loads((out / marker).read_text())["complete"] is False
    elif "after saving" not in lines[0]:
        assert visible(out) == set(), sorted(visible(out))  # nothing under a real name
    return code, process


STARTUP = [(c, s) for c in COMMANDS for s in SIGNALS]


@pytest.mark.parametrize("command, name", STARTUP, ids=[f"{c}-{s}" for c, s in STARTUP])
def test_a_signal_during_start_up_ends_the_command_in_one_line(tmp_path, command, name):
    """The signal as soon as the entry point has installed its handlers: while Drake, numpy and
    scipy are still importing (seconds on a loaded machine)."""
    with fault_case(f"start-up: {command}"):
        code, process = interrupt(tmp_path, command, SIGNALS[name], 0.0)
        assert code == CODES[SIGNALS[name]] or command == "scenarios", process.err


# Every command under every signal, each at its own seeded moment.
MOMENTS = [(c, s, 3 * i + j) for i, c in enumerate(COMMANDS) for j, s in enumerate(SIGNALS)]


@pytest.mark.slow
@pytest.mark.parametrize(
    "command, name, seed", MOMENTS, ids=[f"{c}-{s}-seed{n}" for c, s, n in MOMENTS]
)
def test_a_signal_at_a_random_moment_ends_the_command_cleanly(tmp_path, command, name, seed):
    """The signal at a moment drawn from [0, 3] s after start-up (seeded): loading, claiming the
    folder, simulating, writing, committing. Whatever it hits, the outcome is clean."""
    with fault_case(f"random moment: {command}"):
        interrupt(tmp_path, command, SIGNALS[name], random.Random(seed).uniform(0.0, 3.0))


# ---- a scheduler that is not one -----------------------------------------------------------------


@pytest.mark.slow
def test_an_unusable_scheduler_exits_2_at_once_and_prints_nothing_later(tmp_path):
    """Refused in one line, within seconds, and no traceback from a half-made client after it
    (one used to print 20 s later)."""
    with fault_case("scheduler: refused"):
        with socket.socket() as free:
            free.bind(("127.0.0.1", 0))
            port = free.getsockname()[1]
        for address in (f"tcp://127.0.0.1:{port}", "foo://127.0.0.1:1", "tcp://:::"):
            args = ["sweep", "paper-case1", "--grid", "2", "--scheduler", address]
            started = time.monotonic()
            process = Command([*args, "--out", tmp_path / "o"], cwd=tmp_path)
            assert process.finish(60) == 2, process.err
            assert time.monotonic() - started < 15 * slowness()
            lines = process.err.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("drake-ibvs: error: --scheduler: ")
            assert not (tmp_path / "o").exists()
