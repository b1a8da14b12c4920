"""The drake-ibvs command line: simulate, compare, linearise and analyse IBVS loops.

  drake-ibvs simulate SCENARIO    one run: summary.json, trajectory.csv, scenario.yaml, figures
  drake-ibvs compare SCENARIO     every Jacobian choice on one scenario (the Fig. 5 / 6 analogue)
  drake-ibvs linearize SCENARIO   the closed loop linearised at its goal: linearization.json
  drake-ibvs reproduce            the paper's cases and experiment, figures and report.md
  drake-ibvs analyse              stability analysis: poles, gain limits, eq. 18, basins
  drake-ibvs sweep SCENARIO       one basin-of-attraction sweep
  drake-ibvs scenarios            the built-in scenarios

SCENARIO is a built-in name (drake-ibvs scenarios lists them) or a YAML file; --set KEY=VALUE
changes one value of it (dotted name, YAML value), e.g. --set controller.gain=2.0.

Results go to stdout, progress and errors to stderr. Exit status: 0 when the command ran (a
simulation that diverged ran: read summary.json's status), 1 for an internal error (one line;
--debug shows the traceback), 2 for invalid input (one line naming the field).
"""

import argparse
import dataclasses
import fcntl
import json
import sys
from pathlib import Path

from drake_ibvs.conventions import JacobianKind
from drake_ibvs.scenarios import ScenarioError, builtin_scenarios, load_scenario
from drake_ibvs.version import __version__

EXIT_OK = 0
EXIT_INTERNAL_ERROR = 1
EXIT_USAGE = 2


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


class _Console:
    """Where the command's messages go: results on stdout, progress on stderr."""

    def __init__(self, quiet: bool = False, progress: bool | None = None):
        self.quiet = quiet
        # Progress bars only on a terminal, unless asked for (--progress), never with --quiet.
        self.bars = (not quiet) and (sys.stderr.isatty() if progress is None else progress)

    def result(self, text: str) -> None:
        if not self.quiet:
            print(text, flush=True)

    def progress(self, text: str) -> None:
        if not self.quiet:
            print(text, file=sys.stderr, flush=True)


def _overrides(settings) -> dict:
    """{dotted key: YAML text} from ``--set KEY=VALUE`` arguments."""
    overrides = {}
    for setting in settings or ():
        key, sep, value = setting.partition("=")
        if not sep or not key.strip():
            raise ScenarioError("--set", f"must be KEY=VALUE (got {setting!r})")
        overrides[key.strip()] = value.strip()
    return overrides


def _load(args):
    max_steps = getattr(args, "max_steps", None)
    scenario = load_scenario(args.scenario, max_steps=max_steps)
    overrides = _overrides(getattr(args, "set", None))
    if getattr(args, "jacobian", None):
        overrides["controller.jacobian"] = args.jacobian
    return scenario.with_overrides(overrides, max_steps=max_steps) if overrides else scenario


# The most worker processes a command starts (a typo like --workers 1000 must not fork-bomb).
MAX_WORKERS = 64
LOCK_FILE = ".drake-ibvs.lock"


