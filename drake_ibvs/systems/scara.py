"""The SCARA robot: its MultibodyPlant (``models/scara.urdf``), head kinematics and inverse kinematics.

Joints q = (shoulder, elbow, quill, wrist): two revolute joints about the vertical, a prismatic
quill (q3 > 0 moves the tool down) and a revolute wrist about the vertical. The stereo head frame
C ("stereo_head" in the URDF) looks straight down, its baseline along the tool's x axis, so the arm
moves it with four of the six twist components: (vx, vy, vz, wz) in C.
"""

import functools
import math

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import DiscreteContactApproximation, MultibodyPlant
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs.laws.holds import check_latency, held_step, joint_step
from drake_ibvs.paths import MODELS_DIR, make_parser
from drake_ibvs.systems.ports import from_batch, to_batch

SCARA_URDF = MODELS_DIR / "scara.urdf"
HEAD_FRAME = "stereo_head"
NUM_JOINTS = 4
# The URDF's geometry, for the closed-form inverse kinematics (tests check them against the plant).
SHOULDER_TO_ELBOW = 0.325  # m
ELBOW_TO_QUILL = 0.225  # m
HEAD_HEIGHT_AT_ZERO = 0.23  # z of C in the base frame at q3 = 0 (m)
# Head orientation at zero wrist angle: x along the arm's x, z down.
R_TOOL_HEAD = RotationMatrix.MakeXRotation(math.pi)
# The discrete plant's solver. TAMSI (kTamsi) is gone from Drake 1.57: the SAP family (kLagged,
# kSap, kSimilar) exists from 1.51 to the newest. This model has no contact, so the three pose the
# same problem; measured (1 ms steps; plant alone away from the limits / the whole paper-experiment
# loop, 20 s): 1.51.1: TAMSI 9.2 / 28.0 us per step, kLagged 15.6 / 31.0, kSap 17.8 / 31.5,
# kSimilar 16.3 / 29.5; 1.58.0: kLagged 12.0 / 29.2, kSap 14.7 / 33.1, kSimilar 14.0 / 31.5 (with
# a joint at its limit, 70-95 us for all three against 11 for TAMSI). kLagged: the fastest or tied,
# and Drake's default (MultibodyPlantConfig). SAP treats joint damping implicitly, (M + dt D) v,
# and the joint limits as constraints added only near a limit: the servo's poles at the goal are
# 1 - Kv dt / (1 + dt lambda_i(M^-1 D)), not TAMSI's 1 - Kv dt (tests/stability).
CONTACT_APPROXIMATION = DiscreteContactApproximation.kLagged


def make_scara_plant(time_step: float = 0.0, builder=None, before_finalize=None):
    """A finalised MultibodyPlant of the SCARA, its base welded to the world.

    Args:
        time_step: 0 for a continuous plant (kinematics only), else the discrete step (s).
        builder: if given, the plant and a SceneGraph are added to it (geometry registered) and
            ``(plant, scene_graph)`` is returned; otherwise a standalone plant, no geometry.
        before_finalize: a function of the plant, called before ``Finalize`` (to add geometry).
    """
    if builder is not None:
        from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step)
    else:
        plant = MultibodyPlant(time_step)
    make_parser(plant).AddModels(str(SCARA_URDF))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base"))
    if time_step > 0.0:
        plant.set_discrete_contact_approximation(CONTACT_APPROXIMATION)
        # Outputs from the current state: with sampled output ports (Drake's default) the state
        # output lags the state, and the 50 ms systems would see two states at one instant.
        plant.SetUseSampledOutputPorts(False)
    if before_finalize is not None:
        before_finalize(plant)
    plant.Finalize()
    return plant if builder is None else (plant, scene_graph)


def plant_of_scalar(T):
    """A standalone SCARA MultibodyPlant_[T]."""
    plant = make_scara_plant()
    return plant if T is float else plant.ToAutoDiffXd()


# The tilt (rad) below which a head pose counts as looking straight down, for the inverse
# kinematics of poses computed in floating point from the scenario's transforms.
TILT_TOLERANCE = 1e-6


class JointLimits:
    """Position and velocity limits of the SCARA's joints, read from the URDF (SI)."""

    def __init__(self, plant=None):
        plant = make_scara_plant() if plant is None else plant
        self.lower = plant.GetPositionLowerLimits()
        self.upper = plant.GetPositionUpperLimits()
        self.velocity = plant.GetVelocityUpperLimits()
        self.effort = plant.GetEffortUpperLimits()


@functools.cache
def joint_limits() -> JointLimits:
    """The URDF's joint limits (parsed once)."""
    return JointLimits()


