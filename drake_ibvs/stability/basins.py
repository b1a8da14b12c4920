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
(``complete: false``).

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
import multiprocessing
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import tqdm
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs import geometry, interrupts
from drake_ibvs.conventions import Status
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

    @property
    def is_random(self) -> bool:
        return self.slice in RANDOM_SLICES

    def axes(self) -> list:
        """The coordinate names of ``points()``'s columns."""
        return list(RANDOM_BOX) if self.is_random else [a[0] for a in ALL_SLICES[self.slice].axes]

    def points(self) -> np.ndarray:
        """(N, 2) slice coordinates, or (N, 6) for random samples (m and deg)."""
        if self.is_random:
            rng = np.random.default_rng(self.seed)
            box = np.array(list(RANDOM_BOX.values()))
            points = rng.uniform(-box, box, (self.samples, 6))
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
        """``rows``, one at a time (a large sweep keeps only its arrays)."""
        for kind in self.spec.jacobians:
            for sensor in self.spec.sensors:
                arrays = self.groups[(kind, sensor)]
                for i in np.flatnonzero(self._finished(kind, sensor)):
                    yield {
                        "index": int(i),
                        "point": self.points[i].tolist(),
                        "jacobian": kind,
                        "sensor": sensor,
                        **_row_values(arrays, i),
                    }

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


def _pool_worker_init(parent: int | None = None, max_steps: int | None = None):
    """The initializer of a pool worker (``local_pool``).

    Ctrl-C and a terminal's hang-up reach the whole process group: the parent handles them and
    stops the pool, so the worker ignores SIGINT and SIGHUP; SIGTERM keeps its default action
    (the parent's ``terminate()``). The signals the parent held while starting this worker are
    then discarded (ignored) or take that action. The worker dies with its parent (``parent``:
    its pid), and validates with the parent's step cap (``max_steps``: ``LIMITS.max_steps``,
    which ``drake-ibvs sweep --max-steps`` lifts).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    if parent is not None:
        _exit_with_parent(parent)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STARTUP_SIGNALS)
    if max_steps is not None:
        LIMITS.max_steps = int(max_steps)
    from drake_ibvs.batch import tune_allocator

    tune_allocator()


def local_pool(workers: int) -> concurrent.futures.ProcessPoolExecutor:
    """The local process pool of sweeps and studies (spawned workers that ignore SIGINT and
    SIGHUP, the parent handles them, and die with the parent; ``_pool_worker_init``). It
    remembers the children that existed before it, so that ``_stop_pool`` can find a worker an
    interrupt caught while the pool was still starting it."""
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_pool_worker_init,
        initargs=(os.getpid(), LIMITS.max_steps),
    )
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


def sweep_chunks(base: Scenario, spec: SweepSpec, batch: int = DEFAULT_BATCH, points=None) -> list:
    """The sweep's work as plain data: ``(key, indices, scenario_yaml, X_errs, seeds)`` per chunk,
    with ``key`` = (jacobian, sensor), at most ``batch`` samples each (independent of the
    executor), and each sample's measurement seed (``sample_seed``; None without a model)."""
    points = spec.points() if points is None else points
    errors = np.array([spec.error(p).GetAsMatrix4() for p in points]).reshape(-1, 4, 4)
    seeds = None
    if base.measurement.is_active:
        seeds = np.array([sample_seed(base.measurement.seed, i) for i in range(len(points))])
    chunks = []
    for kind in spec.jacobians:
        for sensor in spec.sensors:
            text = yaml_dump_typed(group_scenario(base, spec, kind, sensor))
            for start in range(0, len(points), batch):
                indices = np.arange(start, min(start + batch, len(points)))
                chunk_seeds = None if seeds is None else seeds[indices]
                chunks.append(((kind, sensor), indices, text, errors[indices], chunk_seeds))
    return chunks


