"""The pool's workers under every signal: SIGINT (Ctrl-C, to the process group), SIGTERM and SIGHUP
(to the command alone) stop ``sweep`` and ``analyse`` within seconds: no worker process or
resource tracker survives (checked by pid), what finished is saved marked ``"complete": false``,
one line on stderr, exit status 130 / 143 / 129. A worker killed (SIGKILL) ends the command in one
line (exit 1), its other workers gone; the command killed (SIGKILL, no handler can run) takes its
workers with it (they notice their parent's death), and the next command into the folder removes
its temporary folder. A sweep on a Dask cluster stops the cluster's work for it.

Each command runs in its own process group (a session) with SIGINT reset to its default: a child
of a non-interactive shell's background job would inherit it ignored (POSIX asynchronous lists).
The tests poll for states (workers started, a chunk finished: the progress bar) instead of sleeping.
"""

import json
import os
import re
import signal
import time

import pytest
from faultlib import (
    Command,
    assert_gone,
    descendants,
    fault_case,
    leftovers,
    slowness,
    tally_text,
    visible,
    wait_for,
)

psutil = pytest.importorskip("psutil")

SWEEP = ["sweep", "paper-case2", "--slice", "random", "--samples", "4000", "--workers", "2"]
SWEEP += ["--batch", "40", "--sensor", "off", "--progress"]
CODES = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGHUP: 129}


@pytest.fixture(scope="module", autouse=True)
def report_tally():
    yield
    print(tally_text("pool interrupts"))


def workers_of(process, count=3, seconds=120.0):
    """The command's descendants once ``count`` of them exist (the pool's two workers and the
    resource tracker)."""
    return wait_for(
        lambda: (lambda c: c if len(c) >= count else None)(descendants(process.pid)),
        seconds,
        "the workers",
        process,
    )


def pool_workers(children):
    return [c for c in children if "spawn_main" in " ".join(c.cmdline())]


def signalled(process, signum, to_group):
    sent = time.monotonic()
    if to_group:
        os.killpg(process.pid, signum)
    else:
        process.send_signal(signum)
    code = process.finish(60)
    assert time.monotonic() - sent < 10.0 * slowness(), "the command took too long to stop"
    return code


def one_interrupted_line(process, code, signum):
    assert code == CODES[signum], process.err
    lines = process.tool_lines()
    name = signal.Signals(signum).name
    assert len(lines) == 1 and lines[0].startswith(f"drake-ibvs: interrupted ({name})"), lines
    assert "Traceback" not in process.err, process.err
    # Nothing from a library or a child after the one line (the resource tracker's warning).
    assert not re.search(r"Warning|leaked|Error|Exception", process.err), process.err


