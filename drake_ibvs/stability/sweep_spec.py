"""What a basin sweep runs: the slices of initial errors, ``SweepSpec``, and the scenarios and
measurement seeds of its samples.

A ``SweepSpec`` names a slice (a grid over two coordinates of the initial error) or a random box,
the Jacobian choices, the sensor settings and the calibration errors; ``group_scenario`` makes the
scenario of one (Jacobian choice, sensor) pair, ``sample_scenario`` that of one sample, and
``sample_seed`` gives each sample its own measurement seed, the same whatever the chunking.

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

import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs import arguments, geometry
from drake_ibvs.conventions import JacobianKind
from drake_ibvs.scenarios import Scenario, SensorConfig
from drake_ibvs.stability import disk_arrays
from drake_ibvs.stability.disk_arrays import _release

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
# The 6-D basin studies' box (``studies.basins_6d``, ``noisy_basins``): X_err uniform in
# translation (m) and roll, pitch, yaw (deg), each within +- these half-widths (RANDOM_BOX: the
# goal camera frame; yaw covers every rotation about the optical axis). Here, not in the study,
# because ``noisy_basins`` (a stability module) draws from it too.
STUDY_BOX = RANDOM_BOX
# The most samples per chunk (``basins.chunk_bounds``). 10^4 random starts on 2 workers, two
# chunks: mono_estimated 9.1 us per trajectory-step against 16.6 in five chunks of 2000 (a batch
# step waits for its slowest pose estimate, and the fifth chunk ran alone), stereo 6.9 s
# against 7.4.
DEFAULT_BATCH = 5000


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
                for start in range(0, self.samples, disk_arrays._BLOCK):
                    stop = min(start + disk_arrays._BLOCK, self.samples)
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
    """An integer argument (numpy integers too), or a ``TypeError`` / ``ValueError`` naming it:
    within ``arguments.RANGES[name]`` when the command line has the option (the same range and
    message as ``--name``), else at least ``low``."""
    if value is None and allow_none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer (got {value!r})")
    if name in arguments.RANGES:
        return arguments.check(name, int(value), field=name)
    if value < low:
        raise ValueError(f"{name} must be at least {low} (got {value!r})")
    return int(value)


def _check_positive(name: str, value) -> float:
    """A finite positive number (numpy scalars too), or a ``TypeError`` / ``ValueError``; within
    ``arguments.RANGES[name]`` when the command line has the option."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise TypeError(f"{name} must be a number (got {value!r})")
    if name in arguments.RANGES:
        return arguments.check(name, float(value), field=name)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite positive number (got {value!r})")
    return float(value)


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
