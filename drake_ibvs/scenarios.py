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

Loading refuses, with a ``ScenarioError`` whose message starts with the dotted field (or
``scenario`` for the document), before anything is built: a file that is not UTF-8 or is over
1 MiB, YAML aliases and merge keys, duplicate keys, nesting over 16 levels, unknown keys and tags,
values of the wrong type, and (``validate``) any number that is not finite or is outside its
documented range (``RANGES``, in each field's comment), a ``duration`` that is not a whole number
of periods, and more work than ``LIMITS`` allows (``max_steps=`` lifts the step caps). Numbers are
read as Drake's loader reads them (``16e-3`` is 0.016).
"""

import dataclasses
import math
import os
import re
import types
import typing
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.schema import Rotation, Transform
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.conventions import ArmLaw, GainArgument, JacobianKind, Robot, Vision
from drake_ibvs.errors import ScenarioError
from drake_ibvs.geometry import ImageSensor, image_points, mono_project, stereo_project
from drake_ibvs.paths import SCENARIOS_DIR

ROBOTS = tuple(r.value for r in Robot)
ARM_LAWS = tuple(law.value for law in ArmLaw)
GAIN_ARGUMENTS = tuple(argument.value for argument in GainArgument)
VISIONS = tuple(v.value for v in Vision)


@dataclasses.dataclass
class SensorConfig:
    """A finite image sensor (both cameras of a stereo head have one each)."""

    # Ranges (``RANGES``, ``LIMITS``): width and height 1..20000 px, width * height at most
    # 5e7 px; pixel_size 1e-7..1e-3 m; the principal point within one image size of the image.
    width: int = 640  # pixels
    height: int = 480  # pixels
    pixel_size: float = 10e-6  # m (square pixels)
    # (cx, cy) in pixels; default the image centre (width / 2 - 0.5, height / 2 - 0.5), Drake's
    # convention for the centre of pixel (0, 0) at (0, 0).
    principal_point: list[float] | None = None


@dataclasses.dataclass
class CameraConfig:
    """The (true) stereo head."""

    focal_length: float = 0.016  # f, m: 1e-4..1
    baseline: float = 0.130  # d, m: 1e-3..10
    # A point nearer than this along the optical axis is "behind the camera" (m): 1e-6..10.
    min_depth: float = 1e-3
    # None: an unbounded image plane, as in the paper's simulation.
    sensor: SensorConfig | None = None


def _square(side):
    h = side / 2.0
    return [[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]]


@dataclasses.dataclass
class TargetConfig:
    """The target's feature points ``p_OP`` in the object frame O (m), 3 to 1000, each at most
    100 m from O, not all on one line.

    Every pose (``X_WO`` here, ``desired``, ``initial_error``, ``head_mounting_error``): a
    translation at most 100 m long; ``!Rpy {deg: [...]}`` angles in -720..720 deg;
    ``!AngleAxis {angle_deg, axis}``: the angle in -720..720 deg, the axis 1e-6..1e6 long (not
    zero); no random distribution, no ``base_frame``.
    """

    points: list[list[float]] = dataclasses.field(default_factory=lambda: _square(0.2))
    # X_WO: the target's pose in the world (for a SCARA, the robot's base frame). Default W = O.
    X_WO: Transform = dataclasses.field(default_factory=Transform)
    # The radius of the white discs centred on the points (m, 1e-4..1): what the rendered cameras
    # see.
    disc_radius: float = 0.02


@dataclasses.dataclass
class ExtractionConfig:
    """Feature extraction from rendered images (``vision: rendered``)."""

    threshold: float = 0.5  # binary threshold, fraction of full scale, in (0, 1)
    min_blob_area: int = 20  # px (1..1e8): smaller blobs are noise
    search_radius: float = 40.0  # px (1e-6..1e5): the largest motion of a blob between samples
    epipolar_tolerance: float = 2.0  # px (1e-6..1e5): |v_left - v_right| for a stereo pair


@dataclasses.dataclass
class MeasurementConfig:
    """What the geometric loops' feature extraction measures (``vision: geometric`` only): the
    true image points, plus Gaussian noise, rounded to the sensor's pixels, with dropped frames.

    All off by default (the paper's simulation: exact features). Deterministic for a ``seed``: the
    draws of control sample k depend on (seed, k) only. A dropped frame delivers nothing: the
    controller holds its previous command (the first frame is never dropped). With any of these on,
    a run converges when its error falls to, and stays within, the noise floor (see
    ``loop.error_floor``) until the end of the run.
    """

    # Standard deviation of the noise on each image coordinate, m on the image plane: 0..1e-3.
    noise_std: float = 0.0
    # The same in pixels (needs camera.sensor): 0..100 px. Adds to noise_std (independent).
    pixel_noise_std: float = 0.0
    # Round each image point to the centre of its pixel (needs camera.sensor).
    quantize: bool = False
    # The probability that a control sample's frame is lost, [0, 1).
    dropout_probability: float = 0.0
    seed: int = 0  # 0..2^32 - 1

    @property
    def is_active(self) -> bool:
        return (
            self.noise_std > 0.0
            or self.pixel_noise_std > 0.0
            or self.quantize
            or self.dropout_probability > 0.0
        )


@dataclasses.dataclass
class CalibrationConfig:
    """What the controllers assume, where it differs from the truth (None / identity: exact).

    The camera always uses the true values (``camera``); the IBVS law uses these, and the robot
    controller maps twists with the URDF's head frame while the true head sits at
    ``head_mounting_error`` from it.
    """

    focal_length: float | None = None  # the f the IBVS law assumes (m, 1e-4..1)
    baseline: float | None = None  # the d it assumes (m, 1e-3..10)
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
    # URDF's effort limits. plant_time_step 1e-6 s..controller.period, dividing it into whole
    # steps; velocity_gain > 0 with velocity_gain * plant_time_step < 1.
    plant_time_step: float = 0.001
    velocity_gain: float = 100.0


@dataclasses.dataclass
class AdaptiveGainConfig:
    """ViSP's adaptive gain (``vpAdaptiveGain``): lambda(x) = a exp(-b x) + c, with lambda(0) =
    at_zero, lambda(inf) = at_infinity, -lambda'(0) = slope_at_zero.

    ``argument`` says what x is: ``twist`` (default, ViSP's ``vpServo``): x = ||J^+ e||_inf, the
    infinity norm of the law's twist at unit gain (m/s and rad/s per 1/s: ViSP's normalised
    features give the same twist); ``image_error``: x = ||s - s*||_inf / f, the image error in
    normalised image coordinates."""

    at_zero: float = 4.0  # 1/s: 1e-9..1e9, and at_zero * period <= 10 (as gain)
    at_infinity: float = 0.4  # 1/s: 1e-9..1e9, at most at_zero
    slope_at_zero: float = 30.0  # 1/s per unit of x: 0..1e12
    argument: str = "twist"  # twist | image_error


@dataclasses.dataclass
class ControllerConfig:
    """The IBVS law ``V = -gain J^+ (s - s_d)``."""

    jacobian: str = "stereo"  # stereo | mono_desired | mono_current | mono_mean | mono_estimated
    # lambda, 1/s: 1e-9..1e9 and gain * period in (0, 10] (the loop is unstable above 2; a user
    # may want to see it diverge).
    gain: float = 1.0
    period: float = 0.05  # T, s: 1e-5..10
    # tau, s: the command computed from the image at t_k acts from t_k + latency (the previous
    # command before that), 0 <= latency <= period; for scara_dynamic a whole number of
    # scara.plant_time_step. latency_periods 0 or 1 is the shorthand for 0 or period; setting
    # both, they must agree.
    latency: float = 0.0
    latency_periods: int = 0  # 0 or 1 (period): the shorthand for latency
    # The smallest sigma_min / sigma_max of the Jacobian before the loop stops as singular, [0, 1).
    rank_tolerance: float = 1e-6
    # A gain that falls with the error (ViSP's adaptive gain); None: the constant gain above.
    adaptive_gain: AdaptiveGainConfig | None = None


@dataclasses.dataclass
class Scenario:
    """One closed-loop run."""

    # Names the output folder (out/NAME-JACOBIAN): 1..100 of A-Z a-z 0-9 . _ -, not starting
    # with a dot.
    name: str = "custom"
    description: str = ""  # at most 10000 characters, no NUL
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
    # Noise, quantisation and dropped frames of the geometric loops' measurements.
    measurement: MeasurementConfig = dataclasses.field(default_factory=MeasurementConfig)
    # s: a whole number of controller.period (within 1e-9 relative), at most LIMITS.max_steps
    # (10^6) periods and, for scara_dynamic, 10^7 plant steps (``max_steps=`` lifts both).
    duration: float = 20.0
    # Converged: final ||s - s_d|| at most this fraction of the initial one, in (0, 1).
    convergence_tolerance: float = 1e-6
    # Diverged (and stopped): ||s - s_d|| above this multiple of the initial one, in (1, 1e6].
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
    def latency(self) -> float:
        """tau (s): when the command computed from the image at t_k starts to act (t_k + tau),
        from ``controller.latency`` or its shorthand ``controller.latency_periods``."""
        ctl = self.controller
        return float(ctl.period) if ctl.latency_periods == 1 else float(ctl.latency)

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

    def with_overrides(self, overrides: dict, *, max_steps: int | None = None) -> "Scenario":
        """A validated copy with some values changed, by dotted field name.

        ``scenario.with_overrides({"controller.gain": 2.0, "camera.baseline": 0.1})``. A value may
        be given as a Python value or as YAML text (``"2.0"``, ``"[0.1, 0, 0.5]"``,
        ``"{translation: [0, 0, 0.5], rotation: !Rpy {deg: [0, 0, 10]}}"`` for a pose), which is
        how ``drake-ibvs simulate --set controller.gain=2.0`` passes them. Setting a key inside an
        optional section that is absent (``camera.sensor.width``) starts from that section's
        defaults.

        Raises:
            ScenarioError: an unknown key, a value of the wrong type, or a value the validation
                refuses; the message starts with the dotted field. ``max_steps`` as in
                ``validate``.
        """
        scenario = self
        _require(isinstance(overrides, dict), "overrides", "must be a dict of dotted keys")
        for path, value in overrides.items():
            _require(
                isinstance(path, str) and path != "" and len(path) <= 200,
                "overrides",
                f"bad key {_short(path)}",
            )
            scenario = _override(scenario, path.split("."), value, path, "")
        validate(scenario, max_steps=max_steps)
        return scenario


def _optional_inner(schema):
    """``(X, True)`` for a schema ``X | None``, else ``(schema, False)``."""
    if typing.get_origin(schema) in (typing.Union, types.UnionType):
        (inner,) = [a for a in typing.get_args(schema) if a is not type(None)]
        return inner, True
    return schema, False


def _override(obj, keys, value, path, prefix):
    """``obj`` (a dataclass or a Transform) with the field ``keys`` set to ``value``."""
    key, rest = keys[0], keys[1:]
    field = _child(prefix, key)  # a key that is not plain text is quoted (printable)
    if isinstance(obj, Transform):
        known = {"translation": list[float], "rotation": Rotation}
        _require(key in known and not rest, field, "unknown key (known: translation, rotation)")
        translation, rotation = obj.translation, obj.rotation
        if key == "translation":
            translation = _decoded(value, list[float], field)
            _require(
                len(translation) == 3, field, f"must be [x, y, z] in metres (got {_short(value)})"
            )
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
        current = _optional_inner(schema)[0]()
    return dataclasses.replace(obj, **{key: _override(current, rest, value, path, field)})


# A line break of any kind YAML (or Python) knows: a scalar's text is one line.
_LINE_BREAK = re.compile("[\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]")


def _decoded(value, schema, field):
    """A value for a field of type ``schema``: checked, and parsed when given as YAML text.

    The text is one YAML document holding one value (never ``key: value``, so no second key can
    ride along): a scalar's text must be one line; a section's (a mapping, a pose, a rotation)
    may be a block. ``null`` removes an optional section (``camera.sensor``); a rotation takes
    the tagged form of the files (``!Rpy {deg: [10, 10, 15]}``, ``!AngleAxis {...}``).
    """
    inner, optional = _optional_inner(schema)
    structured = dataclasses.is_dataclass(inner) or inner in (Transform, Rotation)
    if dataclasses.is_dataclass(inner):
        if isinstance(value, inner):
            return value
        if isinstance(value, dict):  # a section as a Python dict: checked as its YAML text
            value = yaml.safe_dump(value, default_flow_style=True).strip()
    if isinstance(value, str) and inner is not str:
        if not structured:
            _require(
                _LINE_BREAK.search(value) is None,
                field,
                f"must be one value on one line (got {_short(value)})",
            )
        raw = _load_raw(value, field)
        if raw is None and structured:
            _require(
                optional,
                field,
                "cannot be removed (it is not an optional section; set its keys instead)",
            )
            return None
        if not structured:
            value = raw
        elif inner is Rotation:
            _check_shape({"rotation": raw}, Transform, field.rpartition(".")[0] or field)
            return _typed(Transform, "rotation:\n" + _indented(value), field).rotation
        else:
            _check_shape(raw, inner, field)
            return _typed(inner, value, field)
    if structured:
        if value is None:
            _require(
                optional,
                field,
                "cannot be removed (it is not an optional section; set its keys instead)",
            )
            return None
        _require(isinstance(value, inner), field, f"must be YAML text or a {inner.__name__}")
        return value
    _check_shape(value, schema, field)
    return _as_floats(value, schema, field)


def _indented(text: str) -> str:
    """``text`` indented by two spaces, each line (a value nested under a key)."""
    return "".join("  " + line for line in text.splitlines(keepends=True))


def _typed(schema, text, field):
    """``yaml_load_typed(schema, text)``, its errors (which the pre-check should have caught
    already) as one line naming the field."""
    try:
        return yaml_load_typed(schema=schema, data=text)
    except Exception as e:  # noqa: BLE001 (Drake's loader raises RuntimeError and others)
        raise ScenarioError(field, _short(" ".join(str(e).split()), 200)) from None


def _as_floats(value, schema, field):
    """A checked raw value with its float leaves read as Drake's loader reads them."""
    schema, optional = _optional_inner(schema)
    if optional and value is None:
        return None
    if schema is float:
        return _yaml_number(value, field)
    if typing.get_origin(schema) is list:
        (item,) = typing.get_args(schema)
        return [_as_floats(x, item, f"{field}[{i}]") for i, x in enumerate(value)]
    return value


def builtin_scenarios() -> list[str]:
    """The names of the scenarios shipped in ``models/scenarios`` (``drake_ibvs/models`` installed)."""
    return sorted(
        p.name.removesuffix(".scenario.yaml") for p in SCENARIOS_DIR.glob("*.scenario.yaml")
    )


def load_scenario(name_or_path: str, *, max_steps: int | None = None) -> Scenario:
    """A validated scenario from a built-in name (``paper-case1``) or a YAML file path.

    The file is read as bytes and decoded as strict UTF-8; ``max_steps`` lifts the step caps
    (see ``Limits``).

    Raises:
        ScenarioError: unknown name, unreadable file (a name the file system refuses: too long, a
            NUL), a key the schema does not know, a value of the wrong type or out of range; the
            message starts with the offending field.
        TypeError: ``name_or_path`` is not a ``str`` or ``os.PathLike`` (``name_or_path`` named).
    """
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise TypeError(f"name_or_path must be a str or a path (got {type(name_or_path).__name__})")
    try:
        return _load_scenario(Path(name_or_path), name_or_path, max_steps)
    except OSError as e:
        reason = e.strerror or " ".join(str(e).split()) or type(e).__name__
        raise ScenarioError(
            "scenario", f"cannot read {_short(str(name_or_path))}: {reason}"
        ) from None
    except ValueError as e:
        if isinstance(e, ScenarioError):
            raise
        raise ScenarioError("scenario", f"cannot read {_short(str(name_or_path))}: {e}") from None


def _load_scenario(path: Path, name_or_path, max_steps) -> Scenario:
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
                f"no file or built-in scenario named {_short(name_or_path)} "
                f"(built-in: {', '.join(builtin_scenarios())})",
            )
        path = builtin
    size = path.stat().st_size
    _require(
        size <= LIMITS.max_bytes,
        "scenario",
        f"the file is {size} bytes, above the cap of {LIMITS.max_bytes} bytes "
        "(drake_ibvs.scenarios.LIMITS.max_bytes)",
    )
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ScenarioError("scenario", f"cannot read {path}: {e.strerror or e}") from None
    default_name = path.name.removesuffix(".scenario.yaml").removesuffix(".yaml")
    return parse_scenario(data, default_name=default_name, max_steps=max_steps)


# ---- the pre-check: the YAML as Drake's loader reads it, checked before the typed load ----------

# A number as YAML 1.2 (core schema) writes it. PyYAML (YAML 1.1), under Drake's ``yaml_load_typed``
# too, reads some of them (``16e-3``, ``1e3``) as strings; Drake then converts a string to a float
# with Python's ``float``, so the pre-check accepts exactly these strings and reads them the same way.
_YAML12_NUMBER = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?")
_ROTATION_TAGS = {"!Rpy": ("deg",), "!AngleAxis": ("angle_deg", "axis"), "!Identity": ()}
_MAX_DEPTH = 16  # the nesting of a scenario is at most 5 (desired.rotation.deg[0])


class _PrecheckLoader(yaml.SafeLoader):
    """Drake's loader (PyYAML's SafeLoader, tags kept as ``_tag``) that refuses aliases and deep
    nesting while composing, before anything is expanded."""

    def __init__(self, stream, field="scenario"):
        super().__init__(stream)
        self._depth = 0
        self._field = field

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise ScenarioError(
                self._field,
                f"line {mark.line + 1}: YAML aliases (*name) are not supported; write the values out",
            )
        self._depth += 1
        try:
            _require(
                self._depth <= _MAX_DEPTH,
                self._field,
                f"nested more than {_MAX_DEPTH} levels deep",
            )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _tagged_mapping(loader, tag, node):
    """As Drake's loader: a tagged mapping is a dict with its tag under ``_tag``."""
    result = loader.construct_mapping(node)
    result.update({"_tag": tag})
    return result


_PrecheckLoader.add_multi_constructor("", _tagged_mapping)


def _check_keys(node, path):
    """Refuses duplicate keys and merge keys (``<<``) anywhere, naming the dotted path."""
    if isinstance(node, yaml.MappingNode):
        seen = set()
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else "?"
            child = _child(path, key)
            _require(
                key_node.tag != "tag:yaml.org,2002:merge",
                child,
                "merge keys (<<) are not supported; write the values out",
            )
            identity = (key_node.tag, key) if isinstance(key_node, yaml.ScalarNode) else None
            _require(
                identity is None or identity not in seen,
                child,
                f"duplicate key (line {key_node.start_mark.line + 1}; a key may appear once)",
            )
            seen.add(identity)
            _check_keys(value_node, child)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_keys(item, f"{path}[{i}]")


def _load_raw(text, field="scenario"):
    """The untyped YAML data of ``text``, as Drake's loader reads it; None for an empty document."""
    size = len(text.encode("utf-8", errors="surrogatepass"))
    _require(
        size <= LIMITS.max_bytes,
        field,
        f"the document is {size} bytes, above the cap of {LIMITS.max_bytes} bytes "
        "(drake_ibvs.scenarios.LIMITS.max_bytes)",
    )
    loader = None
    try:
        loader = _PrecheckLoader(text, field)  # refuses non-printable characters
        node = loader.get_single_node()
        if node is None:
            return None
        _check_keys(node, "" if field == "scenario" else field)
        return loader.construct_document(node)
    except ScenarioError:
        raise
    except Exception as e:  # the YAML parser's own errors, whatever their class
        message = _short(" ".join(str(e).split()), 200)
        raise ScenarioError(field, "not valid YAML: " + message) from None
    finally:
        if loader is not None:
            loader.dispose()


def _short(value, limit=80):
    """``repr(value)`` (or a str as is), at most ``limit`` characters, built from at most a few
    items of a collection (never the repr of a whole large value)."""
    text = value[: limit + 1] if isinstance(value, str) and limit > 80 else _brief(value, limit)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _brief(value, limit, depth=0):
    if isinstance(value, np.ndarray):
        value = value.reshape(-1)[:9].tolist() if value.size > 8 else value.tolist()
    if isinstance(value, (list, tuple)):
        if depth > 2:
            return "[...]"
        items = [_brief(v, limit, depth + 1) for v in value[:8]]
        return "[" + ", ".join(items + (["..."] if len(value) > 8 else [])) + "]"
    if isinstance(value, dict):
        return "{...}" if value else "{}"
    if isinstance(value, str):
        return repr(value[: limit + 1])
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**30:
        return f"{str(value)[:limit]}..."
    return repr(value)


def _short_field(field):
    return field if len(field) <= 100 else field[:97] + "..."


_PLAIN_KEY = re.compile(r"[A-Za-z0-9_<>+-][A-Za-z0-9_<>+-]{0,59}")


def _child(field, key):
    """The dotted path of ``key`` in ``field``; a key that is not plain text is quoted."""
    if key is None:
        text = "null"
    elif isinstance(key, (int, float)) and not isinstance(key, bool):
        text = str(key)
    else:
        text = key if isinstance(key, str) and _PLAIN_KEY.fullmatch(key) else _short(key, 40)
    return _short_field(f"{field}.{text}" if field else text)


def _is_number(value):
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def _yaml_number(value, field):
    """Checks a raw YAML value for a float field; returns it as Drake's loader reads it."""
    if isinstance(value, str) and _YAML12_NUMBER.fullmatch(value):
        return float(value)  # as Drake's loader: float(str)
    _require(_is_number(value), field, f"must be a number (got {_short(value)})")
    try:
        return float(value)
    except OverflowError:
        raise ScenarioError(field, f"must be a finite number (got {_short(value)})") from None


def _check_shape(value, schema, field):
    """Checks a raw YAML value against the schema's types, so errors name the field."""
    schema, optional = _optional_inner(schema)
    if optional and value is None:
        return
    origin = typing.get_origin(schema)
    name = field or "scenario"
    if dataclasses.is_dataclass(schema):
        if field == "":
            _require(isinstance(value, dict), "scenario", "must be a mapping of sections")
        _require(isinstance(value, dict), field, f"must be a mapping (got {_short(value)})")
        _require("_tag" not in value, name, f"unexpected tag {_short(value.get('_tag'))}")
        known = {f.name: f.type for f in dataclasses.fields(schema)}
        for key, item in value.items():
            child = _child(field, key)
            _require(
                isinstance(key, str), child, f"keys must be strings (known: {', '.join(known)})"
            )
            _require(key in known, child, f"unknown key (known: {', '.join(known)})")
            _check_shape(item, known[key], child)
    elif schema is Transform:
        _require(
            isinstance(value, dict) and "_tag" not in value,
            field,
            "must be a mapping with translation and rotation",
        )
        for key in value:
            _require(
                key in ("translation", "rotation"),
                _child(field, key),
                "unknown key (known: translation, rotation)",
            )
        translation = value.get("translation", [0.0, 0.0, 0.0])
        _require(
            isinstance(translation, list) and len(translation) == 3,
            f"{field}.translation",
            f"must be [x, y, z] in metres (got {_short(translation)})",
        )
        for i, x in enumerate(translation):
            _yaml_number(x, f"{field}.translation[{i}]")
        rotation = value.get("rotation", {})
        _require(
            isinstance(rotation, dict),
            f"{field}.rotation",
            "must be !Rpy {deg: [r, p, y]} or !AngleAxis {angle_deg: a, axis: [x, y, z]}",
        )
        tag = rotation.get("_tag", "!Identity")
        _require(
            tag in _ROTATION_TAGS,
            f"{field}.rotation",
            f"unknown tag {_short(tag)} (known: !Rpy, !AngleAxis; a random rotation is refused)",
        )
        known = _ROTATION_TAGS[tag]
        for key in rotation:
            if key != "_tag":
                _require(
                    key in known,
                    _child(f"{field}.rotation", key),
                    f"unknown key in {tag} (known: {', '.join(known) or 'none'})",
                )
        for key in ("deg", "axis"):
            if key in rotation:
                angles = rotation[key]
                _require(
                    isinstance(angles, list) and len(angles) == 3,
                    f"{field}.rotation.{key}",
                    f"must be three numbers (got {_short(angles)})",
                )
                for i, x in enumerate(angles):
                    _yaml_number(x, f"{field}.rotation.{key}[{i}]")
        if "angle_deg" in rotation:
            _yaml_number(rotation["angle_deg"], f"{field}.rotation.angle_deg")
    elif origin is list:
        _require(isinstance(value, list), field, f"must be a list (got {_short(value)})")
        (item_schema,) = typing.get_args(schema)
        for i, item in enumerate(value):
            _check_shape(item, item_schema, f"{field}[{i}]")
    elif schema is bool:
        _require(isinstance(value, bool), field, f"must be true or false (got {_short(value)})")
    elif schema is float:
        _yaml_number(value, field)
    elif schema is int:
        _require(
            isinstance(value, int) and not isinstance(value, bool),
            field,
            f"must be an integer (got {_short(value)})",
        )
    elif schema is str:
        _require(isinstance(value, str), field, f"must be a string (got {_short(value)})")


def _decode_text(data) -> str:
    if isinstance(data, (bytes, bytearray, memoryview)):
        try:
            return bytes(data).decode("utf-8", errors="strict")
        except UnicodeDecodeError:
            raise ScenarioError("scenario", "not UTF-8 text") from None
    _require(isinstance(data, str), "scenario", f"must be text (got {type(data).__name__})")
    return data


def parse_scenario(
    text: str | bytes, default_name: str = "custom", *, max_steps: int | None = None
) -> Scenario:
    """A validated scenario from YAML text, or bytes in UTF-8 (see ``load_scenario``).

    The text is checked before Drake's loader reads it: at most ``LIMITS.max_bytes``, no YAML
    aliases, no duplicate keys, every key known and every value of its field's type; then the
    scenario is validated (``validate``). ``default_name`` (made safe) names a scenario that has
    no ``name``.
    """
    text = _decode_text(text)
    raw = _load_raw(text)
    _require(raw is not None, "scenario", "the file is empty")
    _check_shape(raw, Scenario, "")
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text)
    except Exception as e:  # the pre-check should have named the field already
        raise ScenarioError("scenario", _short(" ".join(str(e).split()), 200)) from None
    if "name" not in raw:
        scenario.name = _safe_name(default_name)
    validate(scenario, max_steps=max_steps)
    return scenario


