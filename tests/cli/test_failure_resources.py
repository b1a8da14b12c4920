"""Resource bounds (issue 22): a command's memory and time are estimated from the scenario and
its options before any work (points x steps x samples, pixels); one above the budget is refused
(exit 2, one line with the estimate and --accept-cost, nothing written); a sweep large enough
keeps its per-sample arrays on disk, so that its memory does not grow with the samples (peak RSS
measured, where /proc allows it)."""

import json
import os
import subprocess
import sys
import textwrap

import pytest
from faultlib import ROOT, environment, fault_case

from drake_ibvs.cli import main

RING = [[0.2 * (i % 7) / 7 - 0.1, 0.1 * ((i // 7) % 7) / 7, 0.01 * (i % 3)] for i in range(1000)]


@pytest.mark.parametrize(
    "argv, contains",
    [
        (["sweep", "paper-case2", "--slice", "random", "--samples", "10000000"], "GB"),
        (
            ["simulate", "paper-experiment-rendered", "--set", "camera.sensor.width=7070"]
            + ["--set", "camera.sensor.height=7070"],
            "49984900 pixels",
        ),
        (
            ["simulate", "paper-case1", "--set", f"target.points={RING}"]
            + ["--set", "duration=5000", "--max-steps", "100000"],
            "1000 points",
        ),
        (["compare", "paper-case1", "--set", "duration=5000", "--max-steps", "100000"], "run(s)"),
        (["analyse", "--samples-6d", "10000000"], "10000000 starts"),
    ],
    ids=[
        "sweep-10M-samples",
        "rendered-7070-square",
        "1000-points-100k-steps",
        "compare",
        "analyse-10M-starts",
    ],  # fmt: skip
)
def test_a_command_above_the_budget_is_refused_before_any_work(tmp_path, capsys, argv, contains):
    with fault_case("budget: refused"):
        out = tmp_path / "out"
        code = main([*argv, "--out", str(out)])
        lines = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(lines) == 1, lines
        line = lines[0]
        assert line.startswith("drake-ibvs: error: --accept-cost: "), line
        assert "estimated to need about" in line and contains in line, line
        assert not out.exists()


def test_the_estimate_is_said_and_accept_cost_runs_it(tmp_path, capsys):
    from drake_ibvs.stability.costs import estimate_run

    with fault_case("budget: accepted"):
        out = tmp_path / "out"
        argv = ["linearize", "paper-case1", "-q", "--accept-cost", "--out", str(out)]
        assert main(argv) == 0  # every command takes the flag
        from drake_ibvs.scenarios import load_scenario

        small = estimate_run(load_scenario("paper-case1"))
        assert small.memory_bytes < 1e9 and small.seconds < 60


RSS_SCRIPT = textwrap.dedent(
    """
    import json, sys, tempfile

    def hwm_mb():
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM"):
                return int(line.split()[1]) / 1024

    def reset_hwm():
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")

    def main():
        from drake_ibvs.scenarios import load_scenario
        from drake_ibvs.stability import basins, disk_arrays
        from drake_ibvs.stability.basins import run_sweep
        from drake_ibvs.stability.sweep_result import save_sweep
        from drake_ibvs.stability.sweep_spec import SweepSpec

        streamed = sys.argv[1] == "1"
        basins.STREAM_THRESHOLD = 0 if streamed else 10**12
        disk_arrays._BLOCK = 4096  # released every 4096 samples: small sweeps show the bound
        base = load_scenario("paper-case2").with_overrides({"duration": "0.05"})
        growth = {}
        for n in (8000, 48000):
            spec = SweepSpec(slice="random", samples=n, jacobians=("stereo",), sensors=(False,))
            folder = tempfile.mkdtemp(dir=sys.argv[2])
            reset_hwm()
            before = hwm_mb()
            result = run_sweep(base, spec, workers=2, batch=1000, scratch=folder)
            save_sweep(result, folder)
            del result
            growth[n] = hwm_mb() - before
        print(json.dumps(growth))

    if __name__ == "__main__":
        main()
    """
)


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/clear_refs"), reason="needs Linux's /proc")
def test_a_streamed_sweeps_memory_does_not_grow_with_its_samples(tmp_path):
    """Peak RSS of the sweep's process over a sweep of 4000 and of 44000 samples (run, saved):
    the arrays of the 40000 more (112 bytes each in memory: 4.5 MB) are on disk, released as
    chunks finish; the peak grows by less than half of that."""
    with fault_case("resources: a streamed sweep"):
        script = tmp_path / "rss.py"
        script.write_text(RSS_SCRIPT)
        done = subprocess.run(
            [sys.executable, str(script), "1", str(tmp_path)],
            capture_output=True,
            text=True,
            env=environment(),
            cwd=ROOT,
            timeout=600,
        )
        assert done.returncode == 0, done.stderr
        growth = {int(k): v for k, v in json.loads(done.stdout.strip().splitlines()[-1]).items()}
        in_memory_mb = 40000 * 112 / 2**20
        assert growth[48000] - growth[8000] < in_memory_mb / 2, growth