def run_sweep(
    base: Scenario,
    spec: SweepSpec,
    workers: int | None = None,
    progress: bool = False,
    executor: concurrent.futures.Executor | None = None,
    batch: int = DEFAULT_BATCH,
    points: np.ndarray | None = None,
) -> SweepResult:
    """Runs every sample of the sweep, chunk by chunk (``sweep_chunks``, ``run_chunk``).

    Args:
        workers: processes of the local pool (1: in this process); ignored with ``executor``.
        progress: show a progress bar (``tqdm``, on stderr).
        executor: any ``concurrent.futures.Executor`` to run the chunks on (e.g. a Dask
            ``Client(address).get_executor()``); it is not shut down here.
        batch: the most samples in one chunk (one batch loop).
        points: the sample points to run instead of ``spec.points()`` (the random slices'
            (N, 6) coordinates, m and deg).

    Raises:
        SweepInterrupted: on SIGINT or SIGTERM (in the main thread), after stopping the local
            workers (or cancelling the executor's queued chunks), with what finished.
    """
    validate(base)
    if batch < 1:
        raise ValueError(f"batch must be at least 1 (got {batch})")
    workers = default_workers() if workers is None else workers
    points = spec.points() if points is None else np.asarray(points, dtype=float)
    chunks = sweep_chunks(base, spec, batch, points)
    groups = {
        (kind, sensor): {
            "status": np.full(len(points), NOT_RUN),
            "steps": np.zeros(len(points), dtype=int),
            "final_error_ratio": np.full(len(points), np.nan),
            "contraction_rate": np.full(len(points), np.nan),
            "time_to_tolerance": np.full(len(points), np.nan),
            "final_position_error": np.full(len(points), np.nan),
            "final_rotation_error": np.full(len(points), np.nan),
            "infeasible_reason": np.zeros(len(points), dtype=int),
        }
        for kind in spec.jacobians
        for sensor in spec.sensors
    }
    trajectory_steps = 0
    total = sum(len(c[1]) for c in chunks)
    bar = tqdm.tqdm(total=total, unit="run", desc=spec.slice, disable=not progress, file=sys.stderr)
    if executor is not None:
        description = type(executor).__name__
    elif workers == 1:
        description = "this process"
    else:
        description = f"process pool (spawn, {workers} workers)"

    def store(chunk, outcome):
        nonlocal trajectory_steps
        key, indices = chunk[0], chunk[1]
        for field, values in groups[key].items():
            values[indices] = outcome[field]
        trajectory_steps += int(outcome["trajectory_steps"])
        bar.update(len(indices))

    start = time.perf_counter()
    signum = None
    pool = None
    with bar, terminate_as_exception():
        try:
            if executor is None and workers == 1:
                for chunk in chunks:
                    store(chunk, run_chunk(chunk[2], chunk[3], chunk[4]))
            else:
                if executor is None:
                    pool = local_pool(workers)
                runner = executor if executor is not None else pool
                with _starting_workers():  # the pool starts its workers on these submits
                    futures = {runner.submit(run_chunk, c[2], c[3], c[4]): c for c in chunks}
                pending = set(futures)
                try:
                    while pending:
                        # Wake up now and then: a signal handler runs between waits.
                        done, pending = concurrent.futures.wait(
                            pending, timeout=0.5, return_when=concurrent.futures.FIRST_COMPLETED
                        )
                        for future in done:
                            store(futures[future], future.result())
                except BaseException:
                    for future in pending:
                        future.cancel()
                    raise
        except KeyboardInterrupt:
            signum = signal.SIGINT
        except Terminated:
            signum = signal.SIGTERM
        finally:
            if pool is not None:
                if signum is None:
                    pool.shutdown(wait=True)
                else:
                    _stop_pool(pool)
    result = SweepResult(
        spec,
        base.name,
        points,
        groups,
        time.perf_counter() - start,
        1 if executor is None and workers == 1 else workers,
        complete=signum is None,
        trajectory_steps=trajectory_steps,
        executor=description,
        batch=batch,
    )
    if signum is not None:
        raise SweepInterrupted(result, signum)
    return result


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
    np.savez(npz_path, **arrays)
    json_path = out_dir / f"{name}.json"
    meta = result.metadata()
    meta["status_codes"] = {s.label: s.value for s in Status}
    meta["files"] = [csv_path.name, npz_path.name]
    json_path.write_text(json.dumps(meta, indent=2, allow_nan=False) + "\n")
    return [csv_path, npz_path, json_path]
