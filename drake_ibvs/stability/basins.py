"""Basins of attraction: full nonlinear runs over grids or random samples of initial errors.

Each sample is one ``simulate`` of the base scenario with another initial error (and Jacobian
choice, sensor, calibration), classified by its status. Samples run in parallel worker processes
(the scenario travels as its YAML text: Drake's schema types do not pickle), and the results are
saved as ``sweep.csv`` (one row per sample), ``sweep.npz`` (the status grids) and
``sweep.json`` (the specification, counts, fractions converged, throughput).

Slices (the initial error X_err, in the goal camera frame, ``X_OC_initial = X_OC_desired X_err``):

- ``depth_roll``: translation along the optical axis ``tz`` (m; + towards the target) x rotation
  about it ``yaw`` (deg): where the fixed monocular Jacobian's depth is most wrong, and the classic
  large-rotation failure of point-feature IBVS.
- ``lateral_tilt``: lateral offset ``tx`` (m) x tilt about the camera's y axis ``pitch`` (deg).
- ``random``: uniform samples of all six components within ``RANDOM_BOX``.

For a SCARA, a start that needs a tilt of the head is recorded ``unreachable`` without a run.
"""

import concurrent.futures
import csv
import dataclasses
import json
import math
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np
import tqdm
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.scenarios import Scenario, ScenarioError, SensorConfig, parse_scenario, validate
from drake_ibvs.simulation import simulate


@dataclasses.dataclass(frozen=True)
class Slice:
    name: str
    axes: tuple  # (name, unit, low, high) x 2
    description: str

    def error(self, v0, v1) -> RigidTransform:
        """X_err at the slice's coordinates (axis units: m and deg)."""
        values = {"tx": 0.0, "ty": 0.0, "tz": 0.0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0}
        values[self.axes[0][0]] = v0
        values[self.axes[1][0]] = v1
        rpy = [math.radians(values[a]) for a in ("roll", "pitch", "yaw")]
        return RigidTransform(RollPitchYaw(*rpy), [values["tx"], values["ty"], values["tz"]])


SLICES = {
    "depth_roll": Slice(
        "depth_roll",
        (("tz", "m", -1.5, 0.35), ("yaw", "deg", 0.0, 180.0)),
        "translation along the optical axis (m, + towards the target) x rotation about it (deg)",
    ),
    "lateral_tilt": Slice(
        "lateral_tilt",
        (("tx", "m", -0.4, 0.4), ("pitch", "deg", -60.0, 60.0)),
        "lateral offset along x (m) x tilt about the camera's y axis (deg)",
    ),
}
# Half-widths of the random sampling box: translations (m), angles (deg).
RANDOM_BOX = {"tx": 0.3, "ty": 0.3, "tz": 0.4, "roll": 45.0, "pitch": 45.0, "yaw": 180.0}
STATUS_ORDER = [s.label for s in Status if s is not Status.RUNNING]
STATUS_COLOURS = {
    Status.RUNNING: "#ffffff",
    Status.CONVERGED: "#2e7d32",
    Status.CONVERGING: "#9ccc65",
    Status.STALLED: "#fbc02d",
    Status.DIVERGED: "#c62828",
    Status.POINT_BEHIND_CAMERA: "#6a1b9a",
    Status.FEATURE_OUT_OF_VIEW: "#ef6c00",
    Status.SINGULAR_JACOBIAN: "#1565c0",
    Status.INVALID_DISPARITY: "#00838f",
    Status.JOINT_LIMIT: "#5d4037",
    Status.UNREACHABLE: "#9e9e9e",
    Status.ARM_SINGULARITY: "#000000",
    Status.FEATURE_LOST: "#f06292",
    Status.INFEASIBLE_START: "#e0e0e0",
}


def fitted_sensor(scenario: Scenario, margin=1.25, pixel_size=10e-6) -> SensorConfig:
    """A sensor whose image holds the goal view with ``margin`` to spare (both stereo images and
    the monocular one), square pixels of ``pixel_size``, sizes rounded up to 16 pixels."""
    p_CP = scenario.X_CO_desired.multiply(scenario.p_OP.T).T
    cam = scenario.camera
    xs, ys = geometry.image_points(
        geometry.stereo_project(p_CP, cam.focal_length, cam.baseline), True
    )
    xm, ym = geometry.image_points(geometry.mono_project(p_CP, cam.focal_length), False)
    half_x = max(np.abs(xs).max(), np.abs(xm).max()) * margin
    half_y = max(np.abs(ys).max(), np.abs(ym).max()) * margin
    width = int(16 * math.ceil(2 * half_x / pixel_size / 16))
    height = int(16 * math.ceil(2 * half_y / pixel_size / 16))
    return SensorConfig(width=width, height=height, pixel_size=pixel_size)


