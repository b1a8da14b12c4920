"""Basins of attraction: full nonlinear runs over grids or random samples of initial errors.

Each sample is the base scenario with another initial error (and Jacobian choice, sensor,
calibration), classified by ``simulation.classify`` (run-length-free: ``converged``,
``converging``, ``stalled``, ``diverged``, the failures). A start the loop cannot begin from (a
target point behind the camera, a feature out of a finite sensor's view, a head pose the SCARA
cannot reach) is ``infeasible_start``: never run, and left out of the basin fractions, which are
over each Jacobian choice's feasible starts, with a 95 % Wilson interval and the count.

Execution: the samples of one (Jacobian choice, sensor) pair are cut into chunks of at most
``batch`` samples; each chunk travels as plain data (the sample scenario's YAML text,
``yaml_dump_typed``, and an array of initial errors as 4 x 4 matrices) to ``run_chunk``, which runs
it as one batch (``simulation.simulate_batch``; samples the batch cannot run, the dynamic SCARA or
rendered vision, run one ``simulate`` each; each sample draws its measurement noise from its
own seed, ``sample_seed``). Chunks run on any
``concurrent.futures.Executor``: by default a local process pool (spawn), or a Dask cluster's
(``dask.distributed.Client(address).get_executor()``); the chunking does not depend on the
executor, so every executor gives the same sweep. Only per-sample outcomes are kept. On SIGINT or
SIGTERM the workers are stopped and ``SweepInterrupted`` carries what finished
(``complete: false``). Chunks are made and submitted as earlier ones finish (a bounded number in
flight). A local worker that dies (SIGKILL, out of memory) has its chunk re-run once on a fresh
pool; a chunk that kills its worker twice, a chunk that fails on its executor, or ``run_sweep``'s
``watch`` (the command line's Dask monitor) ends the sweep with ``SweepFailed``, which carries what
finished. With a ``scratch`` folder a large sweep keeps its per-sample arrays on disk (unnamed
temporary files, ``np.memmap``), released from memory as it goes. ``estimate_run`` and
``estimate_sweep`` state a command's memory and time before any work (the command line's budget).

Results: ``sweep.csv`` (one row per sample), ``sweep.npz`` (the status grids of a slice) and
``sweep.json`` (the specification, ``complete``, ``elapsed_s``, ``trajectory_steps``, ``counts``,
``fractions``; keys in ``SweepResult.metadata``).

Slices (the initial error X_err, in the goal camera frame, ``X_OC_initial = X_OC_desired X_err``):

- ``depth_roll``: translation along the optical axis ``tz`` (m; + towards the target) x rotation
  about it ``yaw`` (deg): where the fixed monocular Jacobian's depth is most wrong, and the classic
  large-rotation failure of point-feature IBVS.
- ``lateral_tilt``: lateral offset ``tx`` (m) x tilt about the camera's y axis ``pitch`` (deg).
- ``planar`` (for a 4-DoF SCARA: x, y, z, yaw only): ``tx`` x ``ty`` (m), the head's planar offset.
- ``height_yaw`` (SCARA): ``tz`` (m) x ``yaw`` (deg).
- ``random``: uniform samples of all six components within ``RANDOM_BOX``; ``random_scara``: of
  the SCARA's four (``tx, ty, tz, yaw``, within ``RANDOM_BOX``; roll and pitch 0).
"""

import concurrent.futures
import concurrent.futures.process
import contextlib
import csv
import dataclasses
import json
import math
import mmap
import multiprocessing
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import tqdm
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs import geometry, interrupts
from drake_ibvs.conventions import JacobianKind, Status
from drake_ibvs.loop import batches
from drake_ibvs.scenarios import (
    LIMITS,
    Scenario,
    ScenarioError,
    SensorConfig,
    parse_scenario,
    validate,
)
from drake_ibvs.simulation import simulate
from drake_ibvs.systems import scara

# The command line's --sensor choices: which image settings a sweep runs (False: unbounded).
SENSOR_CHOICES = {"off": (False,), "on": (True,), "both": (False, True)}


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
# Slices that suit a 4-DoF SCARA (its head moves in x, y, z and yaw only).
SCARA_SLICES = {
    "planar": Slice(
        "planar",
        (("tx", "m", -0.3, 0.3), ("ty", "m", -0.3, 0.3)),
        "planar offset of the head along x (m) x along y (m)",
    ),
    "height_yaw": Slice(
        "height_yaw",
        (("tz", "m", -0.3, 0.2), ("yaw", "deg", -180.0, 180.0)),
        "height along the optical axis (m, + towards the target) x yaw about it (deg)",
    ),
}
ALL_SLICES = {**SLICES, **SCARA_SLICES}
RANDOM_SLICES = ("random", "random_scara")
SLICE_NAMES = (*ALL_SLICES, *RANDOM_SLICES)
# Half-widths of the random sampling box: translations (m), angles (deg).
RANDOM_BOX = {"tx": 0.3, "ty": 0.3, "tz": 0.4, "roll": 45.0, "pitch": 45.0, "yaw": 180.0}
SCARA_AXES = ("tx", "ty", "tz", "yaw")
STATUS_ORDER = [s.label for s in Status if s is not Status.RUNNING]
# Why a start is infeasible (sweep.csv's infeasible_reason; counts in sweep.json).
INFEASIBLE_REASONS = {
    Status.POINT_BEHIND_CAMERA: "behind_camera",
    Status.FEATURE_OUT_OF_VIEW: "out_of_view",
    Status.INVALID_DISPARITY: "invalid_disparity",
    Status.UNREACHABLE: "unreachable_by_the_arm",
}
REASON_CODES = {name: i + 1 for i, name in enumerate(INFEASIBLE_REASONS.values())}
DEFAULT_BATCH = 2000  # samples per chunk: 2.1 us CPU per trajectory-step here, against 3.0 at 1000 and 5.5 at 250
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
    """What to sweep. ``grid`` points per axis for a slice, or ``samples`` for the random ones."""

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

    def __post_init__(self):
        """Checks each field (``ValueError`` / ``TypeError`` naming it); numpy scalars pass."""
        if not isinstance(self.slice, str) or self.slice not in SLICE_NAMES:
            raise ValueError(f"slice must be one of {', '.join(SLICE_NAMES)} (got {self.slice!r})")
        self.grid = _check_count("grid", self.grid, 2)
        self.samples = _check_count("samples", self.samples, 1)
        self.seed = _check_count("seed", self.seed, 0)
        if isinstance(self.jacobians, str) or not isinstance(self.jacobians, (tuple, list)):
            raise TypeError(f"jacobians must be a tuple of names (got {self.jacobians!r})")
        known = [k.value for k in JacobianKind]
        for kind in self.jacobians:
            if kind not in known:
                raise ValueError(f"jacobians: {kind!r} is not one of {', '.join(known)}")
        if not self.jacobians or len(set(self.jacobians)) != len(self.jacobians):
            raise ValueError(f"jacobians must name each choice once (got {self.jacobians!r})")
        self.jacobians = tuple(self.jacobians)
        if not isinstance(self.sensors, (tuple, list)) or not self.sensors:
            raise TypeError(f"sensors must be a tuple of booleans (got {self.sensors!r})")
        if any(not isinstance(s, (bool, np.bool_)) for s in self.sensors):
            raise TypeError(f"sensors must be a tuple of booleans (got {self.sensors!r})")
        if len(set(self.sensors)) != len(self.sensors):
            raise ValueError(f"sensors must name each setting once (got {self.sensors!r})")
        self.sensors = tuple(bool(s) for s in self.sensors)
        for name in ("focal_factor", "baseline_factor"):
            setattr(self, name, _check_positive(name, getattr(self, name)))
        if self.duration is not None:
            self.duration = _check_positive("duration", self.duration)

    @property
    def is_random(self) -> bool:
        return self.slice in RANDOM_SLICES

    def axes(self) -> list:
        """The coordinate names of ``points()``'s columns."""
        return list(RANDOM_BOX) if self.is_random else [a[0] for a in ALL_SLICES[self.slice].axes]

    def points(self, out: np.ndarray | None = None) -> np.ndarray:
        """(N, 2) slice coordinates, or (N, 6) for random samples (m and deg); random ones drawn
        into ``out`` (an (N, 6) array, a disk-backed one of a streamed sweep) block by block
        when given (the same numbers: the generator draws them in order)."""
        if self.is_random:
            rng = np.random.default_rng(self.seed)
            box = np.array(list(RANDOM_BOX.values()))
            if out is None:
                points = rng.uniform(-box, box, (self.samples, 6))
            else:
                points = out
                for start in range(0, self.samples, _BLOCK):
                    stop = min(start + _BLOCK, self.samples)
                    points[start:stop] = rng.uniform(-box, box, (stop - start, 6))
                    _release(points)
            if self.slice == "random_scara":
                points[:, [3, 4]] = 0.0  # no roll, no pitch
            return points
        (_, _, lo0, hi0), (_, _, lo1, hi1) = ALL_SLICES[self.slice].axes
        v0, v1 = np.linspace(lo0, hi0, self.grid), np.linspace(lo1, hi1, self.grid)
        return np.array([(a, b) for b in v1 for a in v0])

    def error(self, point) -> RigidTransform:
        if self.is_random:
            return error_from_point(point)
        return ALL_SLICES[self.slice].error(*point)


