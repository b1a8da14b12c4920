"""One basin-of-attraction sweep: full nonlinear runs of a scenario over a slice (or random
samples) of initial errors, for several Jacobian choices, with and without a finite sensor.

Writes ``sweep.csv``, ``sweep.npz``, ``sweep.json`` and (for a slice) ``sweep.png`` into
``--out``, and prints the fraction converged per Jacobian choice. The same functions as
``drake-ibvs sweep`` (``drake_ibvs.stability.basins.run_sweep``, ``sweep_result.save_sweep``; ``drake_ibvs.reporting.sweep_figures.plot_sweep``).

    python analysis/basins.py [SCENARIO] [--slice depth_roll] [--grid 13] [--samples 200]
                              [--jacobians stereo mono_desired mono_mean] [--sensor both]
                              [--workers N] [--out DIR] [--quick]

``--quick`` is a smoke run: a 3 x 3 grid (or 6 samples), stereo and mono_desired, unbounded image
only, in this process.
"""

import argparse
from pathlib import Path

from drake_ibvs.conventions import JacobianKind
from drake_ibvs.reporting.sweep_figures import plot_sweep
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.stability.basins import run_sweep
from drake_ibvs.stability.sweep_result import save_sweep
from drake_ibvs.stability.sweep_spec import SENSOR_CHOICES, SLICES, SweepSpec


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "scenario", nargs="?", default="paper-case2", help="built-in name or YAML path"
    )
    parser.add_argument("--slice", choices=[*SLICES, "random"], default="depth_roll")
    parser.add_argument("--grid", type=int, default=13, help="points per axis of a slice")
    parser.add_argument("--samples", type=int, default=200, help="random samples")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--jacobians",
        nargs="+",
        choices=[k.value for k in JacobianKind],
        default=["stereo", "mono_desired", "mono_mean"],
    )
    parser.add_argument(
        "--sensor", choices=list(SENSOR_CHOICES), default="both", help="finite sensor"
    )
    parser.add_argument("--workers", type=int, default=None, help="processes (default: per core)")
    parser.add_argument("--out", help="output folder (default out/sweep-SCENARIO-SLICE)")
    parser.add_argument("--quick", action="store_true", help="smoke run (see above)")
    args = parser.parse_args(argv)
    if args.quick:
        args.grid, args.samples, args.workers = 3, 6, 1
        args.jacobians, args.sensor = ["stereo", "mono_desired"], "off"
    scenario = load_scenario(args.scenario)
    spec = SweepSpec(
        slice=args.slice,
        grid=args.grid,
        samples=args.samples,
        seed=args.seed,
        jacobians=tuple(args.jacobians),
        sensors=SENSOR_CHOICES[args.sensor],
    )
    out = Path(args.out or f"out/sweep-{scenario.name}-{args.slice}")
    result = run_sweep(scenario, spec, workers=args.workers)
    files = save_sweep(result, out)
    if args.slice != "random":
        files.append(plot_sweep(result, out / "sweep.png"))
    for kind, fractions in result.fraction_converged().items():
        print(f"{kind:<13} converged: " + ", ".join(f"{k} {v:.1%}" for k, v in fractions.items()))
    print(
        f"{len(result.rows)} runs in {result.elapsed:.1f} s ({result.throughput:.1f} runs/s, "
        f"{result.workers} workers); wrote {', '.join(str(f) for f in files)}"
    )
    return result


if __name__ == "__main__":
    main()