def _safe_name(name):
    """``name`` reduced to the characters a ``name`` may have (for a default from a file name)."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", str(name)).lstrip(".")[:100]
    return safe or "custom"


def _require(condition, field, message):
    if not condition:
        raise ScenarioError(field, message)


# ---- validation ------------------------------------------------------------------------------


@dataclasses.dataclass
class Limits:
    """Caps on the work one scenario may ask for (``LIMITS``, module-wide).

    ``max_steps`` caps the control steps (``duration / controller.period``) and, times
    ``plant_steps_per_step``, the ``scara_dynamic`` plant's steps (``duration /
    scara.plant_time_step``); the keyword ``max_steps=`` of ``validate``, ``parse_scenario``,
    ``load_scenario`` and ``with_overrides`` (the CLI's ``--max-steps``) lifts both for one call.
    """

    max_steps: int = 1_000_000
    plant_steps_per_step: int = 10  # 10^7 plant steps by default
    max_pixels: int = 50_000_000  # width * height of the sensor
    max_bytes: int = 1 << 20  # the scenario document (1 MiB)


LIMITS = Limits()

# The physical range of each number, (low, high, unit), both ends included; ``validate`` refuses a
# number outside it, or not finite, naming the field and stating the range.
RANGES = {
    "camera.focal_length": (1e-4, 1.0, "m"),
    "camera.baseline": (1e-3, 10.0, "m"),
    "camera.min_depth": (1e-6, 10.0, "m"),
    "camera.sensor.width": (1, 20000, "px"),
    "camera.sensor.height": (1, 20000, "px"),
    "camera.sensor.pixel_size": (1e-7, 1e-3, "m"),
    "target.points": (0.0, 100.0, "m"),  # |p_OP|
    "target.disc_radius": (1e-4, 1.0, "m"),
    "translation": (0.0, 100.0, "m"),  # |p| of every pose
    "rotation.deg": (-720.0, 720.0, "deg"),
    "rotation.angle_deg": (-720.0, 720.0, "deg"),
    "rotation.axis": (1e-6, 1e6, ""),  # |axis|
    "calibration.focal_length": (1e-4, 1.0, "m"),
    "calibration.baseline": (1e-3, 10.0, "m"),
    "controller.period": (1e-5, 10.0, "s"),
    "controller.gain": (1e-9, 1e9, "1/s"),  # and gain * period in (0, 10]
    "controller.rank_tolerance": (0.0, 1.0, ""),  # [0, 1)
    "controller.adaptive_gain.at_zero": (1e-9, 1e9, "1/s"),  # and times period in (0, 10]
    "controller.adaptive_gain.at_infinity": (1e-9, 1e9, "1/s"),  # and at most at_zero
    "controller.adaptive_gain.slope_at_zero": (0.0, 1e12, "1/s"),
    "controller.latency": (0.0, 10.0, "s"),  # and at most controller.period
    "scara.plant_time_step": (1e-6, 10.0, "s"),  # and at most controller.period
    "scara.velocity_gain": (1e-9, 1e9, "1/s"),  # and times plant_time_step < 1
    "extraction.threshold": (0.0, 1.0, ""),  # (0, 1)
    "extraction.min_blob_area": (1, 10**8, "px"),
    "extraction.search_radius": (1e-6, 1e5, "px"),
    "extraction.epipolar_tolerance": (1e-6, 1e5, "px"),
    "measurement.noise_std": (0.0, 1e-3, "m"),
    "measurement.pixel_noise_std": (0.0, 100.0, "px"),
    "measurement.dropout_probability": (0.0, 1.0, ""),  # [0, 1)
    "measurement.seed": (0, 2**32 - 1, ""),
    "duration": (1e-5, 1e9, "s"),  # and a whole number of periods, within the step cap
    "convergence_tolerance": (0.0, 1.0, ""),  # (0, 1)
    "divergence_ratio": (1.0, 1e6, ""),  # (1, 1e6]
}
MAX_GAIN_TIMES_PERIOD = 10.0  # the loop is unstable above 2; a user may want to see it diverge
MAX_POINTS = 1000
_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}")


def _range_text(key, open_low=False, open_high=False):
    low, high, unit = RANGES[key]
    text = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"
    return f"{text} {unit}".rstrip()


def _number(value, field, key=None, open_low=False, open_high=False):
    """``value`` as a float, finite and within ``RANGES[key or field]``."""
    key = key or field
    low, high, _ = RANGES[key]
    try:
        x = float(value)
    except (OverflowError, TypeError, ValueError):
        x = math.nan
    inside = math.isfinite(x) and (low < x if open_low else low <= x)
    inside = inside and (x < high if open_high else x <= high)
    _require(
        inside,
        field,
        f"must be a finite number in {_range_text(key, open_low, open_high)} (got {_short(value)})",
    )
    return x


def _check_object(value, schema, field):
    """Checks a Python value against the schema's types (for a hand-built ``Scenario``)."""
    name = field or "scenario"
    schema, optional = _optional_inner(schema)
    if optional and value is None:
        return
    origin = typing.get_origin(schema)
    if dataclasses.is_dataclass(schema):
        _require(isinstance(value, schema), name, f"must be a {schema.__name__}")
        for f in dataclasses.fields(schema):
            _check_object(getattr(value, f.name), f.type, f"{field}.{f.name}" if field else f.name)
    elif schema is Transform:
        _require(isinstance(value, Transform), name, "must be a pydrake.common.schema.Transform")
    elif origin is list:
        _require(
            isinstance(value, (list, tuple, np.ndarray)),
            name,
            f"must be a list (got {_short(value)})",
        )
        (item_schema,) = typing.get_args(schema)
        for i, item in enumerate(value):
            _check_object(item, item_schema, f"{field}[{i}]")
    elif schema is bool:
        _require(
            isinstance(value, (bool, np.bool_)),
            name,
            f"must be true or false (got {_short(value)})",
        )
    elif schema is float:
        _require(_is_number(value), name, f"must be a number (got {_short(value)})")
    elif schema is int:
        _require(
            isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)),
            name,
            f"must be an integer (got {_short(value)})",
        )
    elif schema is str:
        _require(isinstance(value, str), name, f"must be a string (got {_short(value)})")


