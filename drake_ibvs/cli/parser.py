"""The command line's parser: ``make_parser`` (every command, its options and their help, each
range from ``arguments.RANGES``), argparse with one-line errors and exit 2 (``_Parser``), each
option's default shown in its help (``_HelpFormatter``), and ``DESCRIPTION``, the text of
``drake-ibvs --help``.

The parser holds the command functions (``set_defaults(func=...)``), so this module imports the
command modules; they import their heavy dependencies only when a command runs, which keeps
``--help`` and ``--version`` free of Drake, numpy and matplotlib.
"""

import argparse

from drake_ibvs import arguments
from drake_ibvs.cli.analyse import cmd_analyse
from drake_ibvs.cli.certify import cmd_certify
from drake_ibvs.cli.cluster import SCHEDULER_TIMEOUT_S
from drake_ibvs.cli.exits import EXIT_USAGE
from drake_ibvs.cli.listing import cmd_completion, cmd_scenarios
from drake_ibvs.cli.runs import cmd_compare, cmd_linearize, cmd_reproduce, cmd_simulate
from drake_ibvs.cli.sweep import cmd_sweep
from drake_ibvs.conventions import JacobianKind
from drake_ibvs.version import __version__

# The text of `drake-ibvs --help` (the command line's overview, kept as written).
DESCRIPTION = """The drake-ibvs command line: simulate, compare, linearise and analyse IBVS loops.

  drake-ibvs simulate SCENARIO    one run: summary.json, trajectory.csv, scenario.yaml, figures
  drake-ibvs compare SCENARIO     every Jacobian choice on one scenario (the Fig. 5 / 6 analogue)
  drake-ibvs linearize SCENARIO   the closed loop linearised at its goal: linearization.json
  drake-ibvs reproduce            the paper's cases and experiment, figures and report.md
  drake-ibvs analyse              stability analysis: poles, gain limits, eq. 18, basins
  drake-ibvs sweep SCENARIO       one basin-of-attraction sweep
  drake-ibvs certify SCENARIO     a certified region of attraction: certificate.json, figures
  drake-ibvs scenarios            the built-in scenarios
  drake-ibvs completion bash|zsh  a shell completion script (eval "$(drake-ibvs completion bash)")

SCENARIO is a built-in name (drake-ibvs scenarios lists them) or a YAML file; --set KEY=VALUE
changes one value of it (dotted name, YAML value), e.g. --set controller.gain=2.0.

Results go to stdout, progress and errors to stderr. Exit status: 0 when the command ran (a
simulation that diverged ran: read summary.json's status), 1 for an internal error or a failed
write (one line naming the file; --debug shows the traceback), 2 for invalid input (one line
naming the option or field), 130 / 143 / 129 when interrupted by SIGINT / SIGTERM / SIGHUP (one
line; no temporary file left, every worker stopped), 141 when stdout's reader has gone (`| head`;
nothing printed). A sweep that cannot finish (a Dask cluster with no worker or scheduler for
--scheduler-timeout, a chunk that killed its worker twice) saves what finished (complete: false)
and exits 1 in one line. A command estimated (before any work) to need more than 4 GiB of memory
or an hour is refused (exit 2, the estimate in the line) unless --accept-cost.

Every output folder is claimed before the work (drake_ibvs.files.OutputFolder): locked, refused if
it holds anything drake-ibvs did not write (named in one line), emptied of the previous command's
files (those its manifest, .drake-ibvs.json, lists); the command writes into a private temporary
folder inside it and renames each file into place at the end.
"""


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions kept as written; each option's default shown after its help, unless the
    help already says it or there is none (None, False)."""

    def _get_help_string(self, action):
        help_text = action.help or ""
        default = action.default
        if (
            "default" in help_text
            or default is None
            or default is False
            or default is argparse.SUPPRESS
        ):
            return help_text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return f"{help_text} (default: %(default)s)"
        return help_text


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors on one line (no usage dump) and exit status 2."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _ranged(text: str, name: str) -> str:
    """A help text with its option's range (``arguments.RANGES``)."""
    return f"{text}, in {arguments.range_text(name)}"


def _add_scenario_arguments(p, jacobian=True):
    p.add_argument("scenario", help="a built-in name or a YAML file")
    if jacobian:
        p.add_argument(
            "--jacobian",
            choices=[k.value for k in JacobianKind],
            help="override controller.jacobian",
        )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="change one scenario value (dotted key, YAML value); repeatable",
    )
    p.add_argument(
        "--max-steps",
        type=int,
        metavar="N",
        help="lift the cap on control steps (duration / period; default 10^6, plant steps 10 N; "
        f"{arguments.range_text('max_steps')})",
    )


