"""A sweep's outcome: ``SweepResult`` (per-sample arrays for each Jacobian choice and sensor,
with their counts, basin fractions and 95 % Wilson intervals) and ``save_sweep``, its files.

Files: ``sweep.csv`` (one row per sample), ``sweep.npz`` (the status grids of a slice) and
``sweep.json`` (the specification, ``complete``, ``elapsed_s``, ``trajectory_steps``, ``counts``,
``fractions``; keys in ``SweepResult.metadata``).
"""

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from drake_ibvs.conventions import Status
from drake_ibvs.stability import disk_arrays
from drake_ibvs.stability.disk_arrays import _release, _savez_by_blocks
from drake_ibvs.stability.sweep_spec import ALL_SLICES, DEFAULT_BATCH, RANDOM_BOX, SweepSpec

STATUS_ORDER = [s.label for s in Status if s is not Status.RUNNING]
# Why a start is infeasible (sweep.csv's infeasible_reason; counts in sweep.json).
INFEASIBLE_REASONS = {
    Status.POINT_BEHIND_CAMERA: "behind_camera",
    Status.FEATURE_OUT_OF_VIEW: "out_of_view",
    Status.INVALID_DISPARITY: "invalid_disparity",
    Status.UNREACHABLE: "unreachable_by_the_arm",
}
REASON_CODES = {name: i + 1 for i, name in enumerate(INFEASIBLE_REASONS.values())}
Z_95 = 1.959963984540054  # the standard normal's 97.5 % quantile
NOT_RUN = -1  # the status code of a sample an interrupted sweep did not finish


def wilson_interval(successes: int, n: int, z: float = Z_95) -> list:
    """The Wilson score interval [lo, hi] of a binomial proportion (successes of n); [0, 1] for
    n = 0."""
    if n == 0:
        return [0.0, 1.0]
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denominator
    # Exactly 0 (1) when every trial fails (succeeds): round-off leaves centre -+ half 1 ulp off.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return [lo, hi]


REASON_NAMES = {code: name for name, code in REASON_CODES.items()}


def _optional(value: float):
    return None if not np.isfinite(value) else float(value)


def _row_values(arrays: dict, i: int) -> dict:
    return {
        "status": Status(int(arrays["status"][i])).label,
        "steps": int(arrays["steps"][i]),
        "final_error_ratio": float(arrays["final_error_ratio"][i]),
        "contraction_rate": _optional(arrays["contraction_rate"][i]),
        "time_to_tolerance": _optional(arrays["time_to_tolerance"][i]),
        "final_position_error": _optional(arrays["final_position_error"][i]),
        "final_rotation_error": _optional(arrays["final_rotation_error"][i]),
        "infeasible_reason": REASON_NAMES.get(int(arrays["infeasible_reason"][i])),
    }


FIELDS = (
    "status",
    "steps",
    "final_error_ratio",
    "contraction_rate",
    "time_to_tolerance",
    "final_position_error",
    "final_rotation_error",
)