def _check_count(name: str, value, low: int, allow_none: bool = False):
    """An integer argument (numpy integers too), or a ``TypeError`` / ``ValueError`` naming it."""
    if value is None and allow_none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer (got {value!r})")
    if value < low:
        raise ValueError(f"{name} must be at least {low} (got {value!r})")
    return int(value)


def _check_positive(name: str, value) -> float:
    """A finite positive number (numpy scalars too), or a ``TypeError`` / ``ValueError``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise TypeError(f"{name} must be a number (got {value!r})")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite positive number (got {value!r})")
    return float(value)


_BLOCK = 1 << 18  # rows handled at once when a streamed sweep's arrays are filled or read


def _release(array) -> None:
    """Drops a disk-backed array's pages from this process's memory (they are in the file and
    the page cache; read again when touched): a streamed sweep's memory stays bounded."""
    mapping = getattr(array, "_mmap", None)
    if mapping is not None and hasattr(mapping, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
        with contextlib.suppress(OSError, ValueError):
            mapping.madvise(mmap.MADV_DONTNEED)


def _disk_array(folder, shape, dtype, fill=None) -> np.ndarray:
    """An array on an unnamed temporary file in ``folder`` (gone when the array is), filled with
    ``fill`` block by block (a new file reads as zeros)."""
    handle = tempfile.TemporaryFile(dir=folder)
    array = np.memmap(handle, dtype=dtype, mode="w+", shape=shape)
    handle.close()  # the mapping keeps the file
    rows = shape if isinstance(shape, int) else shape[0]
    if fill is not None and fill != 0:
        for start in range(0, rows, _BLOCK):
            array[start : start + _BLOCK] = fill
            _release(array)
    return array


def error_from_point(point) -> RigidTransform:
    """X_err of (tx, ty, tz, roll, pitch, yaw) (m, deg)."""
    tx, ty, tz, roll, pitch, yaw = point
    return RigidTransform(RollPitchYaw(np.radians([roll, pitch, yaw])), [tx, ty, tz])


def group_scenario(base: Scenario, spec: SweepSpec, kind: str, sensor: bool) -> Scenario:
    """The scenario of one (Jacobian choice, sensor) pair of a sweep, at the base's initial error."""
    scenario = base.with_jacobian(kind)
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


def sample_seed(seed: int, index: int) -> int:
    """The measurement seed of sample ``index`` of a sweep whose scenario has
    ``measurement.seed = seed``: each sample draws its own noise and frame drops, the same
    whatever the chunking (0..2^32 - 1)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def with_sample_seed(scenario: Scenario, index: int | None) -> Scenario:
    """The scenario with sample ``index``'s measurement seed (unchanged without a measurement
    model, or for ``index`` None)."""
    if index is None or not scenario.measurement.is_active:
        return scenario
    seed = sample_seed(scenario.measurement.seed, index)
    return dataclasses.replace(
        scenario, measurement=dataclasses.replace(scenario.measurement, seed=seed)
    )


def sample_scenario(
    base: Scenario, spec: SweepSpec, point, kind: str, sensor: bool, index: int | None = None
) -> Scenario:
    """The scenario of one sample (a user can re-run it: ``yaml_dump_typed``), with sample
    ``index``'s measurement seed."""
    group = group_scenario(base, spec, kind, sensor)
    return with_sample_seed(group, index).with_initial_error(spec.error(point))


def arm_reaches(scenario: Scenario, X_err: RigidTransform) -> bool:
    """Whether the SCARA can place its head at the start ``X_err`` (the scenario validation's
    check)."""
    X_WC = scenario.X_WO @ scenario.X_CO_desired.inverse() @ X_err
    return (
        scara.head_inverse_kinematics(X_WC, scenario.scara.elbow, scenario.head_mounting_error)
        is not None
    )


