"""Validation: every value of a scenario checked before anything is built.

``scenario.validate`` runs these checks: ``_check_object`` the types (a hand-built ``Scenario``
may hold anything), then ``check_values`` every number finite and in its range (``RANGES``), the
enumerations, the geometry at the goal, and the work asked for (``Limits``), section by section;
each raises a ``ScenarioError`` naming the first offending field.
"""

import dataclasses
import math
import re
import typing

import numpy as np
from pydrake.common.schema import Rotation, Transform

from drake_ibvs.conventions import JacobianKind, Robot, Vision
from drake_ibvs.geometry import image_points, mono_project, stereo_project
from drake_ibvs.scenarios.messages import _require, _short
from drake_ibvs.scenarios.schema import (
    ARM_LAWS,
    GAIN_ARGUMENTS,
    ROBOTS,
    VISIONS,
    AdaptiveGainConfig,
    CameraConfig,
    ControllerConfig,
    _optional_inner,
)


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


def _is_number(value):
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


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


def check_values(scenario, max_steps: int | None = None) -> None:
    """Every value of a scenario whose types ``_check_object`` passed: every number finite and in
    its range (``RANGES``), the enumerations, the geometry at the goal, and the work asked for
    (``Limits``; ``max_steps`` overrides ``LIMITS.max_steps``). Raises ``ScenarioError`` naming
    the first offending field."""
    _validate_text(scenario)
    _validate_camera(scenario.camera)
    _validate_target(scenario)
    _validate_goal(scenario)
    _validate_controller(scenario.controller)
    _validate_robot(scenario)
    _validate_vision(scenario)
    _validate_measurement(scenario)
    _validate_duration(scenario, max_steps)
    _number(scenario.convergence_tolerance, "convergence_tolerance", open_low=True, open_high=True)
    _number(scenario.divergence_ratio, "divergence_ratio", open_low=True)


def _validate_text(scenario) -> None:
    """``name`` (it names the output folder) and ``description``."""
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


def _validate_camera(cam: CameraConfig) -> None:
    """``camera``: the true head, and its sensor when there is one."""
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


def _validate_target(scenario) -> None:
    """``target``: 3 to ``MAX_POINTS`` points in range, not all on one line; the disc radius."""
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


def _validate_goal(scenario) -> None:
    """Every pose, then the target at the goal: in front of the camera and, with a sensor, inside
    both images."""
    for field, transform in (
        ("desired", scenario.desired),
        ("initial_error", scenario.initial_error),
        ("target.X_WO", scenario.target.X_WO),
        ("calibration.head_mounting_error", scenario.calibration.head_mounting_error),
    ):
        _check_transform(transform, field)
    cam = scenario.camera
    p_CP = scenario.X_CO_desired.multiply(scenario.p_OP.T).T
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


def _validate_controller(ctl: ControllerConfig) -> None:
    """``controller``: the Jacobian, the period, the gain (constant or adaptive), the latency."""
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
        _validate_adaptive_gain(ctl.adaptive_gain, period)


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


def _validate_adaptive_gain(adaptive: AdaptiveGainConfig, period: float) -> None:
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


def _validate_robot(scenario) -> None:
    """``robot``, the head the controllers assume (``calibration``), and the SCARA's section (a
    head mounting error only with a SCARA)."""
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


def _validate_scara(scenario) -> None:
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
        # The command reaches the servo at a plant step (loop_robots._add_dynamic_servo).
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


def _validate_vision(scenario) -> None:
    """``vision``, and the extraction's settings for rendered images (which need a sensor)."""
    _enum(scenario.vision, VISIONS, "vision")
    if scenario.vision_kind is Vision.RENDERED:
        _require(
            scenario.camera.sensor is not None,
            "camera.sensor",
            "is required with vision: rendered",
        )
        ext = scenario.extraction
        _number(ext.threshold, "extraction.threshold", open_low=True, open_high=True)
        _number(ext.min_blob_area, "extraction.min_blob_area")
        _number(ext.search_radius, "extraction.search_radius")
        _number(ext.epipolar_tolerance, "extraction.epipolar_tolerance")


def _validate_measurement(scenario) -> None:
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


def _validate_duration(scenario, max_steps: int | None) -> None:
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
