"""Helpers of the fault tests (tests/cli/test_faults.py, tests/files/test_output_folders.py,
tests/stability/test_interrupts.py): commands in their own process group, polled for a state (a
line printed, the signal handlers installed, workers started) instead of sleeping a fixed time,
with deadlines scaled to this machine's measured start-up; descendants checked by pid; a tally of
the fault cases tried and how many ended cleanly.
"""

import collections
import contextlib
import functools
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DRAKE_IBVS_FILES = (".drake-ibvs.lock", ".drake-ibvs.json")

# ---- the tally ----------------------------------------------------------------------------------

TALLY = collections.Counter()


@contextlib.contextmanager
def fault_case(name: str):
    """Counts one fault case as tried, and as clean if its block (its assertions) completes."""
    TALLY["tried"] += 1
    TALLY[f"tried {name.split(':')[0]}"] += 1
    yield
    TALLY["clean"] += 1


def tally_text(module: str) -> str:
    kinds = sorted(k.removeprefix("tried ") for k in TALLY if k.startswith("tried "))
    per_kind = ", ".join(f"{k} {TALLY['tried ' + k]}" for k in kinds)
    return f"\n{module}: {TALLY['tried']} fault cases tried, {TALLY['clean']} ended cleanly ({per_kind})"


# ---- time -----------------------------------------------------------------------------------------


@functools.cache
def slowness() -> float:
    """How much slower than a quiet machine this one is now: the start-up of the command line
    (``import drake_ibvs.cli``, about 0.5 s here when idle), measured once; at least 1."""
    start = time.monotonic()
    subprocess.run([sys.executable, "-c", "import drake_ibvs.cli"], env=environment(), check=True)
    return max(1.0, (time.monotonic() - start) / 0.5)


def deadline(seconds: float) -> float:
    """A deadline ``seconds`` from now on a quiet machine, stretched by ``slowness``."""
    return time.monotonic() + seconds * slowness()


def wait_for(predicate, seconds: float, what: str, process=None):
    """Polls ``predicate()`` until it returns a true value (returned), or fails after
    ``seconds`` (scaled); with ``process``, also fails if it ends first."""
    end = deadline(seconds)
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        if process is not None and process.poll() is not None:
            raise AssertionError(f"the command ended before {what}: {process.stderr_text()}")
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


# ---- commands -------------------------------------------------------------------------------------


def environment() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


class Command(subprocess.Popen):
    """``python -m drake_ibvs ARGS`` in its own session (a process group; SIGINT at its default
    action, as a terminal's foreground job has it), its output read as it comes (``out``,
    ``err``: the text so far, progress bars' carriage returns included)."""

    def __init__(self, args, cwd):
        super().__init__(
            [sys.executable, "-m", "drake_ibvs", *map(str, args)],
            cwd=cwd,
            env=environment(),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        self._chunks = {"out": [], "err": []}
        self._readers = [
            threading.Thread(target=self._read, args=(self.stdout, "out"), daemon=True),
            threading.Thread(target=self._read, args=(self.stderr, "err"), daemon=True),
        ]
        for reader in self._readers:
            reader.start()

    def _read(self, stream, key):
        while True:
            chunk = os.read(stream.fileno(), 65536)
            if not chunk:
                return
            self._chunks[key].append(chunk)

    @property
    def out(self) -> str:
        return b"".join(self._chunks["out"]).decode("utf-8", "replace")

    @property
    def err(self) -> str:
        return b"".join(self._chunks["err"]).decode("utf-8", "replace")

    def stderr_text(self) -> str:
        return self.err

    def finish(self, seconds: float = 60.0) -> int:
        """Waits for the command (``seconds``, scaled; then it is killed and the test fails)."""
        try:
            self.wait(timeout=seconds * slowness())
        except subprocess.TimeoutExpired:
            self.kill_group()
            raise AssertionError(f"the command did not end: {self.err}") from None
        for reader in self._readers:
            reader.join(timeout=10)
        return self.returncode

    def tool_lines(self) -> list:
        """The lines drake-ibvs printed on stderr (``drake-ibvs: ...``)."""
        return [line for line in self.err.splitlines() if line.startswith("drake-ibvs:")]

    def finished_runs(self) -> int:
        """The runs a sweep's progress bar (``--progress``) reports done so far."""
        counts = re.findall(r"(\d+)/(\d+) \[", self.err)
        return int(counts[-1][0]) if counts else 0

    def kill_group(self):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, signal.SIGKILL)
        self.wait(timeout=30)


