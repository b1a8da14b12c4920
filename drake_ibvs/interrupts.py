"""Signals: SIGINT, SIGTERM and SIGHUP end every command the same way.

The command line's entry point (``drake_ibvs.entry``) installs ``handler`` before anything heavy
is imported, so that a signal during start-up ends the command as cleanly as one during its work:

- SIGINT (Ctrl-C) raises ``KeyboardInterrupt`` in the main thread, SIGTERM and SIGHUP raise
  ``Interrupted``; the first signal is remembered (``received``), and any later one is ignored,
  so that the clean-up it started (stopping the workers, removing temporary files, releasing the
  output folders) runs to its end.
- ``deferred()`` holds the three signals (pending, not lost) over a critical section: a folder
  being committed or cleaned is never left half done, a worker process is never left half
  started.
- A signal that comes while a finalizer or a weakref callback runs would be lost (Python drops
  what such code raises): ``sys.unraisablehook`` catches that exception and delivers the signal
  again, raised once that code has returned.
- An extension module initialises with the signals held (``deferred``): its C++ may call Python
  code (nanobind, in Drake's newer wheels, builds its enums through ``enum.py``) and treats an
  exception there as fatal ("Critical nanobind error", the process aborts). Drake's modules are
  imported lazily, so this holds for every import, not only the entry point's.
- The command exits with ``exit_code(signum)`` (128 + the signal's number: 130, 143, 129) after
  one line on stderr, ``message(signum, what)``.

Only the standard library is imported here (it runs before the heavy imports).
"""

import contextlib
import importlib.machinery
import signal
import sys
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGHUP: 129}


class Interrupted(BaseException):
    """Raised in the main thread by ``handler`` for SIGTERM and SIGHUP (a ``BaseException``, as
    ``KeyboardInterrupt``: ``except Exception`` does not swallow it)."""

    def __init__(self, signum: int):
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum = int(signum)


_state = {"signum": None, "depth": 0, "installed": False, "again": False, "in_hook": False}


def received() -> int | None:
    """The first signal received since ``reset`` (None: none)."""
    return _state["signum"]


def reset() -> None:
    """Forgets the signal received (a new command starts)."""
    _state["signum"] = None
    _state["again"] = False


def record(signum: int) -> bool:
    """Remembers ``signum`` if it is the first; returns whether it was."""
    if _state["signum"] is not None:
        return False
    _state["signum"] = int(signum)
    return True


def _raise_again(signum: int) -> bool:
    """Whether ``signum``, received already, is to be raised again: its raise was swallowed by
    code Python cannot propagate from (``_unraisable``). Not inside the hook itself (what it
    raised would be dropped too): then it is delivered a little later again."""
    if not (_state["again"] and signum == _state["signum"]):
        return False
    if _state["in_hook"]:
        _deliver_later(signum)
        return False
    _state["again"] = False
    return True


def _deliver_later(signum: int) -> None:
    """``signum`` to this process in 5 ms, from a timer thread (the main thread runs the
    handler), once the code that dropped the first raise has returned."""
    timer = threading.Timer(0.005, signal.raise_signal, (signum,))
    timer.daemon = True
    timer.start()


def handler(signum, frame):
    """The handler of SIGINT, SIGTERM and SIGHUP: the first raises (``KeyboardInterrupt`` for
    SIGINT, else ``Interrupted``), a later one is ignored (the clean-up runs)."""
    if not record(signum) and not _raise_again(signum):
        return
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Interrupted(signum)


def raising(exception_type):
    """A handler like ``handler`` that raises ``exception_type()`` for SIGTERM and SIGHUP, with
    the signal's number as its ``signum`` attribute (``pool.terminate_as_exception``)."""

    def handle(signum, frame):
        if not record(signum) and not _raise_again(signum):
            return
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        error = exception_type()
        error.signum = int(signum)
        raise error

    return handle


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _unraisable(unraisable) -> None:
    """``sys.unraisablehook`` while the handlers are in force. A signal's exception raised where
    Python cannot propagate it (in a finalizer or a weakref callback the signal happened to
    interrupt, which Python reports as "Exception ignored" and drops) is delivered again, once
    that code has returned, and the handler raises it then; anything else goes to the hook in
    force before."""
    error, signum = unraisable.exc_value, _state["signum"]
    ours = isinstance(error, KeyboardInterrupt | Interrupted) or hasattr(error, "signum")
    _state["in_hook"] = True
    try:
        if signum is not None and ours:
            _state["again"] = True
            _deliver_later(signum)
            return
        _state["previous_hook"](unraisable)
    finally:
        _state["in_hook"] = False


def _hook_unraisable() -> None:
    if sys.unraisablehook is not _unraisable:
        _state["previous_hook"] = sys.unraisablehook
        sys.unraisablehook = _unraisable


