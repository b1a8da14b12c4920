"""A local pool worker that dies (SIGKILL: killed, or out of memory) mid-sweep: its chunk is
re-run once on a fresh pool and the sweep completes, equal to the serial sweep; a chunk that kills
its worker twice ends the sweep with ``SweepFailed``, naming the chunk, with every other chunk's
runs kept (``complete: false``). The chunk that kills its worker is ``faultlib.killing_chunk``,
which the spawned workers import (pytest puts tests/ on their ``sys.path``)."""

import dataclasses

import faultlib
import numpy as np
import pytest
from faultlib import fault_case

from drake_ibvs.conventions import Status
from drake_ibvs.stability import basins
from drake_ibvs.stability.basins import SweepFailed, run_sweep
from drake_ibvs.stability.sweep_result import NOT_RUN
from drake_ibvs.stability.sweep_spec import SweepSpec

psutil = pytest.importorskip("psutil")

SPEC = SweepSpec(slice="depth_roll", grid=4, jacobians=("stereo",), sensors=(False,), duration=5.0)
BATCH = 4  # 4 chunks of 4 samples


@pytest.fixture
def killing(monkeypatch):
    monkeypatch.setattr(basins, "_CHUNK_FUNCTION", faultlib.killing_chunk)

    def configure(value):
        monkeypatch.setenv(faultlib.KILL_CHUNK, value)

    return configure


def no_worker_left():
    faultlib.assert_gone(
        [
            c
            for c in psutil.Process().children(recursive=True)
            if "spawn_main" in " ".join(c.cmdline())
        ]
    )


@pytest.mark.slow
def test_a_killed_workers_chunk_is_rerun_and_the_sweep_completes(case2, killing, tmp_path):
    with fault_case("pool: a worker killed once"):
        killing(f"2:once:{tmp_path}")
        notes = []
        serial = run_sweep(case2, SPEC, workers=1, batch=BATCH)
        result = run_sweep(case2, SPEC, workers=2, batch=BATCH, notify=notes.append)
        assert (tmp_path / "killed").exists()  # the worker did die
        assert result.complete and result.num_runs == 16
        for field in ("status", "steps"):
            np.testing.assert_array_equal(
                result.groups[("stereo", False)][field], serial.groups[("stereo", False)][field]
            )
        assert len(notes) == 1 and "chunk 2 (stereo, unbounded, samples 8..11)" in notes[0], notes
        no_worker_left()


@pytest.mark.slow
def test_a_chunk_that_kills_its_worker_twice_ends_the_sweep_naming_it(case2, killing):
    with fault_case("pool: a chunk that always kills its worker"):
        killing("1:always")
        with pytest.raises(SweepFailed) as failed:
            run_sweep(case2, SPEC, workers=2, batch=BATCH)
        error = failed.value
        assert "chunk 1 (stereo, unbounded, samples 4..7) killed its worker twice" in error.reason
        codes = error.result.groups[("stereo", False)]["status"]
        assert not error.result.complete
        assert np.all(codes[4:8] == NOT_RUN)  # the chunk that failed
        assert error.result.num_runs <= 12
        assert all(c != NOT_RUN for c in codes[:4]) or error.result.num_runs < 12
        assert Status.RUNNING not in set(codes.tolist())
        no_worker_left()


@pytest.mark.parametrize("name", ["grid", "samples", "seed", "focal_factor", "baseline_factor"])
def test_the_api_checks_the_command_lines_ranges(name):
    """``SweepSpec`` and ``run_sweep`` refuse what the command line refuses (``arguments.RANGES``:
    the same range, the same message), and accept both ends."""
    from drake_ibvs import arguments

    low, high, kind, _ = arguments.RANGES[name]
    for end in (low, high):
        assert getattr(SweepSpec(slice="random", **{name: end}), name) == end
    outside = high + 1 if kind is int else high * (1 + 1e-9)
    with pytest.raises(arguments.ArgumentError) as error:
        SweepSpec(slice="random", **{name: outside})
    with pytest.raises(arguments.ArgumentError) as expected:
        arguments.check(name, outside, field=name)
    assert str(error.value) == str(expected.value)


def test_run_sweep_checks_the_command_lines_worker_and_batch_ranges(case2):
    from drake_ibvs import arguments

    for name in ("workers", "batch"):
        high = arguments.RANGES[name][1]
        with pytest.raises(arguments.ArgumentError, match=name):
            run_sweep(case2, SPEC, **{name: high + 1})


def test_the_api_names_a_bad_argument(case2):
    with pytest.raises(TypeError, match="base"):
        run_sweep(None, SPEC)
    with pytest.raises(TypeError, match="batch"):
        run_sweep(case2, SPEC, batch=1.5)
    with pytest.raises(ValueError, match="workers"):
        run_sweep(case2, SPEC, workers=0)
    with pytest.raises(ValueError, match="slice"):
        SweepSpec(slice="bogus")
    with pytest.raises(TypeError, match="grid"):
        SweepSpec(grid=2.5)
    with pytest.raises(ValueError, match="jacobians"):
        SweepSpec(jacobians=("nope",))
    assert SweepSpec(grid=np.int64(3), focal_factor=np.float32(1.5)).grid == 3
    assert dataclasses.replace(SPEC, samples=np.int32(5)).samples == 5
