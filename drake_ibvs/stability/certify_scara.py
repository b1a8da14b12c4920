"""The 50 ms step map of the kinematic SCARA's loop in its joint chart, for ``certify``: one code
path for ``Interval``s, ``Jet``s, affine forms and second-order Taylor models (as
``certify_model``), and ``FloatScaraStep``, the same step by the loop's own laws in floats.

Chart: ``e = q - q*`` (rad, rad, m, rad), q the joints (shoulder, elbow, quill, wrist) and q* the
goal's (the loop's inverse kinematics of the goal head pose, ``head_inverse_kinematics``, the
scenario's elbow). One step of ``robot: scara_kinematic`` with latency 0 and a constant gain, in
exact real arithmetic on the float data (the URDF's lengths, the points in the world, q*):

    X_WHn = FK(q)                                  closed form (``scara.head_pose``)
    p_CP = X_HnC^-1 X_WHn^-1 p_WP                  the true camera (the head mounting error X_HnC)
    E = the IBVS law's twist at unit gain          ``FreeCameraModel.law``: the same law code
    qdot = -lambda (S^T J_head(q))^-1 S^T E        the arm law, S = (vx, vy, vz, wz)
    e+ = e + T qdot                                ``JointIntegrator`` with tau = 0

Arm law: ``consistent`` solves the IBVS law for S's four components (``twist_selection``) and the
arm solves ``S^T J qdot = V4``; ``naive`` takes the 6-D twist and ``qdot = J^+ V``, which for the
SCARA (J's rows wx, wy are zero) is the same ``(S^T J)^-1 S^T V``: one formula, in closed form
(``det S^T J = -a b sin q2``, a and b the links). The joints' angles enter as
``cos(q* + eps) = cos q* cos eps - sin q* sin eps`` with cos q*, sin q* enclosed from exact rational
series of the float q* and cos eps, sin eps by the exponential's series (``certify_series``; |eps|
< 1 rad), for eps each of the angle sums the kinematics uses.

The step is valid on a box (``StepEvaluation.valid``) where, on the whole box: the series are in
their domain, the joints are within their position limits, the law's conditions hold
(``FreeCameraModel.law``: depths, least squares, rank, sensor), the arm's Jacobian passes the
robot controller's rank test (``sigma_min / sigma_max`` above its tolerance, via ``|sin q2|``),
every joint velocity is below its limit and q+ is within the position limits (so ``apply_limits``
is the identity).

The goal is q* and s* its image in exact arithmetic, so e = 0 is an exact equilibrium of the
certified map; the loop's s* comes from the desired pose (``desired_features``), which differs by
rounding (about 1e-17 m), and moves the loop's equilibrium by as much.

Camera pose errors and joint states: ``pose_vectors_to_states`` (the loop's inverse kinematics),
``states_to_pose_vectors`` (the forward kinematics); the largest pure camera translation and yaw
inside a certified set: ``translation_radius_lower_bound``, ``yaw_radius_lower_bound``
(validated).
"""

import inspect
import math
from fractions import Fraction

import numpy as np

from drake_ibvs.conventions import Status
from drake_ibvs.laws import arm
from drake_ibvs.laws.holds import joint_step
from drake_ibvs.laws.ibvs import IbvsLaw
from drake_ibvs.laws.supervision import first_failure
from drake_ibvs.laws.view import ViewRule
from drake_ibvs.stability.certify_interval import Interval
from drake_ibvs.stability.certify_linalg import matvec, value
from drake_ibvs.stability.certify_model import FreeCameraModel, StepEvaluation, evaluation
from drake_ibvs.stability.certify_quadratic import stack_any
from drake_ibvs.stability.certify_series import SINE_DEFECT, VERSINE
from drake_ibvs.systems import scara
from drake_ibvs.systems.robot_controller import RobotController_

A_LINK, B_LINK = scara.SHOULDER_TO_ELBOW, scara.ELBOW_TO_QUILL
# The angle sums the kinematics uses, as index sets of e's revolute joints: q1, q1 + q2, the head's
# yaw psi = q1 + q2 + q4 (FK); q2, q4, q2 + q4 (the arm's Jacobian in the head frame).
ANGLES = {"1": (0,), "12": (0, 1), "psi": (0, 1, 3), "2": (1,), "4": (3,), "24": (1, 3)}
STATE_NAMES = ("q1 [rad]", "q2 [rad]", "q3 [m]", "q4 [rad]")


