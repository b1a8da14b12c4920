"""What a command is given, checked before any work (exit 2, naming the option or field): the
scenario and its ``--set`` overrides (``_load``), the path options (``_path``; where
``--meshcat-html`` and ``--save-frames`` may go against ``--out``), the counts against
``arguments.RANGES``, ``--max-steps`` applied to the scenarios' step cap (``_step_cap``), and the
resource budget (``_within_budget``: a command estimated above it is refused unless
``--accept-cost``).

The scenario and cost modules are imported when first used: ``--help`` imports none of them.
"""

import contextlib
import errno
import os
import re
import stat
from pathlib import Path

from drake_ibvs import arguments, files
from drake_ibvs.arguments import ArgumentError
from drake_ibvs.cli.console import _shown
from drake_ibvs.errors import ScenarioError

# The resource budget: a command estimated (before any work, from the scenario and the options:
# points x steps x samples, pixels) to need more memory or time than this is refused (exit 2, the
# estimate in the message); --accept-cost runs it anyway.
MEMORY_BUDGET_BYTES = 4 * 2**30
TIME_BUDGET_S = 3600.0
_SAY_ESTIMATE_S = 60.0  # an accepted command estimated to take longer says so first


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


def _check_arguments(args, *names) -> None:
    """Each named option of ``args`` checked against ``arguments.RANGES`` (exit 2)."""
    for name in names:
        arguments.check(name, getattr(args, name))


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