class _HeldExtensionLoader(importlib.machinery.ExtensionFileLoader):
    """An extension module's loader whose initialisation runs with the signals held."""

    def create_module(self, spec):
        with deferred():
            return super().create_module(spec)

    def exec_module(self, module):
        with deferred():
            super().exec_module(module)


class _HoldExtensionImports:
    """A finder placed just before ``PathFinder`` in ``sys.meta_path``: finds what ``PathFinder``
    finds (the same spec), and gives an extension module ``_HeldExtensionLoader``. (Not an
    ``importlib.abc.MetaPathFinder``: that import costs 15 ms before the handlers are in.)"""

    @staticmethod
    def find_spec(name, path=None, target=None):
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is not None and type(spec.loader) is importlib.machinery.ExtensionFileLoader:
            spec.loader = _HeldExtensionLoader(spec.loader.name, spec.loader.path)
        return spec


def _hold_extension_imports() -> None:
    if any(isinstance(finder, _HoldExtensionImports) for finder in sys.meta_path):
        return
    at = next(
        (i for i, f in enumerate(sys.meta_path) if f is importlib.machinery.PathFinder),
        len(sys.meta_path),
    )
    sys.meta_path.insert(at, _HoldExtensionImports())


def install() -> None:
    """Installs ``handler`` for SIGINT, SIGTERM and SIGHUP, for good (the entry point)."""
    reset()
    _state["installed"] = True
    _hook_unraisable()
    _hold_extension_imports()
    for signum in SIGNALS:
        signal.signal(signum, handler)


def active() -> bool:
    """Whether a command's handlers are in force (``install``, ``handled``): the signal
    received belongs to that command, and nothing else may forget it."""
    return _state["installed"] or _state["depth"] > 0


def exception(signum: int) -> BaseException:
    """The exception ``handler`` raises for ``signum``."""
    return KeyboardInterrupt() if signum == signal.SIGINT else Interrupted(signum)


def ignore() -> None:
    """Ignores the three signals from now on (the command is over, the process exits)."""
    for signum in SIGNALS:
        signal.signal(signum, signal.SIG_IGN)


@contextlib.contextmanager
def handled():
    """``handler`` for the three signals while inside (the previous handlers restored after):
    one command of ``cli.main``, which a test may call in-process. Under the entry point (its
    handlers installed already) the signal received so far is kept: one that came during the
    imports and was swallowed there still stops the command. Nothing changes outside the main
    thread."""
    if not _in_main_thread():
        yield
        return
    previous = {signum: signal.getsignal(signum) for signum in SIGNALS}
    previous_hook = sys.unraisablehook
    if not active():
        reset()
    _hook_unraisable()
    _hold_extension_imports()
    for signum in SIGNALS:
        signal.signal(signum, handler)
    _state["depth"] += 1
    try:
        yield
    finally:
        _state["depth"] -= 1
        for signum, action in previous.items():
            signal.signal(signum, action if action is not None else signal.SIG_DFL)
        sys.unraisablehook = previous_hook


@contextlib.contextmanager
def deferred():
    """The three signals held (pending, not lost) while inside: a critical section (a commit, a
    clean-up, a worker being started) is never cut in the middle. A signal that comes meanwhile
    is noted by a temporary handler and, when the block ends, delivered again to the handler in
    force before (``raise_signal``): ours raises then, Python's default raises
    ``KeyboardInterrupt``, a default action or ``SIG_IGN`` applies. (Blocking the signal with
    ``pthread_sigmask`` would not do: with other threads alive, the kernel hands it to one of
    them, and Python still runs its handler in the main thread, wherever that is.) Nothing
    changes outside the main thread."""
    if not _in_main_thread():
        yield
        return
    pending = []

    def note(signum, frame):
        if signum not in pending:
            pending.append(signum)

    previous = {signum: signal.signal(signum, note) for signum in SIGNALS}
    try:
        yield
    finally:
        for signum, action in previous.items():
            signal.signal(signum, signal.SIG_DFL if action is None else action)
        for signum in pending:
            signal.raise_signal(signum)


def signal_of(error: BaseException) -> int:
    """The signal that ended the command: the first one received, else the one ``error``
    (``KeyboardInterrupt``, ``Interrupted``, a ``Terminated``) stands for."""
    if received() is not None:
        return received()
    if isinstance(error, KeyboardInterrupt):
        return int(signal.SIGINT)
    return int(getattr(error, "signum", signal.SIGTERM))


def exit_code(signum: int) -> int:
    """128 + the signal's number (130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP)."""
    return EXIT_CODES.get(signum, 128 + int(signum))


def message(signum: int, what: str) -> str:
    """The one line an interrupted command prints: ``drake-ibvs: interrupted (SIGINT): what``."""
    return f"drake-ibvs: interrupted ({signal.Signals(signum).name}): {what}"