def _finite(x):
    try:
        return math.isfinite(float(x))
    except (OverflowError, TypeError, ValueError):
        return False


def _vector(value, field, size):
    """A fixed-size vector of finite numbers (a schema's numpy array or a list)."""
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        v = np.full(size + 1, np.nan)
    _require(
        v.shape == (size,) and np.all(np.isfinite(v)),
        field,
        f"must be {size} finite numbers (got {_short(value)})",
    )
    return v


def _check_transform(transform, field):
    """A fixed transform whose numbers are finite and in range (before Drake builds it)."""
    _require(
        transform.base_frame is None,
        f"{field}.base_frame",
        "must be empty (the frames are fixed)",
    )
    _require(transform.IsDeterministic(), field, "must be a fixed transform, not a random one")
    p = _vector(transform.translation, f"{field}.translation", 3)
    low, high, _ = RANGES["translation"]
    _require(
        math.hypot(*p) <= high,  # no overflow warning, unlike np.linalg.norm
        f"{field}.translation",
        f"must be at most {high:g} m from the origin (got {_short(p.tolist())})",
    )
    rotation = transform.rotation.value
    if isinstance(rotation, Rotation.Rpy):
        deg = _vector(rotation.deg, f"{field}.rotation.deg", 3)
        for x in deg:
            _number(x, f"{field}.rotation.deg", "rotation.deg")
    elif isinstance(rotation, Rotation.AngleAxis):
        _number(rotation.angle_deg, f"{field}.rotation.angle_deg", "rotation.angle_deg")
        axis = _vector(rotation.axis, f"{field}.rotation.axis", 3)
        norm = math.hypot(*axis)
        low, high, _ = RANGES["rotation.axis"]
        _require(
            low <= norm <= high,
            f"{field}.rotation.axis",
            f"must have a length in [{low:g}, {high:g}] (a zero axis is no rotation; got "
            f"{_short(axis.tolist())})",
        )
    else:
        _require(
            isinstance(rotation, Rotation.Identity),
            f"{field}.rotation",
            "must be !Rpy or !AngleAxis (a fixed rotation)",
        )


