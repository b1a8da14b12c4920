"""The ``drake-ibvs`` command line.

    drake-ibvs simulate SCENARIO [--jacobian KIND] [--out DIR] [--meshcat-html FILE]
                        [--save-frames DIR]
    drake-ibvs compare SCENARIO [--out DIR]
    drake-ibvs reproduce [--out DIR]
    drake-ibvs sweep SCENARIO [--slice S] [--grid N] [--jacobians K ...] [--sensor on|off|both]
    drake-ibvs analyse [--out DIR] [--grid N]
    drake-ibvs scenarios

SCENARIO is a built-in name (``drake-ibvs scenarios`` lists them) or a YAML file. Exit status: 0
when a simulation ran, whatever its outcome (read ``summary.json``'s ``status``); 2 with a one-line
message on stderr for invalid input.
"""

import argparse
import sys
from pathlib import Path

from drake_ibvs.conventions import JacobianKind
from drake_ibvs.scenarios import ScenarioError, builtin_scenarios, load_scenario

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors on one line (no usage dump) and exit status 2."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _load(args):
    scenario = load_scenario(args.scenario)
    if getattr(args, "jacobian", None):
        scenario = scenario.with_jacobian(args.jacobian)
    return scenario


def cmd_simulate(args):
    from drake_ibvs.reporting.plotting import plot_run
    from drake_ibvs.reporting.records import write_run
    from drake_ibvs.simulation import simulate

    scenario = _load(args)
    if args.save_frames and scenario.camera.sensor is None:
        raise ScenarioError("camera.sensor", "--save-frames needs a finite sensor")
    if args.meshcat_html and not scenario.is_scara:
        raise ScenarioError(
            "robot",
            "--meshcat-html shows SCARA runs only (robot: scara_kinematic or scara_dynamic)",
        )
    out = Path(args.out or f"out/{scenario.name}-{scenario.controller.jacobian}")
    result = simulate(scenario)
    summary = write_run(result, out)
    plot_run(result, out / "run.png")
    print(
        f"{scenario.name} [{result.jacobian}, {scenario.robot}]: {result.status.label} after "
        f"{result.steps} steps ({result.times[-1]:g} s), error {result.initial_error_norm:.4g} -> "
        f"{result.final_error_norm:.4g} m; wrote {out}/summary.json, trajectory.csv, run.png"
    )
    if args.meshcat_html:
        from drake_ibvs.reporting.meshcat_replay import record_html

        print(f"wrote {record_html(result, Path(args.meshcat_html))} (Meshcat recording)")
    if args.save_frames:
        from drake_ibvs.reporting.frames import save_frames

        frames = save_frames(result, Path(args.save_frames))
        print(f"wrote {len(frames)} frames in {args.save_frames}")
    return summary


def cmd_compare(args):
    from drake_ibvs.reporting.plotting import plot_comparison
    from drake_ibvs.reporting.records import write_run
    from drake_ibvs.reporting.reproduce import run_all_jacobians

    scenario = _load(args)
    out = Path(args.out or f"out/compare-{scenario.name}")
    out.mkdir(parents=True, exist_ok=True)
    results = run_all_jacobians(scenario)
    for result in results:
        write_run(result, out / result.jacobian)
        print(
            f"{result.jacobian:<13} {result.status.label:<20} steps {result.steps:>4}  "
            f"error {result.initial_error_norm:.4g} -> {result.final_error_norm:.4g} m"
        )
    files = plot_comparison(results, out, scenario.name)
    print(f"wrote {', '.join(str(f) for f in files)} and one folder per Jacobian in {out}")


def cmd_reproduce(args):
    from drake_ibvs.reporting.reproduce import reproduce

    out = Path(args.out or "out/reproduce")
    data = reproduce(out)
    verdict = data["verdict"]
    print(f"claim: {verdict['claim']}")
    print(
        f"reproduced: {verdict['reproduced']} (stereo converges: {verdict['stereo_converges']}, "
        f"mono_desired diverges: {verdict['mono_desired_diverges']})"
    )
    print(f"wrote {out}/report.md, {out}/reproduce.json and the figures")