# sweep_spec.ALL_SLICES' names (a test pins them equal), here so that --help imports no sweep_spec.
SLICE_NAMES = ("depth_roll", "lateral_tilt", "planar", "height_yaw")

# figure_style.FORMATS (a test pins them equal), here so that --help imports no plotting.
FIGURE_FORMATS = ("png", "svg", "pdf")


def _add_format_argument(p):
    p.add_argument(
        "--format",
        choices=FIGURE_FORMATS,
        default="png",
        help="the figures' file format (svg, pdf: vector, for papers)",
    )


def _add_json_argument(p) -> None:
    p.add_argument(
        "--json",
        action="store_true",
        help="the result as one JSON object on stdout (the file's content: summary.json, "
        "linearization.json, sweep.json, certificate.json; the list of scenarios); the human "
        "lines go to stderr",
    )


def _add_common_arguments(p) -> None:
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None if p.argument_default is None else argparse.SUPPRESS,
        help="progress bars on stderr (default: only on a terminal)",
    )
    p.add_argument("--debug", action="store_true", help="show the traceback of an internal error")
    p.add_argument(
        "--accept-cost",
        action="store_true",
        help="run a command estimated to need more than the budget (4 GiB of memory, or 1 h); "
        "without it such a command is refused before any work, with the estimate",
    )