def handlers_installed(pid: int) -> bool:
    """Whether the process catches SIGTERM and SIGHUP (``/proc/PID/status``, ``SigCgt``): its
    entry point has installed drake-ibvs's handlers, before the heavy imports."""
    try:
        with open(f"/proc/{pid}/status") as status:
            for line in status:
                if line.startswith("SigCgt:"):
                    mask = int(line.split()[1], 16)
                    return all(mask >> (s - 1) & 1 for s in (signal.SIGTERM, signal.SIGHUP))
    except OSError:
        return False
    return False


def descendants(pid: int) -> list:
    """The live descendants of ``pid`` (psutil processes)."""
    import psutil

    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def assert_gone(processes, seconds: float = 10.0) -> None:
    """Every process in ``processes`` has exited (zombies count as gone), within ``seconds``."""
    import psutil

    def alive():
        return [
            p
            for p in processes
            if p.is_running() and _status(p, psutil) not in (psutil.STATUS_ZOMBIE, None)
        ]

    end = deadline(seconds)
    while time.monotonic() < end and alive():
        time.sleep(0.05)
    left = alive()
    assert not left, f"left running: {[(p.pid, _cmdline(p)) for p in left]}"


def _status(process, psutil):
    try:
        return process.status()
    except psutil.NoSuchProcess:
        return None


def _cmdline(process):
    try:
        return process.cmdline()
    except Exception:  # noqa: BLE001
        return "?"


# ---- folders --------------------------------------------------------------------------------------


def leftovers(folder: Path) -> list:
    """Temporary files or folders drake-ibvs left anywhere under ``folder``."""
    if not folder.exists():
        return []
    return [
        str(p)
        for p in folder.rglob("*")
        if ".partial" in p.name or p.name.startswith(".drake-ibvs.staging-")
    ]


def snapshot(folder: Path) -> dict:
    """{relative path: (kind, bytes or link target)} of everything under ``folder``."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        if p.is_symlink():
            out[rel] = ("link", os.readlink(p))
        elif p.is_fifo():
            out[rel] = ("fifo", None)
        elif p.is_dir():
            out[rel] = ("dir", None)
        else:
            out[rel] = ("file", p.read_bytes())
    return out


def visible(folder: Path) -> set:
    """The names in ``folder`` other than drake-ibvs's lock and manifest."""
    return {p.name for p in folder.iterdir() if p.name not in DRAKE_IBVS_FILES}


# ---- a chunk that kills its pool worker -----------------------------------------------------------

KILL_CHUNK = "DRAKE_IBVS_TEST_KILL_CHUNK"  # "NUMBER:once:FOLDER" or "NUMBER:always"


def killing_chunk(scenario_yaml, X_errs, seeds=None):
    """``basins.run_chunk``, except that the worker running chunk NUMBER (``KILL_CHUNK``, set in
    the environment its workers inherit) kills itself with SIGKILL: the first time only
    (``once``: a marker file in FOLDER says it happened), or every time (``always``)."""
    from drake_ibvs.stability import basins, pool

    number, _, rest = os.environ.get(KILL_CHUNK, "-1:always").partition(":")
    mode, _, folder = rest.partition(":")
    if pool._current_chunk == int(number):
        if mode == "always":
            os.kill(os.getpid(), signal.SIGKILL)
        try:
            os.close(os.open(os.path.join(folder, "killed"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            pass
        else:
            os.kill(os.getpid(), signal.SIGKILL)
    return basins.run_chunk(scenario_yaml, X_errs, seeds)


# ---- file systems ---------------------------------------------------------------------------------


@contextlib.contextmanager
def tmpfs(directory, size="1m"):
    """A tmpfs of ``size`` mounted on ``directory`` (a full or read-only disk; root only),
    unmounted (lazily: a killed command may still hold it) afterwards."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("a tmpfs mount needs root")
    directory.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(directory)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here: {done.stderr.strip()}")
    try:
        yield directory
    finally:
        subprocess.run(["umount", "-l", str(directory)], check=True)
