"""The ``drake-ibvs`` command's entry point (``python -m drake_ibvs`` too): thin on purpose.

It installs the signal handlers (``interrupts``) before anything heavy is imported: the command
line imports Drake, numpy and scipy, which takes seconds on a loaded machine, and a Ctrl-C,
SIGTERM or SIGHUP then must end the command as cleanly as one during its work: one line on
stderr, exit status 130, 143 or 129, no traceback. Only the standard library and
``drake_ibvs.interrupts`` are imported before the handlers are in place (``import drake_ibvs``
itself is cheap: its exports load on first use).
"""

import os
import sys

from drake_ibvs import interrupts


def _stop_now(error: BaseException, what: str) -> None:
    """One line, and the exit status of the signal, at once (nothing to clean up yet)."""
    signum = interrupts.signal_of(error)
    with_line = interrupts.message(signum, what) + "\n"
    try:
        sys.stderr.write(with_line)
        _flush()
    finally:
        os._exit(interrupts.exit_code(signum))  # no interpreter shutdown of half-imported modules


def main(argv=None) -> int:
    """Runs the command line (``drake_ibvs.cli.main``) with the signal handlers installed first;
    returns its exit status."""
    interrupts.install()
    try:
        from drake_ibvs import cli
    except BaseException as error:
        # A signal inside an extension module's import can come out as an ImportError.
        if not isinstance(error, KeyboardInterrupt | interrupts.Interrupted):
            if interrupts.received() is None:
                raise
        _stop_now(error, "while starting; nothing written")
    try:
        try:
            code = cli.main(argv)
        finally:
            interrupts.ignore()  # the command is over: the interpreter's exit is not interrupted
    except BaseException as error:
        if not isinstance(error, KeyboardInterrupt | interrupts.Interrupted):
            if interrupts.received() is None:
                raise
        # A signal between the command's own handling and here: the command had finished.
        _stop_now(error, "as the command ended")
    if interrupts.received() is not None:
        # The command handled the signal and cleaned up. Exit now, with its status: CPython
        # would otherwise end a process in which a KeyboardInterrupt once left code run by an
        # extension (pybind11's exec, in Drake's imports) by killing itself with SIGINT.
        _release_multiprocessing()
        _flush()
        os._exit(code)
    return code


def _release_multiprocessing() -> None:
    """Runs multiprocessing's own exit clean-up, which ``os._exit`` skips: the pool's semaphores
    (its queues' locks, the workers' shared slots) are unlinked and unregistered, so that the
    resource tracker has nothing to warn about after the command's one line."""
    if "multiprocessing.util" not in sys.modules:
        return
    try:
        sys.modules["multiprocessing.util"]._exit_function()
    except Exception:  # a clean-up that failed leaves the tracker to unlink what is left
        pass


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass


if __name__ == "__main__":
    sys.exit(main())
