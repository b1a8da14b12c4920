"""The local process pool of sweeps and studies, and the signals around it.

- ``local_pool``: spawned workers that ignore SIGINT and SIGHUP (the parent handles them), die with
  their parent (``_pool_worker_init``), and note the chunk each runs (``_tracked_chunk``), so that
  a dead worker's chunk is known (``_dead_workers_chunks``); ``_stop_pool`` terminates them, with
  any worker an interrupt caught half started (``_starting_workers``).
- ``study_executor``: one pool for all of a study's sweeps.
- ``terminate_as_exception``: SIGTERM and SIGHUP raise ``Terminated`` while a sweep or study runs,
  so that it stops its workers and keeps what finished.

The command line's process-wide handlers are ``drake_ibvs.interrupts`` (the standard library
only, installed before the heavy imports); this module builds on them (``interrupts.raising``,
``interrupts.deferred``) for what the API's sweeps and the pool's workers need.
"""

import concurrent.futures
import concurrent.futures.process
import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time

from drake_ibvs import interrupts
from drake_ibvs.scenarios import LIMITS


class Terminated(BaseException):
    """Raised in the main thread by ``terminate_as_exception``'s SIGTERM handler (a
    ``BaseException``, as ``KeyboardInterrupt``: ``except Exception`` does not swallow it)."""

    signum = signal.SIGTERM


@contextlib.contextmanager
def terminate_as_exception():
    """SIGTERM and SIGHUP raise ``Terminated`` (its ``signum`` the signal's) in the main thread
    while inside, so that the caller can stop its workers and save what finished. The first
    signal counts (``interrupts.received``): a later one is ignored while that clean-up runs.
    Nothing changes outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _terminate_depth
    if _terminate_depth == 0 and not interrupts.active():
        interrupts.reset()  # a new sweep or study (the API may run several in one process)
    handler = interrupts.raising(Terminated)
    previous = {signum: signal.signal(signum, handler) for signum in _TERMINATE_SIGNALS}
    _terminate_depth += 1
    try:
        yield
    finally:
        _terminate_depth -= 1
        for signum, action in previous.items():
            signal.signal(signum, signal.SIG_DFL if action is None else action)


_TERMINATE_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
_terminate_depth = 0


def default_workers() -> int:
    return max(1, multiprocessing.cpu_count())


# Blocked in the parent while it starts workers (``_starting_workers``), so that a worker is never
# interrupted before its initializer runs; the worker inherits the mask and unblocks them there.
_STARTUP_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
_PARENT_POLL_S = 0.5  # how often a worker checks that its parent is alive (besides PDEATHSIG)


@contextlib.contextmanager
def _starting_workers():
    """SIGINT, SIGTERM and SIGHUP held (pending, not lost) while the pool may start worker
    processes: an interrupt inside ``Process.start`` could leave a worker the pool does not know,
    or one that never gets its start-up data (a traceback on stderr). The parent's handlers run
    as soon as the block ends (``interrupts.deferred``). The signals are also blocked in the main
    thread, whose mask a new worker inherits: a Ctrl-C to the process group cannot hit a worker
    still importing; it unblocks them in its initializer (``_pool_worker_init``)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    with interrupts.deferred():
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, _STARTUP_SIGNALS)
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _exit_with_parent(parent: int) -> None:
    """Makes this worker die with its parent, however the parent ends (SIGKILL included): on
    Linux the kernel kills it (``PR_SET_PDEATHSIG``), and everywhere a daemon thread exits the
    process once its parent is gone (it is then reparented, ``getppid`` changes)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the line above
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(_PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="drake-ibvs-parent-watch", daemon=True).start()


def _pool_worker_init(parent: int | None = None, max_steps: int | None = None, slots=None):
    """The initializer of a pool worker (``local_pool``).

    Ctrl-C and a terminal's hang-up reach the whole process group: the parent handles them and
    stops the pool, so the worker ignores SIGINT and SIGHUP; SIGTERM keeps its default action
    (the parent's ``terminate()``). The signals the parent held while starting this worker are
    then discarded (ignored) or take that action. The worker dies with its parent (``parent``:
    its pid), and validates with the parent's step cap (``max_steps``: ``LIMITS.max_steps``,
    which ``drake-ibvs sweep --max-steps`` lifts). ``slots``: the pool's shared record of which
    chunk each worker runs (``_tracked_chunk``).
    """
    global _slots
    _slots = slots
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    if parent is not None:
        _exit_with_parent(parent)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STARTUP_SIGNALS)
    if max_steps is not None:
        LIMITS.max_steps = int(max_steps)
    from drake_ibvs.batch import tune_allocator

    tune_allocator()


def local_pool(
    workers: int, track: bool = False, tasks_per_worker: int | None = None
) -> concurrent.futures.ProcessPoolExecutor:
    """The local process pool of sweeps and studies (spawned workers that ignore SIGINT and
    SIGHUP, the parent handles them, and die with the parent; ``_pool_worker_init``). It
    remembers the children that existed before it, so that ``_stop_pool`` can find a worker an
    interrupt caught while the pool was still starting it. With ``track``, its workers note the
    chunk each runs (``_tracked_chunk``), so that a dead worker's chunk is known. With
    ``tasks_per_worker``, a worker is replaced by a fresh one after that many chunks (each batch
    loop built leaves some memory behind in its process: a long sweep's workers stay bounded)."""
    context = multiprocessing.get_context("spawn")
    slots = context.Array("q", [0, -1] * workers) if track else None
    options = {}
    if tasks_per_worker is not None and sys.version_info >= (3, 11):
        options["max_tasks_per_child"] = max(1, int(tasks_per_worker))
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_pool_worker_init,
        initargs=(os.getpid(), LIMITS.max_steps, slots),
        **options,
    )
    pool._slots = slots
    pool._children_before = set(multiprocessing.active_children())
    return pool


