"""How a command ends: the exit statuses, the exceptions a command raises to end on one line
(``_CommandFailed``: saved what it could, exit 1; ``_Stopped``: interrupted after saving), which
exceptions are a signal's (``_is_interrupt``), and ``_failed``, the one line and the status of
whatever else ended it (2 for a user's mistake, 1 for a failed write or an internal error, 141 for
a closed stdout).

Only the standard library and the light modules of the command line's start-up are imported.
"""

import os
import sys

from drake_ibvs import interrupts
from drake_ibvs.arguments import ArgumentError
from drake_ibvs.cli.console import _one_line, _say, _StdoutClosed
from drake_ibvs.errors import ScenarioError
from drake_ibvs.files import FolderError

EXIT_OK = 0
EXIT_INTERNAL_ERROR = 1
EXIT_USAGE = 2
EXIT_STDOUT_CLOSED = 141  # 128 + SIGPIPE: what a tool that SIGPIPE ended returns (`| head`)
# The one-line errors of a user's mistake (exit 2), each naming its option or field.
USER_ERRORS = (ScenarioError, FolderError, ArgumentError)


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


def _broken_pool(error: BaseException) -> bool:
    futures = sys.modules.get("concurrent.futures")
    return futures is not None and isinstance(error, futures.BrokenExecutor)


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