def make_parser():
    parser = _Parser(prog="drake-ibvs", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"drake-ibvs {__version__}")
    # The options every command takes, accepted before the command (drake-ibvs -q simulate ...)
    # or after it: the subcommand's copies default to SUPPRESS, so they never overwrite a value
    # given before.
    _add_common_arguments(parser)
    common = argparse.ArgumentParser(add_help=False, argument_default=argparse.SUPPRESS)
    _add_common_arguments(common)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    kinds = [k.value for k in JacobianKind]

    p = sub.add_parser("simulate", parents=[common], help="run one scenario")
    _add_scenario_arguments(p)
    p.add_argument("--out", help="output folder (default: out/SCENARIO-JACOBIAN)")
    p.add_argument(
        "--meshcat-html",
        metavar="FILE",
        help="save a 3D replay (camera frame, path, target; the SCARA) as standalone HTML",
    )
    p.add_argument(
        "--save-frames",
        metavar="DIR",
        help="save rendered frames with the detected and desired features",
    )
    _add_format_argument(p)
    _add_json_argument(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("compare", parents=[common], help="run every Jacobian choice on a scenario")
    _add_scenario_arguments(p, jacobian=False)
    p.add_argument("--out", help="output folder (default: out/compare-SCENARIO)")
    _add_format_argument(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("linearize", parents=[common], help="linearise the closed loop at its goal")
    _add_scenario_arguments(p)
    p.add_argument("--out", help="output folder (default: out/linearize-SCENARIO-JACOBIAN)")
    _add_json_argument(p)
    p.set_defaults(func=cmd_linearize)

    p = sub.add_parser(
        "reproduce", parents=[common], help="the paper's simulation cases, figures and a report"
    )
    p.add_argument("--out", help="output folder (default: out/reproduce)")
    _add_format_argument(p)
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser(
        "sweep", parents=[common], help="basins of attraction: nonlinear runs over initial errors"
    )
    _add_scenario_arguments(p, jacobian=False)
    p.add_argument(
        "--slice",
        choices=["depth_roll", "lateral_tilt", "planar", "height_yaw", "random", "random_scara"],
        default="depth_roll",
        help="the initial errors: a 2-D slice (planar, height_yaw: for a 4-DoF SCARA), or random "
        "samples of all six components (random_scara: x, y, z, yaw)",
    )
    p.add_argument(
        "--grid", type=int, default=13, help=_ranged("points per axis of a slice", "grid")
    )
    p.add_argument("--samples", type=int, default=200, help=_ranged("random samples", "samples"))
    p.add_argument(
        "--seed", type=int, default=0, help=_ranged("seed of the random samples", "seed")
    )
    p.add_argument(
        "--jacobians",
        nargs="+",
        choices=kinds,
        default=["stereo", "mono_desired", "mono_mean"],
        metavar="KIND",
        help=f"the Jacobian choices to compare ({', '.join(kinds)})",
    )
    p.add_argument("--sensor", choices=["off", "on", "both"], default="both", help="finite sensor")
    p.add_argument(
        "--focal-factor",
        type=float,
        default=1.0,
        help=_ranged("assumed f / true f", "focal_factor"),
    )
    p.add_argument(
        "--baseline-factor",
        type=float,
        default=1.0,
        help=_ranged("assumed d / true d", "baseline_factor"),
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help=f"processes (default: one per core; {arguments.range_text('workers')})",
    )
    p.add_argument(
        "--batch",
        type=int,
        default=5000,  # sweep_spec.DEFAULT_BATCH
        help=_ranged("the most samples simulated together (one chunk)", "batch"),
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the chunks on a running Dask scheduler, e.g. tcp://HOST:8786 (needs the "
        "'distributed' extra; --workers is then ignored)",
    )
    p.add_argument(
        "--scheduler-timeout",
        type=float,
        default=SCHEDULER_TIMEOUT_S,
        metavar="SECONDS",
        help=_ranged(
            "how long to wait for the Dask scheduler to answer, and during the sweep for a "
            "worker or the scheduler; then the sweep stops, saves what finished (complete: "
            "false) and exits 1",
            "scheduler_timeout",
        ),
    )
    p.add_argument("--out", help="output folder (default: out/sweep-SCENARIO-SLICE)")
    _add_format_argument(p)
    _add_json_argument(p)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser(
        "analyse",
        parents=[common],
        help="stability analysis: linearisations, gain limits, eq. 18, basins",
    )
    p.add_argument("--out", help="output folder (default: out/analysis)")
    p.add_argument(
        "--grid", type=int, default=13, help=_ranged("points per axis of the sweeps", "grid")
    )
    p.add_argument("--samples", type=int, default=200, help=_ranged("random samples", "samples"))
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help=f"processes (default: one per core; {arguments.range_text('workers')})",
    )
    p.add_argument("--quick", action="store_true", help="coarser gain sweeps")
    p.add_argument(
        "--samples-6d",
        type=int,
        default=None,
        help="feasible random starts per Jacobian choice and image of the 6-D basin study "
        "(default 100000; 1000 with --quick)",
    )
    p.add_argument(
        "--samples-6d-noisy",
        type=int,
        default=None,
        help="feasible random starts per law (stereo, mono_desired, mono_estimated) of the 6-D "
        "basin study with the paper's 10 um image noise (default 10000; 200 with --quick)",
    )
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="the search budget of each certified region of attraction (s; default 120; with "
        f"--quick 2000 boxes under 600 s; {arguments.range_text('time_budget')})",
    )
    _add_format_argument(p)
    p.set_defaults(func=cmd_analyse)

    p = sub.add_parser(
        "certify",
        parents=[common],
        help="a certified region of attraction of the goal (a Lyapunov function and its level)",
    )
    _add_scenario_arguments(p)
    p.add_argument(
        "--degree",
        type=int,
        default=2,
        help="the Lyapunov function's degree: 2 (quadratic) or 4 (a quartic searched by a linear "
        "program over the quadratic certificate, which gets half the budgets, then proved)",
    )
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help=_ranged(
            "the proof's search budget (s; default 300, or a day with --max-boxes); rho is what "
            "it proved by then",
            "time_budget",
        ),
    )
    p.add_argument(
        "--max-boxes",
        type=int,
        default=None,
        help="a budget of boxes: with the same --workers, the same certificate on any machine, "
        f"however loaded ({arguments.range_text('max_boxes')}; default: the time budget alone)",
    )
    p.add_argument(
        "--check-samples",
        type=int,
        default=10_000,
        help=_ranged("runs from random starts inside the certified set", "check_samples"),
    )
    p.add_argument(
        "--slices",
        nargs="+",
        choices=list(SLICE_NAMES),
        help="the slices drawn (default: depth_roll lateral_tilt; planar height_yaw for a SCARA)",
    )
    p.add_argument(
        "--grid", type=int, default=21, help=_ranged("runs per axis of each slice figure", "grid")
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help=f"processes (default: up to 2; {arguments.range_text('workers')})",
    )
    p.add_argument("--out", help="output folder (default: out/certify-SCENARIO-JACOBIAN)")
    _add_format_argument(p)
    _add_json_argument(p)
    p.set_defaults(func=cmd_certify)

    p = sub.add_parser(
        "completion",
        parents=[common],
        help='print a shell completion script: eval "$(drake-ibvs completion bash)"',
    )
    p.add_argument("shell", choices=["bash", "zsh"], help="the shell")
    p.set_defaults(func=cmd_completion, parser=parser)  # the script is generated from it

    p = sub.add_parser("scenarios", parents=[common], help="list the built-in scenarios")
    _add_json_argument(p)
    p.set_defaults(func=cmd_scenarios)
    return parser
