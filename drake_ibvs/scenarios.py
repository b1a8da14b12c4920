"""Scenarios: typed dataclasses loaded from YAML with Drake's ``yaml_load_typed``.

A scenario file (``models/scenarios/*.scenario.yaml``), SI units throughout (metres, seconds;
degrees only inside ``!Rpy { deg: [...] }``)::

    camera: {focal_length: 0.016, baseline: 0.130}
    target: {points: [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]}
    desired: {translation: [0.1, 0.1, 0.5], rotation: !Rpy { deg: [0, 0, 0] }}   # X_CO at the goal
    initial_error: {translation: [-0.15, -0.15, -0.45], rotation: !Rpy { deg: [20, 20, 20] }}
    controller: {jacobian: stereo, gain: 1.0, period: 0.05}
    robot: free_camera
    duration: 20.0

``initial_error`` is ``X_err`` in ``X_OC_initial = X_OC_desired * X_err``: the camera's initial pose
is the desired one moved by the error, expressed in the desired camera frame; the rotation is
Drake's RollPitchYaw (extrinsic x-y-z).
"""

import dataclasses
import types
import typing
from pathlib import Path

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.common.yaml import yaml_load, yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.conventions import ArmLaw, JacobianKind, Robot, Vision
from drake_ibvs.geometry import ImageSensor, image_points, mono_project, stereo_project
from drake_ibvs.paths import SCENARIOS_DIR

ROBOTS = tuple(r.value for r in Robot)
ARM_LAWS = tuple(law.value for law in ArmLaw)
VISIONS = tuple(v.value for v in Vision)


class ScenarioError(ValueError):
    """An invalid scenario value. ``field`` is the dotted name of the offending key."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclasses.dataclass
class SensorConfig:
    """A finite image sensor (both cameras of a stereo head have one each)."""

    width: int = 640  # pixels
    height: int = 480  # pixels
    pixel_size: float = 10e-6  # m (square pixels)
    # (cx, cy) in pixels; default the image centre (width / 2 - 0.5, height / 2 - 0.5), Drake's
    # convention for the centre of pixel (0, 0) at (0, 0).
    principal_point: list[float] | None = None


@dataclasses.dataclass
class CameraConfig:
    """The (true) stereo head."""

    focal_length: float = 0.016  # f, m
    baseline: float = 0.130  # d, m
    # A point nearer than this along the optical axis is "behind the camera" (m).
    min_depth: float = 1e-3
    # None: an unbounded image plane, as in the paper's simulation.
    sensor: SensorConfig | None = None


def _square(side):
    h = side / 2.0
    return [[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]]


@dataclasses.dataclass
class TargetConfig:
    """The target's feature points ``p_OP`` in the object frame O (m), at least 3."""

    points: list[list[float]] = dataclasses.field(default_factory=lambda: _square(0.2))
    # X_WO: the target's pose in the world (for a SCARA, the robot's base frame). Default W = O.
    X_WO: Transform = dataclasses.field(default_factory=Transform)
    # The radius of the white discs centred on the points (m): what the rendered cameras see.
    disc_radius: float = 0.02


@dataclasses.dataclass
class ExtractionConfig:
    """Feature extraction from rendered images (``vision: rendered``)."""

    threshold: float = 0.5  # binary threshold, fraction of full scale
    min_blob_area: int = 20  # px: smaller blobs are noise
    search_radius: float = 40.0  # px: the largest motion of a blob between two samples
    epipolar_tolerance: float = 2.0  # px: |v_left - v_right| allowed for a stereo pair


@dataclasses.dataclass
class CalibrationConfig:
    """What the controllers assume, where it differs from the truth (None / identity: exact).

    The camera always uses the true values (``camera``); the IBVS law uses these, and the robot
    controller maps twists with the URDF's head frame while the true head sits at
    ``head_mounting_error`` from it.
    """

    focal_length: float | None = None  # the f the IBVS law assumes (m)
    baseline: float | None = None  # the d it assumes (m)
    # X_HnHt: the true head frame in the nominal (URDF) one. SCARA robots only.
    head_mounting_error: Transform = dataclasses.field(default_factory=Transform)


