"""The command's streams (issue 22): stdout whose reader has gone (``| head``) ends the command
quietly with 141 (128 + SIGPIPE, what a tool that SIGPIPE ended returns); a full stdout is one
line naming stdout (exit 1); a stderr that cannot be written never changes the exit status; a
terminal encoding that cannot show a path (ASCII, a folder named in UTF-8) prints it escaped."""

import subprocess
import sys

import pytest
from faultlib import ROOT, environment, fault_case


def drake_ibvs(args, **kwargs):
    return subprocess.run(
        [sys.executable, "-m", "drake_ibvs", *map(str, args)],
        env=kwargs.pop("env", environment()),
        cwd=kwargs.pop("cwd", ROOT),
        timeout=300,
        **kwargs,
    )


def test_a_closed_stdout_ends_the_command_quietly():
    with fault_case("streams: stdout closed"):
        process = subprocess.Popen(
            [sys.executable, "-m", "drake_ibvs", "scenarios"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=environment(),
        )
        process.stdout.close()  # the reader has gone before the first line
        err = process.stderr.read().decode()
        assert process.wait(timeout=300) == 141, err
        assert err == ""


@pytest.mark.skipif(not __import__("os").path.exists("/dev/full"), reason="needs /dev/full")
def test_a_full_stdout_and_a_full_stderr(tmp_path):
    with fault_case("streams: a full device"):
        with open("/dev/full", "w") as full:
            done = drake_ibvs(["scenarios"], stdout=full, stderr=subprocess.PIPE, text=True)
        assert done.returncode == 1
        assert done.stderr.strip() == "drake-ibvs: error: No space left on device: stdout"
        with open("/dev/full", "w") as full:
            done = drake_ibvs(["simulate", "no-such-scenario"], stdout=subprocess.PIPE, stderr=full)
        assert done.returncode == 2  # the refusal's line is lost, not its status


def test_an_ascii_terminal_gets_the_path_escaped(tmp_path):
    with fault_case("streams: an ASCII terminal"):
        env = {**environment(), "PYTHONIOENCODING": "ascii", "LC_ALL": "C"}
        out = tmp_path / "d\u00e9j\u00e0"
        done = drake_ibvs(
            ["linearize", "paper-case1", "--out", out], env=env, capture_output=True, cwd=tmp_path
        )
        assert done.returncode == 0, done.stderr
        assert b"d\\xe9j\\xe0" in done.stdout and b"Traceback" not in done.stderr
        assert (out / "linearization.json").exists()
        bad = drake_ibvs(
            ["linearize", "paper-case1", "--set", "controller.gain=\u00e9", "--out", out],
            env=env,
            capture_output=True,
            cwd=tmp_path,
        )
        assert bad.returncode == 2 and bad.stderr.count(b"\n") == 1, bad.stderr
