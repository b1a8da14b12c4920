"""The signal handlers in-process: a signal whose exception Python cannot propagate (it came while
a finalizer or a weakref callback ran, and Python drops what such code raises) is raised again
once that code has returned, not lost; other unraisable exceptions still reach the hook in force
before."""

import signal
import sys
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