@dataclasses.dataclass
class ScaraConfig:
    """The SCARA robot (``robot: scara_kinematic`` or ``scara_dynamic``)."""

    # consistent: the IBVS law on the arm's 4 twist components, solved exactly by the arm;
    # naive: the 6-D IBVS twist, least squares on the 4 joints.
    law: str = "consistent"
    elbow: int = 1  # +1 or -1: the sign of the elbow angle at the start (inverse kinematics)
    # scara_dynamic only: the MultibodyPlant's time step (s) and the joint velocity servo's gain
    # (1/s): inverse dynamics with the acceleration Kv (qdot_cmd - qdot), torques saturated at the
    # URDF's effort limits.
    plant_time_step: float = 0.001
    velocity_gain: float = 100.0


@dataclasses.dataclass
class ControllerConfig:
    """The IBVS law ``V = -gain J^+ (s - s_d)``."""

    jacobian: str = "stereo"  # stereo | mono_desired | mono_current | mono_mean
    gain: float = 1.0  # lambda, 1/s
    period: float = 0.05  # T, s
    latency_periods: int = 0  # 0 or 1 sample of delay between image and command
    # The smallest sigma_min / sigma_max of the Jacobian before the loop stops as singular.
    rank_tolerance: float = 1e-6


@dataclasses.dataclass
class Scenario:
    """One closed-loop run."""

    name: str = "custom"
    description: str = ""
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    target: TargetConfig = dataclasses.field(default_factory=TargetConfig)
    # X_CO at the goal: the object frame in the head frame.
    desired: Transform = dataclasses.field(
        default_factory=lambda: Transform(translation=[0.1, 0.1, 0.5])
    )
    # X_err, in X_OC_initial = X_OC_desired * X_err.
    initial_error: Transform = dataclasses.field(default_factory=Transform)
    controller: ControllerConfig = dataclasses.field(default_factory=ControllerConfig)
    calibration: CalibrationConfig = dataclasses.field(default_factory=CalibrationConfig)
    robot: str = "free_camera"
    scara: ScaraConfig = dataclasses.field(default_factory=ScaraConfig)
    # geometric: features projected from the pose; rendered: Drake's cameras and the extractor.
    vision: str = "geometric"
    extraction: ExtractionConfig = dataclasses.field(default_factory=ExtractionConfig)
    duration: float = 20.0  # s
    # Converged: final ||s - s_d|| at most this fraction of the initial one.
    convergence_tolerance: float = 1e-6
    # Diverged (and stopped): ||s - s_d|| above this multiple of the initial one.
    divergence_ratio: float = 100.0

    # ---- derived quantities -------------------------------------------------------------------

    # The schema's strings as enums: the one place they are converted (``validate`` checks them).

    @property
    def jacobian_kind(self) -> JacobianKind:
        return JacobianKind(self.controller.jacobian)

    @property
    def robot_kind(self) -> Robot:
        return Robot(self.robot)

    @property
    def vision_kind(self) -> Vision:
        return Vision(self.vision)

    @property
    def arm_law(self) -> ArmLaw:
        return ArmLaw(self.scara.law)

    @property
    def p_OP(self) -> np.ndarray:
        return np.array(self.target.points, dtype=float)

    @property
    def X_CO_desired(self) -> RigidTransform:
        return self.desired.GetDeterministicValue()

    @property
    def X_OC_initial(self) -> RigidTransform:
        return self.X_CO_desired.inverse() @ self.initial_error.GetDeterministicValue()

    @property
    def X_WO(self) -> RigidTransform:
        return self.target.X_WO.GetDeterministicValue()

    @property
    def is_scara(self) -> bool:
        return self.robot_kind.is_scara

    @property
    def assumed_focal_length(self) -> float:
        f = self.calibration.focal_length
        return self.camera.focal_length if f is None else f

    @property
    def assumed_baseline(self) -> float:
        d = self.calibration.baseline
        return self.camera.baseline if d is None else d

    @property
    def head_mounting_error(self) -> RigidTransform:
        return self.calibration.head_mounting_error.GetDeterministicValue()

    @property
    def image_sensor(self) -> ImageSensor | None:
        s = self.camera.sensor
        if s is None:
            return None
        pp = None if s.principal_point is None else tuple(s.principal_point)
        return ImageSensor(s.width, s.height, s.pixel_size, pp)

    def with_initial_error(self, X_err: RigidTransform) -> "Scenario":
        """A copy that starts at another initial error (X_err in the goal camera frame)."""
        error = Transform(
            translation=X_err.translation(), rotation=Rotation(RollPitchYaw(X_err.rotation()))
        )
        return dataclasses.replace(self, initial_error=error)

    def with_jacobian(self, kind) -> "Scenario":
        """A copy that uses another Jacobian choice."""
        copy = dataclasses.replace(self)
        copy.controller = dataclasses.replace(self.controller, jacobian=JacobianKind(kind).value)
        return copy

    def with_overrides(self, overrides: dict) -> "Scenario":
        """A validated copy with some values changed, by dotted field name.

        ``scenario.with_overrides({"controller.gain": 2.0, "camera.baseline": 0.1})``. A value may
        be given as a Python value or as YAML text (``"2.0"``, ``"[0.1, 0, 0.5]"``,
        ``"{translation: [0, 0, 0.5], rotation: !Rpy {deg: [0, 0, 10]}}"`` for a pose), which is
        how ``drake-ibvs simulate --set controller.gain=2.0`` passes them. Setting a key inside an
        optional section that is absent (``camera.sensor.width``) starts from that section's
        defaults.

        Raises:
            ScenarioError: an unknown key, a value of the wrong type, or a value the validation
                refuses; the message starts with the dotted field.
        """
        scenario = self
        for path, value in overrides.items():
            _require(isinstance(path, str) and path != "", "overrides", f"bad key {path!r}")
            scenario = _override(scenario, path.split("."), value, path, "")
        validate(scenario)
        return scenario