def head_pose(q) -> RigidTransform:
    """X_WC of the nominal head frame at joint positions q, in closed form (float)."""
    q1, q2, q3, q4 = q
    x = SHOULDER_TO_ELBOW * math.cos(q1) + ELBOW_TO_QUILL * math.cos(q1 + q2)
    y = SHOULDER_TO_ELBOW * math.sin(q1) + ELBOW_TO_QUILL * math.sin(q1 + q2)
    R = RotationMatrix.MakeZRotation(q1 + q2 + q4) @ R_TOOL_HEAD
    return RigidTransform(R, [x, y, HEAD_HEIGHT_AT_ZERO - q3])


def head_tilt(X_WC: RigidTransform) -> float:
    """The angle between the head's optical axis and the downward vertical (rad)."""
    z = X_WC.rotation().col(2)
    return float(math.acos(max(-1.0, min(1.0, -z[2]))))


def inverse_kinematics(
    X_WC: RigidTransform, elbow: int = 1, limits: JointLimits = None, tilt_tolerance=1e-9
):
    """Joint positions placing the nominal head frame at X_WC, or None when the arm cannot.

    Args:
        X_WC: the head's pose; it must look straight down (tilt below ``tilt_tolerance`` rad).
        elbow: +1 or -1, the sign of the elbow angle (the two arm configurations).
        limits: joint limits to respect (None: no check).

    Returns:
        q (4,) within the limits (the wrist angle wrapped into its range), or None: tilted head,
        out of reach, or out of a joint's range.
    """
    if head_tilt(X_WC) > tilt_tolerance:
        return None
    x, y, z = X_WC.translation()
    r2 = x * x + y * y
    c2 = (r2 - SHOULDER_TO_ELBOW**2 - ELBOW_TO_QUILL**2) / (2 * SHOULDER_TO_ELBOW * ELBOW_TO_QUILL)
    if abs(c2) > 1.0 + 1e-12:
        return None
    q2 = elbow * math.acos(max(-1.0, min(1.0, c2)))  # round-off at the stretched or folded arm
    q1 = math.atan2(y, x) - math.atan2(
        ELBOW_TO_QUILL * math.sin(q2), SHOULDER_TO_ELBOW + ELBOW_TO_QUILL * math.cos(q2)
    )
    q3 = HEAD_HEIGHT_AT_ZERO - z
    # Yaw of the head's x axis: R_WC = Rz(psi) Rx(pi), so x_C = (cos psi, sin psi, 0).
    x_axis = X_WC.rotation().col(0)
    psi = math.atan2(x_axis[1], x_axis[0])
    q4 = psi - q1 - q2
    q = np.array([_wrap(q1), q2, q3, _wrap(q4)])
    if limits is not None:
        # The wrist has a range of more than one turn: pick the equivalent angle nearest zero.
        for k in (0.0, 2 * math.pi, -2 * math.pi):
            if limits.lower[3] <= q[3] + k <= limits.upper[3]:
                q[3] += k
                break
        if np.any(q < limits.lower) or np.any(q > limits.upper):
            return None
    return q


def _wrap(angle):
    return (angle + math.pi) % (2 * math.pi) - math.pi


def head_inverse_kinematics(X_WC: RigidTransform, elbow: int, mounting_error=None):
    """The joints (4,) that put the true head frame at X_WC, or None: the one inverse kinematics
    of the loops (the head is mounted at ``mounting_error`` X_HnHt from the URDF's frame; the
    URDF's joint limits; ``TILT_TOLERANCE``)."""
    X_WHn = X_WC if mounting_error is None else X_WC @ mounting_error.inverse()
    return inverse_kinematics(X_WHn, elbow, joint_limits(), TILT_TOLERANCE)