def arm_rank_tolerance() -> float:
    """The robot controller's rank tolerance for the arm's Jacobian, as the loop builds it (its
    default: ``loop`` does not pass one)."""
    signature = inspect.signature(RobotController_[float]._construct)
    return float(signature.parameters["rank_tolerance"].default)


def goal_joints(scenario) -> np.ndarray:
    """q* (4,): the loop's inverse kinematics of the goal head pose (the scenario's elbow).

    Raises:
        ValueError: the arm cannot hold its head at the goal.
    """
    X_WC = scenario.X_WO @ scenario.X_CO_desired.inverse()
    q = scara.head_inverse_kinematics(X_WC, scenario.scara.elbow, scenario.head_mounting_error)
    if q is None:
        raise ValueError(
            "desired: the SCARA cannot hold its head at the goal with scara.elbow "
            f"{scenario.scara.elbow} (tilted, out of reach or of a joint's range)"
        )
    return q


def _mounting(scenario):
    """(R (3, 3), p (3,)) of X_HnC, the true head frame in the nominal one, or None (identity)."""
    X = scenario.head_mounting_error
    if X.IsExactlyIdentity():
        return None
    return X.rotation().matrix(), X.translation()


def head_points(c1, s1, c12, s12, cpsi, spsi, q3, p_WP, mounting):
    """The points in the true camera frame, (X, Y, Z) each (B, n), from the joints' cosines and
    sines (B,) and q3 (B,) (any number type): ``X_WHn = (Rz(psi) Rx(pi), (a c1 + b c12,
    a s1 + b s12, H - q3))`` (``scara.head_pose``), then the mounting error."""
    p = (A_LINK * c1 + B_LINK * c12, A_LINK * s1 + B_LINK * s12, scara.HEAD_HEIGHT_AT_ZERO - q3)
    d = [p_WP[j][None, :] - p[j][:, None] for j in range(3)]
    c, s = cpsi[:, None], spsi[:, None]
    # R_WHn's columns: x = (c, s, 0), y = (s, -c, 0), z = (0, 0, -1).
    points = [c * d[0] + s * d[1], s * d[0] - c * d[1], -d[2]]
    if mounting is None:
        return points
    R, t = mounting
    shifted = [points[j] - float(t[j]) for j in range(3)]
    return [sum(float(R[j, i]) * shifted[j] for j in range(3)) for i in range(3)]


def arm_rates(E, trig, gain):
    """qdot (4 entries (B,)) = -gain (S^T J)^-1 (Ex, Ey, Ez, Ewz), S^T J the head's Jacobian's
    rows (vx, vy, vz, wz) in the head frame::

        vx = (a sin(q2 + q4) + b sin q4) q1d + b sin q4 q2d
        vy = -(a cos(q2 + q4) + b cos q4) q1d - b cos q4 q2d
        vz = q3d,   wz = -(q1d + q2d + q4d)

    ``trig`` maps ``ANGLES``' names to (cos, sin); ``det = -a b sin q2``.
    """
    (c4, s4), (c24, s24), (_, s2) = trig["4"], trig["24"], trig["2"]
    Ex, Ey, Ez, Ewz = E[0], E[1], E[2], E[5]
    inv_s2 = 1.0 / s2
    q1d = -gain * ((c4 * Ex + s4 * Ey) * inv_s2) / A_LINK  # divisions: rounded outward
    k = (A_LINK * c24 + B_LINK * c4) * Ex + (A_LINK * s24 + B_LINK * s4) * Ey
    q2d = gain * (k * inv_s2) / A_LINK / B_LINK
    q3d = -gain * Ez
    q4d = gain * Ewz - q1d - q2d
    return [q1d, q2d, q3d, q4d]


def _arm_sine_floor(tolerance) -> float:
    """The smallest |sin q2| at which ``sigma_min / sigma_max >= tolerance`` is certain for
    S^T J: ``sigma_max <= ||J||_F <= sqrt((a + b)^2 + b^2 + 4)`` and ``sigma_min >=
    1 / ||J^-1||_F``, ``||J^-1||_F <= 2 + 2 (1 / a + (a + b) / (a b)) / |sin q2|`` (its rows'
    norms: ``1 / (a |s2|)``, ``(a + b) / (a b |s2|)``, 1, and the wrist's row at most their sum
    plus 1). With a 1 % margin for the float evaluation of these constants."""
    a, b = A_LINK, B_LINK
    norm_J = math.sqrt((a + b) ** 2 + b**2 + 4.0)
    rows = 2.0 * (1.0 / a + (a + b) / (a * b))
    room = 1.0 / (tolerance * norm_J) - 2.0
    return 1.01 * rows / room


