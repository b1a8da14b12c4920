"""``Scenario``, one closed-loop run: the typed sections (``scenarios.schema``) together, what
the loop derives from them (the enums of its strings, the poses as ``RigidTransform``), changed
copies (``with_overrides``, validated), and ``validate``, which checks a whole scenario.

The top of the package: it uses the sections, the validation and the overrides, and none of
them uses it (so a check never needs the class it checks, only its fields).
"""

import dataclasses

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.conventions import ArmLaw, JacobianKind, Robot, Vision
from drake_ibvs.geometry import ImageSensor
from drake_ibvs.scenarios.messages import _require, _short
from drake_ibvs.scenarios.overrides import _override
from drake_ibvs.scenarios.schema import (
    CalibrationConfig,
    CameraConfig,
    ControllerConfig,
    ExtractionConfig,
    MeasurementConfig,
    ScaraConfig,
    TargetConfig,
)
from drake_ibvs.scenarios.validation import _check_object, check_values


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


def validate(scenario: Scenario, *, max_steps: int | None = None) -> None:
    """Checks every value; raises ``ScenarioError`` naming the first offending field.

    Types first (a hand-built ``Scenario`` may hold anything), then every number finite and in
    its range (``RANGES``), the enumerations, the geometry at the goal, and the work asked for
    (``Limits``; ``max_steps`` overrides ``LIMITS.max_steps``). Nothing is built before.
    """
    _require(isinstance(scenario, Scenario), "scenario", "must be a Scenario")
    _check_object(scenario, Scenario, "")
    check_values(scenario, max_steps)
