"""The ``drake-ibvs`` command line.

    drake-ibvs simulate SCENARIO [--jacobian KIND] [--out DIR] [--meshcat-html FILE]
    drake-ibvs compare SCENARIO [--out DIR]
    drake-ibvs reproduce [--out DIR]
    drake-ibvs scenarios

SCENARIO is a built-in name (``drake-ibvs scenarios`` lists them) or a YAML file. Exit status: 0
when a simulation ran, whatever its outcome (read ``summary.json``'s ``status``); 2 with a one-line
message on stderr for invalid input.
"""

import argparse
import sys
from pathlib import Path

from drake_ibvs.controller import JacobianKind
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
    from drake_ibvs.diagrams import simulate
    from drake_ibvs.plotting import plot_run
    from drake_ibvs.records import write_run

    scenario = _load(args)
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
        from drake_ibvs.visualization import record_html

        print(f"wrote {record_html(result, Path(args.meshcat_html))} (Meshcat recording)")
    return summary


def cmd_compare(args):
    from drake_ibvs.plotting import plot_comparison
    from drake_ibvs.records import write_run
    from drake_ibvs.report import run_all_jacobians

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
    from drake_ibvs.report import reproduce

    out = Path(args.out or "out/reproduce")
    data = reproduce(out)
    verdict = data["verdict"]
    print(f"claim: {verdict['claim']}")
    print(
        f"reproduced: {verdict['reproduced']} (stereo converges: {verdict['stereo_converges']}, "
        f"mono_desired diverges: {verdict['mono_desired_diverges']})"
    )
    print(f"wrote {out}/report.md, {out}/reproduce.json and the figures")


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
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("compare", help="run every Jacobian choice on one scenario")
    p.add_argument("scenario", help="built-in name or YAML path")
    p.add_argument("--out", help="output folder (default out/compare-SCENARIO)")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("reproduce", help="the paper's simulation cases, figures and a report")
    p.add_argument("--out", help="output folder (default out/reproduce)")
    p.set_defaults(func=cmd_reproduce)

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