def _exact_cos_sin(angle: Fraction) -> tuple:
    """Thin Intervals enclosing cos and sin of an exact rational angle (|angle| < 20): their
    alternating series to 40 terms, the tail at most the first omitted term (the terms decrease
    from the 10th on)."""
    if not abs(angle) < 20:
        raise ValueError(f"an angle of {float(angle)} rad: beyond the series' range")
    terms = 40
    x2 = angle * angle
    cos_sum, sin_sum = Fraction(0), Fraction(0)
    term_c, term_s = Fraction(1), angle
    for k in range(terms):
        cos_sum += term_c
        sin_sum += term_s
        term_c = -term_c * x2 / ((2 * k + 1) * (2 * k + 2))
        term_s = -term_s * x2 / ((2 * k + 2) * (2 * k + 3))
    out = []
    for total, tail in ((cos_sum, abs(term_c)), (sin_sum, abs(term_s))):
        out.append(Interval(Interval.exact(total - tail).lo, Interval.exact(total + tail).hi))
    return tuple(out)


def _angle_sums(e) -> dict:
    """``ANGLES``' name -> the sum of e's entries (B,) of that angle (e (B, 4), any type)."""
    out = {}
    for name, idx in ANGLES.items():
        eps = e[:, idx[0]]
        for i in idx[1:]:
            eps = eps + e[:, i]
        out[name] = eps
    return out


def _square(x):
    return x.square() if hasattr(x, "square") else x * x


def _cos_sin_small(eps):
    """(cos eps, sin eps) for |eps| < 1 (any number type): ``1 - eps^2 (1 - cos)/eps^2`` and
    ``eps - eps^3 (eps - sin)/eps^3`` by the series (NaN outside the domain)."""
    u = _square(eps)
    return 1.0 - u * VERSINE(u), eps - (eps * u) * SINE_DEFECT(u)


