"""A sweep on a Dask cluster (2 worker processes on this machine) equals the serial sweep.

Needs the ``distributed`` extra (``pip install -e '.[test]'`` installs it); skipped without it.
Nothing may listen beyond loopback: the cluster binds 127.0.0.1, and its dashboard (which
``dashboard_address=None`` still starts, on 127.0.0.1:8787, measured with distributed 2026.11) gets a
free loopback port, so parallel test runs do not collide; the test checks every listening socket.
"""

import ipaddress
import os

import numpy as np
import pytest

from drake_ibvs.stability.basins import run_sweep
from drake_ibvs.stability.sweep_spec import SweepSpec

distributed = pytest.importorskip("dask.distributed")
psutil = pytest.importorskip("psutil")

DASHBOARD = "127.0.0.1:0"
FIELDS = ("status", "steps", "infeasible_reason")
NUMBERS = ("final_error_ratio", "contraction_rate", "time_to_tolerance")


def assert_same_sweep(a, b):
    assert a.groups.keys() == b.groups.keys()
    for key in a.groups:
        for field in FIELDS:
            np.testing.assert_array_equal(a.groups[key][field], b.groups[key][field], err_msg=field)
        for field in NUMBERS:
            np.testing.assert_allclose(
                a.groups[key][field], b.groups[key][field], rtol=1e-12, atol=0, err_msg=field
            )
    assert a.trajectory_steps == b.trajectory_steps
    assert a.counts() == b.counts() and a.fractions() == b.fractions()


def listening_addresses(pids):
    addresses = []
    for pid in pids:
        try:
            connections = psutil.Process(pid).net_connections(kind="inet")
        except (psutil.AccessDenied, psutil.NoSuchProcess):
            continue
        addresses += [c.laddr.ip for c in connections if c.status == psutil.CONN_LISTEN]
    return addresses


@pytest.mark.slow
def test_a_sweep_on_a_dask_local_cluster_equals_the_serial_sweep(case2):
    spec = SweepSpec(
        slice="depth_roll",
        grid=4,
        jacobians=("stereo", "mono_desired"),
        sensors=(False, True),
        duration=15.0,
    )
    serial = run_sweep(case2, spec, workers=1, batch=5)
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=DASHBOARD,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        executor = client.get_executor()
        on_dask = run_sweep(case2, spec, executor=executor, batch=5)
        worker_pids = list(client.run(os.getpid).values())
        assert len(worker_pids) == 2
        pids = {psutil.Process().pid, *worker_pids}
        pids |= {p.pid for pid in worker_pids for p in psutil.Process(pid).parents()[:1]}
        for address in listening_addresses(pids):
            assert ipaddress.ip_address(address).is_loopback, address
    assert on_dask.complete and on_dask.executor == "ClientExecutor"
    assert_same_sweep(serial, on_dask)
    # Several chunks per (Jacobian, sensor) pair, and each status of the sweep is meaningful.
    assert len(serial.rows) == 4 * 16
    statuses = {r["status"] for r in serial.rows}
    assert "converged" in statuses and "infeasible_start" in statuses


@pytest.mark.slow
def test_cli_sweep_on_a_running_scheduler_equals_the_local_sweep(tmp_path):
    import json

    from drake_ibvs.cli import main

    common = ["sweep", "paper-case1", "--grid", "3", "--sensor", "both", "--batch", "4"]
    common += ["--set", "duration=15.0", "--jacobians", "stereo", "mono_desired"]
    assert main([*common, "--workers", "1", "--out", str(tmp_path / "local")]) == 0
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=DASHBOARD,
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        assert main([*common, "--scheduler", address, "--out", str(tmp_path / "dask")]) == 0
    local, on_dask = (
        json.loads((tmp_path / d / "sweep.json").read_text()) for d in ("local", "dask")
    )
    assert on_dask["executor"] == "ClientExecutor" and on_dask["complete"] is True
    for key in ("counts", "fractions", "trajectory_steps", "num_runs"):
        assert local[key] == on_dask[key], key
    rows = [(tmp_path / d / "sweep.csv").read_text() for d in ("local", "dask")]
    assert rows[0] == rows[1]


