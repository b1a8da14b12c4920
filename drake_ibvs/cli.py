"""The drake-ibvs command line: simulate, compare, linearise and analyse IBVS loops.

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

import argparse
import contextlib
import dataclasses
import errno
import json
import os
import re
import socket
import stat
import sys
import threading
import time
from pathlib import Path

from drake_ibvs import arguments, files, interrupts
from drake_ibvs.arguments import ArgumentError
from drake_ibvs.conventions import JacobianKind
from drake_ibvs.errors import ScenarioError
from drake_ibvs.files import FolderError
from drake_ibvs.version import __version__

EXIT_OK = 0
EXIT_INTERNAL_ERROR = 1
EXIT_USAGE = 2
EXIT_STDOUT_CLOSED = 141  # 128 + SIGPIPE: what a tool that SIGPIPE ended returns (`| head`)
# The one-line errors of a user's mistake (exit 2), each naming its option or field.
USER_ERRORS = (ScenarioError, FolderError, ArgumentError)

LOCK_FILE = files.LOCK_FILE
# The resource budget: a command estimated (before any work, from the scenario and the options:
# points x steps x samples, pixels) to need more memory or time than this is refused (exit 2, the
# estimate in the message); --accept-cost runs it anyway.
MEMORY_BUDGET_BYTES = 4 * 2**30
TIME_BUDGET_S = 3600.0
_SAY_ESTIMATE_S = 60.0  # an accepted command estimated to take longer says so first
# The most worker processes a command starts (a typo like --workers 1000 must not fork-bomb).
MAX_WORKERS = arguments.RANGES["workers"][1]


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

    def __init__(self, quiet: bool = False, progress: bool | None = None, json_out=False):
        self.quiet = quiet
        # With --json the one object is stdout's only content; the human lines go to stderr.
        self.json = json_out
        # Progress bars only on a terminal, unless asked for (--progress), never with --quiet.
        self.bars = (not quiet) and (sys.stderr.isatty() if progress is None else progress)

    def result(self, text: str) -> None:
        if self.json:
            if not self.quiet:
                _say(text)
            return
        if not self.quiet:
            self._print(text)

    def emit(self, obj) -> None:
        """With --json: ``obj`` as one JSON document on stdout (even with --quiet: it is the
        result a script asked for)."""
        if self.json:
            self._print(json.dumps(obj, indent=2, allow_nan=False))

    def _print(self, text: str) -> None:
        try:
            print(_encodable(text, sys.stdout), flush=True)
        except (BrokenPipeError, ValueError):  # its reader has gone (`| head`), or closed
            _detach_stdout()
            raise _StdoutClosed() from None
        except OSError as e:  # a full device
            _detach_stdout()
            raise OSError(e.errno, e.strerror, "stdout") from None

    def progress(self, text: str) -> None:
        if not self.quiet:
            _say(text)


class _StdoutClosed(Exception):
    """stdout's reader has gone (``drake-ibvs scenarios | head -1``): the command stops quietly,
    exit status 141 (``EXIT_STDOUT_CLOSED``), as a tool that SIGPIPE ended."""


def _detach_stdout() -> None:
    """stdout pointed at /dev/null, so that the interpreter's last flush prints nothing."""
    with contextlib.suppress(Exception):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def _say(text: str) -> None:
    """One line on stderr, in any encoding (``errors="replace"``); a stderr that cannot take it
    (a full device, a closed pipe) never changes the command's exit status."""
    with contextlib.suppress(OSError, ValueError):
        print(_encodable(text, sys.stderr), file=sys.stderr, flush=True)


def _encodable(text: str, stream) -> str:
    """``text`` as ``stream`` can print it (a path that is not UTF-8 never ends the command)."""
    encoding = getattr(stream, "encoding", None) or "utf-8"
    try:
        return text.encode(encoding, "backslashreplace").decode(encoding, "replace")
    except LookupError:  # an encoding Python does not know
        return text.encode("ascii", "backslashreplace").decode("ascii", "replace")


def _one_line(text: str) -> str:
    """``text`` on one line: control characters (a newline in a path) shown escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


def _shown(value, limit: int = 80) -> str:
    """A value the user typed, as a message shows it (quoted, short, on one line)."""
    text = repr(value[: limit + 1] if isinstance(value, str) else value)
    return _one_line(text if len(text) <= limit else text[: limit - 3] + "...")


class _CommandFailed(Exception):
    """A command that could not finish and saved what it could (a sweep whose Dask cluster or
    worker was lost): its one line (exit 1); ``__cause__`` is shown with ``--debug``."""


class _Stopped(BaseException):
    """An interrupted command that saved what finished: ``signum``, and ``saved`` (the message's
    end, ``saved ... (complete: false)``)."""

    def __init__(self, signum: int, saved: str):
        super().__init__(saved)
        self.signum = int(signum)
        self.saved = saved


def _is_interrupt(error: BaseException) -> bool:
    """A signal's exception: ``KeyboardInterrupt``, ``interrupts.Interrupted``, ``_Stopped`` or
    the sweeps' ``Terminated``."""
    if isinstance(error, (KeyboardInterrupt, interrupts.Interrupted, _Stopped)):
        return True
    pool = sys.modules.get("drake_ibvs.stability.pool")
    return pool is not None and isinstance(error, pool.Terminated)


class _Session:
    """The output folders one command claimed: released (and their temporary files removed, if
    not committed) when it ends, however it ends."""

    def __init__(self):
        self.folders = []

    def claim(self, path, option: str = "--out", command: str = "") -> files.OutputFolder:
        held = {f.lock_identity for f in self.folders if f.lock_identity is not None}
        folder = files.OutputFolder.claim(path, option, command=command, held=held)
        self.folders.append(folder)
        return folder

    def real_name(self, filename) -> str | None:
        for folder in self.folders:
            name = folder.real_name(filename)
            if name is not None:
                return name
        return None

    def newest_file(self) -> str | None:
        for folder in reversed(self.folders):
            name = folder.newest_file()
            if name is not None:
                return name
        return None

    def saved(self) -> str:
        """What an interrupted command leaves: the folders it committed, or nothing."""
        done = [str(f.path) for f in self.folders if f.committed]
        return f"after saving {', '.join(done)}" if done else "nothing saved"

    def close(self) -> None:
        with interrupts.deferred():
            while self.folders:
                self.folders.pop().close()