@dataclasses.dataclass
class SweepResult:
    """A sweep's per-sample outcomes: for each (Jacobian choice, sensor) pair, arrays over the
    sample points (``run_chunk``'s fields; status ``NOT_RUN`` where an interrupted sweep did not
    finish a sample)."""

    spec: SweepSpec
    scenario: str
    points: np.ndarray
    groups: dict  # (jacobian, sensor) -> {field: (N,) array}
    elapsed: float
    workers: int
    complete: bool = True
    trajectory_steps: int = 0
    executor: str = "process pool"
    batch: int = DEFAULT_BATCH

    def _label(self, sensor: bool) -> str:
        return "sensor" if sensor else "unbounded"

    def _finished(self, kind, sensor) -> np.ndarray:
        return self.groups[(kind, sensor)]["status"] != NOT_RUN

    @property
    def rows(self) -> list:
        """One dict per finished sample: index, point, jacobian, sensor, and ``run_chunk``'s
        fields (None where undefined), ordered by Jacobian choice, sensor, index."""
        return list(self.iter_rows())

    def iter_rows(self):
        """``rows``, one at a time (a large sweep keeps only its arrays), read block by block
        (a streamed sweep's disk-backed arrays are released after each)."""
        for kind in self.spec.jacobians:
            for sensor in self.spec.sensors:
                arrays = self.groups[(kind, sensor)]
                status = arrays["status"]
                for start in range(0, len(status), disk_arrays._BLOCK):
                    finished = status[start : start + disk_arrays._BLOCK] != NOT_RUN
                    for i in start + np.flatnonzero(finished):
                        yield {
                            "index": int(i),
                            "point": self.points[i].tolist(),
                            "jacobian": kind,
                            "sensor": sensor,
                            **_row_values(arrays, i),
                        }
                    self.release()

    def release(self) -> None:
        """Drops the pages of a streamed sweep's disk-backed arrays from memory (nothing for an
        in-memory sweep)."""
        _release(self.points)
        for arrays in self.groups.values():
            for values in arrays.values():
                _release(values)

    @property
    def num_runs(self) -> int:
        return int(sum(np.count_nonzero(self._finished(k, s)) for k, s in self.groups))

    def counts(self) -> dict:
        """{jacobian: {"unbounded"/"sensor": {status: count}}}, every status (infeasible_start
        included; ``not_run`` for the samples an interrupted sweep left)."""
        out = {}
        for kind in self.spec.jacobians:
            out[kind] = {}
            for sensor in self.spec.sensors:
                codes = self.groups[(kind, sensor)]["status"]
                counts = {
                    s: int(np.count_nonzero(codes == Status[s.upper()])) for s in STATUS_ORDER
                }
                if not self.complete:
                    counts["not_run"] = int(np.count_nonzero(codes == NOT_RUN))
                out[kind][self._label(sensor)] = counts
                _release(codes)
        return out

    def infeasible_reasons(self) -> dict:
        """{jacobian: {"unbounded"/"sensor": {reason: count}}} of the infeasible starts."""
        out = {}
        for kind in self.spec.jacobians:
            out[kind] = {}
            for sensor in self.spec.sensors:
                reasons = self.groups[(kind, sensor)]["infeasible_reason"]
                out[kind][self._label(sensor)] = {
                    name: int(np.count_nonzero(reasons == code))
                    for name, code in REASON_CODES.items()
                    if np.any(reasons == code)
                }
                _release(reasons)
        return out

    def fractions(self) -> dict:
        """{jacobian: {"unbounded"/"sensor": {"converged": x, "interval_95": [lo, hi],
        "feasible": n}}}: the fraction of the feasible starts (finished, not infeasible_start)
        that converged, its 95 % Wilson interval and n (``converged`` None when n = 0)."""
        out = {}
        for kind in self.spec.jacobians:
            out[kind] = {}
            for sensor in self.spec.sensors:
                codes = self.groups[(kind, sensor)]["status"]
                feasible = (codes != NOT_RUN) & (codes != Status.INFEASIBLE_START)
                n = int(np.count_nonzero(feasible))
                converged = int(np.count_nonzero(codes == Status.CONVERGED))
                out[kind][self._label(sensor)] = {
                    "converged": converged / n if n else None,
                    "interval_95": wilson_interval(converged, n),
                    "feasible": n,
                }
                _release(codes)
        return out

    def fraction_converged(self) -> dict:
        """{jacobian: {"unbounded"/"sensor": fraction}} of the feasible starts (0 when none)."""
        return {
            kind: {label: v["converged"] or 0.0 for label, v in by_sensor.items()}
            for kind, by_sensor in self.fractions().items()
        }

    def status_grid(self, kind: str, sensor: bool) -> np.ndarray:
        """(grid, grid) status codes of a slice sweep, rows along axis 1 (0 where not run)."""
        codes = np.maximum(self.groups[(kind, sensor)]["status"], 0)
        n = self.spec.grid
        return codes.reshape(n, n)

    def disagreements(self, a: str = "stereo", b: str = "mono_desired", examples: int = 5) -> dict:
        """Where one Jacobian choice converges and the other does not, over the starts feasible
        for both, per sensor setting: counts and a few sample indices and points of each kind."""
        out = {}
        if a not in self.spec.jacobians or b not in self.spec.jacobians:
            return out
        converged, infeasible = int(Status.CONVERGED), int(Status.INFEASIBLE_START)
        for sensor in self.spec.sensors:
            sa, sb = self.groups[(a, sensor)]["status"], self.groups[(b, sensor)]["status"]
            both = (sa != NOT_RUN) & (sb != NOT_RUN) & (sa != infeasible) & (sb != infeasible)
            only_a = np.flatnonzero(both & (sa == converged) & (sb != converged))
            only_b = np.flatnonzero(both & (sb == converged) & (sa != converged))

            def listed(indices, other, codes):
                return [
                    {
                        "index": int(i),
                        "point": self.points[i].tolist(),
                        other: Status(int(codes[i])).label,
                    }
                    for i in indices[:examples]
                ]

            self.release()
            out[self._label(sensor)] = {
                "feasible_for_both": int(np.count_nonzero(both)),
                f"{a}_only": len(only_a),
                f"{b}_only": len(only_b),
                f"{a}_only_examples": listed(only_a, b, sb),
                f"{b}_only_examples": listed(only_b, a, sa),
            }
        return out

    @property
    def throughput(self) -> float:
        return self.num_runs / self.elapsed if self.elapsed > 0 else 0.0

    def metadata(self) -> dict:
        spec = dataclasses.asdict(self.spec)
        slice_ = ALL_SLICES.get(self.spec.slice)
        return {
            "scenario": self.scenario,
            "spec": spec,
            "slice": None
            if slice_ is None
            else {"axes": [list(a) for a in slice_.axes], "description": slice_.description},
            "random_box": RANDOM_BOX if self.spec.is_random else None,
            "complete": self.complete,
            "num_runs": self.num_runs,
            "workers": self.workers,
            "executor": self.executor,
            "batch": self.batch,
            "elapsed_s": self.elapsed,
            "trajectory_steps": self.trajectory_steps,
            "runs_per_second": self.throughput,
            "counts": self.counts(),
            "infeasible_reasons": self.infeasible_reasons(),
            "fractions": self.fractions(),
            "fraction_converged": self.fraction_converged(),
            "stereo_vs_mono_desired": self.disagreements(),
        }