def _enum(value, allowed, field):
    _require(
        isinstance(value, str) and value in allowed,
        field,
        f"must be one of {', '.join(allowed)} (got {_short(value)})",
    )


def validate(scenario: Scenario, *, max_steps: int | None = None) -> None:
    """Checks every value; raises ``ScenarioError`` naming the first offending field.

    Types first (a hand-built ``Scenario`` may hold anything), then every number finite and in
    its range (``RANGES``), the enumerations, the geometry at the goal, and the work asked for
    (``Limits``; ``max_steps`` overrides ``LIMITS.max_steps``). Nothing is built before.
    """
    _require(isinstance(scenario, Scenario), "scenario", "must be a Scenario")
    _check_object(scenario, Scenario, "")
    _require(
        _NAME.fullmatch(scenario.name) is not None,
        "name",
        "must be 1 to 100 characters from A-Z a-z 0-9 . _ - not starting with a dot "
        f"(it names the output folder; got {_short(scenario.name)})",
    )
    _require(
        len(scenario.description) <= 10000 and "\x00" not in scenario.description,
        "description",
        "must be at most 10000 characters, with no NUL",
    )
    cam = scenario.camera
    _number(cam.focal_length, "camera.focal_length")
    _number(cam.baseline, "camera.baseline")
    _number(cam.min_depth, "camera.min_depth")
    if cam.sensor is not None:
        s = cam.sensor
        _number(s.width, "camera.sensor.width")
        _number(s.height, "camera.sensor.height")
        _require(
            s.width * s.height <= LIMITS.max_pixels,
            "camera.sensor",
            f"width * height = {s.width * s.height} pixels, above the cap of "
            f"{LIMITS.max_pixels} (drake_ibvs.scenarios.LIMITS.max_pixels)",
        )
        _number(s.pixel_size, "camera.sensor.pixel_size")
        pp = s.principal_point
        if pp is not None:
            _require(
                len(pp) == 2
                and all(map(_finite, pp))
                and -s.width <= pp[0] <= 2 * s.width
                and -s.height <= pp[1] <= 2 * s.height,
                "camera.sensor.principal_point",
                "must be [cx, cy] in pixels, within one image size of the image "
                f"(got {_short(list(pp))})",
            )

    points = scenario.target.points
    _require(len(points) >= 3, "target.points", f"need at least 3 points (got {len(points)})")
    _require(
        len(points) <= MAX_POINTS,
        "target.points",
        f"at most {MAX_POINTS} points (got {len(points)})",
    )
    for i, p in enumerate(points):
        _require(
            len(p) == 3 and all(map(_finite, p)),
            f"target.points[{i}]",
            f"must be [x, y, z] in metres (got {_short(list(p))})",
        )
        _require(
            math.hypot(*map(float, p)) <= RANGES["target.points"][1],
            f"target.points[{i}]",
            f"must be at most {RANGES['target.points'][1]:g} m from O (got {_short(list(p))})",
        )
    p_OP = scenario.p_OP
    _require(
        np.linalg.matrix_rank(p_OP - p_OP.mean(axis=0), tol=1e-9) >= 2,
        "target.points",
        "the points must not all lie on one line",
    )
    _number(scenario.target.disc_radius, "target.disc_radius")

    for field, transform in (
        ("desired", scenario.desired),
        ("initial_error", scenario.initial_error),
        ("target.X_WO", scenario.target.X_WO),
        ("calibration.head_mounting_error", scenario.calibration.head_mounting_error),
    ):
        _check_transform(transform, field)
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
    _enum(ctl.jacobian, [k.value for k in JacobianKind], "controller.jacobian")
    period = _number(ctl.period, "controller.period")
    gain = _number(ctl.gain, "controller.gain")
    _require(
        gain * period <= MAX_GAIN_TIMES_PERIOD,
        "controller.gain",
        f"times controller.period must be in (0, {MAX_GAIN_TIMES_PERIOD:g}] (got "
        f"{gain * period:g}; the discrete loop is unstable above 2)",
    )
    _require(
        ctl.latency_periods in (0, 1),
        "controller.latency_periods",
        f"must be 0 or 1 (got {_short(ctl.latency_periods)})",
    )
    _validate_latency(ctl, period)
    _number(ctl.rank_tolerance, "controller.rank_tolerance", open_high=True)
    if ctl.adaptive_gain is not None:
        adaptive = ctl.adaptive_gain
        field = "controller.adaptive_gain"
        at_zero = _number(adaptive.at_zero, f"{field}.at_zero")
        _require(
            at_zero * period <= MAX_GAIN_TIMES_PERIOD,
            f"{field}.at_zero",
            f"times controller.period must be in (0, {MAX_GAIN_TIMES_PERIOD:g}] (got "
            f"{at_zero * period:g}; the discrete loop is unstable above 2)",
        )
        at_infinity = _number(adaptive.at_infinity, f"{field}.at_infinity")
        _require(
            at_infinity <= at_zero,
            f"{field}.at_infinity",
            f"must be at most at_zero = {at_zero:g} 1/s (the gain falls with the error; got "
            f"{at_infinity:g})",
        )
        _number(adaptive.slope_at_zero, f"{field}.slope_at_zero")
        _enum(adaptive.argument, GAIN_ARGUMENTS, f"{field}.argument")
    _enum(scenario.robot, ROBOTS, "robot")
    for field in ("focal_length", "baseline"):
        value = getattr(scenario.calibration, field)
        if value is not None:
            _number(value, f"calibration.{field}")
    if scenario.is_scara:
        _validate_scara(scenario)
    else:
        _require(
            scenario.head_mounting_error.IsExactlyIdentity(),
            "calibration.head_mounting_error",
            "applies to SCARA robots only",
        )
    _enum(scenario.vision, VISIONS, "vision")
    if scenario.vision_kind is Vision.RENDERED:
        _require(cam.sensor is not None, "camera.sensor", "is required with vision: rendered")
        ext = scenario.extraction
        _number(ext.threshold, "extraction.threshold", open_low=True, open_high=True)
        _number(ext.min_blob_area, "extraction.min_blob_area")
        _number(ext.search_radius, "extraction.search_radius")
        _number(ext.epipolar_tolerance, "extraction.epipolar_tolerance")
    _validate_measurement(scenario)
    _validate_duration(scenario, max_steps)
    _number(scenario.convergence_tolerance, "convergence_tolerance", open_low=True, open_high=True)
    _number(scenario.divergence_ratio, "divergence_ratio", open_low=True)