# A line break of any kind (YAML's and Python's): a --set value is one line.
_LINE_BREAK = re.compile("[\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]")


def _overrides(settings) -> dict:
    """{dotted key: YAML text} from ``--set KEY=VALUE`` arguments: one key, one value, each on
    one line, each key once."""
    overrides = {}
    for setting in settings or ():
        key, sep, value = setting.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ScenarioError("--set", f"must be KEY=VALUE (got {_shown(setting)})")
        if _LINE_BREAK.search(setting):
            raise ScenarioError(
                "--set",
                f"{_shown(key)} must be one line, KEY=VALUE (a line break would start another "
                f"key; got {_shown(setting)})",
            )
        if key in overrides:
            raise ScenarioError("--set", f"{_shown(key)} is set twice (set each key once)")
        overrides[key] = value.strip()
    return overrides


def _load(args):
    max_steps = arguments.check("max_steps", getattr(args, "max_steps", None))
    try:
        from drake_ibvs.scenarios import load_scenario

        scenario = load_scenario(args.scenario, max_steps=max_steps)
    except ScenarioError:
        raise
    except (OSError, ValueError) as e:  # a name the file system refuses (too long, a NUL)
        reason = getattr(e, "strerror", None) or " ".join(str(e).split())
        raise ScenarioError("scenario", f"cannot read {_shown(args.scenario)}: {reason}") from None
    overrides = _overrides(getattr(args, "set", None))
    if getattr(args, "jacobian", None):
        overrides["controller.jacobian"] = args.jacobian
    return scenario.with_overrides(overrides, max_steps=max_steps) if overrides else scenario


def _path(value, option: str) -> Path | None:
    """A path option's value, refused (exit 2) if no file system could take it."""
    if value is None:
        return None
    if value == "":
        raise ScenarioError(option, "must not be empty")
    if "\x00" in value:
        raise ScenarioError(option, f"must not contain a NUL character (got {_shown(value)})")
    try:
        os.lstat(value)
    except OSError as e:
        if e.errno in (errno.ENAMETOOLONG, errno.ELOOP, errno.EILSEQ):
            raise ScenarioError(option, f"{_shown(value)}: {e.strerror or e}") from None
    return Path(value)


def _where(path: Path, folder: Path) -> str | None:
    """Where ``path`` is relative to ``folder``: ``same``, ``direct`` (a direct child),
    ``deep`` (further inside), ``contains`` (folder is inside path), or None (apart)."""
    p, f = os.path.realpath(path), os.path.realpath(folder)
    if p == f:
        return "same"
    if os.path.dirname(p) == f:
        return "direct"
    if p.startswith(f + os.sep):
        return "deep"
    if f.startswith(p + os.sep):
        return "contains"
    return None


def _check_replay(html: Path, out: Path) -> str | None:
    """Where ``--meshcat-html`` goes: ``direct`` (a file of the output folder, named NAME.html)
    or None (a file elsewhere: absent, or a regular file it replaces, in a writable folder)."""
    where = _where(html, out)
    if where == "direct":
        if not (html.name.endswith(".html") and files.is_known_file_name(html.name)):
            raise ScenarioError(
                "--meshcat-html",
                f"inside --out the replay must be named NAME.html (letters, digits, . _ -; got "
                f"{_shown(html.name)})",
            )
        return where
    if where is not None:
        raise ScenarioError(
            "--meshcat-html", f"must be a file directly in --out ({out}), or outside it"
        )
    if files.is_known_file_name(html.name) and not html.name.endswith(".html"):
        raise ScenarioError(
            "--meshcat-html",
            f"{_shown(html.name)} is a name drake-ibvs gives its own results: name the replay "
            "NAME.html",
        )
    if os.path.lexists(Path(os.path.abspath(html)).parent / files.MANIFEST_FILE):
        raise ScenarioError(
            "--meshcat-html",
            f"{html.parent} is another drake-ibvs output folder: put the replay in --out "
            f"({out}), or outside any output folder",
        )
    with contextlib.suppress(FileNotFoundError):
        mode = os.lstat(html).st_mode
        if not stat.S_ISREG(mode):
            raise ScenarioError(
                "--meshcat-html",
                f"{html} is {files.kind_of(mode)}: give a regular file's path (it is replaced)",
            )
    existing = Path(os.path.abspath(html)).parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise ScenarioError("--meshcat-html", f"cannot write in {existing}")
    return None


def _check_frames(frames: Path, out: Path) -> str | None:
    """Where ``--save-frames`` goes: ``direct`` (a subfolder of the output folder) or None (a
    folder of its own, claimed as the output folder is)."""
    where = _where(frames, out)
    if where == "direct" and files.is_known_file_name(frames.name):
        raise ScenarioError(
            "--save-frames",
            f"{_shown(frames.name)} is a name drake-ibvs gives its own results: name the frames' "
            "folder otherwise (frames, say)",
        )
    if where == "direct" and not files.is_known_folder_name(frames.name):
        raise ScenarioError(
            "--save-frames",
            f"inside --out the folder must be named with letters, digits, . _ - (got "
            f"{_shown(frames.name)})",
        )
    if where in ("same", "deep", "contains"):
        raise ScenarioError(
            "--save-frames",
            f"must be a folder directly in --out ({out}) or apart from it (got {_shown(str(frames))})",
        )
    return where


