"""Sampled checks of a certificate: not the proof, the evidence that it is not wrong and a
measure of how conservative it is (issue 18).

- ``check_inside``: runs from starts drawn uniformly inside the certified set, in the batched
  simulation (every one must converge), and the first step of the loop's own float step map at
  each (every one must decrease V). With the SCARA's held command (a latency) the runs start at
  rest (w = 0, the loop's default state) inside the slice ``{V(e, 0) <= rho}`` and the first
  step is sampled over the whole 8-D set (w != 0 too); ``certify_latency.run_held_starts`` runs
  the loop from held commands as well.
- ``largest_converging_scale``: the largest tried multiple k of the certified ellipsoid from
  whose boundary every sampled run still converges (the sampled set the certificate is part of).
- ``slice_check``: a slice of the sweeps (``sweep_spec.ALL_SLICES``): V / rho on a fine grid of the
  slice's two coordinates (the others 0) and the sampled outcomes on a coarser one, over the
  whole slice and over a window around the goal a few times the certified set's size; the
  sampled failures inside the certified boundary (there must be none) and the ratio of the
  certified to the sampled basin's area in the slice.

Every start goes through ``basins.run_chunk``: the same runs, statuses and infeasibility rules as
a sweep.
"""

import dataclasses
import math

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.scenarios import Scenario
from drake_ibvs.stability.basins import run_chunk
from drake_ibvs.stability.certify_latency import rest_states
from drake_ibvs.stability.pool import study_executor
from drake_ibvs.stability.sweep_spec import ALL_SLICES, SCARA_SLICES, SLICES

# A run that converges, or is still converging when its time is up (no counterexample).
GOOD = (int(Status.CONVERGED), int(Status.CONVERGING))
CHUNK = 2000  # starts per batched simulation
# Multiples of the certified ellipsoid tried for the sampled comparison.
SCALES = (1.0, 1.25, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10, 12, 16, 20, 25, 32, 40, 50, 64, 80, 100)


def slices_for(scenario: Scenario) -> tuple:
    """The sweeps' slices that suit the scenario's robot (names)."""
    return tuple(SCARA_SLICES if scenario.is_scara else SLICES)


def errors_of(certificate, states) -> np.ndarray:
    """Homogeneous matrices X_err (B, 4, 4) of certificate states (B, dim)."""
    x7 = certificate.states_to_pose_vectors(states)
    return np.array(
        [
            RigidTransform(Quaternion(v[:4] / np.linalg.norm(v[:4])), v[4:]).GetAsMatrix4()
            for v in x7
        ]
    ).reshape(-1, 4, 4)


def inside_states(certificate, n: int, seed: int = 0) -> np.ndarray:
    """n states drawn uniformly inside the certified ellipsoid {V <= rho} (B, dim) (degree 4:
    inside its set, ``QuarticCertificate.inside_states``)."""
    if hasattr(certificate, "inside_states"):
        return certificate.inside_states(n, seed)
    rng = np.random.default_rng(seed)
    d = certificate.dimension
    u = rng.normal(size=(n, d))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = rng.uniform(size=(n, 1)) ** (1.0 / d)
    return (math.sqrt(certificate.rho) * r * u) @ certificate.M.T


def run_starts(scenario: Scenario, X_errs, workers: int = 1, progress=None) -> np.ndarray:
    """The statuses (B,) of runs from the initial errors X_errs (B, 4, 4), by ``run_chunk``."""
    X_errs = np.asarray(X_errs, dtype=float).reshape(-1, 4, 4)
    text = yaml_dump_typed(scenario)
    parts = [X_errs[i : i + CHUNK] for i in range(0, len(X_errs), CHUNK)]
    statuses = []
    with study_executor(workers) as pool:
        if pool is None:  # this process
            results = (run_chunk(text, part) for part in parts)
        else:
            results = (f.result() for f in [pool.submit(run_chunk, text, p) for p in parts])
        for result in results:
            statuses.append(result["status"])
            if progress is not None:
                progress(sum(len(s) for s in statuses), len(X_errs))
    return np.concatenate(statuses) if statuses else np.zeros(0, dtype=int)


def _counts(statuses) -> dict:
    labels, counts = np.unique(np.asarray(statuses, dtype=int), return_counts=True)
    return {Status(int(c)).label: int(k) for c, k in zip(labels, counts, strict=True)}


def is_empty(certificate) -> bool:
    """Whether the certified set is empty: rho = 0, and for degree 4 its quadratic core's too (a
    degree-4 set holds its core even where rho4 <= 0: the quadratic certificate stands)."""
    return certificate.rho <= 0.0 and getattr(certificate, "core_rho", 0.0) <= 0.0