def _validate_measurement(scenario: Scenario) -> None:
    m = scenario.measurement
    _number(m.noise_std, "measurement.noise_std")
    _number(m.pixel_noise_std, "measurement.pixel_noise_std")
    _number(m.dropout_probability, "measurement.dropout_probability", open_high=True)
    _number(m.seed, "measurement.seed")
    if scenario.camera.sensor is None:
        for field, on in (("pixel_noise_std", m.pixel_noise_std > 0.0), ("quantize", m.quantize)):
            _require(not on, f"measurement.{field}", "needs camera.sensor (its pixel size)")
    if m.is_active:
        _require(
            scenario.vision_kind is Vision.GEOMETRIC,
            "measurement",
            "applies to vision: geometric only (rendered images have their own pixels)",
        )


def _validate_latency(ctl: ControllerConfig, period: float) -> None:
    latency = _number(ctl.latency, "controller.latency")
    _require(
        latency <= period,
        "controller.latency",
        f"must be in [0, controller.period = {period:g}] s (got {latency:g})",
    )
    _require(
        ctl.latency_periods == 0 or latency in (0.0, period),
        "controller.latency",
        f"= {latency:g} s disagrees with controller.latency_periods = 1 (which means latency = "
        f"controller.period = {period:g} s): set one of them",
    )


