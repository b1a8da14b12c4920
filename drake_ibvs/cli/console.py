"""Where a command's messages go, and how a line is made printable: ``_Console`` (results on
stdout, progress and the human lines of ``--json`` on stderr, bars only on a terminal), the
refusal of a stdout whose reader has gone (``_StdoutClosed``, exit 141), one line on stderr in any
encoding (``_say``), and a user's value shown quoted, short and on one line (``_shown``).

Only the standard library is imported.
"""

import contextlib
import json
import os
import sys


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