def _within_budget(estimate, args, console, what: str) -> None:
    """Refuses (exit 2, naming the estimate and --accept-cost) a command whose estimate is above
    the budget, unless --accept-cost; says the estimate of a long one on stderr."""
    from drake_ibvs.stability.costs import _bytes_text, _seconds_text

    over = []
    if estimate.memory_bytes > MEMORY_BUDGET_BYTES:
        over.append(f"memory (budget {_bytes_text(MEMORY_BUDGET_BYTES)})")
    if estimate.seconds > TIME_BUDGET_S:
        over.append(f"time (budget {_seconds_text(TIME_BUDGET_S)})")
    if over and not getattr(args, "accept_cost", False):
        raise ArgumentError(
            "--accept-cost",
            f"{what} is estimated to need {estimate.text()} ({estimate.basis}), above the "
            f"{' and '.join(over)}: make it smaller, or pass --accept-cost to run it anyway",
        )
    if over or estimate.seconds > _SAY_ESTIMATE_S:
        console.progress(f"estimate: {what} needs {estimate.text()} ({estimate.basis})")


def cmd_simulate(args, console, session):
    from drake_ibvs.reporting.plotting import write_run_figures
    from drake_ibvs.reporting.records import write_run
    from drake_ibvs.simulation import simulate
    from drake_ibvs.stability.costs import estimate_run

    scenario = _load(args)
    if args.save_frames and scenario.camera.sensor is None:
        raise ScenarioError("camera.sensor", "--save-frames needs a finite sensor")
    _within_budget(estimate_run(scenario), args, console, "this run")
    out_path = _path(args.out, "--out") or Path(
        f"out/{scenario.name}-{scenario.controller.jacobian}"
    )
    html = _path(args.meshcat_html, "--meshcat-html")
    frames = _path(args.save_frames, "--save-frames")
    html_where = _check_replay(html, out_path) if html else None
    frames_where = _check_frames(frames, out_path) if frames else None
    out = session.claim(out_path, "--out", "simulate")
    frames_folder = None
    if frames is not None and frames_where is None:
        frames_folder = session.claim(frames, "--save-frames", "simulate --save-frames")
    with _runs_bar(
        console, scenario, 1, f"{scenario.name} [{scenario.controller.jacobian}]"
    ) as each:
        progress = None if each is None else each(scenario)
        result = simulate(scenario, max_steps=args.max_steps, progress=progress)
    figures = [path.name for path in write_run_figures(result, out.staging, args.format)]
    extra = []
    if html is not None and html_where == "direct":
        from drake_ibvs.reporting.meshcat_replay import record_html

        record_html(result, out.staging / html.name)
        extra.append(html.name)
    frame_paths = []
    if frames is not None:
        from drake_ibvs.reporting.frames import save_frames

        target = out.staging / frames.name if frames_where == "direct" else frames_folder.staging
        frame_paths = save_frames(result, target)
    write_run(result, out.staging, extra_files=figures + extra)
    out.commit()
    reason = f" ({result.failure_reason})" if result.failure_reason else ""
    console.result(
        f"{scenario.name} [{result.jacobian}, {scenario.robot}]: {result.status.label}{reason} "
        f"after {result.steps} steps ({result.times[-1]:g} s), error "
        f"{result.initial_error_norm:.4g} -> {result.final_error_norm:.4g} m; wrote "
        f"{out.path}/summary.json, trajectory.csv, scenario.yaml, {', '.join(figures + extra)}"
    )
    if html is not None:
        if html_where is None:
            from drake_ibvs.reporting.meshcat_replay import record_html

            record_html(result, html)
        console.result(f"wrote {html} (Meshcat recording)")
    if frames is not None:
        if frames_folder is not None:
            frames_folder.commit()
        console.result(f"wrote {len(frame_paths)} frames in {frames}")
    console.emit(json.loads((out.path / "summary.json").read_text()))


@contextlib.contextmanager
def _runs_bar(console, scenario, runs: int, desc: str):
    """One progress bar (tqdm, on stderr, when the console shows bars) over the control steps of
    ``runs`` runs of ``scenario``'s duration: yields a factory of ``simulate``'s ``progress``
    callback, one call per run (``run_all_jacobians`` takes it), or None without a bar."""
    if not console.bars:
        yield None
        return
    import tqdm

    period = scenario.controller.period
    steps = round(scenario.duration / period)
    with tqdm.tqdm(total=runs * steps, unit="step", desc=desc, file=sys.stderr, leave=False) as bar:
        started = []

        def each(run):
            done = len(started) * steps  # a run that stopped early still counts whole
            started.append(run)
            bar.update(done - bar.n)

            def advanced(t, horizon):
                bar.update(done + round(t / period) - bar.n)

            if runs > 1:
                bar.set_postfix_str(run.controller.jacobian)
            return advanced

        yield each


def cmd_compare(args, console, session):
    from drake_ibvs.conventions import JacobianKind as _Kinds
    from drake_ibvs.reporting.plotting import plot_comparison
    from drake_ibvs.reporting.records import write_run
    from drake_ibvs.stability.costs import estimate_run
    from drake_ibvs.studies.reproduction import run_all_jacobians

    scenario = _load(args)
    runs = len(_Kinds) * (2 if scenario.controller.adaptive_gain is not None else 1)
    _within_budget(estimate_run(scenario, runs), args, console, "this comparison")
    out = session.claim(
        _path(args.out, "--out") or Path(f"out/compare-{scenario.name}"), "--out", "compare"
    )
    with _runs_bar(console, scenario, runs, f"compare {scenario.name}") as each:
        results = run_all_jacobians(scenario, max_steps=args.max_steps, progress=each)
        if scenario.controller.adaptive_gain is not None:
            # Side by side: each Jacobian with the constant gain, then with the adaptive one.
            constant = dataclasses.replace(
                scenario, controller=dataclasses.replace(scenario.controller, adaptive_gain=None)
            )
            constant_results = run_all_jacobians(constant, max_steps=args.max_steps, progress=each)
            results = [run for pair in zip(constant_results, results, strict=True) for run in pair]
    for result in results:
        write_run(result, out.staging / result.folder_name)
    figures = [
        Path(f).name for f in plot_comparison(results, out.staging, scenario.name, args.format)
    ]
    out.commit()
    for result in results:
        converge = (
            ""
            if result.time_to_tolerance is None
            else f"  tolerance at {result.time_to_tolerance:.4g} s"
        )
        console.result(
            f"{result.folder_name:<28} {result.status.label:<20} steps {result.steps:>4}  "
            f"error {result.initial_error_norm:.4g} -> {result.final_error_norm:.4g} m{converge}"
        )
    written = ", ".join(str(out.path / name) for name in figures)
    console.result(f"wrote {written} and one folder per Jacobian in {out.path}")