def _output_folder(path, console=None) -> Path:
    """The output folder, claimed for this command before any work: created, checked writable,
    locked (a second command into it fails at once), and emptied of the previous run's files
    (those its ``summary.json`` lists, the summary first: the folder never looks complete while a
    new run writes into it)."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock = open(out / LOCK_FILE, "w")  # noqa: SIM115 (held until the process ends)
    except OSError as e:
        raise ScenarioError("--out", f"cannot write to {out}: {e.strerror or e}") from None
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        lock.close()
        raise ScenarioError(
            "--out", f"{out} is in use by another drake-ibvs command (wait for it, or pick --out)"
        ) from None
    _HELD_LOCKS.append(lock)
    _remove_previous_run(out)
    return out


_HELD_LOCKS = []  # the lock files of this command's output folders, released when it ends


def _release_output_folders() -> None:
    while _HELD_LOCKS:
        _HELD_LOCKS.pop().close()  # closing the file releases its flock


def _remove_previous_run(out: Path) -> None:
    summary = out / "summary.json"
    try:
        listed = json.loads(summary.read_text()).get("files", [])
    except (OSError, ValueError, AttributeError):
        return
    summary.unlink(missing_ok=True)
    for name in listed:
        # Only plain file names inside the folder: a summary cannot make us delete elsewhere.
        if isinstance(name, str) and name == Path(name).name and name not in ("", ".", ".."):
            (out / name).unlink(missing_ok=True)


def cmd_simulate(args, console):
    from drake_ibvs.reporting.plotting import write_run_figures
    from drake_ibvs.reporting.records import write_run
    from drake_ibvs.simulation import simulate

    scenario = _load(args)
    if args.save_frames and scenario.camera.sensor is None:
        raise ScenarioError("camera.sensor", "--save-frames needs a finite sensor")
    out = _output_folder(args.out or f"out/{scenario.name}-{scenario.controller.jacobian}")
    result = simulate(scenario, max_steps=args.max_steps)
    figures = [path.name for path in write_run_figures(result, out, args.format)]
    write_run(result, out, extra_files=figures)
    reason = f" ({result.failure_reason})" if result.failure_reason else ""
    console.result(
        f"{scenario.name} [{result.jacobian}, {scenario.robot}]: {result.status.label}{reason} "
        f"after {result.steps} steps ({result.times[-1]:g} s), error "
        f"{result.initial_error_norm:.4g} -> {result.final_error_norm:.4g} m; wrote "
        f"{out}/summary.json, trajectory.csv, scenario.yaml, {', '.join(figures)}"
    )
    if args.meshcat_html:
        from drake_ibvs.reporting.meshcat_replay import record_html

        console.result(f"wrote {record_html(result, Path(args.meshcat_html))} (Meshcat recording)")
    if args.save_frames:
        from drake_ibvs.reporting.frames import save_frames

        frames = save_frames(result, Path(args.save_frames))
        console.result(f"wrote {len(frames)} frames in {args.save_frames}")


def cmd_compare(args, console):
    from drake_ibvs.reporting.plotting import plot_comparison
    from drake_ibvs.reporting.records import write_run
    from drake_ibvs.reporting.reproduce import run_all_jacobians

    scenario = _load(args)
    out = _output_folder(args.out or f"out/compare-{scenario.name}")
    results = run_all_jacobians(scenario, max_steps=args.max_steps)
    if scenario.controller.adaptive_gain is not None:
        # Side by side: each Jacobian with the constant gain, then with the adaptive one.
        constant = dataclasses.replace(
            scenario, controller=dataclasses.replace(scenario.controller, adaptive_gain=None)
        )
        constant_results = run_all_jacobians(constant, max_steps=args.max_steps)
        results = [run for pair in zip(constant_results, results, strict=True) for run in pair]
    for result in results:
        write_run(result, out / result.folder_name)
        converge = (
            ""
            if result.time_to_tolerance is None
            else f"  tolerance at {result.time_to_tolerance:.4g} s"
        )
        console.result(
            f"{result.folder_name:<28} {result.status.label:<20} steps {result.steps:>4}  "
            f"error {result.initial_error_norm:.4g} -> {result.final_error_norm:.4g} m{converge}"
        )
    files = plot_comparison(results, out, scenario.name, args.format)
    console.result(f"wrote {', '.join(str(f) for f in files)} and one folder per Jacobian in {out}")


def cmd_linearize(args, console):
    from drake_ibvs.stability.linearization import LinearizationError, linearize

    scenario = _load(args)
    out = _output_folder(
        args.out or f"out/linearize-{scenario.name}-{scenario.controller.jacobian}"
    )
    try:
        linear = linearize(scenario)
    except LinearizationError as e:
        raise ScenarioError("scenario", str(e)) from None
    data = {
        "scenario": scenario.name,
        "jacobian": scenario.controller.jacobian,
        "robot": scenario.robot,
        "at": "goal",
        **linear.to_dict(),
    }
    path = out / "linearization.json"
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    eigenvalues = ", ".join(
        f"{z.real:.6g}" + (f"{z.imag:+.6g}j" if abs(z.imag) > 1e-12 else "")
        for z in linear.eigenvalues
    )
    console.result(
        f"{scenario.name} [{scenario.controller.jacobian}, {scenario.robot}] at the goal, "
        f"{linear.method}, T = {linear.period:g} s: spectral radius "
        f"{linear.spectral_radius:.6g}; eigenvalues {eigenvalues}; wrote {path}"
    )


def cmd_reproduce(args, console):
    from drake_ibvs.reporting.reproduce import reproduce

    out = _output_folder(args.out or "out/reproduce")
    data = reproduce(out, progress=console.progress, figure_format=args.format)
    verdict = data["verdict"]
    console.result(f"claim: {verdict['claim']}")
    console.result(
        f"reproduced: {verdict['reproduced']} (stereo converges: {verdict['stereo_converges']}, "
        f"mono_desired diverges: {verdict['mono_desired_diverges']})"
    )
    experiment = data["experiment_verdict"]
    console.result(f"claim: {experiment['claim']}")
    console.result(
        f"confirmed: {experiment['confirmed']} (miscalibrated stereo run "
        f"{experiment['miscalibrated_status']}, final position error "
        f"{experiment['final_position_error'] * 1e3:.3g} mm)"
    )
    console.result(f"wrote {out}/report.md, {out}/reproduce.json and the figures")


def _check_counts(*named):
    """Each (option, value, low, high): an integer in [low, high] (None: the default)."""
    for name, value, low, high in named:
        if value is not None and not low <= value <= high:
            raise ScenarioError(name, f"must be an integer in [{low}, {high}] (got {value})")


EXIT_INTERRUPTED = {2: 130, 15: 143}  # SIGINT, SIGTERM: 128 + the signal's number


def _interrupted(signum, saved: str) -> SystemExit:
    """One line on stderr, and the exit status of an interrupted command (130 / 143)."""
    import signal

    print(f"drake-ibvs: interrupted ({signal.Signals(signum).name}): {saved}", file=sys.stderr)
    return SystemExit(EXIT_INTERRUPTED.get(int(signum), 128 + int(signum)))


def _dask_executor(address: str):
    """(client, executor) of a running Dask scheduler at ``address`` (tcp://HOST:PORT)."""
    if "://" not in address:
        raise ScenarioError(
            "--scheduler", f"must be an address like tcp://HOST:8786 (got {address!r})"
        )
    try:
        from dask.distributed import Client
    except ImportError:
        raise ScenarioError(
            "--scheduler", "needs dask.distributed: pip install 'drake-ibvs[distributed]'"
        ) from None
    try:
        client = Client(address, timeout=10, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        message = " ".join(str(e).split()) or type(e).__name__
        raise ScenarioError("--scheduler", f"cannot connect to {address}: {message}") from None
    return client, client.get_executor()


def cmd_sweep(args, console):
    from drake_ibvs.reporting.plotting import plot_sweep
    from drake_ibvs.reporting.records import write_scenario_yaml
    from drake_ibvs.stability.basins import (
        SENSOR_CHOICES,
        SweepInterrupted,
        SweepSpec,
        Terminated,
        run_sweep,
        save_sweep,
        terminate_as_exception,
    )

    _check_counts(
        ("--grid", args.grid, 2, 1000),
        ("--samples", args.samples, 1, 10_000_000),
        ("--workers", args.workers, 1, MAX_WORKERS),
        ("--batch", args.batch, 1, 100_000),
    )
    for name, value in (
        ("--focal-factor", args.focal_factor),
        ("--baseline-factor", args.baseline_factor),
    ):
        if not value > 0:
            raise ScenarioError(name, f"must be > 0 (got {value})")
    scenario = _load(args)
    sensors = SENSOR_CHOICES[args.sensor]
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
    client = executor = None
    try:
        with terminate_as_exception():
            if args.scheduler:  # before the output folder: a bad address leaves nothing behind
                client, executor = _dask_executor(args.scheduler)
            out = _output_folder(args.out or f"out/sweep-{scenario.name}-{args.slice}")
            try:
                result = run_sweep(
                    scenario,
                    spec,
                    workers=args.workers,
                    progress=console.bars,
                    executor=executor,
                    batch=args.batch,
                )
            except SweepInterrupted as e:
                if executor is not None:
                    executor.shutdown(wait=False)  # cancels this sweep's queued chunks
                files = save_sweep(e.result, out)
                total = len(e.result.points) * len(e.result.groups)
                raise _interrupted(
                    e.signum,
                    f"saved the {e.result.num_runs} of {total} runs that finished in "
                    f"{files[-1]} (complete: false)",
                ) from None
            files = save_sweep(result, out)
            # The base scenario, every default filled in: `drake-ibvs sweep DIR/scenario.yaml`.
            files.append(write_scenario_yaml(scenario, out / "scenario.yaml"))
            if not spec.is_random:
                files.append(plot_sweep(result, out / f"sweep.{args.format}"))
    except KeyboardInterrupt:
        raise _interrupted(2, "before the sweep ran or while saving it; nothing saved") from None
    except Terminated:
        raise _interrupted(15, "before the sweep ran or while saving it; nothing saved") from None
    finally:
        if client is not None:
            client.close()
    for kind, by_sensor in result.fractions().items():
        text = ", ".join(
            f"{k} {v['converged']:.1%} [{v['interval_95'][0]:.1%}, {v['interval_95'][1]:.1%}] "
            f"of {v['feasible']} feasible"
            if v["feasible"]
            else f"{k} no feasible start"
            for k, v in by_sensor.items()
        )
        console.result(f"{kind:<13} converged: {text}")
    console.result(
        f"{result.num_runs} runs ({result.trajectory_steps} trajectory steps) in "
        f"{result.elapsed:.1f} s ({result.throughput:.1f} runs/s, {result.executor}); wrote "
        f"{', '.join(str(f) for f in files)}"
    )


def cmd_analyse(args, console):
    from drake_ibvs.reporting.stability_report import analyse
    from drake_ibvs.stability.basins import (
        SweepInterrupted,
        Terminated,
        save_sweep,
        terminate_as_exception,
    )

    _check_counts(
        ("--grid", args.grid, 2, 1000),
        ("--samples", args.samples, 1, 10_000_000),
        ("--workers", args.workers, 1, MAX_WORKERS),
        ("--samples-6d", args.samples_6d, 1, 10_000_000),
        ("--samples-6d-noisy", args.samples_6d_noisy, 1, 10_000_000),
    )
    out = _output_folder(args.out or "out/analysis")

    def save_interrupted(signum, sweep=None):
        saved = []
        if sweep is not None:
            saved = [p.name for p in save_sweep(sweep, out, "interrupted_sweep")]
        marker = out / "analysis.json"
        marker.write_text(
            json.dumps({"complete": False, "interrupted_by": signum, "files": saved}, indent=2)
            + "\n"
        )
        what = f"the finished runs of the current sweep in {out / saved[-1]}, " if saved else ""
        return _interrupted(signum, f"saved {what}{marker} (complete: false)")

    try:
        with terminate_as_exception():
            data = analyse(
                out,
                grid=args.grid,
                samples=args.samples,
                workers=args.workers,
                quick=args.quick,
                progress=console.progress,
                samples_6d=args.samples_6d,
                figure_format=args.format,
                samples_6d_noisy=args.samples_6d_noisy,
            )
    except SweepInterrupted as e:
        raise save_interrupted(e.signum, e.result) from None
    except KeyboardInterrupt:
        raise save_interrupted(2) from None
    except Terminated:
        raise save_interrupted(15) from None
    for claim in data["claims"]:
        console.result(f"[{claim['verdict']}] {claim['claim']}")
    console.result(
        f"wrote {out}/report.md, {out}/analysis.json and the figures ({data['elapsed_s']:.0f} s)"
    )


def cmd_scenarios(args, console):
    for name in builtin_scenarios():
        console.result(f"{name:<26} {load_scenario(name).description}")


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
        help="lift the cap on control steps (duration / period; default 10^6, plant steps 10 N)",
    )


# plotting.FORMATS (a test pins them equal), here so that --help imports no plotting.
FIGURE_FORMATS = ("png", "svg", "pdf")


def _add_format_argument(p):
    p.add_argument(
        "--format",
        choices=FIGURE_FORMATS,
        default="png",
        help="the figures' file format (svg, pdf: vector, for papers)",
    )


def make_parser():
    parser = _Parser(prog="drake-ibvs", description=__doc__)
    parser.add_argument("--version", action="version", version=f"drake-ibvs {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    common.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bars on stderr (default: only on a terminal)",
    )
    common.add_argument(
        "--debug", action="store_true", help="show the traceback of an internal error"
    )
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
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("compare", parents=[common], help="run every Jacobian choice on a scenario")
    _add_scenario_arguments(p, jacobian=False)
    p.add_argument("--out", help="output folder (default: out/compare-SCENARIO)")
    _add_format_argument(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("linearize", parents=[common], help="linearise the closed loop at its goal")
    _add_scenario_arguments(p)
    p.add_argument("--out", help="output folder (default: out/linearize-SCENARIO-JACOBIAN)")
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
    p.add_argument("--grid", type=int, default=13, help="points per axis of a slice")
    p.add_argument("--samples", type=int, default=200, help="random samples")
    p.add_argument("--seed", type=int, default=0, help="seed of the random samples")
    p.add_argument(
        "--jacobians",
        nargs="+",
        choices=kinds,
        default=["stereo", "mono_desired", "mono_mean"],
        metavar="KIND",
        help=f"the Jacobian choices to compare ({', '.join(kinds)})",
    )
    p.add_argument("--sensor", choices=["off", "on", "both"], default="both", help="finite sensor")
    p.add_argument("--focal-factor", type=float, default=1.0, help="assumed f / true f")
    p.add_argument("--baseline-factor", type=float, default=1.0, help="assumed d / true d")
    p.add_argument("--workers", type=int, default=None, help="processes (default: one per core)")
    p.add_argument(
        "--batch",
        type=int,
        default=2000,  # basins.DEFAULT_BATCH
        help="the most samples simulated together (one chunk)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the chunks on a running Dask scheduler, e.g. tcp://HOST:8786 (needs the "
        "'distributed' extra; --workers is then ignored)",
    )
    p.add_argument("--out", help="output folder (default: out/sweep-SCENARIO-SLICE)")
    _add_format_argument(p)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser(
        "analyse",
        parents=[common],
        help="stability analysis: linearisations, gain limits, eq. 18, basins",
    )
    p.add_argument("--out", help="output folder (default: out/analysis)")
    p.add_argument("--grid", type=int, default=13, help="points per axis of the sweeps")
    p.add_argument("--samples", type=int, default=200, help="random samples")
    p.add_argument("--workers", type=int, default=None, help="processes (default: one per core)")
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
    _add_format_argument(p)
    p.set_defaults(func=cmd_analyse)

    p = sub.add_parser("scenarios", parents=[common], help="list the built-in scenarios")
    p.set_defaults(func=cmd_scenarios)
    return parser


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    console = _Console(quiet=args.quiet, progress=args.progress)
    try:
        return _run(args, console)
    finally:
        _release_output_folders()


def _run(args, console) -> int:
    try:
        args.func(args, console)
    except ScenarioError as e:
        print(f"drake-ibvs: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:  # a full disk, say: the folder itself was checked before the work
        print(f"drake-ibvs: error: {e.strerror or e}: {e.filename}", file=sys.stderr)
        return EXIT_INTERNAL_ERROR
    except Exception as e:  # noqa: BLE001 (one line, never a traceback by default)
        if args.debug:
            raise
        message = " ".join(str(e).split()) or type(e).__name__
        print(
            f"drake-ibvs: internal error: {type(e).__name__}: {message} (--debug shows where)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL_ERROR
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
