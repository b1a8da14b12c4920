"""One command from its arguments to its exit status: ``main`` (the signal handling around it,
the one line of an interruption), ``_Session`` (the output folders the command claimed, released
however it ends), ``_run`` (the command, its failure reported by ``exits._failed``), and Drake's
own log following ``-q`` and ``--debug``.
"""

from drake_ibvs import files, interrupts
from drake_ibvs.cli.console import _Console, _one_line, _say
from drake_ibvs.cli.exits import EXIT_OK, _failed, _is_interrupt, _Stopped
from drake_ibvs.cli.parser import make_parser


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


def _run(args, console, session) -> int:
    try:
        args.func(args, console, session)
    except BaseException as e:
        if _is_interrupt(e) or interrupts.received() is not None:
            raise  # main reports the interruption
        return _failed(e, args, session)
    return EXIT_OK
