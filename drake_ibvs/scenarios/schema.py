"""The scenario schema's sections: the typed dataclasses a scenario file's sections are loaded
into (``yaml_load_typed``); ``Scenario``, which holds them, is in ``scenarios.scenario``.

Each field's comment states its unit and range (the ranges the validator enforces:
``drake_ibvs.scenarios.validation``); the scenario reference is generated from these comments.
"""

import dataclasses
import types
import typing

from pydrake.common.schema import Transform

from drake_ibvs.conventions import ArmLaw, GainArgument, Robot, Vision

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


def _optional_inner(schema):
    """``(X, True)`` for a schema ``X | None``, else ``(schema, False)``."""
    if typing.get_origin(schema) in (typing.Union, types.UnionType):
        (inner,) = [a for a in typing.get_args(schema) if a is not type(None)]
        return inner, True
    return schema, False