def cmd_linearize(args, console, session):
    from drake_ibvs.reporting.records import write_text_atomically
    from drake_ibvs.stability.linearization import LinearizationError, linearize

    scenario = _load(args)
    out = session.claim(
        _path(args.out, "--out")
        or Path(f"out/linearize-{scenario.name}-{scenario.controller.jacobian}"),
        "--out",
        "linearize",
    )
    if console.bars:  # asked for (--progress) or on a terminal: a line, it takes seconds
        console.progress(f"linearize: {scenario.name} [{scenario.controller.jacobian}] at the goal")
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
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    write_text_atomically(out.staging / "linearization.json", text)
    out.commit()
    eigenvalues = ", ".join(
        f"{z.real:.6g}" + (f"{z.imag:+.6g}j" if abs(z.imag) > 1e-12 else "")
        for z in linear.eigenvalues
    )
    console.result(
        f"{scenario.name} [{scenario.controller.jacobian}, {scenario.robot}] at the goal, "
        f"{linear.method}, T = {linear.period:g} s: spectral radius "
        f"{linear.spectral_radius:.6g}; eigenvalues {eigenvalues}; wrote "
        f"{out.path / 'linearization.json'}"
    )
    console.emit(data)


def cmd_reproduce(args, console, session):
    from drake_ibvs.studies.reproduction import reproduce

    out = session.claim(_path(args.out, "--out") or Path("out/reproduce"), "--out", "reproduce")
    data = reproduce(out.staging, progress=console.progress, figure_format=args.format)
    out.commit()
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
    console.result(f"wrote {out.path}/report.md, {out.path}/reproduce.json and the figures")


def _check_arguments(args, *names) -> None:
    """Each named option of ``args`` checked against ``arguments.RANGES`` (exit 2)."""
    for name in names:
        arguments.check(name, getattr(args, name))


# What a sweep's options change in each group's scenario: a refusal names the option.
_SWEEP_FIELDS = {
    "calibration.focal_length": "--focal-factor",
    "calibration.baseline": "--baseline-factor",
    "camera.sensor": "--sensor",
}


def _check_sweep(scenario, spec, max_steps) -> None:
    """Validates every (Jacobian, sensor) group's scenario of the sweep before any work: what
    ``--focal-factor``, ``--baseline-factor`` and ``--sensor`` make of the base is refused
    naming the option."""
    from drake_ibvs.scenarios import validate
    from drake_ibvs.stability.sweep_spec import group_scenario

    for kind in spec.jacobians:
        for sensor in spec.sensors:
            try:
                validate(group_scenario(scenario, spec, kind, sensor), max_steps=max_steps)
            except ScenarioError as e:
                option = next(
                    (o for f, o in _SWEEP_FIELDS.items() if e.field.split("[")[0].startswith(f)),
                    None,
                )
                if option is None:
                    raise
                raise ScenarioError(option, f"makes {e}") from None


@contextlib.contextmanager
def _step_cap(max_steps):
    """``LIMITS.max_steps`` set to ``--max-steps`` while inside (a sweep's samples, in this
    process and in its pool's workers, validate against it)."""
    from drake_ibvs.scenarios import LIMITS

    if max_steps is None:
        yield
        return
    previous = LIMITS.max_steps
    LIMITS.max_steps = max_steps
    try:
        yield
    finally:
        LIMITS.max_steps = previous


_ADDRESS = re.compile(r"(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):([0-9]{1,5})")


def _scheduler_address(address: str) -> tuple:
    """(scheme, host, port) of a ``--scheduler`` address, or a one-line refusal (exit 2)."""
    match = _ADDRESS.fullmatch(address)
    if match is None or not 1 <= int(match[3]) <= 65535:
        raise ScenarioError(
            "--scheduler",
            "must be an address like tcp://HOST:8786 (tcp or tls, a host, a port in 1..65535; "
            f"got {_shown(address)})",
        )
    return match[1], match[2].strip("[]"), int(match[3])


def _discard_client(client) -> None:
    """A ``Client`` whose start failed, made inert: its ``__del__`` would otherwise wait 20 s
    and print a traceback after the command's one line."""
    with contextlib.suppress(Exception):
        client.status = "closed"
    with contextlib.suppress(Exception):
        client._loop_runner.stop()


# How long a sweep waits for a Dask cluster (--scheduler-timeout): for the scheduler to answer
# when connecting, and, while the sweep runs, for a worker (a cluster with none, its workers all
# lost) or for the scheduler again (lost, or not answering). Then it stops, saves what finished
# (complete: false) and exits 1.
SCHEDULER_TIMEOUT_S = 60.0
_RPC_TIMEOUT_S = 5.0  # one question to the scheduler while the sweep runs


def _probe_scheduler(address: str, scheme: str, host: str, port: int, timeout: float) -> None:
    """Refuses at once an address nothing listens on, and within ``timeout`` one that does not
    greet as a Dask scheduler does (over tcp it speaks first: its handshake)."""
    try:
        with socket.create_connection((host, port), timeout=timeout) as probe:
            if scheme == "tcp":
                probe.settimeout(timeout)
                if not probe.recv(1):
                    raise ScenarioError(
                        "--scheduler", f"{address} closed the connection: not a Dask scheduler"
                    )
    except TimeoutError:
        raise ScenarioError(
            "--scheduler",
            f"{address} did not answer as a Dask scheduler within {timeout:g} s "
            "(--scheduler-timeout)",
        ) from None
    except OSError as e:
        reason = e.strerror or " ".join(str(e).split()) or type(e).__name__
        raise ScenarioError("--scheduler", f"cannot connect to {address}: {reason}") from None