def run_chunk(scenario_yaml: str, X_errs, seeds=None) -> dict:
    """Runs one chunk of a sweep: the samples of one scenario at the initial errors ``X_errs``
    ((k, 4, 4) homogeneous matrices), with their measurement ``seeds`` (k; None: the scenario's),
    as one batch where the loop batches (``loop.batches``), else one ``simulate`` each.

    Everything in and out is plain data (it may run in another process or on a Dask worker).

    Returns:
        arrays of k: ``status`` (Status codes), ``steps`` (the sample at which the run was
        classified: the first sample at the tolerance when converged), ``final_error_ratio``,
        ``contraction_rate`` (1/s), ``time_to_tolerance`` (s; NaN for None), ``infeasible_reason``
        (``REASON_CODES``, 0: feasible); and ``trajectory_steps``, the control steps simulated.
    """
    from drake_ibvs.simulation import simulate_batch

    scenario = parse_scenario(scenario_yaml)
    X_errs = np.asarray(X_errs, dtype=float).reshape(-1, 4, 4)
    k = len(X_errs)
    out = {
        "status": np.full(k, int(Status.INFEASIBLE_START)),
        "steps": np.zeros(k, dtype=int),
        "final_error_ratio": np.ones(k),
        "contraction_rate": np.full(k, np.nan),
        "time_to_tolerance": np.full(k, np.nan),
        "infeasible_reason": np.zeros(k, dtype=int),
        "final_position_error": np.full(k, np.nan),
        "final_rotation_error": np.full(k, np.nan),
        "trajectory_steps": 0,
    }
    transforms = [RigidTransform(X) for X in X_errs]
    seeds = None if seeds is None else np.asarray(seeds, dtype=np.int64).reshape(k)
    feasible = np.ones(k, dtype=bool)
    if scenario.is_scara:
        feasible = np.array([arm_reaches(scenario, X) for X in transforms], dtype=bool)
        out["infeasible_reason"][~feasible] = REASON_CODES["unreachable_by_the_arm"]
    index = np.flatnonzero(feasible)
    if not len(index):
        return out
    if batches(scenario):
        result = simulate_batch(
            scenario, [transforms[i] for i in index], seeds=None if seeds is None else seeds[index]
        )
        out["status"][index] = result.status_codes
        out["steps"][index] = result.end_steps
        out["final_error_ratio"][index] = result.final_error_ratios
        out["contraction_rate"][index] = result.contraction_rates
        out["time_to_tolerance"][index] = result.times_to_tolerance
        out["trajectory_steps"] = int(result.trajectory_steps)
        errors = pose_errors(scenario, result.final_x_WC)
        out["final_position_error"][index], out["final_rotation_error"][index] = errors
        failures = result.stop_codes
    else:
        failures = np.zeros(len(index), dtype=int)
        period = scenario.controller.period
        for j, i in enumerate(index):
            sample = scenario
            if seeds is not None:
                measurement = dataclasses.replace(scenario.measurement, seed=int(seeds[i]))
                sample = dataclasses.replace(scenario, measurement=measurement)
            run = simulate(sample.with_initial_error(transforms[i]))
            out["status"][i] = int(run.status)
            ttt = run.time_to_tolerance
            converged = run.status is Status.CONVERGED
            out["steps"][i] = int(round(ttt / period)) if converged else run.steps
            initial = run.initial_error_norm
            out["final_error_ratio"][i] = (
                run.error_norms[out["steps"][i]] / initial if initial > 0 else 1.0
            )
            out["contraction_rate"][i] = (
                np.nan if run.contraction_rate is None else run.contraction_rate
            )
            out["time_to_tolerance"][i] = np.nan if ttt is None else ttt
            out["trajectory_steps"] += run.steps
            (position,), (rotation,) = pose_errors(scenario, run.x_WC[-1:])
            out["final_position_error"][i], out["final_rotation_error"][i] = position, rotation
            failures[j] = int(_stop_code(run))
    infeasible = out["status"][index] == int(Status.INFEASIBLE_START)
    for j in np.flatnonzero(infeasible):
        reason = INFEASIBLE_REASONS.get(Status(int(failures[j])))
        out["infeasible_reason"][index[j]] = REASON_CODES.get(reason, 0)
    return out


def pose_errors(scenario: Scenario, x_WC) -> tuple:
    """``(position (B,) m, rotation angle (B,) rad)`` of the camera poses x_WC (B, 7) from the
    goal: the translation and angle of X_err = X_CO* X_OC, the camera in the goal camera frame."""
    X_CO_goal = scenario.X_CO_desired @ scenario.X_WO.inverse()
    position, rotation = [], []
    for x in np.asarray(x_WC, dtype=float).reshape(-1, 7):
        X_err = X_CO_goal @ geometry.transform_from_pose_vector(x)
        position.append(np.linalg.norm(X_err.translation()))
        rotation.append(abs(X_err.rotation().ToAngleAxis().angle()))
    return np.array(position), np.array(rotation)


def _stop_code(run) -> Status:
    """The failure an infeasible single run stopped on (its camera's status at the start)."""
    if run.status is not Status.INFEASIBLE_START:
        return run.status
    reason = run.failure_reason or ""
    if "nearer than camera.min_depth" in reason:
        return Status.POINT_BEHIND_CAMERA
    if "disparity" in reason:
        return Status.INVALID_DISPARITY
    return Status.FEATURE_OUT_OF_VIEW


def run_sample(
    base: Scenario, spec: SweepSpec, point, kind: str, sensor: bool, index: int | None = None
) -> dict:
    """One sample run by itself (``simulate``; ``index``: the sample's place in its sweep, which
    sets its measurement seed): what ``run_chunk`` gives it.

    A start the robot cannot take (a SCARA asked to tilt its head) is not run: it is recorded as
    ``infeasible_start`` with no step.
    """
    scenario = sample_scenario(base, spec, point, kind, sensor, index)
    try:
        validate(scenario)
    except ScenarioError as e:
        if e.field != "initial_error":
            raise
        return {
            "status": Status.INFEASIBLE_START.label,
            "steps": 0,
            "final_error_ratio": 1.0,
            "contraction_rate": None,
            "time_to_tolerance": None,
            "final_position_error": None,
            "final_rotation_error": None,
            "infeasible_reason": "unreachable_by_the_arm",
        }
    chunk = run_chunk(
        yaml_dump_typed(group_scenario(base, spec, kind, sensor)),
        [spec.error(point).GetAsMatrix4()],
        None if not scenario.measurement.is_active else [scenario.measurement.seed],
    )
    return _row_values(chunk, 0)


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
                for start in range(0, len(status), _BLOCK):
                    finished = status[start : start + _BLOCK] != NOT_RUN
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


class SweepInterrupted(Exception):
    """A sweep stopped by SIGINT or SIGTERM: ``result`` holds what finished (``complete`` False),
    ``signum`` the signal."""

    def __init__(self, result: SweepResult, signum: int):
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.result = result
        self.signum = signum


class Terminated(BaseException):
    """Raised in the main thread by ``terminate_as_exception``'s SIGTERM handler (a
    ``BaseException``, as ``KeyboardInterrupt``: ``except Exception`` does not swallow it)."""

    signum = signal.SIGTERM