def save_sweep(result: SweepResult, out_dir: Path, name: str = "sweep") -> list:
    """Writes ``NAME.csv``, ``NAME.npz`` and ``NAME.json`` (last: it marks the set complete, or
    ``complete: false`` for an interrupted sweep); returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    axes = result.spec.axes()
    csv_path = out_dir / f"{name}.csv"

    def text(value):
        return "" if value is None else repr(value)

    with open(csv_path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["index", *axes, "jacobian", "sensor", *FIELDS, "infeasible_reason"])
        for r in result.iter_rows():
            writer.writerow([
                r["index"],
                *r["point"],
                r["jacobian"],
                int(r["sensor"]),
                r["status"],
                r["steps"],
                repr(r["final_error_ratio"]),
                text(r["contraction_rate"]),
                text(r["time_to_tolerance"]),
                text(r["final_position_error"]),
                text(r["final_rotation_error"]),
                r["infeasible_reason"] or "",
            ])  # fmt: skip
    arrays = {"points": result.points}
    if not result.spec.is_random:
        for kind in result.spec.jacobians:
            for sensor in result.spec.sensors:
                arrays[f"status_{kind}_{'sensor' if sensor else 'unbounded'}"] = result.status_grid(
                    kind, sensor
                )
    npz_path = out_dir / f"{name}.npz"
    if any(isinstance(a, np.memmap) for a in arrays.values()):
        _savez_by_blocks(npz_path, arrays)
    else:
        np.savez(npz_path, **arrays)
    json_path = out_dir / f"{name}.json"
    meta = result.metadata()
    meta["status_codes"] = {s.label: s.value for s in Status}
    meta["files"] = [csv_path.name, npz_path.name]
    json_path.write_text(json.dumps(meta, indent=2, allow_nan=False) + "\n")
    return [csv_path, npz_path, json_path]