def _quiet_distributed(debug: bool) -> None:
    """distributed's own log lines (a traceback when its scheduler goes away) off stderr: the
    command says what happened in one line (``--debug`` keeps them)."""
    if debug:
        return
    import logging

    for name in ("distributed", "tornado", "asyncio", "dask", "bokeh"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 10)
    for name in list(logging.root.manager.loggerDict):
        if name.split(".")[0] in ("distributed", "tornado", "dask", "bokeh"):
            logging.getLogger(name).setLevel(logging.CRITICAL + 10)


def _dask_executor(address: str, timeout: float = SCHEDULER_TIMEOUT_S, debug: bool = False):
    """(client, executor) of a running Dask scheduler at ``address`` (tcp://HOST:PORT); the
    connection bounded by ``timeout`` (a server that greets and never answers included: the
    client's own timeout does not bound that)."""
    scheme, host, port = _scheduler_address(address)
    try:
        from dask.distributed import Client
    except ImportError:
        raise ScenarioError(
            "--scheduler", "needs dask.distributed: pip install 'drake-ibvs[distributed]'"
        ) from None
    _quiet_distributed(debug)
    _probe_scheduler(address, scheme, host, port, timeout)
    client = Client.__new__(Client)
    outcome = {}

    def connect():
        try:
            client.__init__(address, timeout=timeout, set_as_default=False)
        except BaseException as e:  # noqa: BLE001 - reported by the main thread
            outcome["error"] = e
        else:
            outcome["ok"] = True

    thread = threading.Thread(target=connect, name="drake-ibvs-dask-connect", daemon=True)
    with interrupts.deferred():  # never a thread left half started
        thread.start()
    started = time.monotonic()
    while thread.is_alive() and time.monotonic() < started + timeout:
        thread.join(0.2)  # a signal handler runs between joins
    if thread.is_alive() or "ok" not in outcome:
        _discard_client(client)
        error = outcome.get("error")
        if error is not None and not isinstance(error, Exception):
            raise error
        # The client's own timeout ends in odd errors (an UnboundLocalError, measured with
        # distributed 2026.11): past the timeout, the server did not answer.
        if error is None or time.monotonic() - started >= 0.9 * timeout:
            message = (
                f"did not answer as a Dask scheduler within {timeout:g} s (--scheduler-timeout)"
            )
        else:
            message = " ".join(str(error).split()) or type(error).__name__
        raise ScenarioError("--scheduler", f"cannot connect to {address}: {message}") from None
    return client, client.get_executor()


class _DaskWatch:
    """``run_sweep``'s ``watch`` on a Dask cluster: a text once the cluster has had no running
    worker, or the scheduler has not answered, for ``timeout`` seconds."""

    def __init__(self, client, address: str, timeout: float):
        self.client, self.address, self.timeout = client, address, timeout
        self.since = time.monotonic()  # the last time the cluster could run a chunk
        self.problem = None

    def check(self) -> str | None:
        """What is wrong with the cluster now (None: a worker is running)."""
        if getattr(self.client, "status", None) != "running":
            return f"lost the Dask scheduler at {self.address}"
        try:
            info = self.client.sync(
                self.client.scheduler.identity,
                n_workers=-1,
                callback_timeout=min(_RPC_TIMEOUT_S, self.timeout),
            )
        except Exception:  # noqa: BLE001 - a scheduler gone, or not answering
            return f"the Dask scheduler at {self.address} does not answer"
        workers = (info or {}).get("workers") or {}
        if not any(w.get("status", "running") == "running" for w in workers.values()):
            return f"no Dask worker at {self.address}"
        return None

    def __call__(self) -> str | None:
        self.problem = self.check()
        if self.problem is None:
            self.since = time.monotonic()
            return None
        waited = time.monotonic() - self.since
        if waited < self.timeout:
            return None
        return f"{self.problem} for {waited:.0f} s (--scheduler-timeout {self.timeout:g})"

    def explain(self, reason: str) -> str:
        """A chunk's failure, told as the cluster's when that is its cause (a scheduler lost
        cancels every task)."""
        problem = self.problem if self.problem is not None else self.check()
        if problem is not None and problem not in reason:
            return f"{problem} ({reason})"
        return reason


def _close_client(client) -> None:
    """Closes the client within seconds, whatever its scheduler's state."""

    def close():
        with contextlib.suppress(BaseException):
            client.close(timeout=5)

    thread = threading.Thread(target=close, name="drake-ibvs-dask-close", daemon=True)
    with contextlib.suppress(BaseException):
        thread.start()
        thread.join(7)
    _discard_client(client)