def cmd_sweep(args):
    from drake_ibvs.stability.basins import SweepSpec, plot_sweep, run_sweep, save_sweep

    scenario = load_scenario(args.scenario)
    sensors = {"off": (False,), "on": (True,), "both": (False, True)}[args.sensor]
    for name, value in (
        ("--grid", args.grid),
        ("--samples", args.samples),
        ("--workers", args.workers or 1),
    ):
        if value < 1:
            raise ScenarioError(name, f"must be at least 1 (got {value})")
    for name, value in (
        ("--focal-factor", args.focal_factor),
        ("--baseline-factor", args.baseline_factor),
    ):
        if not value > 0:
            raise ScenarioError(name, f"must be > 0 (got {value})")
    spec = SweepSpec(
        slice=args.slice,
        grid=args.grid,
        samples=args.samples,
        seed=args.seed,
        jacobians=tuple(args.jacobians),
        sensors=sensors,
        focal_factor=args.focal_factor,
        baseline_factor=args.baseline_factor,
    )
    out = Path(args.out or f"out/sweep-{scenario.name}-{args.slice}")
    result = run_sweep(scenario, spec, workers=args.workers)
    files = save_sweep(result, out)
    if args.slice != "random":
        files.append(plot_sweep(result, out / "sweep.png"))
    for kind, fractions in result.fraction_converged().items():
        text = ", ".join(f"{k} {v:.1%}" for k, v in fractions.items())
        print(f"{kind:<13} converged: {text}")
    print(
        f"{len(result.rows)} runs in {result.elapsed:.1f} s ({result.throughput:.1f} runs/s, "
        f"{result.workers} workers); wrote {', '.join(str(f) for f in files)}"
    )


def cmd_analyse(args):
    from drake_ibvs.reporting.stability_report import analyse

    out = Path(args.out or "out/analysis")
    data = analyse(
        out, grid=args.grid, samples=args.samples, workers=args.workers, quick=args.quick
    )
    for claim in data["claims"]:
        print(f"[{claim['verdict']}] {claim['claim']}")
    print(f"wrote {out}/report.md, {out}/analysis.json and the figures ({data['elapsed_s']:.0f} s)")


def cmd_scenarios(args):
    for name in builtin_scenarios():
        print(f"{name:<16} {load_scenario(name).description}")


def make_parser():
    parser = _Parser(
        prog="drake-ibvs", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    kinds = [k.value for k in JacobianKind]

    p = sub.add_parser("simulate", help="run one scenario")
    p.add_argument("scenario", help="built-in name or YAML path")
    p.add_argument("--jacobian", choices=kinds, help="override controller.jacobian")
    p.add_argument("--out", help="output folder (default out/SCENARIO-JACOBIAN)")
    p.add_argument(
        "--meshcat-html", metavar="FILE", help="SCARA runs: save a 3D replay as standalone HTML"
    )
    p.add_argument(
        "--save-frames",
        metavar="DIR",
        help="save rendered frames with the detected and desired features",
    )
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("compare", help="run every Jacobian choice on one scenario")
    p.add_argument("scenario", help="built-in name or YAML path")
    p.add_argument("--out", help="output folder (default out/compare-SCENARIO)")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("reproduce", help="the paper's simulation cases, figures and a report")
    p.add_argument("--out", help="output folder (default out/reproduce)")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("sweep", help="basins of attraction: nonlinear runs over initial errors")
    p.add_argument("scenario", help="built-in name or YAML path (the base case)")
    p.add_argument(
        "--slice", choices=["depth_roll", "lateral_tilt", "random"], default="depth_roll"
    )
    p.add_argument("--grid", type=int, default=13, help="points per axis of a slice")
    p.add_argument("--samples", type=int, default=200, help="random samples")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--jacobians", nargs="+", choices=kinds, default=["stereo", "mono_desired", "mono_mean"]
    )
    p.add_argument("--sensor", choices=["off", "on", "both"], default="both", help="finite sensor")
    p.add_argument("--focal-factor", type=float, default=1.0, help="assumed f / true f")
    p.add_argument("--baseline-factor", type=float, default=1.0, help="assumed d / true d")
    p.add_argument("--workers", type=int, default=None, help="processes (default: one per core)")
    p.add_argument("--out", help="output folder (default out/sweep-SCENARIO-SLICE)")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser(
        "analyse", help="stability analysis: linearisations, gain limits, eq. 18, basins"
    )
    p.add_argument("--out", help="output folder (default out/analysis)")
    p.add_argument("--grid", type=int, default=13, help="points per axis of the sweeps")
    p.add_argument("--samples", type=int, default=200, help="random samples")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--quick", action="store_true", help="coarser gain sweeps")
    p.set_defaults(func=cmd_analyse)

    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=cmd_scenarios)
    return parser


def main(argv=None):
    args = make_parser().parse_args(argv)
    try:
        args.func(args)
    except ScenarioError as e:
        print(f"drake-ibvs: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:  # an unwritable --out, say
        print(f"drake-ibvs: error: {e.strerror}: {e.filename}", file=sys.stderr)
        return EXIT_USAGE
    return 0


if __name__ == "__main__":
    sys.exit(main())