@pytest.mark.slow
@pytest.mark.parametrize(
    "signum, to_group",
    [(signal.SIGINT, True), (signal.SIGTERM, False), (signal.SIGHUP, False)],
    ids=["sigint-to-group", "sigterm-to-command", "sighup-to-the-parent-alone"],
)
def test_an_interrupted_sweep_stops_its_workers_and_saves_what_finished(tmp_path, signum, to_group):
    with fault_case(f"sweep: {signal.Signals(signum).name}"):
        out = tmp_path / "sweep"
        process = Command([*SWEEP, "--out", out], cwd=tmp_path)
        try:
            children = workers_of(process)
            wait_for(process.finished_runs, 120, "a finished chunk", process)
            code = signalled(process, signum, to_group)
        finally:
            if process.poll() is None:
                process.kill_group()
        one_interrupted_line(process, code, signum)
        assert_gone(children)
        meta = json.loads((out / "sweep.json").read_text())
        assert meta["complete"] is False
        assert 0 < meta["num_runs"] < 3 * 4000
        assert meta["counts"]["stereo"]["unbounded"]["not_run"] > 0
        assert not leftovers(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize(
    "signum, to_group",
    [(signal.SIGINT, True), (signal.SIGTERM, False)],
    ids=["sigint-to-group", "sigterm-to-command"],
)
def test_an_interrupted_analysis_stops_its_workers(tmp_path, signum, to_group):
    with fault_case(f"analyse: {signal.Signals(signum).name}"):
        out = tmp_path / "analysis"
        args = ["analyse", "--grid", "9", "--samples", "400", "--quick", "--workers", "2"]
        process = Command([*args, "--out", out], cwd=tmp_path)
        try:
            children = workers_of(process, seconds=300.0)
            code = signalled(process, signum, to_group)
        finally:
            if process.poll() is None:
                process.kill_group()
        one_interrupted_line(process, code, signum)
        assert_gone(children)
        assert json.loads((out / "analysis.json").read_text())["complete"] is False
        assert not leftovers(tmp_path) and "report.md" not in visible(out)


@pytest.mark.slow
def test_a_killed_workers_chunk_is_rerun_on_a_fresh_worker(tmp_path):
    """A worker SIGKILLed mid-sweep: the sweep says so in one progress line, re-runs its chunk on
    a fresh pool and goes on (more runs finish); stopped then by Ctrl-C, it saves what finished
    and leaves no process. (tests/stability/test_failure_pool.py: the sweep completes, or a chunk that
    kills its worker twice ends it, named.)"""
    with fault_case("sweep: a worker killed"):
        out = tmp_path / "sweep"
        process = Command([*SWEEP, "--out", out], cwd=tmp_path)
        try:
            children = workers_of(process)
            wait_for(process.finished_runs, 120, "a finished chunk", process)
            os.kill(pool_workers(children)[0].pid, signal.SIGKILL)
            wait_for(lambda: "sweep: a worker process died" in process.err, 60, "the note", process)
            after = process.finished_runs()
            wait_for(lambda: process.finished_runs() > after, 120, "a re-run chunk", process)
            assert process.poll() is None
            code = signalled(process, signal.SIGINT, True)
        finally:
            if process.poll() is None:
                process.kill_group()
        one_interrupted_line(process, code, signal.SIGINT)
        assert_gone(children)
        meta = json.loads((out / "sweep.json").read_text())
        assert meta["complete"] is False and meta["num_runs"] > after
        assert not leftovers(tmp_path)


@pytest.mark.slow
def test_the_workers_die_with_a_killed_parent_and_the_next_command_cleans_up(tmp_path):
    from drake_ibvs.cli import main

    with fault_case("sweep: the parent killed"):
        out = tmp_path / "sweep"
        process = Command([*SWEEP, "--out", out], cwd=tmp_path)
        try:
            children = workers_of(process)
            process.send_signal(signal.SIGKILL)  # no handler runs: the workers must notice
            assert process.finish(30) == -signal.SIGKILL
        finally:
            if process.poll() is None:
                process.kill_group()
        assert_gone(children)
        assert leftovers(tmp_path)  # the killed command's temporary folder, recorded in its lock
        assert main(["linearize", "paper-case2", "-q", "--out", str(out)]) == 0
        assert not leftovers(tmp_path) and visible(out) == {"linearization.json"}


@pytest.mark.slow
def test_an_interrupted_sweep_on_dask_stops_the_clusters_work(tmp_path):
    distributed = pytest.importorskip("distributed")

    with fault_case("sweep: Dask"):
        with distributed.LocalCluster(
            n_workers=1,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster:
            out = tmp_path / "sweep"
            args = [*SWEEP[:6], "--batch", "20", "--sensor", "off", "--progress"]
            process = Command(
                [*args, "--scheduler", cluster.scheduler_address, "--out", out], cwd=tmp_path
            )
            try:
                wait_for(process.finished_runs, 120, "a finished chunk", process)
                code = signalled(process, signal.SIGINT, True)
            finally:
                if process.poll() is None:
                    process.kill_group()
            one_interrupted_line(process, code, signal.SIGINT)
            assert json.loads((out / "sweep.json").read_text())["complete"] is False
            # The scheduler forgets the sweep's chunks once its client has gone.
            wait_for(lambda: not cluster.scheduler.tasks, 30, "the cluster to drop the chunks")
        assert not leftovers(tmp_path)