@contextlib.contextmanager
def terminate_as_exception():
    """SIGTERM and SIGHUP raise ``Terminated`` (its ``signum`` the signal's) in the main thread
    while inside, so that the caller can stop its workers and save what finished. The first
    signal counts (``interrupts.received``): a later one is ignored while that clean-up runs.
    Nothing changes outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _terminate_depth
    if _terminate_depth == 0 and not interrupts.active():
        interrupts.reset()  # a new sweep or study (the API may run several in one process)
    handler = interrupts.raising(Terminated)
    previous = {signum: signal.signal(signum, handler) for signum in _TERMINATE_SIGNALS}
    _terminate_depth += 1
    try:
        yield
    finally:
        _terminate_depth -= 1
        for signum, action in previous.items():
            signal.signal(signum, signal.SIG_DFL if action is None else action)


_TERMINATE_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
_terminate_depth = 0


def default_workers() -> int:
    return max(1, multiprocessing.cpu_count())


# Blocked in the parent while it starts workers (``_starting_workers``), so that a worker is never
# interrupted before its initializer runs; the worker inherits the mask and unblocks them there.
_STARTUP_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
_PARENT_POLL_S = 0.5  # how often a worker checks that its parent is alive (besides PDEATHSIG)


@contextlib.contextmanager
def _starting_workers():
    """SIGINT, SIGTERM and SIGHUP held (pending, not lost) while the pool may start worker
    processes: an interrupt inside ``Process.start`` could leave a worker the pool does not know,
    or one that never gets its start-up data (a traceback on stderr). The parent's handlers run
    as soon as the block ends (``interrupts.deferred``). The signals are also blocked in the main
    thread, whose mask a new worker inherits: a Ctrl-C to the process group cannot hit a worker
    still importing; it unblocks them in its initializer (``_pool_worker_init``)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    with interrupts.deferred():
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, _STARTUP_SIGNALS)
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _exit_with_parent(parent: int) -> None:
    """Makes this worker die with its parent, however the parent ends (SIGKILL included): on
    Linux the kernel kills it (``PR_SET_PDEATHSIG``), and everywhere a daemon thread exits the
    process once its parent is gone (it is then reparented, ``getppid`` changes)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the line above
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(_PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="drake-ibvs-parent-watch", daemon=True).start()


def _pool_worker_init(parent: int | None = None, max_steps: int | None = None, slots=None):
    """The initializer of a pool worker (``local_pool``).

    Ctrl-C and a terminal's hang-up reach the whole process group: the parent handles them and
    stops the pool, so the worker ignores SIGINT and SIGHUP; SIGTERM keeps its default action
    (the parent's ``terminate()``). The signals the parent held while starting this worker are
    then discarded (ignored) or take that action. The worker dies with its parent (``parent``:
    its pid), and validates with the parent's step cap (``max_steps``: ``LIMITS.max_steps``,
    which ``drake-ibvs sweep --max-steps`` lifts). ``slots``: the pool's shared record of which
    chunk each worker runs (``_tracked_chunk``).
    """
    global _slots
    _slots = slots
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    if parent is not None:
        _exit_with_parent(parent)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STARTUP_SIGNALS)
    if max_steps is not None:
        LIMITS.max_steps = int(max_steps)
    from drake_ibvs.batch import tune_allocator

    tune_allocator()


def local_pool(
    workers: int, track: bool = False, tasks_per_worker: int | None = None
) -> concurrent.futures.ProcessPoolExecutor:
    """The local process pool of sweeps and studies (spawned workers that ignore SIGINT and
    SIGHUP, the parent handles them, and die with the parent; ``_pool_worker_init``). It
    remembers the children that existed before it, so that ``_stop_pool`` can find a worker an
    interrupt caught while the pool was still starting it. With ``track``, its workers note the
    chunk each runs (``_tracked_chunk``), so that a dead worker's chunk is known. With
    ``tasks_per_worker``, a worker is replaced by a fresh one after that many chunks (each batch
    loop built leaves some memory behind in its process: a long sweep's workers stay bounded)."""
    context = multiprocessing.get_context("spawn")
    slots = context.Array("q", [0, -1] * workers) if track else None
    options = {}
    if tasks_per_worker is not None and sys.version_info >= (3, 11):
        options["max_tasks_per_child"] = max(1, int(tasks_per_worker))
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_pool_worker_init,
        initargs=(os.getpid(), LIMITS.max_steps, slots),
        **options,
    )
    pool._slots = slots
    pool._children_before = set(multiprocessing.active_children())
    return pool


@contextlib.contextmanager
def study_executor(workers: int | None, executor=None):
    """The executor of a study's sweeps: ``executor`` if given, else one local pool for all of
    them (spawning one per sweep costs seconds each), or None (this process) for one worker. The
    pool is shut down at the end, or stopped with its workers if anything (an interrupt) ends the
    study early."""
    workers = default_workers() if workers is None else workers
    if executor is not None or workers == 1:
        yield executor
        return
    pool = local_pool(workers)
    try:
        yield pool
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _stop_pool(pool) -> None:
    """Cancels what is queued and terminates the pool's worker processes (they may be in the
    middle of a chunk), with any worker started since the pool was made that the pool has not
    registered yet (an interrupt inside ``Process.start``: Python's exit would wait for it)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    before = getattr(pool, "_children_before", None)
    if before is not None:
        processes += [
            child
            for child in multiprocessing.active_children()
            if child not in before
            and child not in processes
            and getattr(child, "_target", None) is concurrent.futures.process._process_worker
        ]
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(timeout=5)
            if process.is_alive():
                process.kill()
    # Let the pool's manager thread see its dead workers and close its wake-up pipe before the
    # interpreter exits: Python 3.11's exit hook (concurrent.futures._python_exit) otherwise races
    # it and can print "OSError: Bad file descriptor" after our one line.
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None:
        with contextlib.suppress(Exception):
            manager.join(timeout=5)


def iter_chunks(base: Scenario, spec: SweepSpec, batch: int = DEFAULT_BATCH, points=None):
    """``sweep_chunks``, one chunk at a time: each chunk's initial errors and seeds are made when
    it is taken, so that a sweep of any size holds only the chunks in flight."""
    points = spec.points() if points is None else points
    seeded = base.measurement.is_active
    for kind in spec.jacobians:
        for sensor in spec.sensors:
            text = yaml_dump_typed(group_scenario(base, spec, kind, sensor))
            for start in range(0, len(points), batch):
                indices = np.arange(start, min(start + batch, len(points)))
                errors = np.array([spec.error(points[i]).GetAsMatrix4() for i in indices]).reshape(
                    -1, 4, 4
                )
                chunk_seeds = None
                if seeded:
                    chunk_seeds = np.array([sample_seed(base.measurement.seed, i) for i in indices])
                yield ((kind, sensor), indices, text, errors, chunk_seeds)


def sweep_chunks(base: Scenario, spec: SweepSpec, batch: int = DEFAULT_BATCH, points=None) -> list:
    """The sweep's work as plain data: ``(key, indices, scenario_yaml, X_errs, seeds)`` per chunk,
    with ``key`` = (jacobian, sensor), at most ``batch`` samples each (independent of the
    executor), and each sample's measurement seed (``sample_seed``; None without a model)."""
    return list(iter_chunks(base, spec, batch, points))


def chunk_text(number: int, chunk) -> str:
    """How a message names a chunk: ``chunk 3 (stereo, unbounded, samples 80..119)``."""
    (kind, sensor), indices = chunk[0], chunk[1]
    image = "sensor" if sensor else "unbounded"
    return f"chunk {number} ({kind}, {image}, samples {indices[0]}..{indices[-1]})"


class SweepFailed(Exception):
    """A sweep that could not finish: a chunk whose local worker died twice (killed, out of
    memory), a chunk that failed on its executor (a Dask worker lost, a cancelled task), or what
    ``run_sweep``'s ``watch`` reported (a Dask cluster without workers or scheduler). ``result``
    holds what finished (``complete`` False), ``reason`` says why in one line."""

    def __init__(self, result: "SweepResult", reason: str):
        super().__init__(reason)
        self.result = result
        self.reason = reason


# The chunks a local pool holds at once (queued or running) per worker, and an executor's: a sweep
# of any size submits its chunks as earlier ones finish, so that memory stays bounded.
CHUNKS_PER_WORKER = 2
EXECUTOR_CHUNKS = 256
WATCH_INTERVAL_S = 1.0  # how often run_sweep calls its ``watch``
# A local pool worker is replaced after running about this many samples: each batch loop built
# leaves about 17 kB per sample behind in its process (Drake systems kept alive), measured here.
SAMPLES_PER_WORKER = 40_000
# Runs (samples x groups) from which a sweep given a ``scratch`` folder keeps its arrays on disk.
STREAM_THRESHOLD = 1_000_000
# What a pool worker runs (``_tracked_chunk``); a fault test replaces it with a chunk that kills
# its worker (tests/faultlib.py).
_CHUNK_FUNCTION = run_chunk
_slots = None  # in a pool worker: (pid, chunk number) per worker, shared with the parent
_slot = None
_current_chunk = None  # in a pool worker: the number of the chunk it runs