class ScaraModel:
    """The step map of a kinematic SCARA loop (constant gain, no latency) in ``z`` coordinates,
    ``e = M z`` (see the module).

    Args:
        scenario: a validated ``scara_kinematic`` scenario (``certify`` checks what it supports).
        M: (4, 4) float, e = M z.
        M_inverse: (4, 4) Interval enclosing M^-1.
    """

    dim = 4

    def __init__(self, scenario, M=None, M_inverse=None):
        self.scenario = scenario
        self.camera = FreeCameraModel(scenario)  # the camera and the IBVS law
        self.M = np.eye(4) if M is None else np.asarray(M, float)
        self.M_inverse = Interval(np.eye(4)) if M_inverse is None else M_inverse
        self.q_star = goal_joints(scenario)
        self.limits = scara.joint_limits()
        self.gain = Interval(np.asarray(float(scenario.controller.gain)))
        self.period = float(scenario.controller.period)
        self.p_WP = scenario.X_WO.multiply(scenario.p_OP.T)  # (3, n), as the loop computes them
        self.mounting = _mounting(scenario)
        q = [Fraction(float(v)) for v in self.q_star]
        self.trig_star = {
            name: _exact_cos_sin(sum((q[i] for i in idx), Fraction(0)))
            for name, idx in ANGLES.items()
        }
        self.sine_floor = _arm_sine_floor(arm_rank_tolerance())
        # s*: the true camera's image at q*, so that e = 0 is an exact equilibrium.
        zero = Interval(np.zeros((1, 4)))
        X, Y, Z = self.points(self.trig(zero), zero[:, 2])
        self.s_star = self.camera._features(X, Y, Z)[0][0]

    def trig(self, e) -> dict:
        """``ANGLES``' name -> (cos, sin) of q* + e's angle sums (each (B,))."""
        out = {}
        for name, eps in _angle_sums(e).items():
            c, s = _cos_sin_small(eps)
            C, S = self.trig_star[name]
            out[name] = (c * C - s * S, c * S + s * C)
        return out

    def points(self, trig, e3):
        """The points in the true camera frame (X, Y, Z), each (B, n)."""
        q3 = e3 + Interval(np.asarray(self.q_star[2]))
        return head_points(
            *trig["1"], *trig["12"], *trig["psi"], q3, self.p_WP, self.mounting
        )  # fmt: skip

    def step(self, z) -> StepEvaluation:
        """The step map over boxes z (B, 4): Intervals, Jets, affine forms or Taylor models."""
        e = matvec(self.M, z)
        qdot, checks, error = self.joint_rates(e)
        e_next = [e[:, i] + self.period * qdot[i] for i in range(4)]
        z_next = matvec(self.M_inverse, stack_any(e_next, 1))
        return evaluation(z_next, checks, error)

    def joint_rates(self, e) -> tuple:
        """``(qdot, checks, error)`` at chart states e (B, 4) (any number type): the arm law's
        joint command (4 entries (B,)) from the image at q* + e, the checks (reason, (B,) bool)
        of everything the loop needs there (the last: the robot controller's own one-period
        prediction ``e + T qdot`` inside the position limits, so it stops no joint) and the
        image error. ``step`` and the latency states' model (``certify_latency``) share it."""
        ec = [e[:, i] for i in range(4)]
        eps_max = np.max([value(eps).mag for eps in _angle_sums(e).values()], axis=0)
        trig = self.trig(e)
        X, Y, Z = self.points(trig, ec[2])
        E, error, law_checks = self.camera.law(X, Y, Z, self.s_star)
        qdot = arm_rates(E, trig, self.gain)
        e_next = [ec[i] + self.period * qdot[i] for i in range(4)]
        checks = [
            ("a joint angle error of 1 rad or more (series)", eps_max < 1.0),
            ("a joint outside its position limits", self._within_limits(ec)),
            *law_checks,
            (
                "the arm's Jacobian not certified above the robot controller's rank tolerance "
                "(elbow stretched or folded)",
                value(trig["2"][1]).mig > self.sine_floor,
            ),
            (
                "a joint velocity at its limit (the command would be scaled)",
                np.all([value(qdot[i]).mag < self.limits.velocity[i] for i in range(4)], axis=0),
            ),
            (
                "the next joints at a position limit (a joint would stop)",
                self._within_limits(e_next),
            ),
        ]
        return qdot, checks, error

    def _within_limits(self, e) -> np.ndarray:
        ok = True
        for i in range(4):
            q = value(e[i]) + Interval(np.asarray(self.q_star[i]))
            ok = ok & (q.lo > self.limits.lower[i]) & (q.hi < self.limits.upper[i])
        return np.asarray(ok, dtype=bool)


# --------------------------------------------------------------------------------------------------
# Camera pose errors and joint states (float)
# --------------------------------------------------------------------------------------------------


def _goal_pose(scenario):
    return scenario.X_WO @ scenario.X_CO_desired.inverse()  # X_WC* (the loop's, ``initial_pose``)


def states_to_pose_vectors(scenario, states, q_star=None) -> np.ndarray:
    """The camera's pose errors X_C*C (B, 7) (``initial_error``'s convention, as
    ``geometry.pose_vector``) at chart states e (B, 4): ``X_WC*^-1 FK(q* + e) X_HnC``."""
    from drake_ibvs.geometry import pose_vector

    q_star = goal_joints(scenario) if q_star is None else q_star
    X_CsW = _goal_pose(scenario).inverse()
    mounting = scenario.head_mounting_error
    states = np.atleast_2d(np.asarray(states, dtype=float))
    return np.array(
        [pose_vector(X_CsW @ scara.head_pose(q_star + e) @ mounting) for e in states]
    ).reshape(-1, 7)


def pose_vectors_to_states(scenario, X7, q_star=None) -> tuple:
    """``(e (B, 4), ok (B,))`` of camera pose errors X_C*C (B, 7): the loop's inverse kinematics
    (``head_inverse_kinematics``, the scenario's elbow) of ``X_WC* X_err``; ok False (e NaN) where
    the arm cannot hold its head there (tilted, out of reach or of a joint's range)."""
    from drake_ibvs.geometry import transform_from_pose_vector

    q_star = goal_joints(scenario) if q_star is None else q_star
    X_WCs = _goal_pose(scenario)
    X7 = np.atleast_2d(np.asarray(X7, dtype=float))
    states = np.full((len(X7), 4), np.nan)
    for b, x in enumerate(X7):
        x = np.concatenate([x[:4] / np.linalg.norm(x[:4]), x[4:]])
        q = scara.head_inverse_kinematics(
            X_WCs @ transform_from_pose_vector(x), scenario.scara.elbow,
            scenario.head_mounting_error,
        )  # fmt: skip
        if q is not None:
            states[b] = q - q_star
    return states, np.all(np.isfinite(states), axis=1)