def _override(obj, keys, value, path, prefix):
    """``obj`` (a dataclass or a Transform) with the field ``keys`` set to ``value``."""
    key, rest = keys[0], keys[1:]
    field = f"{prefix}.{key}" if prefix else key
    if isinstance(obj, Transform):
        known = {"translation": list[float], "rotation": Rotation}
        _require(key in known and not rest, field, "unknown key (known: translation, rotation)")
        translation, rotation = obj.translation, obj.rotation
        if key == "translation":
            translation = _decoded(value, list[float], field)
            _require(len(translation) == 3, field, f"must be [x, y, z] in metres (got {value!r})")
        else:
            rotation = _decoded(value, Rotation, field)
        return Transform(translation=translation, rotation=rotation)
    _require(dataclasses.is_dataclass(obj), prefix, "has no fields to set")
    types_ = {f.name: f.type for f in dataclasses.fields(obj)}
    _require(key in types_, field, f"unknown key (known: {', '.join(types_)})")
    schema = types_[key]
    if not rest:
        return dataclasses.replace(obj, **{key: _decoded(value, schema, field)})
    current = getattr(obj, key)
    if current is None:  # an absent optional section: start from its defaults
        (schema,) = [a for a in typing.get_args(schema) if a is not type(None)]
        current = schema()
    return dataclasses.replace(obj, **{key: _override(current, rest, value, path, field)})


def _decoded(value, schema, field):
    """A value for a field of type ``schema``: checked, and parsed when given as YAML text."""
    structured = dataclasses.is_dataclass(schema) or schema in (Transform, Rotation)
    optional = typing.get_origin(schema) in (typing.Union, types.UnionType)
    inner = [a for a in typing.get_args(schema) if a is not type(None)] if optional else [schema]
    if isinstance(value, str) and schema is not str:
        if structured or (len(inner) == 1 and dataclasses.is_dataclass(inner[0])):
            target = schema if structured else inner[0]
            try:
                return yaml_load_typed(schema=target, data=value)
            except Exception as e:  # Drake's loader names no field
                raise ScenarioError(field, " ".join(str(e).split())) from None
        try:
            value = yaml_load(data=f"value: {value}")["value"]
        except Exception as e:
            raise ScenarioError(field, "not valid YAML: " + " ".join(str(e).split())) from None
    if structured:
        _require(isinstance(value, schema), field, f"must be YAML text or a {schema.__name__}")
        return value
    _check_shape(value, schema, field)
    if schema is float and value is not None:
        return float(value)
    return value


