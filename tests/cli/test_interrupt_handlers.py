"""The signal handlers in-process: a signal whose exception Python cannot propagate (it came while
a finalizer or a weakref callback ran, and Python drops what such code raises) is raised again
once that code has returned, not lost; other unraisable exceptions still reach the hook in force
before. A signal during an extension module's initialisation is held until it has finished (a
C++ module may treat an exception in the Python it calls as fatal)."""

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from drake_ibvs import interrupts


class RaisesFromItsFinalizer:
    """As if ``signum`` came while this object's finalizer ran: the handler raises inside it."""

    def __init__(self, signum):
        self.signum = signum

    def __del__(self):
        interrupts.handler(self.signum, None)


def wait_for_the_signal():
    """A signal raised with ``raise_signal`` is handled at the next bytecode in the main thread;
    poll a little in case the interpreter defers it."""
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        time.sleep(0.001)


@pytest.mark.parametrize(
    "signum, error",
    [(signal.SIGTERM, interrupts.Interrupted), (signal.SIGINT, KeyboardInterrupt)],
)
def test_a_signal_swallowed_by_a_finalizer_is_raised_again(signum, error):
    with interrupts.handled():
        with pytest.raises(error):
            instance = RaisesFromItsFinalizer(signum)
            del instance  # the finalizer runs here; its exception is dropped by Python
            wait_for_the_signal()
        assert interrupts.received() == signum
        # Only once: a later signal is ignored while the clean-up runs.
        signal.raise_signal(signal.SIGTERM)
        time.sleep(0.01)


def test_other_unraisable_exceptions_reach_the_previous_hook(monkeypatch):
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", lambda unraisable: seen.append(unraisable))

    class Fails:
        def __del__(self):
            raise ValueError("not a signal")

    with interrupts.handled():
        instance = Fails()
        del instance
    assert len(seen) == 1 and isinstance(seen[0].exc_value, ValueError)
    assert sys.unraisablehook is not interrupts._unraisable  # restored on the way out


# In a fresh interpreter: an extension module of the standard library that nothing imported yet.
# Its initialisation is made to raise SIGTERM at its start, as a signal arriving then would.
SIGNAL_IN_AN_EXTENSION_INIT = textwrap.dedent(
    """
    import importlib.machinery, importlib.util, signal, sys
    from drake_ibvs import interrupts

    interrupts.install()
    base = importlib.machinery.ExtensionFileLoader
    name = next(
        name for name in ("_lzma", "_bz2", "mmap", "_curses", "_dbm", "_gdbm", "_tkinter")
        if name not in sys.modules and importlib.util.find_spec(name) is not None
    )
    original = base.create_module
    def create_module(self, spec):
        if spec.name == name:
            signal.raise_signal(signal.SIGTERM)
            for _ in range(1000):  # the handler would run at any of these bytecodes
                pass
        module = original(self, spec)
        print("initialised", flush=True)
        return module
    base.create_module = create_module
    try:
        importlib.import_module(name)
    except interrupts.Interrupted as error:
        loader = importlib.util.find_spec(name).loader
        print("then", error, "; loader", type(loader).__name__)
    """
)


def test_a_signal_during_an_extension_modules_initialisation_comes_after_it():
    run = subprocess.run(
        [sys.executable, "-c", SIGNAL_IN_AN_EXTENSION_INIT],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines() == [
        "initialised",
        "then interrupted by SIGTERM ; loader _HeldExtensionLoader",
    ], run.stdout + run.stderr