def _validate_duration(scenario: Scenario, max_steps: int | None) -> None:
    duration = _number(scenario.duration, "duration")
    period = float(scenario.controller.period)
    _require(
        duration >= period * (1 - 1e-9),
        "duration",
        f"must be at least one controller.period ({period:g} s; got {duration:g})",
    )
    steps = round(duration / period)
    _require(
        abs(duration - steps * period) <= 1e-9 * duration,
        "duration",
        f"must be a whole number of controller.period = {period:g} s (got {duration:g} s, "
        f"{duration / period:.6g} periods; {steps * period:g} s is {steps})",
    )
    cap = LIMITS.max_steps if max_steps is None else max_steps
    _require(
        steps <= cap,
        "duration",
        f"asks for {steps} control steps (duration / controller.period), above the cap of {cap}; "
        "lift it with --max-steps (or max_steps= in Python) if you mean it",
    )
    if scenario.robot == Robot.SCARA_DYNAMIC.value:
        plant_steps = round(duration / float(scenario.scara.plant_time_step))
        plant_cap = cap * LIMITS.plant_steps_per_step
        _require(
            plant_steps <= plant_cap,
            "duration",
            f"asks for {plant_steps} plant steps (duration / scara.plant_time_step), above the "
            f"cap of {plant_cap} ({LIMITS.plant_steps_per_step} x the step cap); lift it with "
            "--max-steps (or max_steps= in Python) if you mean it",
        )