def builtin_scenarios() -> list[str]:
    """The names of the scenarios shipped in ``models/scenarios`` (``drake_ibvs/models`` installed)."""
    return sorted(
        p.name.removesuffix(".scenario.yaml") for p in SCENARIOS_DIR.glob("*.scenario.yaml")
    )


def load_scenario(name_or_path: str) -> Scenario:
    """A validated scenario from a built-in name (``paper-case1``) or a YAML file path.

    Raises:
        ScenarioError: unknown name, unreadable file, a key the schema does not know, a value of the
            wrong type or out of range; the message starts with the offending field.
    """
    path = Path(name_or_path)
    if not path.is_file() and not SCENARIOS_DIR.is_dir():
        raise ScenarioError(
            "scenario",
            f"the built-in scenarios are not at {SCENARIOS_DIR}: this drake-ibvs install lacks "
            "its package data (drake_ibvs/models); reinstall it (`pip install drake-ibvs` or a "
            "wheel, or `pip install -e .` in a clone)",
        )
    if not path.is_file():
        builtin = SCENARIOS_DIR / f"{name_or_path}.scenario.yaml"
        if not builtin.is_file():
            raise ScenarioError(
                "scenario",
                f"no file or built-in scenario named {name_or_path!r} "
                f"(built-in: {', '.join(builtin_scenarios())})",
            )
        path = builtin
    return parse_scenario(path.read_text(), default_name=path.name.removesuffix(".scenario.yaml"))


def _is_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_shape(value, schema, field):
    """Checks a raw YAML value against the schema's types, so errors name the field."""
    origin = typing.get_origin(schema)
    if origin in (typing.Union, types.UnionType):  # X | None
        if value is None:
            return
        (schema,) = [a for a in typing.get_args(schema) if a is not type(None)]
        origin = typing.get_origin(schema)
    if dataclasses.is_dataclass(schema):
        _require(isinstance(value, dict), field, f"must be a mapping (got {value!r})")
        known = {f.name: f.type for f in dataclasses.fields(schema)}
        for key, item in value.items():
            child = f"{field}.{key}" if field else str(key)
            _require(key in known, child, f"unknown key (known: {', '.join(known)})")
            _check_shape(item, known[key], child)
    elif schema is Transform:
        _require(isinstance(value, dict), field, "must be a mapping with translation and rotation")
        translation = value.get("translation", [0.0, 0.0, 0.0])
        _require(
            isinstance(translation, list)
            and len(translation) == 3
            and all(map(_is_number, translation)),
            f"{field}.translation",
            f"must be [x, y, z] in metres (got {translation!r})",
        )
        rotation = value.get("rotation", {})
        _require(
            isinstance(rotation, dict),
            f"{field}.rotation",
            "must be !Rpy {deg: [r, p, y]} or similar",
        )
        for key in ("deg", "rad", "axis"):
            if key in rotation:
                angles = rotation[key]
                _require(
                    isinstance(angles, list) and len(angles) == 3 and all(map(_is_number, angles)),
                    f"{field}.rotation.{key}",
                    f"must be three numbers (got {angles!r})",
                )
    elif origin is list:
        _require(isinstance(value, list), field, f"must be a list (got {value!r})")
        (item_schema,) = typing.get_args(schema)
        for i, item in enumerate(value):
            _check_shape(item, item_schema, f"{field}[{i}]")
    elif schema is float:
        _require(_is_number(value), field, f"must be a number (got {value!r})")
    elif schema is int:
        _require(
            isinstance(value, int) and not isinstance(value, bool),
            field,
            f"must be an integer (got {value!r})",
        )
    elif schema is str:
        _require(isinstance(value, str), field, f"must be a string (got {value!r})")