def _tracked_chunk(number: int, function, scenario_yaml: str, X_errs, seeds=None) -> dict:
    """``function`` (``run_chunk``) in a local pool's worker, which notes the chunk it runs in the
    pool's shared slots: if the worker dies, the parent knows which chunk it was running."""
    global _slot, _current_chunk
    if _slots is not None and _slot is None:
        with _slots.get_lock():  # a free slot, or one of a worker that has ended
            for s in range(0, len(_slots), 2):
                if _slots[s] == 0 or not _alive(_slots[s]):
                    _slots[s] = os.getpid()
                    _slots[s + 1] = -1
                    _slot = s
                    break
    _current_chunk = number
    if _slot is not None:
        _slots[_slot + 1] = number
    try:
        return function(scenario_yaml, X_errs, seeds)
    finally:
        _current_chunk = None
        if _slot is not None:
            _slots[_slot + 1] = -1


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _dead_workers_chunks(pool) -> set:
    """The chunk numbers the pool's dead workers were running (from the shared slots): a worker
    that ended other than by the pool's own SIGTERM (the pool terminates its other workers once
    it is broken)."""
    slots = getattr(pool, "_slots", None)
    if slots is None:
        return set()
    processes = {p.pid: p for p in list((getattr(pool, "_processes", None) or {}).values())}
    values = list(slots[:])
    found = set()
    for s in range(0, len(values), 2):
        pid, number = values[s], values[s + 1]
        process = processes.get(pid)
        if pid == 0 or number < 0 or process is None:
            continue
        with contextlib.suppress(Exception):
            process.join(timeout=1.0)
        if process.exitcode is not None and process.exitcode != -signal.SIGTERM:
            found.add(int(number))
    return found


def run_sweep(
    base: Scenario,
    spec: SweepSpec,
    workers: int | None = None,
    progress: bool = False,
    executor: concurrent.futures.Executor | None = None,
    batch: int = DEFAULT_BATCH,
    points: np.ndarray | None = None,
    *,
    watch=None,
    notify=None,
    scratch=None,
) -> SweepResult:
    """Runs every sample of the sweep, chunk by chunk (``iter_chunks``, ``run_chunk``).

    Args:
        workers: processes of the local pool (1: in this process); ignored with ``executor``.
        progress: show a progress bar (``tqdm``, on stderr).
        executor: any ``concurrent.futures.Executor`` to run the chunks on (e.g. a Dask
            ``Client(address).get_executor()``); it is not shut down here.
        batch: the most samples in one chunk (one batch loop).
        points: the sample points to run instead of ``spec.points()`` (the random slices'
            (N, 6) coordinates, m and deg).
        watch: called about once a second while chunks run in parallel; a text it returns (not
            None) stops the sweep with ``SweepFailed`` (the command line's Dask monitor: no
            worker, or no scheduler, for too long).
        notify: called with a one-line text when a dead local worker's chunk is re-run.
        scratch: a folder for unnamed temporary files: a sweep of at least ``STREAM_THRESHOLD``
            runs (samples x groups) then keeps its points and per-sample results there, on disk
            (``np.memmap``, released from memory as chunks finish), so that its memory stays
            bounded whatever the number of samples (None: in memory).

    A local pool worker that dies (SIGKILL, out of memory) breaks the pool: the chunk it ran is
    re-run once on a fresh pool, with every other unfinished chunk; a chunk that kills its
    worker twice ends the sweep (``SweepFailed``, naming it).

    Raises:
        SweepInterrupted: on SIGINT or SIGTERM (in the main thread), after stopping the local
            workers (or cancelling the executor's queued chunks), with what finished.
        SweepFailed: a chunk that could not run (see above), or ``watch``'s verdict, with what
            finished.
        ScenarioError: ``base`` is not a valid scenario.
        TypeError, ValueError: ``workers`` or ``batch`` not a positive integer, ``points`` not
            (N, 2) or (N, 6) finite numbers.
    """
    if not isinstance(base, Scenario):
        raise TypeError(f"base must be a Scenario (got {type(base).__name__})")
    if not isinstance(spec, SweepSpec):
        raise TypeError(f"spec must be a SweepSpec (got {type(spec).__name__})")
    validate(base)
    batch = _check_count("batch", batch, 1)
    workers = _check_count("workers", workers, 1, allow_none=True)
    workers = default_workers() if workers is None else workers
    size = (spec.samples if spec.is_random else spec.grid**2) if points is None else len(points)
    groups_count = len(spec.jacobians) * len(spec.sensors)
    streamed = scratch is not None and size * groups_count >= STREAM_THRESHOLD

    def array(shape, dtype, fill):
        if streamed:
            return _disk_array(scratch, shape, dtype, fill)
        return np.full(shape, fill, dtype=dtype)

    if points is None:
        if streamed and spec.is_random:
            points = spec.points(out=array((size, 6), float, 0.0))
        else:
            points = spec.points()
    else:
        points = np.asarray(points, dtype=float)
        width = 6 if spec.is_random else 2
        if points.ndim != 2 or points.shape[1] != width or not np.all(np.isfinite(points)):
            raise ValueError(
                f"points must be (N, {width}) finite numbers for slice {spec.slice!r} "
                f"(got shape {points.shape})"
            )
    chunks = iter_chunks(base, spec, batch, points)
    n = len(points)
    groups = {
        (kind, sensor): {
            "status": array(n, int, NOT_RUN),
            "steps": array(n, int, 0),
            "final_error_ratio": array(n, float, np.nan),
            "contraction_rate": array(n, float, np.nan),
            "time_to_tolerance": array(n, float, np.nan),
            "final_position_error": array(n, float, np.nan),
            "final_rotation_error": array(n, float, np.nan),
            "infeasible_reason": array(n, int, 0),
        }
        for kind in spec.jacobians
        for sensor in spec.sensors
    }
    trajectory_steps = 0
    stored = 0
    total = len(points) * len(groups)
    bar = tqdm.tqdm(total=total, unit="run", desc=spec.slice, disable=not progress, file=sys.stderr)
    if executor is not None:
        description = type(executor).__name__
    elif workers == 1:
        description = "this process"
    else:
        description = f"process pool (spawn, {workers} workers)"

    def store(chunk, outcome):
        nonlocal trajectory_steps, stored
        key, indices = chunk[0], chunk[1]
        for field, values in groups[key].items():
            values[indices] = outcome[field]
        trajectory_steps += int(outcome["trajectory_steps"])
        bar.update(len(indices))
        stored += len(indices)
        if streamed and stored >= _BLOCK:
            stored = 0
            _release(points)
            for arrays in groups.values():
                for values in arrays.values():
                    _release(values)

    start = time.perf_counter()
    signum = None
    failure = None
    with bar, terminate_as_exception():
        try:
            if executor is None and workers == 1:
                for chunk in chunks:
                    store(chunk, run_chunk(chunk[2], chunk[3], chunk[4]))
            else:
                failure = _run_in_parallel(chunks, store, executor, workers, batch, watch, notify)
        except KeyboardInterrupt:
            signum = signal.SIGINT
        except Terminated:
            signum = signal.SIGTERM
    result = SweepResult(
        spec,
        base.name,
        points,
        groups,
        time.perf_counter() - start,
        1 if executor is None and workers == 1 else workers,
        complete=signum is None and failure is None,
        trajectory_steps=trajectory_steps,
        executor=description,
        batch=batch,
    )
    if signum is not None:
        raise SweepInterrupted(result, signum)
    if failure is not None:
        reason, cause = failure
        raise SweepFailed(result, reason) from cause
    return result