def _validate_scara(scenario: Scenario) -> None:
    from drake_ibvs.systems import scara  # the robot's model, loaded only for SCARA scenarios

    config = scenario.scara
    _enum(config.law, ARM_LAWS, "scara.law")
    _require(
        config.elbow in (-1, 1), "scara.elbow", f"must be +1 or -1 (got {_short(config.elbow)})"
    )
    dt = _number(config.plant_time_step, "scara.plant_time_step")
    period = float(scenario.controller.period)
    _require(
        dt <= period,
        "scara.plant_time_step",
        f"must be at most controller.period ({period} s)",
    )
    steps = period / dt
    _require(
        abs(steps - round(steps)) < 1e-9,
        "scara.plant_time_step",
        f"must divide controller.period ({period} s) into whole steps",
    )
    if scenario.robot == Robot.SCARA_DYNAMIC.value:
        # The command reaches the servo at a plant step (loop._add_dynamic_servo).
        latency_steps = scenario.latency / dt
        _require(
            abs(latency_steps - round(latency_steps)) < 1e-9 * max(1.0, latency_steps),
            "controller.latency",
            f"must be a whole number of scara.plant_time_step = {dt:g} s with robot: "
            f"scara_dynamic (got {scenario.latency:g} s, {latency_steps:.6g} steps)",
        )
    kv = _number(config.velocity_gain, "scara.velocity_gain")
    _require(
        kv * dt < 1.0,
        "scara.velocity_gain",
        f"times scara.plant_time_step must be < 1 for a stable discrete servo (got {kv * dt:g})",
    )
    X_WC = scenario.X_WO @ scenario.X_OC_initial
    q0 = scara.head_inverse_kinematics(X_WC, config.elbow, scenario.head_mounting_error)
    X_WHn = X_WC @ scenario.head_mounting_error.inverse()
    _require(
        q0 is not None,
        "initial_error",
        "the SCARA cannot place its head there (it needs a tilt of "
        f"{np.degrees(scara.head_tilt(X_WHn)):.3g} deg, or is out of reach or of a joint's range)",
    )
