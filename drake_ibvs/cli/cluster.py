"""A sweep on a running Dask cluster (``drake-ibvs sweep --scheduler ADDRESS``): the address
checked (``_scheduler_address``), the scheduler probed and connected to within
``--scheduler-timeout`` (``_dask_executor``), the cluster watched while the sweep runs
(``_DaskWatch``: no worker, or no scheduler, for that long ends the sweep), and the client closed
within seconds whatever the scheduler's state.

``dask.distributed`` is imported only when a sweep is given ``--scheduler``.
"""

import contextlib
import re
import socket
import threading
import time

from drake_ibvs import interrupts
from drake_ibvs.cli.console import _shown
from drake_ibvs.errors import ScenarioError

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
        self.answered = None  # the last problem the scheduler itself reported since then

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
            self.answered = None
            return None
        if self.problem.startswith("no Dask worker"):
            self.answered = self.problem
        waited = time.monotonic() - self.since
        if waited < self.timeout:
            return None
        limit = f"(--scheduler-timeout {self.timeout:g})"
        if self.answered is not None and self.answered != self.problem:
            # A scheduler that said it had no worker, then was slow to answer (a loaded
            # machine): the cause is still the first.
            return f"{self.answered} for {waited:.0f} s {limit}; then {self.problem}"
        return f"{self.problem} for {waited:.0f} s {limit}"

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