def _run_in_parallel(chunks, store, executor, workers, batch, watch, notify):
    """Runs ``chunks`` on ``executor``, or on a local pool of ``workers`` (re-made when a worker
    dies, its chunk re-run once), a bounded number at a time; returns None when every chunk
    finished, else ``(reason, cause)``. Interrupts propagate, after the local workers are
    stopped (or the executor's chunks cancelled)."""
    numbered = enumerate(chunks)
    again = []  # (number, chunk) to run again on a fresh pool, in order
    attempts = {}  # chunk number -> times its worker died on it
    limit = EXECUTOR_CHUNKS if executor is not None else CHUNKS_PER_WORKER * workers
    tasks = max(1, SAMPLES_PER_WORKER // batch)
    running = {}  # future -> (number, chunk)
    pool = None
    clean = False
    breaks = 0
    last_watch = time.monotonic()
    try:
        if executor is None:
            pool = local_pool(workers, track=True, tasks_per_worker=tasks)
        while True:
            with _starting_workers():  # the pool starts its workers on these submits
                while len(running) < limit:
                    item = again.pop(0) if again else next(numbered, None)
                    if item is None:
                        break
                    number, chunk = item
                    if pool is not None:
                        future = pool.submit(
                            _tracked_chunk, number, _CHUNK_FUNCTION, chunk[2], chunk[3], chunk[4]
                        )
                    else:
                        future = executor.submit(run_chunk, chunk[2], chunk[3], chunk[4])
                    running[future] = item
            if not running:
                clean = True
                return None
            # Wake up now and then: a signal handler runs between waits.
            done, _ = concurrent.futures.wait(
                running, timeout=0.5, return_when=concurrent.futures.FIRST_COMPLETED
            )
            broken = False
            for future in done:
                number, chunk = running.pop(future)
                try:
                    outcome = future.result()
                except concurrent.futures.process.BrokenProcessPool:
                    broken = True
                    again.append((number, chunk))
                    continue
                except concurrent.futures.CancelledError as error:  # a lost Dask scheduler
                    return (f"{chunk_text(number, chunk)} was cancelled by its executor", error)
                except Exception as error:  # noqa: BLE001 - the chunk's failure, reported
                    what = " ".join(str(error).split()) or "no message"
                    where = "its executor" if pool is None else "a pool worker"
                    return (
                        f"{chunk_text(number, chunk)} failed on {where}: "
                        f"{type(error).__name__}: {what}",
                        error,
                    )
                store(chunk, outcome)
            if broken:
                # Every unfinished chunk of the broken pool runs again on a fresh one; the one a
                # dead worker was running counts an attempt.
                dead = _dead_workers_chunks(pool)
                for future, item in running.items():
                    future.cancel()
                    again.append(item)
                running.clear()
                again.sort(key=lambda item: item[0])
                _stop_pool(pool)
                pool = None
                breaks += 1
                by_number = dict(again)
                for number in sorted(dead):
                    attempts[number] = attempts.get(number, 0) + 1
                    if attempts[number] > 1:
                        return (
                            f"{chunk_text(number, by_number[number])} killed its worker twice "
                            "(killed, or out of memory)",
                            None,
                        )
                if not dead and breaks > 2:
                    return ("the pool's workers died three times (killed, or out of memory)", None)
                if notify is not None:
                    which = ", ".join(chunk_text(n, by_number[n]) for n in sorted(dead))
                    notify(
                        f"a worker process died (killed, or out of memory) running "
                        f"{which or 'a chunk'}: re-running it on a fresh worker"
                    )
                pool = local_pool(workers, track=True, tasks_per_worker=tasks)
            if watch is not None and time.monotonic() - last_watch >= WATCH_INTERVAL_S:
                last_watch = time.monotonic()
                verdict = watch()
                if verdict is not None:
                    return (verdict, None)
    finally:
        for future in running:
            future.cancel()
        if pool is not None:
            if clean:
                pool.shutdown(wait=True)
            else:
                _stop_pool(pool)


# ---- the 6-D basin study --------------------------------------------------------------------------

# The study's box: X_err uniform in translation (m) and roll, pitch, yaw (deg), each within +-
# these half-widths (RANDOM_BOX: the goal camera frame; yaw covers every rotation about the optical
# axis).
STUDY_BOX = RANDOM_BOX
# Not mono_estimated by default: it batches too, but each step refines a pose per sample (several
# times the other laws' cost per trajectory-step, analysis/benchmark_batch.py); pass it in
# ``jacobians``. The noisy study (``noisy_basins``) includes it.
STUDY_JACOBIANS = ("stereo", "mono_desired", "mono_current", "mono_mean")
# Bins of the initial error's size: |t| (m) and the rotation angle of R_err (deg).
TRANSLATION_BINS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.6)
ROTATION_BINS = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0)


def start_statuses(scenario: Scenario, X_errs) -> np.ndarray:
    """Each start's status before any step (B codes): ``POINT_BEHIND_CAMERA``,
    ``FEATURE_OUT_OF_VIEW`` (the loop's own camera rule, ``laws.view``), ``UNREACHABLE`` (a SCARA
    that cannot place its head there), or 0 (feasible)."""
    from drake_ibvs.laws.view import ViewRule
    from drake_ibvs.loop import initial_pose_vectors

    X_errs = np.asarray(X_errs, dtype=float).reshape(-1, 4, 4)
    x_WC = initial_pose_vectors(scenario, X_errs)
    p_WP = scenario.X_WO.multiply(scenario.p_OP.T).T
    cam = scenario.camera
    rule = ViewRule(
        cam.focal_length,
        cam.baseline if scenario.jacobian_kind.is_stereo else None,
        scenario.image_sensor,
        cam.min_depth,
    )
    codes = rule.status(geometry.points_in_camera_batch(x_WC, p_WP)).astype(int)
    if scenario.is_scara:
        for b, X in enumerate(X_errs):
            if codes[b] == 0 and not arm_reaches(scenario, RigidTransform(X)):
                codes[b] = int(Status.UNREACHABLE)
    return codes


def _sizes(points: np.ndarray) -> tuple:
    """(|t| in m, rotation angle in deg) of each point's X_err."""
    translation = np.linalg.norm(points[:, :3], axis=1)
    angles = np.array(
        [np.degrees(error_from_point(p).rotation().ToAngleAxis().angle()) for p in points]
    )
    return translation, angles


def _binned(values, edges, converged) -> list:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (values >= lo) & ((values < hi) | (hi == edges[-1]) & (values <= hi))
        n = int(np.count_nonzero(inside))
        x = int(np.count_nonzero(converged & inside))
        out.append({
            "range": [lo, hi],
            "feasible": n,
            "converged": x / n if n else None,
            "interval_95": wilson_interval(x, n),
        })  # fmt: skip
    return out