def check_inside(
    certificate, scenario: Scenario, samples: int = 10_000, seed: int = 0, workers: int = 1,
    progress=None,
) -> dict:  # fmt: skip
    """Runs from ``samples`` starts drawn uniformly inside the certified set, and the first step's
    decrease of V at each. A certificate is contradicted if ``failed`` or ``not_decreasing`` is
    not 0; an empty set (rho = 0) has nothing to check.

    Returns:
        JSON-ready: samples, seed, statuses (label: count), failed (runs neither converged nor
        converging), not_decreasing (starts where V(F(x)) >= V(x) or the step failed).
    """
    if is_empty(certificate) or samples == 0:
        return {"samples": 0, "seed": seed, "statuses": {}, "failed": 0, "not_decreasing": 0}
    states = inside_states(certificate, samples, seed)
    # With the held command (a latency) the runs start at rest, w = 0 (the loop's default
    # state), inside the slice {V(e, 0) <= rho}; V's decrease is sampled over the whole set.
    starts = rest_states(certificate, samples, seed) if certificate.holds_command else states
    statuses = run_starts(scenario, errors_of(certificate, starts), workers, progress)
    decreasing = certificate.first_step_decreases(states)
    out = {
        "samples": int(samples),
        "seed": int(seed),
        "statuses": _counts(statuses),
        "failed": int(np.count_nonzero(~np.isin(statuses, GOOD))),
        "not_decreasing": int(np.count_nonzero(~decreasing)),
    }
    if certificate.holds_command:
        out["runs_start"] = "at rest (held command w = 0), inside {V(e, 0) <= rho}"
    return out


def largest_converging_scale(
    certificate, scenario: Scenario, samples: int = 200, seed: int = 0, workers: int = 1
) -> float:
    """The largest k of ``SCALES`` with every sampled run from the boundary of k times the
    certified ellipsoid converging (0 when rho = 0, or when even k = 1 fails)."""
    if is_empty(certificate):
        return 0.0
    if certificate.holds_command:  # runs start at rest: the slice's boundary
        unit = rest_states(certificate, samples, seed, boundary=True)
    else:
        unit = certificate.boundary(samples, seed=seed)
    best = 0.0
    for k in SCALES:
        X7 = certificate.states_to_pose_vectors(k * unit)
        _, ok = certificate.pose_vectors_to_states(X7)
        if not np.all(ok) or not np.all(np.isfinite(X7)):  # beyond the chart or the arm
            break
        if not np.all(
            np.isin(run_starts(scenario, errors_of(certificate, k * unit), workers), GOOD)
        ):
            break
        best = float(k)
    return best


# ---- slices ------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Window:
    """A rectangle of a slice's two coordinates (axis units: m, deg)."""

    low: tuple
    high: tuple

    @property
    def area(self) -> float:
        return (self.high[0] - self.low[0]) * (self.high[1] - self.low[1])

    def grid(self, n: int) -> tuple:
        """(a (n,), b (n,), points (n * n, 2)), b the slow axis (rows of a status grid)."""
        a = np.linspace(self.low[0], self.high[0], n)
        b = np.linspace(self.low[1], self.high[1], n)
        A, Bm = np.meshgrid(a, b)
        return a, b, np.column_stack([A.ravel(), Bm.ravel()])


@dataclasses.dataclass(frozen=True)
class SliceCheck:
    """A certificate seen in one slice: see ``slice_check``."""

    slice: str
    axes: tuple  # (name, unit, low, high) x 2, the slice's own
    full: Window
    zoom: Window
    fine: int
    ratio_full: np.ndarray  # (fine, fine) V / rho over the full window (inf: outside the chart)
    ratio_zoom: np.ndarray  # (fine, fine) over the zoom window
    grid: int
    status_full: np.ndarray  # (grid, grid) Status codes of the sampled runs
    status_zoom: np.ndarray
    failures_inside: int  # sampled runs inside the certified boundary that failed
    samples_inside: int
    certified_area: float  # in axis units (m deg, m^2, ...)
    sampled_area: float  # the converged cells' area over the full slice

    @property
    def area_ratio(self) -> float | None:
        return self.certified_area / self.sampled_area if self.sampled_area > 0 else None

    def to_dict(self) -> dict:
        return {
            "slice": self.slice,
            "axes": [list(a) for a in self.axes],
            "zoom": {"low": list(self.zoom.low), "high": list(self.zoom.high)},
            "grid": self.grid,
            "samples_inside": self.samples_inside,
            "failures_inside": self.failures_inside,
            "statuses_full": _counts(self.status_full),
            "statuses_zoom": _counts(self.status_zoom),
            "certified_area": self.certified_area,
            "sampled_area": self.sampled_area,
            "area_ratio": self.area_ratio,
            "area_unit": f"{self.axes[0][1]} {self.axes[1][1]}",
        }