@TemplateSystem.define("HeadKinematics_", T_list=[float, AutoDiffXd])
def HeadKinematics_(T):
    class Impl(LeafSystem_[T]):
        """Forward kinematics of the SCARA's stereo head, with the plant's own kinematics, for B
        samples (one plant call each).

        .. pydrake_system::

            name: HeadKinematics
            input_ports:
            - joint_positions
            output_ports:
            - X_WC

        ``joint_positions`` (4 per sample) to the true head frames ``X_WC``,
        ``[qw, qx, qy, qz, px, py, pz]`` (component-major, ``systems.ports``): the URDF's head
        frame moved by ``mounting_error`` (X_HnHt, the true head frame in the nominal one), so
        that a mounting the robot controller does not know about can be simulated.

        Args:
            mounting_error: a float RigidTransform (identity: the head is where the URDF says).
            batch_size: B.
        """

        def _construct(self, mounting_error=None, batch_size=1, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.mounting_error = RigidTransform() if mounting_error is None else mounting_error
            self.batch_size = B = int(batch_size)
            self._plant = plant_of_scalar(T)
            self._plant_context = self._plant.CreateDefaultContext()
            self._head = self._plant.GetFrameByName(HEAD_FRAME)
            self._world = self._plant.world_frame()
            # None: the head is where the URDF puts it (no product to pay for at every sample).
            self._mount = (
                None
                if self.mounting_error.IsExactlyIdentity()
                else self.mounting_error
                if T is float
                else self.mounting_error.cast[AutoDiffXd]()
            )
            self._q = self.DeclareVectorInputPort("joint_positions", NUM_JOINTS * B)
            # A function of q alone: without this, Drake assumes the output depends on time too, and
            # recomputes it (and all it feeds) at every plant step.
            self.DeclareVectorOutputPort(
                "X_WC",
                7 * B,
                lambda context, out: out.SetFromVector(
                    from_batch(self.head_poses(to_batch(self._q.Eval(context), NUM_JOINTS)))
                ),
                prerequisites_of_calc={self.input_port_ticket(self._q.get_index())},
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.mounting_error, other.batch_size, converter=converter)

        def head_poses(self, q):
            """X_WC (B, 7) at joint positions q (B, 4)."""
            poses = []
            for q_b in q:
                self._plant.SetPositions(self._plant_context, q_b)
                X = self._plant.CalcRelativeTransform(self._plant_context, self._world, self._head)
                if self._mount is not None:
                    X = X @ self._mount
                poses.append(np.concatenate([X.rotation().ToQuaternion().wxyz(), X.translation()]))
            return np.array(poses)

    return Impl


HeadKinematics = HeadKinematics_[None]


@TemplateSystem.define("JointIntegrator_", T_list=[float, AutoDiffXd])
def JointIntegrator_(T):
    class Impl(LeafSystem_[T]):
        """The ideal joint velocity servo (``scara_kinematic``), with a command latency tau, for
        B samples.

        .. pydrake_system::

            name: JointIntegrator
            input_ports:
            - joint_velocity_command
            - status (with stoppable)
            output_ports:
            - joint_positions

        The command ``qdot_k`` computed at t_k acts from t_k + tau, the previous one before that
        (``laws.holds.joint_step``):

            q[k+1] = q[k] + tau qdot[k-1] + (T - tau) qdot[k]

        Discrete state: group 0, q (4 per sample, component-major); with tau > 0, group 1,
        ``qdot[k-1]`` (zero at the start). Both update every ``period``. With ``stoppable``, a
        sample whose ``status`` input is not 0 keeps its joints (its loop has stopped).

        Args:
            period: T (s).
            latency: tau (s), 0 <= tau <= T.
            q_initial: the initial joints, (4,) or (B, 4) (default: one sample at zero).
            stoppable: add the ``status`` input.
        """

        def _construct(self, period, latency=0.0, q_initial=None, stoppable=False,
                       converter=None):  # fmt: skip
            LeafSystem_[T].__init__(self, converter)
            self.period, self.latency = check_latency(period, latency)
            self.q_initial = (
                np.zeros((1, NUM_JOINTS))
                if q_initial is None
                else np.array(q_initial, dtype=float).reshape(-1, NUM_JOINTS)
            )
            self.batch_size = B = len(self.q_initial)
            self.stoppable = bool(stoppable)
            self._command = self.DeclareVectorInputPort("joint_velocity_command", NUM_JOINTS * B)
            self._status = self.DeclareVectorInputPort("status", B) if stoppable else None
            q = self.DeclareDiscreteState(from_batch(self.q_initial))
            if self.latency > 0.0:
                self.DeclareDiscreteState(NUM_JOINTS * B)  # qdot[k-1]
            self.DeclarePeriodicDiscreteUpdateEvent(
                period_sec=self.period, offset_sec=0.0, update=self._update
            )
            self.DeclareStateOutputPort("joint_positions", q)

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.period, other.latency, other.q_initial, other.stoppable,
                converter=converter,
            )  # fmt: skip

        def _update(self, context, discrete_state):
            n = NUM_JOINTS
            previous = None
            if self.latency > 0.0:
                previous = to_batch(context.get_discrete_state(1).CopyToVector(), n)
            q, held = held_step(
                joint_step, to_batch(context.get_discrete_state(0).CopyToVector(), n), previous,
                to_batch(self._command.Eval(context), n), self.period, self.latency,
                None if self._status is None else self._status.Eval(context),
            )  # fmt: skip
            discrete_state.get_mutable_vector(0).SetFromVector(from_batch(q))
            if held is not None:
                discrete_state.get_mutable_vector(1).SetFromVector(from_batch(held))

    return Impl


JointIntegrator = JointIntegrator_[None]