@dataclasses.dataclass
class SweepSpec:
    """What to sweep. ``grid`` points per axis for a slice, or ``samples`` for ``random``."""

    slice: str = "depth_roll"
    grid: int = 13
    samples: int = 200
    seed: int = 0
    jacobians: tuple = ("stereo", "mono_desired", "mono_mean")
    sensors: tuple = (False, True)  # unbounded image, and a finite one (fitted_sensor)
    # Multiplicative errors of the f and d the law assumes (1: exact).
    focal_factor: float = 1.0
    baseline_factor: float = 1.0
    duration: float | None = None  # None: the scenario's

    def points(self) -> np.ndarray:
        """(N, 2) slice coordinates, or (N, 6) for random samples."""
        if self.slice == "random":
            rng = np.random.default_rng(self.seed)
            box = np.array(list(RANDOM_BOX.values()))
            return rng.uniform(-box, box, (self.samples, 6))
        (_, _, lo0, hi0), (_, _, lo1, hi1) = SLICES[self.slice].axes
        v0, v1 = np.linspace(lo0, hi0, self.grid), np.linspace(lo1, hi1, self.grid)
        return np.array([(a, b) for b in v1 for a in v0])

    def error(self, point) -> RigidTransform:
        if self.slice == "random":
            tx, ty, tz, roll, pitch, yaw = point
            return RigidTransform(RollPitchYaw(*np.radians([roll, pitch, yaw])), [tx, ty, tz])
        return SLICES[self.slice].error(*point)


def sample_scenario(base: Scenario, spec: SweepSpec, point, kind: str, sensor: bool) -> Scenario:
    """The scenario of one sample."""
    scenario = base.with_jacobian(kind).with_initial_error(spec.error(point))
    camera = dataclasses.replace(base.camera, sensor=fitted_sensor(base) if sensor else None)
    calibration = dataclasses.replace(
        base.calibration,
        focal_length=base.assumed_focal_length * spec.focal_factor,
        baseline=base.assumed_baseline * spec.baseline_factor,
    )
    changes = {"camera": camera, "calibration": calibration}
    if spec.duration is not None:
        changes["duration"] = spec.duration
    return dataclasses.replace(scenario, **changes)


def run_sample(base: Scenario, spec: SweepSpec, point, kind: str, sensor: bool) -> dict:
    """One sample: its simulation's outcome.

    A start the robot cannot take (a SCARA asked to tilt its head) is not run: it is recorded as
    ``unreachable`` with no step.
    """
    scenario = sample_scenario(base, spec, point, kind, sensor)
    try:
        validate(scenario)
    except ScenarioError as e:
        if e.field != "initial_error":
            raise
        return {"status": Status.UNREACHABLE.label, "steps": 0, "final_error_ratio": 1.0}
    result = simulate(scenario)
    return {
        "status": result.status.label,
        "steps": result.steps,
        "final_error_ratio": result.final_error_norm / max(result.initial_error_norm, 1e-300),
    }


def _worker(base_yaml: str, spec: SweepSpec, tasks: list) -> list:
    return _worker_local(parse_scenario(base_yaml), spec, tasks)


