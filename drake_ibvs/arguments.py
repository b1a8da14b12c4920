"""The command line's numeric options, checked from one table (``RANGES``).

``drake-ibvs sweep``, ``analyse`` and ``certify`` check every count and factor here before any work (exit 2,
one line naming the option); the API checks the same values from the same table
(``SweepSpec``'s fields and ``run_sweep``'s ``workers`` and ``batch``, naming the keyword), and a
script can call ``check`` (``check("workers", n)``) itself: the same rule and the same message. Scenario values have
their own table, ``drake_ibvs.scenarios.RANGES``. Only the standard library is imported.
"""

import math

# name: (low, high, type, what it is); both ends included.
RANGES = {
    "grid": (2, 1000, int, "points per axis of a slice"),
    "samples": (1, 10_000_000, int, "random samples"),
    "samples_6d": (1, 10_000_000, int, "feasible starts per Jacobian choice and image"),
    "samples_6d_noisy": (1, 10_000_000, int, "feasible starts per law"),
    "workers": (1, 64, int, "worker processes (a typo like 1000 must not fork-bomb)"),
    "batch": (1, 100_000, int, "samples simulated together"),
    "seed": (0, 2**63 - 1, int, "the seed of the random samples"),
    "focal_factor": (1e-3, 1e3, float, "assumed f / true f"),
    "baseline_factor": (1e-3, 1e3, float, "assumed d / true d"),
    "max_steps": (1, 10**12, int, "the cap on control steps"),
    "time_budget": (1.0, 86_400.0, float, "the certificate's search budget (s)"),
    "check_samples": (0, 1_000_000, int, "sampled starts inside a certified set"),
    "max_boxes": (1, 10**9, int, "the certificate's search budget in boxes"),
    "scheduler_timeout": (0.1, 86_400.0, float, "the wait for a Dask scheduler or worker (s)"),
}


class ArgumentError(ValueError):
    """An option's value out of its range; ``field`` is the option (``--grid``)."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


def option(name: str) -> str:
    """The command-line option of a ``RANGES`` name (``samples_6d`` -> ``--samples-6d``)."""
    return "--" + name.replace("_", "-")


def range_text(name: str) -> str:
    """``[low, high]`` of a ``RANGES`` name, as the messages and the help state it."""
    low, high, kind, _ = RANGES[name]
    if kind is int:
        return f"[{low}, {high}]"
    return f"[{low:g}, {high:g}]"


def check(name: str, value, field: str | None = None):
    """``value`` (None passes: the default), checked against ``RANGES[name]``.

    Raises:
        ArgumentError: naming ``field`` (default: the option), the range and the value.
    """
    if value is None:
        return None
    low, high, kind, _ = RANGES[name]
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind is int:
        inside = number and isinstance(value, int) and low <= value <= high
        what = "an integer"
    else:
        inside = number and math.isfinite(value) and low <= value <= high
        what = "a finite number"
    if not inside:
        raise ArgumentError(
            field or option(name), f"must be {what} in {range_text(name)} (got {value!r})"
        )
    return value