def cmd_sweep(args, console, session):
    from drake_ibvs.reporting.records import write_scenario_yaml
    from drake_ibvs.reporting.sweep_figures import plot_sweep
    from drake_ibvs.scenarios import LIMITS
    from drake_ibvs.stability.basins import SweepFailed, SweepInterrupted, run_sweep
    from drake_ibvs.stability.costs import estimate_sweep
    from drake_ibvs.stability.pool import default_workers, terminate_as_exception
    from drake_ibvs.stability.sweep_result import save_sweep
    from drake_ibvs.stability.sweep_spec import SENSOR_CHOICES, SweepSpec

    _check_arguments(
        args,
        "grid",
        "samples",
        "seed",
        "workers",
        "batch",
        "focal_factor",
        "baseline_factor",
        "scheduler_timeout",
    )
    if args.scheduler:
        _scheduler_address(args.scheduler)
        if args.max_steps is not None and args.max_steps > LIMITS.max_steps:
            raise ScenarioError(
                "--max-steps",
                f"cannot lift the step cap of a Dask cluster's workers (they validate with "
                f"{LIMITS.max_steps}); run without --scheduler",
            )
    scenario = _load(args)
    spec = SweepSpec(
        slice=args.slice,
        grid=args.grid,
        samples=args.samples,
        seed=args.seed,
        jacobians=tuple(args.jacobians),
        sensors=SENSOR_CHOICES[args.sensor],
        focal_factor=args.focal_factor,
        baseline_factor=args.baseline_factor,
    )
    _check_sweep(scenario, spec, args.max_steps)
    workers = args.workers or default_workers()
    _within_budget(
        estimate_sweep(
            scenario,
            spec,
            workers=None if args.scheduler else workers,
            batch=args.batch,
            streamed=True,
        ),
        args,
        console,
        "this sweep",
    )
    out_path = _path(args.out, "--out") or Path(f"out/sweep-{scenario.name}-{args.slice}")
    client = executor = watch = None
    timeout = args.scheduler_timeout
    try:
        with _step_cap(args.max_steps), terminate_as_exception():
            if args.scheduler:  # before the output folder: a bad address leaves nothing behind
                client, executor = _dask_executor(args.scheduler, timeout, args.debug)
                watch = _DaskWatch(client, args.scheduler, timeout)
            out = session.claim(out_path, "--out", "sweep")
            try:
                result = run_sweep(
                    scenario,
                    spec,
                    workers=args.workers,
                    progress=console.bars,
                    executor=executor,
                    batch=args.batch,
                    watch=watch,
                    notify=lambda text: console.progress(f"sweep: {text}"),
                    scratch=out.staging,  # a large sweep's arrays: unnamed files, on disk
                )
            except SweepFailed as e:
                if executor is not None:
                    executor.shutdown(wait=False)  # cancels this sweep's queued chunks
                reason = watch.explain(e.reason) if watch is not None else e.reason
                save_sweep(e.result, out.staging)
                out.commit()
                total = len(e.result.points) * len(e.result.groups)
                raise _CommandFailed(
                    f"{reason}: saved the {e.result.num_runs} of {total} runs that finished in "
                    f"{out.path / 'sweep.json'} (complete: false)"
                ) from e.__cause__
            except SweepInterrupted as e:
                if executor is not None:
                    executor.shutdown(wait=False)  # cancels this sweep's queued chunks
                save_sweep(e.result, out.staging)
                out.commit()
                total = len(e.result.points) * len(e.result.groups)
                raise _Stopped(
                    interrupts.received() or e.signum,
                    f"saved the {e.result.num_runs} of {total} runs that finished in "
                    f"{out.path / 'sweep.json'} (complete: false)",
                ) from None
            names = [p.name for p in save_sweep(result, out.staging)]
            # The base scenario, every default filled in: `drake-ibvs sweep DIR/scenario.yaml`.
            names.append(write_scenario_yaml(scenario, out.staging / "scenario.yaml").name)
            names.append(plot_sweep(result, out.staging / f"sweep.{args.format}").name)
            out.commit()
    finally:
        if client is not None:
            _close_client(client)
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
        f"{', '.join(str(out.path / name) for name in names)}"
    )
    console.emit(json.loads((out.path / "sweep.json").read_text()))


_FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def _parses(path: Path) -> bool:
    try:
        json.loads(path.read_bytes())
    except (OSError, ValueError):
        return False
    return True


def _complete(path: Path) -> bool:
    """Whether a staged file of an interrupted analysis is known to be whole: a figure (written
    atomically), a JSON file that parses, a sweep's CSV or NPZ whose JSON (written last) parses,
    an example scenario whose study's JSON parses. Anything else (report.md) is dropped."""
    if path.suffix in _FIGURE_SUFFIXES:
        return True
    if path.suffix == ".json":
        return _parses(path)
    if path.suffix in (".csv", ".npz"):
        return _parses(path.with_suffix(".json"))
    if path.name.endswith(".scenario.yaml"):
        return _parses(path.parent.parent / f"{path.parent.name.removesuffix('_examples')}.json")
    return False


def _analyse_estimate(args):
    """The cost of analyse's two 6-D studies, its largest stages (``costs.estimate_sweep``):
    the starts of each Jacobian choice and image, and of each law with and without noise."""
    from drake_ibvs.scenarios import load_scenario
    from drake_ibvs.stability import noisy_basins
    from drake_ibvs.stability.costs import Estimate, estimate_sweep
    from drake_ibvs.stability.pool import default_workers
    from drake_ibvs.stability.sweep_spec import SweepSpec
    from drake_ibvs.studies import stability_study
    from drake_ibvs.studies.basins_6d import STUDY_JACOBIANS

    quick = args.quick
    clean = args.samples_6d or (stability_study.SAMPLES_6D_QUICK if quick else stability_study.SAMPLES_6D)
    noisy = args.samples_6d_noisy or (
        stability_study.SAMPLES_6D_NOISY_QUICK if quick else stability_study.SAMPLES_6D_NOISY
    )
    case2 = load_scenario("paper-case2")
    workers = args.workers or default_workers()
    parts = [
        estimate_sweep(
            case2, SweepSpec(slice="random", samples=n, jacobians=kinds), workers=workers
        )
        for n, kinds in ((clean, STUDY_JACOBIANS), (noisy, noisy_basins.JACOBIANS))
    ]
    return Estimate(
        max(p.memory_bytes for p in parts),  # one study after the other
        sum(p.seconds for p in parts),
        f"the 6-D studies: {clean} starts x {len(STUDY_JACOBIANS)} Jacobian choices x 2 images, "
        f"{noisy} starts x {len(noisy_basins.JACOBIANS)} laws x 2 noise levels",
    )