# --------------------------------------------------------------------------------------------------
# The float step, by the loop's own laws
# --------------------------------------------------------------------------------------------------


def head_jacobians(q) -> np.ndarray:
    """The nominal head's Jacobians (B, 6, 4), rows ``[v; w]`` of C in C (the robot controller's
    ``head_jacobian``, in closed form; ``arm_rates`` inverts its rows (vx, vy, vz, wz))."""
    q = np.atleast_2d(q)
    B = len(q)
    s4, c4 = np.sin(q[:, 3]), np.cos(q[:, 3])
    s24, c24 = np.sin(q[:, 1] + q[:, 3]), np.cos(q[:, 1] + q[:, 3])
    J = np.zeros((B, 6, 4))
    J[:, 0, 0], J[:, 0, 1] = A_LINK * s24 + B_LINK * s4, B_LINK * s4
    J[:, 1, 0], J[:, 1, 1] = -(A_LINK * c24 + B_LINK * c4), -B_LINK * c4
    J[:, 2, 2] = 1.0
    J[:, 5, [0, 1, 3]] = -1.0
    return J


def camera_points(q, p_WP, mounting) -> np.ndarray:
    """The points in the true camera frame (B, n, 3) at joints q (B, 4) (float)."""
    q = np.atleast_2d(q)
    q12, psi = q[:, 0] + q[:, 1], q[:, 0] + q[:, 1] + q[:, 3]
    X, Y, Z = head_points(
        np.cos(q[:, 0]), np.sin(q[:, 0]), np.cos(q12), np.sin(q12), np.cos(psi), np.sin(psi),
        q[:, 2], p_WP, mounting,
    )  # fmt: skip
    return np.stack([X, Y, Z], axis=-1)


class FloatScaraStep:
    """The loop's step at chart states e (B, 4), by the loop's own laws (``laws.view``,
    ``laws.ibvs``, ``laws.arm``, ``laws.holds.joint_step``): ``(e_next (B, 4), status (B,))``,
    status 0 where the loop runs on with its limits inactive (``JOINT_LIMIT`` where a joint is
    outside its range, or the command was scaled or a joint stopped)."""

    def __init__(self, scenario):
        from drake_ibvs.loop import controller_parameters

        self.view = ViewRule.of(scenario)
        p_CsP = scenario.X_CO_desired.multiply(scenario.p_OP.T).T
        self.s_desired = self.view.project(p_CsP[None])[0]  # the loop's ``desired_features``
        self.law = IbvsLaw(controller_parameters(scenario))
        self.arm_law = scenario.arm_law
        self.limits = scara.joint_limits()
        self.rank_tolerance = arm_rank_tolerance()
        self.q_star = goal_joints(scenario)
        self.p_WP = scenario.X_WO.multiply(scenario.p_OP.T)
        self.mounting = _mounting(scenario)
        self.fa, self.da = scenario.assumed_focal_length, scenario.assumed_baseline
        self.gain, self.period = scenario.controller.gain, scenario.controller.period

    def __call__(self, e):
        q, qdot, status = self.command(e)
        return joint_step(q, None, qdot, self.period, 0.0) - self.q_star, status

    def command(self, e):
        """``(q (B, 4), qdot (B, 4), status (B,))`` at chart states e (B, 4): the joints, the arm
        law's joint command after the robot controller's limits (which must stay inactive:
        else status ``JOINT_LIMIT``) and the status (``__call__``'s)."""
        e = np.atleast_2d(np.asarray(e, dtype=float))
        q = self.q_star + e
        p_CP = camera_points(q, self.p_WP, self.mounting)
        status = self.view.status(p_CP)
        s = self.view.project(p_CP)
        V, status = self.law(
            s, self.s_desired, status, p_CP[..., 2], self.gain, self.fa, self.da,
            np.full(len(e), np.inf),
        )  # fmt: skip
        qdot, flags, arm_status = arm.joint_velocities(
            self.arm_law, head_jacobians(q), V, q, self.limits, self.period, self.rank_tolerance
        )
        inside = np.all((q >= self.limits.lower) & (q <= self.limits.upper), axis=1)
        status = first_failure([status, arm_status])
        limited = ~inside | np.any(flags != 0.0, axis=1)
        status = np.where((status == 0.0) & limited, float(Status.JOINT_LIMIT), status)
        return q, qdot, status