def basin_study_6d(
    base: Scenario,
    samples: int = 100_000,
    jacobians: tuple = STUDY_JACOBIANS,
    seed: int = 0,
    workers: int | None = None,
    executor=None,
    batch: int = DEFAULT_BATCH,
    progress=None,
    examples: int = 5,
) -> dict:
    """The 6-D basin study: for each Jacobian choice and image (unbounded, finite sensor), the
    first ``samples`` feasible starts of one stream of X_err uniform in ``STUDY_BOX`` (seeded), run
    to their outcome; plain data.

    Returns:
        ``box``, ``samples``, ``seed``; per Jacobian and image (``unbounded``/``sensor``):
        ``drawn`` (starts drawn to find ``samples`` feasible ones), ``feasible_fraction`` of the
        box with its interval, ``fraction`` (``converged``, ``interval_95``, ``feasible``),
        ``counts`` (every status), ``by_translation`` and ``by_rotation`` (fraction converged per
        size bin of the initial error), ``trajectory_steps``, ``elapsed_s``; and
        ``stereo_vs_mono_desired`` per image: over the starts feasible and run for both, how many
        converge with one only, with ``examples`` of each (their coordinates, the other's status
        and the sample's scenario as YAML text, ``yaml_dump_typed``, to re-run).
    """
    workers = default_workers() if workers is None else workers
    with study_executor(workers, executor) as runner:
        return _basin_study_6d(
            base, samples, jacobians, seed, workers, runner, batch, progress, examples
        )


def _basin_study_6d(base, samples, jacobians, seed, workers, executor, batch, progress, examples):
    rng = np.random.default_rng(seed)
    box = np.array(list(STUDY_BOX.values()))
    stream = np.zeros((0, 6))
    images = {False: "unbounded", True: "sensor"}
    needed = {(k, sensor): samples for k in jacobians for sensor in images}
    chosen = {}
    feasible_masks = {}
    templates = {key: group_scenario(base, SweepSpec(), *key) for key in needed}
    # Draw until every group has `samples` feasible starts (a finite sensor rejects most).
    while True:
        block = rng.uniform(-box, box, (max(samples, 1000), 6))
        errors = np.array([error_from_point(p).GetAsMatrix4() for p in block])
        stream = np.concatenate([stream, block])
        for key, template in templates.items():
            ok = start_statuses(template, errors) == 0
            feasible_masks[key] = np.concatenate([feasible_masks.get(key, np.zeros(0, bool)), ok])
        if all(np.count_nonzero(m) >= samples for m in feasible_masks.values()):
            break
    out = {
        "box": dict(STUDY_BOX),
        "box_units": {"tx": "m", "ty": "m", "tz": "m", "roll": "deg", "pitch": "deg", "yaw": "deg"},
        "samples": samples,
        "seed": seed,
        "translation_bins_m": list(TRANSLATION_BINS),
        "rotation_bins_deg": list(ROTATION_BINS),
        "groups": {},
        "stereo_vs_mono_desired": {},
    }
    outcomes = {}
    for key, mask in feasible_masks.items():
        kind, sensor = key
        index = np.flatnonzero(mask)[:samples]
        drawn = int(index[-1]) + 1 if len(index) else len(stream)
        chosen[key] = index
        if progress:
            progress(f"6-D basin study: {kind}, {images[sensor]} ({samples} feasible starts)")
        spec = SweepSpec(
            slice="random", samples=samples, seed=seed, jacobians=(kind,), sensors=(sensor,)
        )
        result = run_sweep(
            base, spec, workers=workers, executor=executor, batch=batch, points=stream[index]
        )
        codes = result.groups[key]["status"]
        outcomes[key] = dict(zip(index.tolist(), codes.tolist(), strict=True))
        converged = codes == Status.CONVERGED
        translation, angle = _sizes(stream[index])
        n_feasible = int(np.count_nonzero(mask[:drawn]))
        out["groups"].setdefault(kind, {})[images[sensor]] = {
            "drawn": drawn,
            "feasible_fraction": n_feasible / drawn,
            "feasible_fraction_interval_95": wilson_interval(n_feasible, drawn),
            "fraction": result.fractions()[kind][images[sensor]],
            "counts": result.counts()[kind][images[sensor]],
            "by_translation": _binned(translation, TRANSLATION_BINS, converged),
            "by_rotation": _binned(angle, ROTATION_BINS, converged),
            "trajectory_steps": result.trajectory_steps,
            "elapsed_s": result.elapsed,
        }
    if "stereo" in jacobians and "mono_desired" in jacobians:
        converged = int(Status.CONVERGED)
        for sensor, image in images.items():
            a, b = outcomes[("stereo", sensor)], outcomes[("mono_desired", sensor)]
            both = sorted(set(a) & set(b))
            only = {
                "stereo_only": [i for i in both if a[i] == converged != b[i]],
                "mono_desired_only": [i for i in both if b[i] == converged != a[i]],
            }
            entry = {"compared": len(both), **{k: len(v) for k, v in only.items()}}
            for name, indices in only.items():
                other, statuses = ("mono_desired", b) if name == "stereo_only" else ("stereo", a)
                kind = "stereo" if name == "stereo_only" else "mono_desired"
                entry[f"{name}_examples"] = [
                    {
                        "point": stream[i].tolist(),
                        other: Status(statuses[i]).label,
                        "scenario_yaml": yaml_dump_typed(
                            dataclasses.replace(
                                templates[(other, sensor)].with_initial_error(
                                    error_from_point(stream[i])
                                ),
                                name=f"{base.name}-6d-{image}-{name.replace('_', '-')}-{j}",
                            )
                        ),
                        "converges_with": kind,
                    }
                    for j, i in enumerate(indices[:examples])
                ]
            out["stereo_vs_mono_desired"][image] = entry
    return out


def save_basin_study(study: dict, out_dir: Path, name: str = "basins_6d") -> list:
    """Writes ``NAME.json`` (the study without the YAML texts) and each disagreement's scenario
    as ``NAME_examples/<scenario name>.scenario.yaml`` (with the Jacobian that does not converge;
    ``drake-ibvs simulate FILE`` re-runs it, ``--jacobian`` the other); returns the paths."""
    out_dir = Path(out_dir)
    folder = out_dir / f"{name}_examples"
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    data = json.loads(json.dumps(study))
    for entry in data["stereo_vs_mono_desired"].values():
        for key in ("stereo_only_examples", "mono_desired_only_examples"):
            for example in entry.get(key, []):
                text = example.pop("scenario_yaml")
                scenario_name = parse_scenario(text).name
                path = folder / f"{scenario_name}.scenario.yaml"
                path.write_text(text)
                example["scenario_file"] = f"{folder.name}/{path.name}"
                paths.append(path)
    json_path = out_dir / f"{name}.json"
    json_path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    return [json_path, *paths]


def _savez_by_blocks(path: Path, arrays: dict) -> None:
    """``np.savez(path, **arrays)`` (the same file: stored, zip64, format 1.0 headers), written
    block by block, each disk-backed array released as it goes (a streamed sweep's points)."""
    import zipfile

    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as archive:
        for key, array in arrays.items():
            with archive.open(f"{key}.npy", "w", force_zip64=True) as f:
                if not isinstance(array, np.memmap):
                    np.lib.format.write_array(f, np.asanyarray(array), allow_pickle=False)
                    continue
                header = np.lib.format.header_data_from_array_1_0(array)
                np.lib.format.write_array_header_1_0(f, header)
                for start in range(0, len(array), _BLOCK):
                    f.write(np.ascontiguousarray(array[start : start + _BLOCK]).tobytes("C"))
                    _release(array)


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


