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

from drake_ibvs.stability.basins import SweepSpec, run_sweep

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