# --------------------------------------------------------------------------------------------------
# Radii of camera pose errors inside a certified set (validated)
# --------------------------------------------------------------------------------------------------

# The joints' slice of pure camera translations: the head's yaw q1 + q2 + q4 fixed, e = N w.
_TRANSLATION_SLICE = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [-1.0, -1.0, 0]])


def _interval_matmul(A: Interval, B: Interval) -> Interval:
    return (A[:, :, None] * B[None, :, :]).sum(1)


def translation_radius_lower_bound(model, rho, *, target=0.99, max_patches=200_000):
    """A validated lower bound (m) of the largest r such that every pure camera translation of
    norm at most r is a state of ``{e : |M^-1 e|^2 <= rho}`` (``model``: a ``ScaraModel`` with
    M and its verified inverse), or None where the argument does not apply.

    A pure translation keeps the head's yaw, so its joints lie in the slice e = N w (``e4 = -e1 -
    e2``). An ellipsoid ``W = {G u : |u| <= 1}`` of the slice is proved inside the set (``D^T D -
    I`` negative definite for ``D = M^-1 N G / sqrt(rho)``, intervals); on W the joints are
    proved on one branch of the inverse kinematics (q1, q4 in (-pi, pi), the elbow's sign), so
    the camera's translation t(w) (forward kinematics, a homeomorphism of W with t(0) = 0) has
    every t with ``|t| < min over the boundary of |t(w)|`` in its image (degree theory), and the
    loop's inverse kinematics maps t to that w. The minimum is bounded below by second-order
    Taylor models of |t|^2 over patches of the boundary sphere (the cube's faces, radially),
    bisected until the bound is within ``target`` of the patches' float minimum.
    """
    from drake_ibvs.stability.certify_linalg import (
        certified_negative_definite,
        gram_minus_identity,
    )
    from drake_ibvs.stability.certify_quadratic import Quadratic

    N = _TRANSLATION_SLICE
    Q, R = np.linalg.qr(np.linalg.solve(model.M, N))
    G = np.linalg.inv(R) * (math.sqrt(rho) * (1.0 - 1e-6))
    NG = _interval_matmul(Interval(N), Interval(G))
    D = _interval_matmul(model.M_inverse, NG) / Interval(np.asarray(float(rho))).sqrt()
    if not bool(certified_negative_definite(gram_minus_identity(D))):
        return None
    # One branch of the inverse kinematics on W (its bounding box).
    w_box = Interval(-np.sum(np.abs(G), axis=1), np.sum(np.abs(G), axis=1))
    e_box = _interval_matmul(Interval(N), w_box[:, None])[:, 0]
    q = [e_box[i] + Interval(np.asarray(model.q_star[i])) for i in range(4)]
    elbow = float(model.scenario.scara.elbow)
    q2 = q[1] * elbow
    if not (
        all(q[i].lo > -math.pi and q[i].hi < math.pi for i in (0, 3))
        and q2.lo > 0.0
        and q2.hi < math.pi
    ):
        return None
    C1, S1 = model.trig_star["1"]
    C12, S12 = model.trig_star["12"]

    def norm2(lo, hi, axis, sign):
        """|t|^2 over patches of the face v_axis = sign (Quadratic over the 2 free coordinates),
        or its float value at points (lo = hi = None: ``hi`` the points (P, 3))."""
        if lo is None:
            v = [hi[:, i] for i in range(3)]
        else:
            s = Quadratic.seeds(lo, hi)
            free = [i for i in range(3) if i != axis]
            v = [None] * 3
            v[free[0]], v[free[1]] = s[:, 0], s[:, 1]
            v[axis] = sign + 0.0 * s[:, 0]
        length2 = _square(v[0]) + _square(v[1]) + _square(v[2])
        inverse = 1.0 / (np.sqrt(length2) if lo is None else length2.sqrt())
        u = [v[i] * inverse for i in range(3)]
        w = [sum(float(G[i, j]) * u[j] for j in range(3)) for i in range(3)]
        eps1, eps12 = w[0], w[0] + w[1]
        deltas = []
        for eps, (C, S) in ((eps1, (C1, S1)), (eps12, (C12, S12))):
            if lo is None:
                dc, ds = np.cos(eps) - 1.0, np.sin(eps)
                C, S = C.mid, S.mid
            else:
                u2 = _square(eps)
                dc, ds = -(u2 * VERSINE(u2)), eps - (eps * u2) * SINE_DEFECT(u2)
            deltas.append((dc * C - ds * S, dc * S + ds * C))  # cos, sin of q* + eps less q*'s
        dx = A_LINK * deltas[0][0] + B_LINK * deltas[1][0]
        dy = A_LINK * deltas[0][1] + B_LINK * deltas[1][1]
        return _square(dx) + _square(dy) + _square(w[2])

    faces = [(axis, sign) for axis in range(3) for sign in (-1.0, 1.0)]
    n = 8
    grid = np.linspace(-1.0, 1.0, n + 1)
    lo0 = np.array([[a, b] for a in grid[:-1] for b in grid[:-1]])
    patches = {face: (lo0, lo0 + 2.0 / n) for face in faces}
    best = standing = np.inf  # the float minimum; the smallest bound of the patches set aside
    for _ in range(40):
        bounds = {}
        for (axis, sign), (lo, hi) in patches.items():
            centre = np.insert(0.5 * (lo + hi), axis, sign, axis=1)
            best = min(best, float(np.min(norm2(None, centre, axis, sign))))
            bounds[(axis, sign)] = norm2(lo, hi, axis, sign).range().lo
        threshold = target**2 * best
        lower = min(standing, *(float(np.min(b)) for b in bounds.values()))
        count = sum(len(lo) for lo, _ in patches.values())
        if lower >= threshold or 4 * count > max_patches:
            break
        refined = {}
        for face, (lo, hi) in patches.items():
            low = bounds[face] < threshold
            if np.any(~low):  # set aside: bounded well enough, whatever the refinement
                standing = min(standing, float(np.min(bounds[face][~low])))
            if not np.any(low):
                continue
            lo, hi = lo[low], hi[low]
            m = 0.5 * (lo + hi)
            parts_lo = [lo, np.column_stack([m[:, 0], lo[:, 1]]),
                        np.column_stack([lo[:, 0], m[:, 1]]), m]  # fmt: skip
            parts_hi = [m, np.column_stack([hi[:, 0], m[:, 1]]),
                        np.column_stack([m[:, 0], hi[:, 1]]), hi]  # fmt: skip
            refined[face] = (np.concatenate(parts_lo), np.concatenate(parts_hi))
        patches = refined
    if not (lower > 0.0 and np.isfinite(lower)):
        return None
    return float(math.sqrt(lower) * (1.0 - 1e-12))


def yaw_radius_lower_bound(model, rho):
    """A validated lower bound (rad) of the largest theta such that every pure camera yaw (about
    its optical axis, through C's origin) up to theta is in ``{|M^-1 e|^2 <= rho}``, or None
    with a head mounting error (the yaw is then not the wrist's alone). Without one a yaw by
    theta is ``e = (0, 0, 0, -theta)`` (the wrist's axis through C): ``theta <= sqrt(rho) /
    |M^-1 e_4|``, on the inverse kinematics' branch while ``|q4* -+ theta| < pi``."""
    if model.mounting is not None:
        return None
    column = model.M_inverse[:, 3]
    norm = math.sqrt(float(np.sum(np.square(column.mag)))) * (1 + 1e-12)
    theta = math.sqrt(rho) / norm * (1 - 1e-12)
    return float(min(theta, (math.pi - abs(float(model.q_star[3]))) * (1 - 1e-12)))


__all__ = [
    "STATE_NAMES",
    "FloatScaraStep",
    "ScaraModel",
    "camera_points",
    "goal_joints",
    "head_jacobians",
    "pose_vectors_to_states",
    "states_to_pose_vectors",
    "translation_radius_lower_bound",
    "yaw_radius_lower_bound",
]