def parse_scenario(text: str, default_name: str = "custom") -> Scenario:
    """A validated scenario from YAML text (see ``load_scenario``)."""
    try:
        raw = yaml_load(data=text)
    except Exception as e:  # the YAML parser's own errors, whatever their class
        raise ScenarioError("scenario", "not valid YAML: " + " ".join(str(e).split())) from None
    if raw is None:
        raw = {}
    _check_shape(raw, Scenario, "")
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text)
    except Exception as e:  # e.g. a malformed !Rpy: Drake's loader names no field
        raise ScenarioError("scenario", " ".join(str(e).split())) from None
    if scenario.name == "custom":
        scenario.name = default_name
    validate(scenario)
    return scenario


def _require(condition, field, message):
    if not condition:
        raise ScenarioError(field, message)


def _positive(value, field, unit):
    _require(
        np.isfinite(value) and value > 0.0,
        field,
        f"must be a finite number > 0 {unit} (got {value})",
    )


def validate(scenario: Scenario) -> None:
    """Checks every value; raises ``ScenarioError`` naming the first offending field."""
    cam = scenario.camera
    _positive(cam.focal_length, "camera.focal_length", "m")
    _positive(cam.baseline, "camera.baseline", "m")
    _positive(cam.min_depth, "camera.min_depth", "m")
    if cam.sensor is not None:
        _require(
            cam.sensor.width >= 1,
            "camera.sensor.width",
            f"must be >= 1 pixel (got {cam.sensor.width})",
        )
        _require(
            cam.sensor.height >= 1,
            "camera.sensor.height",
            f"must be >= 1 pixel (got {cam.sensor.height})",
        )
        _positive(cam.sensor.pixel_size, "camera.sensor.pixel_size", "m")
        pp = cam.sensor.principal_point
        _require(
            pp is None or (len(pp) == 2 and all(np.isfinite(pp))),
            "camera.sensor.principal_point",
            f"must be [cx, cy] in pixels (got {pp})",
        )

    points = scenario.target.points
    _require(len(points) >= 3, "target.points", f"need at least 3 points (got {len(points)})")
    for i, p in enumerate(points):
        _require(
            len(p) == 3 and all(np.isfinite(p)),
            f"target.points[{i}]",
            f"must be [x, y, z] in metres (got {p})",
        )
    p_OP = scenario.p_OP
    _require(
        np.linalg.matrix_rank(p_OP - p_OP.mean(axis=0), tol=1e-9) >= 2,
        "target.points",
        "the points must not all lie on one line",
    )

    for field, transform in (
        ("desired", scenario.desired),
        ("initial_error", scenario.initial_error),
        ("target.X_WO", scenario.target.X_WO),
        ("calibration.head_mounting_error", scenario.calibration.head_mounting_error),
    ):
        _require(
            transform.base_frame is None,
            f"{field}.base_frame",
            "must be empty (the frames are fixed)",
        )
        _require(transform.IsDeterministic(), field, "must be a fixed transform, not a random one")
    p_CP = scenario.X_CO_desired.multiply(p_OP.T).T
    for i, Z in enumerate(p_CP[:, 2]):
        _require(
            Z >= cam.min_depth,
            "desired",
            f"target point {i} is behind the camera at the goal (Z = {Z:.4g} m, "
            f"needs >= camera.min_depth = {cam.min_depth:g} m)",
        )

    sensor = scenario.image_sensor
    if sensor is not None:
        stereo = image_points(stereo_project(p_CP, cam.focal_length, cam.baseline), True)
        mono = image_points(mono_project(p_CP, cam.focal_length), False)
        inside = sensor.contains(*stereo).all() and sensor.contains(*mono).all()
        _require(inside, "camera.sensor", "the target at the goal does not fit in the image")

    ctl = scenario.controller
    kinds = [k.value for k in JacobianKind]
    _require(
        ctl.jacobian in kinds,
        "controller.jacobian",
        f"must be one of {', '.join(kinds)} (got {ctl.jacobian!r})",
    )
    _positive(ctl.gain, "controller.gain", "1/s")
    _positive(ctl.period, "controller.period", "s")
    _require(
        ctl.latency_periods in (0, 1),
        "controller.latency_periods",
        f"must be 0 or 1 (got {ctl.latency_periods})",
    )
    _require(
        0.0 <= ctl.rank_tolerance < 1.0,
        "controller.rank_tolerance",
        f"must be in [0, 1) (got {ctl.rank_tolerance})",
    )
    _require(
        scenario.robot in ROBOTS,
        "robot",
        f"must be one of {', '.join(ROBOTS)} (got {scenario.robot!r})",
    )
    for field in ("focal_length", "baseline"):
        value = getattr(scenario.calibration, field)
        if value is not None:
            _positive(value, f"calibration.{field}", "m")
    if scenario.is_scara:
        _validate_scara(scenario)
    else:
        _require(
            scenario.head_mounting_error.IsExactlyIdentity(),
            "calibration.head_mounting_error",
            "applies to SCARA robots only",
        )
    _require(
        scenario.vision in VISIONS,
        "vision",
        f"must be one of {', '.join(VISIONS)} (got {scenario.vision!r})",
    )
    _positive(scenario.target.disc_radius, "target.disc_radius", "m")
    if scenario.vision_kind is Vision.RENDERED:
        _require(cam.sensor is not None, "camera.sensor", "is required with vision: rendered")
        ext = scenario.extraction
        _require(
            0.0 < ext.threshold < 1.0,
            "extraction.threshold",
            f"must be in (0, 1) (got {ext.threshold})",
        )
        _require(
            ext.min_blob_area >= 1,
            "extraction.min_blob_area",
            f"must be >= 1 px (got {ext.min_blob_area})",
        )
        _positive(ext.search_radius, "extraction.search_radius", "px")
        _positive(ext.epipolar_tolerance, "extraction.epipolar_tolerance", "px")
    _positive(scenario.duration, "duration", "s")
    _require(
        scenario.duration >= ctl.period,
        "duration",
        f"must be at least one controller.period ({ctl.period} s; got {scenario.duration})",
    )
    _require(
        0.0 < scenario.convergence_tolerance < 1.0,
        "convergence_tolerance",
        f"must be in (0, 1) (got {scenario.convergence_tolerance})",
    )
    _require(
        scenario.divergence_ratio > 1.0,
        "divergence_ratio",
        f"must be > 1 (got {scenario.divergence_ratio})",
    )