def cmd_analyse(args, console, session):
    from drake_ibvs.reporting.records import write_text_atomically
    from drake_ibvs.stability.basins import SweepInterrupted
    from drake_ibvs.stability.pool import terminate_as_exception
    from drake_ibvs.stability.sweep_result import save_sweep
    from drake_ibvs.studies.stability_study import analyse

    _check_arguments(
        args, "grid", "samples", "workers", "samples_6d", "samples_6d_noisy", "time_budget"
    )
    _within_budget(_analyse_estimate(args), args, console, "this analysis")
    out = session.claim(_path(args.out, "--out") or Path("out/analysis"), "--out", "analyse")

    def stopped(signum, sweep=None):
        """Saves what finished (complete: false) and returns the command's end."""
        signum = interrupts.received() or signum
        saved = []
        if sweep is not None:
            saved = [p.name for p in save_sweep(sweep, out.staging, "interrupted_sweep")]
        marker = {"complete": False, "interrupted_by": signum, "files": saved}
        write_text_atomically(out.staging / "analysis.json", json.dumps(marker, indent=2) + "\n")
        out.commit(keep=_complete)
        what = (
            f"the finished runs of the current sweep in {out.path / saved[-1]}, " if saved else ""
        )
        return _Stopped(signum, f"saved {what}{out.path / 'analysis.json'} (complete: false)")

    try:
        with terminate_as_exception():
            data = analyse(
                out.staging,
                grid=args.grid,
                samples=args.samples,
                workers=args.workers,
                quick=args.quick,
                progress=console.progress,
                samples_6d=args.samples_6d,
                figure_format=args.format,
                samples_6d_noisy=args.samples_6d_noisy,
                certify_budget_s=args.time_budget,
            )
    except SweepInterrupted as e:
        raise stopped(e.signum, e.result) from None
    except BaseException as e:
        if not _is_interrupt(e):
            raise
        raise stopped(interrupts.signal_of(e)) from None
    out.commit()
    for claim in data["claims"]:
        console.result(f"[{claim['verdict']}] {claim['claim']}")
    console.result(
        f"wrote {out.path}/report.md, {out.path}/analysis.json and the figures "
        f"({data['elapsed_s']:.0f} s)"
    )


def cmd_certify(args, console, session):
    from drake_ibvs.stability.certify import check_supported

    _check_arguments(args, "time_budget", "max_boxes", "check_samples", "workers", "grid")
    if args.time_budget is None:  # a box budget alone is not cut short by a loaded machine
        args.time_budget = CERTIFY_TIME_BUDGET_S if args.max_boxes is None else 86_400.0
    if args.degree != 2:
        raise ArgumentError(
            "--degree",
            f"only 2 (a quadratic V) is certified (got {args.degree}): a polynomial V of higher "
            "degree has no validated check here yet",
        )
    scenario = _load(args)
    try:
        check_supported(scenario)
    except ValueError as e:
        field, _, message = str(e).partition(": ")
        raise ScenarioError(field, message) from None
    workers = args.workers or min(2, os.cpu_count() or 1)
    from drake_ibvs.stability.certify_checks import slices_for

    slices = args.slices or slices_for(scenario)
    _within_budget(_certify_estimate(scenario, args, workers, slices), args, console, "this proof")
    out = session.claim(
        _path(args.out, "--out")
        or Path(f"out/certify-{scenario.name}-{scenario.controller.jacobian}"),
        "--out",
        "certify",
    )
    with _step_cap(args.max_steps):
        _certify_into(out, scenario, args, console, workers, slices)


def _certify_estimate(scenario, args, workers, slices):
    """The search's time budget, and the sampled checks' runs as a sweep of as many samples
    (``costs.estimate_sweep``)."""
    from drake_ibvs.stability.costs import Estimate, estimate_sweep
    from drake_ibvs.stability.sweep_spec import SweepSpec

    runs = max(1, args.check_samples + 2 * args.grid**2 * len(slices))
    spec = SweepSpec(slice="random", samples=runs, jacobians=(scenario.controller.jacobian,),
                     sensors=(False,))  # fmt: skip
    checks = estimate_sweep(scenario, spec, workers=workers)
    search = args.time_budget
    if args.max_boxes is not None:  # measured: up to about 5 ms a box in one process
        search = min(search, args.max_boxes * CERTIFY_SECONDS_PER_BOX / workers)
    return Estimate(
        checks.memory_bytes,
        search + checks.seconds,
        f"a search of at most {search:.0f} s, then {runs} sampled runs",
    )


def _certify_into(out, scenario, args, console, workers, slices):
    import numpy as np

    from drake_ibvs.reporting.certificate_figures import certificate_slice_figure
    from drake_ibvs.reporting.figure_style import figure_path, save_figure
    from drake_ibvs.reporting.records import write_text_atomically
    from drake_ibvs.stability import certify_checks, certify_document
    from drake_ibvs.stability.certify import certify
    from drake_ibvs.stability.certify_lyapunov import CertificationError

    last = [0.0]

    def searching(rho, checked, pending):
        now = time.monotonic()
        if now - last[0] >= 5.0:
            last[0] = now
            console.progress(
                f"certify: searching below level {rho:.4g}: {checked} boxes checked, {pending} pending"
            )

    console.progress(
        f"certify: {scenario.name} [{scenario.controller.jacobian}], budget {args.time_budget:g} s"
    )
    try:
        certificate = certify(
            scenario,
            time_budget_s=args.time_budget,
            max_boxes=args.max_boxes,
            max_steps=args.max_steps,
            workers=workers,
            progress=searching,
        )
    except (CertificationError, np.linalg.LinAlgError, FloatingPointError) as error:
        # The proof's own machinery failed: a status in the file, then exit 1 in one line
        # (anything else, a dead worker or an interrupt, ends the command as it ends any other).
        data = certify_document.failed_document(scenario, error)
        write_text_atomically(out.staging / "certificate.json", json.dumps(data, indent=2) + "\n")
        out.commit()
        console.emit(data)
        raise _CommandFailed(
            f"{scenario.name} [{scenario.controller.jacobian}]: solver_failed "
            f"({data['solver']['status']}); wrote {out.path / 'certificate.json'}"
        ) from error
    checks = {}
    console.progress(f"certify: {args.check_samples} runs from inside the certified set")
    checks["inside"] = certify_checks.check_inside(
        certificate, scenario, args.check_samples, workers=workers
    )
    figures = []
    slice_checks = []
    for name in slices:
        console.progress(f"certify: the {name} slice ({2 * args.grid**2} runs)")
        check = certify_checks.slice_check(
            certificate, scenario, name, grid=args.grid, workers=workers
        )
        slice_checks.append(check.to_dict())
        path = figure_path(out.staging, f"certificate_{name}", args.format)
        save_figure(certificate_slice_figure(check, certificate), path)
        figures.append(path.name)
    checks["slices"] = slice_checks
    data = certify_document.document(certificate, checks)
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    write_text_atomically(out.staging / "certificate.json", text)
    out.commit()
    inside = checks["inside"]
    console.result(
        f"{scenario.name} [{scenario.controller.jacobian}, {scenario.robot}]: {data['status']}, "
        f"rho {certificate.rho:.4g} ({certificate.limited_by}; {certificate.boxes_checked} boxes, "
        f"{certificate.wall_time_s:.0f} s): translation {certificate.translation_radius_m:.4g} m, "
        f"rotation {certificate.rotation_radius_deg:.3g} deg; {inside['samples']} runs from "
        f"inside: {inside['failed']} failed, {inside['not_decreasing']} without V decreasing; "
        f"wrote {out.path / 'certificate.json'}, {', '.join(figures)}"
    )
    console.emit(data)