@contextlib.contextmanager
def study_executor(workers: int | None, executor=None):
    """The executor of a study's sweeps: ``executor`` if given, else one local pool for all of
    them (spawning one per sweep costs seconds each), or None (this process) for one worker. The
    pool is shut down at the end, or stopped with its workers if anything (an interrupt) ends the
    study early."""
    workers = default_workers() if workers is None else workers
    if executor is not None or workers == 1:
        yield executor
        return
    pool = local_pool(workers)
    try:
        yield pool
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _stop_pool(pool) -> None:
    """Cancels what is queued and terminates the pool's worker processes (they may be in the
    middle of a chunk), with any worker started since the pool was made that the pool has not
    registered yet (an interrupt inside ``Process.start``: Python's exit would wait for it)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    before = getattr(pool, "_children_before", None)
    if before is not None:
        processes += [
            child
            for child in multiprocessing.active_children()
            if child not in before
            and child not in processes
            and getattr(child, "_target", None) is concurrent.futures.process._process_worker
        ]
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(timeout=5)
            if process.is_alive():
                process.kill()
    # Let the pool's manager thread see its dead workers and close its wake-up pipe before the
    # interpreter exits: Python 3.11's exit hook (concurrent.futures._python_exit) otherwise races
    # it and can print "OSError: Bad file descriptor" after our one line.
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None:
        with contextlib.suppress(Exception):
            manager.join(timeout=5)


_slots = None  # in a pool worker: (pid, chunk number) per worker, shared with the parent
_slot = None
_current_chunk = None  # in a pool worker: the number of the chunk it runs


def _tracked_chunk(number: int, function, scenario_yaml: str, X_errs, seeds=None) -> dict:
    """``function`` (``run_chunk``) in a local pool's worker, which notes the chunk it runs in the
    pool's shared slots: if the worker dies, the parent knows which chunk it was running."""
    global _slot, _current_chunk
    if _slots is not None and _slot is None:
        with _slots.get_lock():  # a free slot, or one of a worker that has ended
            for s in range(0, len(_slots), 2):
                if _slots[s] == 0 or not _alive(_slots[s]):
                    _slots[s] = os.getpid()
                    _slots[s + 1] = -1
                    _slot = s
                    break
    _current_chunk = number
    if _slot is not None:
        _slots[_slot + 1] = number
    try:
        return function(scenario_yaml, X_errs, seeds)
    finally:
        _current_chunk = None
        if _slot is not None:
            _slots[_slot + 1] = -1


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _dead_workers_chunks(pool) -> set:
    """The chunk numbers the pool's dead workers were running (from the shared slots): a worker
    that ended other than by the pool's own SIGTERM (the pool terminates its other workers once
    it is broken)."""
    slots = getattr(pool, "_slots", None)
    if slots is None:
        return set()
    processes = {p.pid: p for p in list((getattr(pool, "_processes", None) or {}).values())}
    values = list(slots[:])
    found = set()
    for s in range(0, len(values), 2):
        pid, number = values[s], values[s + 1]
        process = processes.get(pid)
        if pid == 0 or number < 0 or process is None:
            continue
        with contextlib.suppress(Exception):
            process.join(timeout=1.0)
        if process.exitcode is not None and process.exitcode != -signal.SIGTERM:
            found.add(int(number))
    return found
