"""Conventions and the choices a scenario makes, as types: written once, used everywhere.

Frames (Drake's monogram notation): ``X_WC`` is the pose of the stereo head frame C in the world W,
``p_CoP_C`` a point's position from Co expressed in C. C is at the baseline's midpoint, +x along the
baseline towards the right camera, +z along the parallel optical axes, +y down in the image; the
left and right camera centres are at x = -d/2 and x = +d/2. O is the target (object) frame; for the
free camera W = O. SI units throughout (m, s, rad); degrees only in scenario files, inside ``!Rpy``.

Feature order (paper eq. 2): stereo ``s = (Lx1, Rx1, Ly1, Ry1, ..., Lxn, Rxn, Lyn, Ryn)`` (4n),
monocular ``s = (x1, y1, ..., xn, yn)`` (2n), metric image coordinates (m, image plane at f).
Image points (what a camera measures, per camera): ``(x1, y1, ..., xn, yn)`` of the left image,
then of the right one (stereo), or of the one image (mono).

Twists ``V = (v, w)``, translation first, the camera's body velocity expressed in C. The error is
``e = s - s*`` and the law ``V = -lambda J^+ e``. Pose 7-vectors ``[qw, qx, qy, qz, px, py, pz]``.

The strings of a scenario file become these enums once, in ``scenarios`` (``Scenario.robot_kind``,
``vision_kind``, ``arm_law``, ``jacobian_kind``): nothing below compares strings.

Loop status codes: a status travels through the diagram as a 1-vector (Drake vector ports carry the
scalar type), so the codes are small integers. ``RUNNING`` (0) means "no failure so far". The codes
are of two kinds, kept in one enum because one integer space is carried on ports, stored in sweep
files and counted in reports: ``STOP_CODES``, which a block raises on its ``status`` port and which
stop the loop at once, and ``OUTCOMES``, which ``outcome.classify`` assigns when a run ends
(``DIVERGED`` is both: a blown-up error stops the loop; a batch also stops a sample on
``CONVERGED``).
"""

import enum


class JacobianKind(enum.Enum):
    """The image Jacobian the IBVS law uses (ViSP's current / desired / mean, and the stereo one)."""

    STEREO = "stereo"
    MONO_DESIRED = "mono_desired"
    MONO_CURRENT = "mono_current"
    MONO_MEAN = "mono_mean"
    # At the current features, like mono_current, with the depths of a pose estimate from the one
    # image and the target's known geometry (``systems.pose_estimator``): no oracle.
    MONO_ESTIMATED = "mono_estimated"

    @property
    def is_stereo(self) -> bool:
        return self is JacobianKind.STEREO

    @property
    def needs_depths(self) -> bool:
        """Whether the law has a ``point_depths`` input (the current depths: true or estimated)."""
        return self in (
            JacobianKind.MONO_CURRENT,
            JacobianKind.MONO_MEAN,
            JacobianKind.MONO_ESTIMATED,
        )

    @property
    def reads_true_depths(self) -> bool:
        """Whether the law reads the true current depths (a simulation-only oracle)."""
        return self in (JacobianKind.MONO_CURRENT, JacobianKind.MONO_MEAN)

    @property
    def estimates_depths(self) -> bool:
        """Whether the depths come from a pose estimator (float only: the loop is not
        scalar-convertible; the batched estimator runs it in batches)."""
        return self is JacobianKind.MONO_ESTIMATED


class Robot(enum.Enum):
    """What moves the camera."""

    FREE_CAMERA = "free_camera"  # the paper's 6-DoF simulation
    SCARA_KINEMATIC = "scara_kinematic"  # the SCARA with an ideal velocity servo
    SCARA_DYNAMIC = "scara_dynamic"  # the SCARA's MultibodyPlant with its velocity servo

    @property
    def is_scara(self) -> bool:
        return self is not Robot.FREE_CAMERA


class Vision(enum.Enum):
    """Where the features come from."""

    GEOMETRIC = "geometric"  # projected from the pose
    RENDERED = "rendered"  # Drake's cameras and the image feature extractor


class ArmLaw(enum.Enum):
    """How the SCARA's controller maps the IBVS command to its four joints."""

    NAIVE = "naive"  # the 6-D twist, least squares on the joints
    CONSISTENT = "consistent"  # the IBVS law on (vx, vy, vz, wz), solved exactly


class GainArgument(enum.Enum):
    """Where the adaptive gain lambda(x) is evaluated."""

    # ViSP's (``vpServo::computeControlLaw``): x = ||J^+ e||_inf, the law's twist at unit gain.
    TWIST = "twist"
    # x = ||s - s*||_inf / f: the image error in normalised image coordinates.
    IMAGE_ERROR = "image_error"


class Status(enum.IntEnum):
    RUNNING = 0
    CONVERGED = 1
    CONVERGING = 2  # at the horizon, on its way at a steady rate (``outcome.classify``)
    DIVERGED = 3
    POINT_BEHIND_CAMERA = 4
    FEATURE_OUT_OF_VIEW = 5
    SINGULAR_JACOBIAN = 6
    INVALID_DISPARITY = 7
    JOINT_LIMIT = 8
    UNREACHABLE = 9
    ARM_SINGULARITY = 10
    FEATURE_LOST = 11
    STALLED = 12  # at the horizon, no progress (``outcome.classify``)
    INFEASIBLE_START = 13  # the start is out of view, behind the camera or out of the arm's reach
    POSE_ESTIMATION_FAILED = 14  # mono_estimated: no usable pose from the image (``PoseEstimator``)

    @property
    def label(self) -> str:
        """The name used in files and on the command line, e.g. ``point_behind_camera``."""
        return self.name.lower()

    @classmethod
    def from_code(cls, code) -> "Status":
        """The status of a code carried by a port (float, or AutoDiffXd after scalar conversion)."""
        value = code.value() if hasattr(code, "value") and callable(code.value) else code
        return cls(int(round(float(value))))


#: The codes a block raises on its ``status`` port (``laws``, ``systems``): the loop stops at the
#: first one. ``CONVERGED`` only in a batch, where a converged sample stops stepping.
STOP_CODES = frozenset({
    Status.CONVERGED,
    Status.DIVERGED,
    Status.POINT_BEHIND_CAMERA,
    Status.FEATURE_OUT_OF_VIEW,
    Status.SINGULAR_JACOBIAN,
    Status.INVALID_DISPARITY,
    Status.ARM_SINGULARITY,
    Status.FEATURE_LOST,
    Status.POSE_ESTIMATION_FAILED,
})  # fmt: skip

#: What ``outcome.classify`` assigns a finished run besides the stop code it ended on: how the
#: error history ended, a joint limit held, a goal or start out of reach.
OUTCOMES = frozenset({
    Status.CONVERGED,
    Status.CONVERGING,
    Status.STALLED,
    Status.DIVERGED,
    Status.JOINT_LIMIT,
    Status.UNREACHABLE,
    Status.INFEASIBLE_START,
})  # fmt: skip