def slice_ratio(certificate, slice_name: str, points) -> np.ndarray:
    """V / rho (B,) at slice points (B, 2) (inf where the state is outside the chart or the
    arm's reach)."""
    s = ALL_SLICES[slice_name]
    X7 = np.array([geometry.pose_vector(s.error(a, b)) for a, b in points]).reshape(-1, 7)
    states, ok = certificate.pose_vectors_to_states(X7)
    if hasattr(certificate, "ratio"):  # degree 4: its set's gauge (``QuarticCertificate``)
        return np.where(ok, certificate.ratio(np.where(ok[:, None], states, 0.0)), np.inf)
    V = certificate.V(np.where(ok[:, None], states, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = V / certificate.rho if certificate.rho > 0 else np.full(len(V), np.inf)
    return np.where(ok, ratio, np.inf)


def _axis_extent(certificate, slice_name, axis, high) -> float:
    """The largest |v| along one slice axis (the other 0) inside the certified set (bisection
    of the float V; 0 when rho = 0)."""
    if is_empty(certificate):
        return 0.0

    def inside(v):
        point = [0.0, 0.0]
        point[axis] = v
        return bool(slice_ratio(certificate, slice_name, [point])[0] <= 1.0)

    extent = 0.0
    for sign in (1.0, -1.0):
        lo, hi = 0.0, high
        if inside(sign * hi):
            extent = max(extent, hi)
            continue
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if inside(sign * mid) else (lo, mid)
        extent = max(extent, lo)
    return extent


def slice_check(
    certificate, scenario: Scenario, slice_name: str, *, grid: int = 25, fine: int = 201,
    zoom: float = 3.0, workers: int = 1,
) -> SliceCheck:  # fmt: skip
    """The certificate in one slice (module description). The zoom window is ``zoom`` times the
    certified set's extent along each axis, centred on the goal."""
    s = ALL_SLICES[slice_name]
    (_, _, lo0, hi0), (_, _, lo1, hi1) = s.axes
    full = Window((lo0, lo1), (hi0, hi1))
    span = (max(abs(lo0), abs(hi0)), max(abs(lo1), abs(hi1)))
    half = [zoom * _axis_extent(certificate, slice_name, i, span[i]) for i in (0, 1)]
    half = [h if h > 0 else 0.02 * span[i] for i, h in enumerate(half)]  # rho = 0: a small window
    # Clipped to the slice's own range on each side the slice extends to (depth_roll's yaw
    # starts at 0: its window still shows both signs).
    low = [max(-h, a) if a < 0 else -h for h, a in zip(half, (lo0, lo1), strict=True)]
    high = [min(h, b) if b > 0 else h for h, b in zip(half, (hi0, hi1), strict=True)]
    window = Window(tuple(low), tuple(high))
    ratios, statuses = [], []
    for w in (full, window):
        _, _, points = w.grid(fine)
        ratios.append(slice_ratio(certificate, slice_name, points).reshape(fine, fine))
        _, _, points = w.grid(grid)
        X_errs = np.array([s.error(a, b).GetAsMatrix4() for a, b in points])
        statuses.append(run_starts(scenario, X_errs, workers).reshape(grid, grid))
    inside = []
    for w, status in zip((full, window), statuses, strict=True):
        _, _, points = w.grid(grid)
        r = slice_ratio(certificate, slice_name, points)
        inside.append((r <= 1.0, status.ravel()))
    samples_inside = sum(int(np.count_nonzero(m)) for m, _ in inside)
    failures_inside = sum(int(np.count_nonzero(m & ~np.isin(st, GOOD))) for m, st in inside)
    certified_area = float(np.mean(ratios[1] <= 1.0)) * window.area
    if np.any(ratios[1][[0, -1], :] <= 1.0) or np.any(ratios[1][:, [0, -1]] <= 1.0):
        # The set reaches the window's edge (clipped to the slice): measure it on the slice.
        certified_area = float(np.mean(ratios[0] <= 1.0)) * full.area
    sampled_area = float(np.mean(np.isin(statuses[0], GOOD))) * full.area
    return SliceCheck(
        slice=slice_name, axes=s.axes, full=full, zoom=window, fine=fine, ratio_full=ratios[0],
        ratio_zoom=ratios[1], grid=grid, status_full=statuses[0], status_zoom=statuses[1],
        failures_inside=failures_inside, samples_inside=samples_inside,
        certified_area=certified_area, sampled_area=sampled_area,
    )  # fmt: skip