@dataclasses.dataclass
class SweepResult:
    spec: SweepSpec
    scenario: str
    points: np.ndarray
    rows: list  # dicts: index, point, jacobian, sensor, status, steps, final_error_ratio
    elapsed: float
    workers: int

    def fraction_converged(self) -> dict:
        """{jacobian: {"unbounded"/"sensor": fraction}}."""
        out = {}
        for kind in self.spec.jacobians:
            out[kind] = {}
            for sensor in self.spec.sensors:
                rows = [r for r in self.rows if r["jacobian"] == kind and r["sensor"] == sensor]
                converged = sum(r["status"] == Status.CONVERGED.label for r in rows)
                out[kind]["sensor" if sensor else "unbounded"] = converged / max(len(rows), 1)
        return out

    def counts(self) -> dict:
        out = {}
        for kind in self.spec.jacobians:
            for sensor in self.spec.sensors:
                key = f"{kind}/{'sensor' if sensor else 'unbounded'}"
                rows = [r for r in self.rows if r["jacobian"] == kind and r["sensor"] == sensor]
                out[key] = {s: sum(r["status"] == s for r in rows) for s in STATUS_ORDER}
                out[key] = {s: n for s, n in out[key].items() if n}
        return out

    def status_grid(self, kind: str, sensor: bool) -> np.ndarray:
        """(grid, grid) status codes of a slice sweep, rows along axis 1."""
        codes = np.zeros(len(self.points), dtype=int)
        for r in self.rows:
            if r["jacobian"] == kind and r["sensor"] == sensor:
                codes[r["index"]] = Status[r["status"].upper()].value
        n = self.spec.grid
        return codes.reshape(n, n)

    def disagreements(self, a: str = "stereo", b: str = "mono_desired", examples: int = 5) -> dict:
        """Where one Jacobian choice converges and the other does not, per sensor setting:
        counts and a few initial errors (the sweep's coordinates) of each kind."""
        out = {}
        if a not in self.spec.jacobians or b not in self.spec.jacobians:
            return out
        converged = Status.CONVERGED.label
        for sensor in self.spec.sensors:
            status = {
                (r["jacobian"], r["index"]): r["status"] for r in self.rows if r["sensor"] == sensor
            }
            only_a = [
                i for i in range(len(self.points)) if status[(a, i)] == converged != status[(b, i)]
            ]
            only_b = [
                i for i in range(len(self.points)) if status[(b, i)] == converged != status[(a, i)]
            ]
            out["sensor" if sensor else "unbounded"] = {
                f"{a}_only": len(only_a),
                f"{b}_only": len(only_b),
                f"{a}_only_examples": [
                    {"point": self.points[i].tolist(), b: status[(b, i)]} for i in only_a[:examples]
                ],
                f"{b}_only_examples": [
                    {"point": self.points[i].tolist(), a: status[(a, i)]} for i in only_b[:examples]
                ],
            }
        return out

    @property
    def throughput(self) -> float:
        return len(self.rows) / self.elapsed if self.elapsed > 0 else float("nan")

    def metadata(self) -> dict:
        spec = dataclasses.asdict(self.spec)
        return {
            "scenario": self.scenario,
            "spec": spec,
            "slice": None
            if self.spec.slice == "random"
            else {
                "axes": [list(a) for a in SLICES[self.spec.slice].axes],
                "description": SLICES[self.spec.slice].description,
            },
            "random_box": RANDOM_BOX if self.spec.slice == "random" else None,
            "num_runs": len(self.rows),
            "workers": self.workers,
            "elapsed_s": self.elapsed,
            "runs_per_second": self.throughput,
            "fraction_converged": self.fraction_converged(),
            "counts": self.counts(),
            "stereo_vs_mono_desired": self.disagreements(),
        }


def default_workers() -> int:
    return max(1, multiprocessing.cpu_count())