# ---- what a command will cost, before any work ----------------------------------------------------

# Measured on this project's reference machine (2 cores, Drake 1.51; analysis notes in the README):
# a drake-ibvs process with Drake loaded and its figures drawn; a single run's memory per control
# step and per target point and step (its logged trajectory and figures), per rendered pixel (the
# images, depth, labels of both cameras and the extraction's arrays), and its CPU time likewise; a
# batched sweep's CPU time per sample and control step (4 points), with a per-chunk overhead; a
# pool worker's memory per sample of its chunk, and what each chunk leaves behind.
PROCESS_BYTES = 260e6
RUN_BYTES_PER_STEP = 9e3
RUN_BYTES_PER_POINT_STEP = 1.2e3
RENDERED_BYTES_PER_PIXEL = 90.0
RUN_SECONDS = 4.0  # start-up, figures
RUN_SECONDS_PER_STEP = 150e-6
RUN_SECONDS_PER_POINT_STEP = 25e-6
RENDERED_SECONDS_PER_PIXEL_STEP = 100e-9
RENDERED_PROCESS_BYTES = 100e6  # Drake's renderer loaded
RENDERED_SECONDS = 1.0
BATCH_SECONDS_PER_SAMPLE_STEP = 1.2e-6
BATCH_SECONDS_PER_CHUNK_STEP = 0.5e-3  # per control step of a chunk, whatever its size
WORKER_BYTES_PER_BATCH_SAMPLE = 40e3
WORKER_BYTES_LEFT_PER_SAMPLE = 17e3
SWEEP_BYTES_PER_SAMPLE = 8 * 8  # the 8 per-sample fields kept for each group
STREAMED_BYTES_PER_SAMPLE = 20  # a streamed sweep's temporaries over one group (masks, indices)
SWEEP_SPAWN_SECONDS = 5.0  # a pool's start


@dataclasses.dataclass(frozen=True)
class Estimate:
    """What a command is estimated to need before it starts: peak memory (bytes, over every
    process it starts) and wall time (s), and how they were counted (``basis``, one line)."""

    memory_bytes: float
    seconds: float
    basis: str

    def text(self) -> str:
        return f"about {_bytes_text(self.memory_bytes)} and {_seconds_text(self.seconds)}"


def _bytes_text(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 1e3:.3g} kB"


def _seconds_text(s: float) -> str:
    if s >= 2 * 86400:
        return f"{s / 86400:.3g} days"
    if s >= 2 * 3600:
        return f"{s / 3600:.3g} h"
    if s >= 120:
        return f"{s / 60:.3g} min"
    return f"{s:.2g} s"


def _steps(scenario: Scenario, duration: float | None = None) -> int:
    return max(1, round((duration or scenario.duration) / scenario.controller.period))


def _pixels(scenario: Scenario) -> int:
    sensor = scenario.camera.sensor
    if scenario.vision_kind.value != "rendered" or sensor is None:
        return 0
    return int(sensor.width) * int(sensor.height)


def estimate_run(scenario: Scenario, runs: int = 1) -> Estimate:
    """The cost of ``runs`` single runs of ``scenario`` one after the other, each kept
    (``simulate``, ``compare``): points x steps, and the rendered pixels x steps."""
    steps, points, pixels = _steps(scenario), len(scenario.p_OP), _pixels(scenario)
    memory = (  # every run's trajectory is kept (compare draws them together)
        PROCESS_BYTES
        + runs * steps * (RUN_BYTES_PER_STEP + RUN_BYTES_PER_POINT_STEP * points)
        + (RENDERED_PROCESS_BYTES + RENDERED_BYTES_PER_PIXEL * pixels if pixels else 0.0)
    )
    per_step = (
        RUN_SECONDS_PER_STEP
        + RUN_SECONDS_PER_POINT_STEP * points
        + RENDERED_SECONDS_PER_PIXEL_STEP * pixels
    )
    seconds = RUN_SECONDS + (RENDERED_SECONDS if pixels else 0.0) + runs * steps * per_step
    basis = f"{runs} run(s) of {steps} steps, {points} points" + (
        f", {pixels} pixels" if pixels else ""
    )
    return Estimate(memory, seconds, basis)


def estimate_sweep(
    base: Scenario,
    spec: SweepSpec,
    workers: int | None = 1,
    batch: int = DEFAULT_BATCH,
    samples: int | None = None,
    streamed: bool = False,
) -> Estimate:
    """The cost of ``run_sweep(base, spec, workers=..., batch=...)`` (``samples``: the number of
    points, default the spec's): samples x groups x steps x points, at most ``batch`` samples a
    chunk, on ``workers`` processes (1: this one); the memory of the parent's per-sample results
    and of each worker."""
    if samples is None:
        samples = spec.samples if spec.is_random else spec.grid**2
    groups = len(spec.jacobians) * len(spec.sensors)
    runs = samples * groups
    steps = _steps(base, spec.duration)
    points = len(base.p_OP)
    width = 6 if spec.is_random else 2
    chunk = min(batch, samples)
    cores = max(1, min(workers or 1, os.cpu_count() or 1))
    if streamed and runs >= STREAM_THRESHOLD:  # on disk: a block's and a group's temporaries
        parent = PROCESS_BYTES + samples * STREAMED_BYTES_PER_SAMPLE + _BLOCK * 200
    else:
        parent = PROCESS_BYTES + samples * (width * 8 + groups * SWEEP_BYTES_PER_SAMPLE)
    if batches(base):
        point_factor = 0.5 + points / 8.0
        cpu = runs * steps * point_factor * BATCH_SECONDS_PER_SAMPLE_STEP
        cpu += math.ceil(samples / chunk) * groups * steps * BATCH_SECONDS_PER_CHUNK_STEP
        per_worker = samples * groups / max(1, workers or 1)
        left = min(per_worker, SAMPLES_PER_WORKER) * WORKER_BYTES_LEFT_PER_SAMPLE
        worker = PROCESS_BYTES + chunk * WORKER_BYTES_PER_BATCH_SAMPLE * point_factor + left
    else:
        single = estimate_run(base)
        cpu = runs * (single.seconds - RUN_SECONDS)
        worker = single.memory_bytes
    in_flight = (EXECUTOR_CHUNKS if (workers or 2) > 1 else 1) * chunk * 200
    if workers is None:  # another executor's (a Dask cluster's): this process holds the results
        memory = parent + EXECUTOR_CHUNKS * chunk * 200
        seconds = 0.0
    elif workers == 1:  # in this process: what each chunk leaves behind is never given back
        memory = parent + worker - PROCESS_BYTES + in_flight
        if batches(base):
            memory += runs * WORKER_BYTES_LEFT_PER_SAMPLE - left
        seconds = cpu
    else:
        memory = parent + workers * worker + min(in_flight, 2 * workers * chunk * 200)
        seconds = cpu / cores + SWEEP_SPAWN_SECONDS
    where = f"{workers} worker(s)" if workers else "a Dask cluster (its time not estimated)"
    basis = f"{samples} samples x {groups} groups x {steps} steps x {points} points on {where}"
    return Estimate(memory, seconds, basis)