# ---- a cluster that fails: no worker, its workers killed, its scheduler killed, a fake one ----

SCHEDULER_SCRIPT = """
import asyncio
from distributed import Scheduler
async def main():
    async with Scheduler(host="127.0.0.1", port=0, dashboard_address="127.0.0.1:0") as s:
        print(s.address, flush=True)
        await asyncio.Event().wait()
asyncio.run(main())
"""


# Long enough to be cut: 4000 random samples a Jacobian, 40 a chunk, on one worker.
def long_sweep() -> list:
    """A sweep of minutes on one worker. Its --scheduler-timeout (5 s on a quiet machine) is
    stretched by the machine's slowness: a live scheduler on a loaded machine can take seconds
    to answer, and the sweep must not end on its own before the test kills anything."""
    from faultlib import slowness

    args = ["sweep", "paper-case2", "--slice", "random", "--samples", "4000", "--batch", "40"]
    return [*args, "--sensor", "off", "--progress", "--scheduler-timeout", f"{5 * slowness():.1f}"]


class _Cluster:
    """A scheduler and ``workers`` worker processes (no nanny: a killed worker stays dead), each
    its own process, on loopback."""

    def __init__(self, workers: int):
        import subprocess
        import sys

        from faultlib import environment, wait_for

        self.processes = []
        self.scheduler = subprocess.Popen(
            [sys.executable, "-c", SCHEDULER_SCRIPT],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=environment(),
            text=True,
        )
        self.processes.append(self.scheduler)
        self.address = wait_for(self.scheduler.stdout.readline, 60, "the scheduler").strip()
        self.workers = [
            subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", self.address]
                + ["--no-nanny", "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard"],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                env=environment(),
            )
            for _ in range(workers)
        ]
        self.processes += self.workers
        if workers:
            client = distributed.Client(self.address, timeout=30, set_as_default=False)
            try:
                client.wait_for_workers(workers, timeout=60)
            finally:
                client.close()

    def close(self):
        for process in self.processes:
            if process.poll() is None:
                process.kill()
            process.wait(timeout=30)


@pytest.fixture
def cluster_of(request):
    made = []

    def make(workers):
        made.append(_Cluster(workers))
        return made[-1]

    yield make
    for cluster in made:
        cluster.close()


def failed_sweep(process, out, start_with: str):
    """The command ended (exit 1) in one line starting with ``start_with``, no traceback nor
    distributed log line, what finished saved (complete: false); its processes gone."""
    import json

    from faultlib import assert_gone, descendants

    children = descendants(process.pid)
    code = process.finish(90)
    assert code == 1, process.err
    lines = [line for line in process.err.splitlines() if line.strip() and "run/s" not in line]
    tool = process.tool_lines()
    assert len(tool) == 1 and tool[0].startswith(f"drake-ibvs: error: {start_with}"), tool
    assert tool[0].endswith("(complete: false)"), tool
    for text in ("Traceback", "CancelledError", "distributed.", "Exception ignored"):
        assert text not in process.err, process.err
    assert all(line.startswith(("drake-ibvs:", "estimate:")) or "%" in line for line in lines), (
        lines
    )
    assert_gone(children)
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["complete"] is False
    return meta


@pytest.mark.slow
def test_a_fake_scheduler_that_never_answers_is_refused_within_the_timeout(tmp_path):
    """A loopback server that accepts, greets with one byte and never answers: exit 2 within
    --scheduler-timeout (the client's own timeout does not bound that), one line, nothing
    written."""
    import socket
    import threading

    from faultlib import Command, fault_case

    with fault_case("Dask: a server that never answers"), socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        held = []

        def accept():
            while True:
                try:
                    connection, _ = server.accept()
                except OSError:
                    return
                connection.sendall(b"\x00")
                held.append(connection)

        threading.Thread(target=accept, daemon=True).start()
        address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
        args = ["sweep", "paper-case1", "--grid", "2", "--scheduler", address]
        process = Command([*args, "--scheduler-timeout", "2", "--out", tmp_path / "o"], tmp_path)
        assert process.finish(60) == 2, process.err
        lines = process.err.strip().splitlines()
        assert len(lines) == 1, lines
        assert lines[0].startswith("drake-ibvs: error: --scheduler: cannot connect to "), lines
        assert "within 2 s" in lines[0]
        assert not (tmp_path / "o").exists()
        for connection in held:
            connection.close()