def run_sweep(
    base: Scenario, spec: SweepSpec, workers: int | None = None, progress: bool = False
) -> SweepResult:
    """Runs every sample of the sweep, in ``workers`` processes (1: in this process).

    Args:
        progress: show a progress bar (``tqdm``, on stderr).
    """
    workers = default_workers() if workers is None else workers
    points = spec.points()
    tasks = [
        (i, tuple(p), kind, sensor)
        for kind in spec.jacobians
        for sensor in spec.sensors
        for i, p in enumerate(points)
    ]
    meta = {(i, kind, sensor): p for i, p, kind, sensor in tasks}
    results = {}
    start = time.perf_counter()
    chunk = max(1, min(32, len(tasks) // (4 * workers) or 1))
    chunks = [tasks[i : i + chunk] for i in range(0, len(tasks), chunk)]
    bar = tqdm.tqdm(
        total=len(tasks), unit="run", desc=spec.slice, disable=not progress, file=sys.stderr
    )
    with bar:
        if workers == 1:
            for c in chunks:
                outcomes = _worker_local(base, spec, c)
                results.update(outcomes)
                bar.update(len(outcomes))
        else:
            base_yaml = yaml_dump_typed(base)
            context = multiprocessing.get_context("spawn")
            with concurrent.futures.ProcessPoolExecutor(
                max_workers=workers, mp_context=context
            ) as pool:
                futures = [pool.submit(_worker, base_yaml, spec, c) for c in chunks]
                for future in concurrent.futures.as_completed(futures):
                    outcomes = future.result()
                    results.update(outcomes)
                    bar.update(len(outcomes))
    elapsed = time.perf_counter() - start
    rows = []
    for (i, kind, sensor), outcome in sorted(
        results.items(), key=lambda kv: (kv[0][1], kv[0][2], kv[0][0])
    ):
        rows.append(
            {
                "index": i,
                "point": list(meta[(i, kind, sensor)]),
                "jacobian": kind,
                "sensor": sensor,
                **outcome,
            }
        )
    return SweepResult(spec, base.name, points, rows, elapsed, workers)


def _worker_local(base, spec, tasks):
    return [
        ((index, kind, sensor), run_sample(base, spec, point, kind, sensor))
        for index, point, kind, sensor in tasks
    ]


def save_sweep(result: SweepResult, out_dir: Path, name: str = "sweep") -> list:
    """Writes ``NAME.csv``, ``NAME.npz`` and ``NAME.json``; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    axes = (
        [a[0] for a in SLICES[result.spec.slice].axes]
        if result.spec.slice != "random"
        else list(RANDOM_BOX)
    )
    csv_path = out_dir / f"{name}.csv"
    with open(csv_path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["index", *axes, "jacobian", "sensor", "status", "steps", "final_error_ratio"]
        )
        for r in result.rows:
            writer.writerow(
                [
                    r["index"],
                    *r["point"],
                    r["jacobian"],
                    int(r["sensor"]),
                    r["status"],
                    r["steps"],
                    repr(r["final_error_ratio"]),
                ]
            )
    arrays = {"points": result.points}
    if result.spec.slice != "random":
        for kind in result.spec.jacobians:
            for sensor in result.spec.sensors:
                arrays[f"status_{kind}_{'sensor' if sensor else 'unbounded'}"] = result.status_grid(
                    kind, sensor
                )
    npz_path = out_dir / f"{name}.npz"
    np.savez(npz_path, **arrays)
    json_path = out_dir / f"{name}.json"
    meta = result.metadata()
    meta["status_codes"] = {s.label: s.value for s in Status}
    meta["files"] = [csv_path.name, npz_path.name]
    json_path.write_text(json.dumps(meta, indent=2) + "\n")
    return [csv_path, npz_path, json_path]


def plot_sweep(result: SweepResult, path: Path) -> Path:
    """Status maps of a slice sweep: one panel per Jacobian choice and sensor setting."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    spec = result.spec
    if spec.slice == "random":
        raise ValueError("maps are for slice sweeps")
    (n0, u0, lo0, hi0), (n1, u1, lo1, hi1) = SLICES[spec.slice].axes
    codes = [s.value for s in Status]
    colours = [STATUS_COLOURS[s] for s in Status]
    cmap = ListedColormap(colours[: len(codes)])
    norm = BoundaryNorm(np.arange(len(codes) + 1) - 0.5, cmap.N)
    panels = [(k, s) for k in spec.jacobians for s in spec.sensors]
    fig = Figure(figsize=(4.2 * len(spec.jacobians), 3.8 * len(spec.sensors)))
    axes = fig.subplots(len(spec.sensors), len(spec.jacobians), squeeze=False)
    for (kind, sensor), ax in zip(panels, axes.T.ravel(), strict=True):
        grid = result.status_grid(kind, sensor)
        h0, h1 = (hi0 - lo0) / (2 * (spec.grid - 1)), (hi1 - lo1) / (2 * (spec.grid - 1))
        ax.imshow(
            grid,
            origin="lower",
            extent=[lo0 - h0, hi0 + h0, lo1 - h1, hi1 + h1],  # cells centred on the samples
            aspect="auto",
            cmap=cmap,
            norm=norm,
            interpolation="nearest",
        )
        fraction = np.mean(grid == Status.CONVERGED.value)
        ax.set_title(
            f"{kind}, {'finite sensor' if sensor else 'unbounded'}: {fraction:.0%} converged",
            fontsize=9,
        )
        ax.set_xlabel(f"{n0} ({u0})")
        ax.set_ylabel(f"{n1} ({u1})")
    present = sorted({c for k, s in panels for c in np.unique(result.status_grid(k, s))})
    handles = [Rectangle((0, 0), 1, 1, color=colours[c]) for c in present]
    fig.legend(
        handles,
        [Status(c).label for c in present],
        loc="lower center",
        ncol=len(present),
        fontsize=8,
    )
    fig.suptitle(
        f"{result.scenario}: outcome by initial error ({SLICES[spec.slice].description})",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    fig.savefig(path, dpi=100)
    return Path(path)
