"""The scenario schema: the typed sections a scenario file is loaded into (``yaml_load_typed``).

Each field's comment states its unit and range (the ranges the validator enforces:
``drake_ibvs.scenarios.validation``); the scenario reference is generated from these comments.
``Scenario`` also derives what the loop needs (the enums of its strings, the poses as
``RigidTransform``) and makes changed copies (``with_overrides``, validated).
"""

import dataclasses
import types
import typing

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.conventions import ArmLaw, GainArgument, JacobianKind, Robot, Vision
from drake_ibvs.geometry import ImageSensor
from drake_ibvs.scenarios.messages import _require, _short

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
    ``outcome.error_floor``) until the end of the run.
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
        # Imported here, not at the top: both modules import this one.
        from drake_ibvs.scenarios.loading import _override
        from drake_ibvs.scenarios.validation import validate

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