@pytest.mark.slow
def test_a_scheduler_without_workers_ends_the_sweep_after_the_timeout(tmp_path, cluster_of):
    from faultlib import Command, fault_case, slowness

    with fault_case("Dask: no worker"):
        cluster = cluster_of(0)
        out = tmp_path / "sweep"
        args = ["sweep", "paper-case1", "--grid", "2", "--scheduler", cluster.address]
        # Stretched on a loaded machine, where the live scheduler itself can be slow to answer
        # (the sweep would then end on "does not answer", a different failure): a question to it
        # waits at most the timeout, and under load one took over 2 s.
        timeout = f"{5 * slowness():.1f}"
        process = Command([*args, "--scheduler-timeout", timeout, "--out", out], tmp_path)
        meta = failed_sweep(process, out, f"no Dask worker at {cluster.address} for ")
        assert meta["num_runs"] == 0
        assert cluster.scheduler.poll() is None  # the cluster is not ours to stop


@pytest.mark.slow
@pytest.mark.parametrize("victim", ["workers", "scheduler"])
def test_a_cluster_killed_mid_sweep_ends_it_with_what_finished(tmp_path, cluster_of, victim):
    """Its only worker, or its scheduler, SIGKILLed once a chunk has finished: the sweep stops
    within --scheduler-timeout (plus one question to the scheduler), exit 1, one line, the
    finished runs saved."""
    import signal

    from faultlib import Command, fault_case, wait_for

    with fault_case(f"Dask: the {victim} killed"):
        cluster = cluster_of(1)
        out = tmp_path / "sweep"
        process = Command([*long_sweep(), "--scheduler", cluster.address, "--out", out], tmp_path)
        try:
            wait_for(process.finished_runs, 120, "a finished chunk", process)
            for killed in cluster.workers if victim == "workers" else [cluster.scheduler]:
                killed.send_signal(signal.SIGKILL)
            expected = "no Dask worker at" if victim == "workers" else ""
            meta = failed_sweep(process, out, expected)
        finally:
            if process.poll() is None:
                process.kill_group()
        if victim == "scheduler":
            assert "Dask scheduler" in process.tool_lines()[0], process.tool_lines()
        assert 0 < meta["num_runs"] < 3 * 4000


# ---- the watch's verdict, from a scripted cluster -----------------------------------------------


class ScriptedWatch:
    """``_DaskWatch`` whose checks answer from a script (a problem or None per call)."""

    def __init__(self, answers, timeout=1.0):
        from drake_ibvs.cli.cluster import _DaskWatch

        class Watch(_DaskWatch):
            def check(self):
                return answers.pop(0)

        self.watch = Watch(client=None, address="tcp://127.0.0.1:1", timeout=timeout)

    def after(self, seconds):
        """The watch's verdict as if its last good check was ``seconds`` ago."""
        import time

        self.watch.since = time.monotonic() - seconds
        return self.watch()


def test_a_cluster_without_workers_is_told_so_even_if_its_scheduler_then_slows_down():
    """No worker, then (a loaded machine) the scheduler slow to answer: the verdict names the
    cause first; a scheduler that never answered is told as such; a good check resets both."""
    no_worker = "no Dask worker at tcp://127.0.0.1:1"
    silent = "the Dask scheduler at tcp://127.0.0.1:1 does not answer"
    scripted = ScriptedWatch([no_worker, silent])
    assert scripted.after(0.0) is None  # within the timeout
    verdict = scripted.after(5.0)
    assert verdict.startswith(f"{no_worker} for 5 s (--scheduler-timeout 1)") and silent in verdict
    assert ScriptedWatch([silent]).after(5.0).startswith(f"{silent} for 5 s")
    scripted = ScriptedWatch([no_worker, None, silent])
    assert scripted.after(0.0) is None and scripted.after(0.0) is None
    assert scripted.after(5.0).startswith(f"{silent} for 5 s")