def _validate_scara(scenario: Scenario) -> None:
    from drake_ibvs.systems import scara  # the robot's model, loaded only for SCARA scenarios

    config = scenario.scara
    _require(
        config.law in ARM_LAWS,
        "scara.law",
        f"must be one of {', '.join(ARM_LAWS)} (got {config.law!r})",
    )
    _require(config.elbow in (-1, 1), "scara.elbow", f"must be +1 or -1 (got {config.elbow})")
    _positive(config.plant_time_step, "scara.plant_time_step", "s")
    _require(
        config.plant_time_step <= scenario.controller.period,
        "scara.plant_time_step",
        f"must be at most controller.period ({scenario.controller.period} s)",
    )
    steps = scenario.controller.period / config.plant_time_step
    _require(
        abs(steps - round(steps)) < 1e-9,
        "scara.plant_time_step",
        f"must divide controller.period ({scenario.controller.period} s) into whole steps",
    )
    _positive(config.velocity_gain, "scara.velocity_gain", "1/s")
    _require(
        config.velocity_gain * config.plant_time_step < 1.0,
        "scara.velocity_gain",
        f"times scara.plant_time_step must be < 1 for a stable discrete servo (got {config.velocity_gain * config.plant_time_step:g})",
    )
    X_WHn = scenario.X_WO @ scenario.X_OC_initial @ scenario.head_mounting_error.inverse()
    q0 = scara.inverse_kinematics(X_WHn, config.elbow, scara.joint_limits(), scara.TILT_TOLERANCE)
    _require(
        q0 is not None,
        "initial_error",
        "the SCARA cannot place its head there (it needs a tilt of "
        f"{np.degrees(scara.head_tilt(X_WHn)):.3g} deg, or is out of reach or of a joint's range)",
    )