def cmd_completion(args, console, session):
    from drake_ibvs import completion
    from drake_ibvs.paths import SCENARIOS_DIR

    names = [p.name.removesuffix(".scenario.yaml") for p in SCENARIOS_DIR.glob("*.scenario.yaml")]
    console._print(completion.SHELLS[args.shell](make_parser(), names).rstrip("\n"))


def cmd_scenarios(args, console, session):
    from drake_ibvs.scenarios import builtin_scenarios, load_scenario

    listed = []
    for name in builtin_scenarios():
        description = load_scenario(name).description
        listed.append({"name": name, "description": description})
        console.result(f"{name:<26} {description}")
    console.emit(listed)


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


CERTIFY_TIME_BUDGET_S = 300.0  # certify's default search budget without --max-boxes
CERTIFY_SECONDS_PER_BOX = 0.005  # the slowest measured (stereo, a loaded 2-core machine)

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
    parser = _Parser(prog="drake-ibvs", description=__doc__)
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
        default=2000,  # sweep_spec.DEFAULT_BATCH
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
        "--degree", type=int, default=2, help="the Lyapunov function's degree (2: quadratic)"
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
    p.set_defaults(func=cmd_completion)

    p = sub.add_parser("scenarios", parents=[common], help="list the built-in scenarios")
    _add_json_argument(p)
    p.set_defaults(func=cmd_scenarios)
    return parser


def main(argv=None) -> int:
    """Runs one command (``argv``: the arguments after ``drake-ibvs``); returns its exit status.

    SIGINT, SIGTERM and SIGHUP are handled while it runs (``interrupts``): the command stops,
    removes its temporary files, saves what finished where it can, prints one line and returns
    130, 143 or 129.
    """
    with interrupts.handled():
        session = _Session()
        try:
            if interrupts.received() is not None:  # one that came during the imports
                raise interrupts.exception(interrupts.received())
            args = make_parser().parse_args(argv)
            console = _Console(args.quiet, args.progress, getattr(args, "json", False))
            _route_drake_log(args)
            return _run(args, console, session)
        except BaseException as error:
            if not (_is_interrupt(error) or interrupts.received() is not None):
                raise
            # After a signal, any exception is its doing (one raised inside an extension's
            # import comes out as an ImportError, say): the command was interrupted.
            signum = interrupts.signal_of(error)
            saved = error.saved if isinstance(error, _Stopped) else session.saved()
            session.close()  # first: no temporary file is left when the line is printed
            _say(_one_line(interrupts.message(signum, saved)))
            return interrupts.exit_code(signum)
        finally:
            session.close()


def _route_drake_log(args) -> None:
    """Drake's own log (pydrake forwards it to Python's logger "drake": e.g. Meshcat's "listening"
    line) follows -q (warnings and errors only) and --debug (everything)."""
    import logging

    if not (args.quiet or args.debug):
        return
    import pydrake.common  # noqa: F401  (its import configures the logger: set it after)

    if args.quiet:
        logging.getLogger("drake").setLevel(logging.WARNING)
    elif args.debug:
        logging.getLogger("drake").setLevel(logging.DEBUG)


def _broken_pool(error: BaseException) -> bool:
    futures = sys.modules.get("concurrent.futures")
    return futures is not None and isinstance(error, futures.BrokenExecutor)


def _run(args, console, session) -> int:
    try:
        args.func(args, console, session)
    except BaseException as e:
        if _is_interrupt(e) or interrupts.received() is not None:
            raise  # main reports the interruption
        return _failed(e, args, session)
    return EXIT_OK


def _failed(error: BaseException, args, session) -> int:
    """Reports the error that ended the command in one line; returns the exit status (2 for a
    user's mistake, 1 for a failed write or an internal error). Re-raises what is not an
    ``Exception`` (``SystemExit``), and an internal error with ``--debug``."""
    if isinstance(error, _StdoutClosed):
        return EXIT_STDOUT_CLOSED
    if isinstance(error, USER_ERRORS):
        _say(f"drake-ibvs: error: {_one_line(error)}")
        return EXIT_USAGE
    if isinstance(error, _CommandFailed):
        _say(f"drake-ibvs: error: {_one_line(error)}")
        if args.debug and error.__cause__ is not None:
            raise error.__cause__
        return EXIT_INTERNAL_ERROR
    if isinstance(error, OSError):  # a full disk, say: the folder itself was checked before
        if error.filename is not None:
            name = session.real_name(error.filename) or os.fsdecode(error.filename)
        else:
            name = session.newest_file()  # a writer that names no file: the one it was writing
        reason = error.strerror or " ".join(str(error).split()) or type(error).__name__
        where = f": {name}" if name else ""
        _say(_one_line(f"drake-ibvs: error: {reason}{where}"))
        return EXIT_INTERNAL_ERROR
    if not isinstance(error, Exception):
        raise error
    if _broken_pool(error) and not args.debug:
        _say("drake-ibvs: error: a worker process died (killed, or out of memory); nothing saved")
        return EXIT_INTERNAL_ERROR
    if args.debug:
        raise error
    message = " ".join(str(error).split()) or type(error).__name__
    _say(
        _one_line(
            f"drake-ibvs: internal error: {type(error).__name__}: {message} (--debug shows where)"
        )
    )
    return EXIT_INTERNAL_ERROR


if __name__ == "__main__":  # the documented entry points are drake-ibvs and python -m drake_ibvs
    sys.exit(main())
