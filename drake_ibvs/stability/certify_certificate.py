"""The certificate ``certify`` returns: ``Certificate``, the certified set ``{x : V(x) <= rho}`` in
its chart, with the maps between camera pose errors and chart states, the float step's check and
the set's sizes (semi-axes, extents, the pure translation and rotation radii).

The charts are ``CHART`` (the free camera: its pose relative to the goal, 6 states),
``CHART_SCARA`` (the kinematic SCARA: its joints less the goal's, 4 states) and
``CHART_SCARA_LATENCY`` (with a latency: the joints and the held joint command, 8 states; the
camera pose errors are states at rest, w = 0, and the radii those of the slice at rest).
"""

import dataclasses
import functools
import math

import numpy as np

from drake_ibvs.conventions import Robot
from drake_ibvs.scenarios import Scenario
from drake_ibvs.stability.certify_latency import STATE_NAMES as LATENCY_STATE_NAMES
from drake_ibvs.stability.certify_latency import has_latency_states, rest_slice_model
from drake_ibvs.stability.certify_lyapunov import float_step, verified_inverse
from drake_ibvs.stability.certify_model import chart_to_pose_vectors, pose_vectors_to_chart
from drake_ibvs.stability.certify_scara import STATE_NAMES as SCARA_STATE_NAMES
from drake_ibvs.stability.certify_scara import ScaraModel
from drake_ibvs.stability.certify_scara import pose_vectors_to_states as scara_pose_to_states
from drake_ibvs.stability.certify_scara import states_to_pose_vectors as scara_states_to_pose

CHART = (
    "x = (p_C*C [m], 2 q_v [rad to first order]): the camera's pose relative to the goal, "
    "X_C*C = X_WC*^-1 X_WC (the scenario's initial_error X_err), as its translation and twice "
    "the vector part of its unit quaternion with q_w > 0 (2 sin(theta/2) n)"
)
CHART_SCARA = (
    "e = q - q* = (q1 [rad], q2 [rad], q3 [m], q4 [rad]) less the goal's: the kinematic SCARA's "
    "joints (shoulder, elbow, quill, wrist) relative to q*, the loop's inverse kinematics of the "
    "goal head pose (the scenario's elbow)"
)
CHART_SCARA_LATENCY = (
    "x = (e, w): e = q - q* = (q1 [rad], q2 [rad], q3 [m], q4 [rad]) as CHART_SCARA, and w = "
    "qdot[k-1] (rad/s, rad/s, m/s, rad/s), the joint command held over the latency tau "
    "(q[k+1] = q[k] + tau w + (T - tau) qdot[k]); every run starts at rest, w = 0, so the pose "
    "radii are of the slice {V(e, 0) <= rho}"
)
CAMERA_STATE_NAMES = ("x [m]", "y [m]", "z [m]", "2 qx [rad]", "2 qy [rad]", "2 qz [rad]")


def chart_of(scenario: Scenario) -> str:
    """The scenario's chart: ``CHART``, ``CHART_SCARA`` or ``CHART_SCARA_LATENCY``."""
    if has_latency_states(scenario):
        return CHART_SCARA_LATENCY
    return CHART_SCARA if scenario.is_scara else CHART


@dataclasses.dataclass(frozen=True, eq=False)
class Certificate:
    """A certified inner estimate of the goal's region of attraction: ``{x : V(x) <= rho}``.

    ``V(x) = |M^-1 x|^2`` in the chart ``chart`` (``P = M^-T M^-1``, reported to rounding); for
    every x with ``0 < V(x) <= rho`` the loop is defined at x and ``V(F(x)) < V(x)``.

    Attributes:
        scenario, jacobian, robot: what was certified (names).
        chart: the state coordinates (``CHART``, or ``CHART_SCARA``: the joints less the goal's,
            rad, rad, m, rad).
        method: how (``METHODS``).
        lyapunov: the Lyapunov equation's right-hand side Q (a name, or "matrix").
        P: (n, n) the Lyapunov matrix (n = ``dimension``: 6, or 4 for the SCARA).
        M: (n, n) float, ``x = M z`` (V(x) = |z|^2).
        rho: the certified level.
        sampled_rho: the level at which sampling (rays from the goal, float step map) first
            finds V not decreasing or the loop failing: no certificate of this V can exceed it.
        boxes_checked, boxes_passed: the branch and bound's boxes.
        wall_time_s: the whole certification (s).
        inner_half_width: the cube around the goal (z units) certified by the inner checks.
        limited_by: what set rho.
        timed_out: whether the time budget ended the search.
        eigenvalues: the linearisation's eigenvalues in the chart.
        scenario_config: the certified ``Scenario`` itself (for the methods that map camera pose
            errors to states and run the float step; None: those methods raise).
        goal_joints: q* (4,) of the SCARA (None for the free camera).
    """

    scenario: str
    jacobian: str
    robot: str
    chart: str
    method: str
    lyapunov: str
    P: np.ndarray
    M: np.ndarray
    rho: float
    sampled_rho: float
    boxes_checked: int
    boxes_passed: int
    wall_time_s: float
    inner_half_width: float
    limited_by: str
    timed_out: bool
    eigenvalues: tuple
    scenario_config: Scenario | None = dataclasses.field(default=None, repr=False)
    goal_joints: tuple | None = None

    @property
    def dimension(self) -> int:
        """The state's dimension: 6 (free camera) or 4 (SCARA)."""
        return int(self.M.shape[0])

    @property
    def is_scara(self) -> bool:
        return self.robot != Robot.FREE_CAMERA.value

    @property
    def holds_command(self) -> bool:
        """Whether the states include the SCARA's held joint command (a latency: 8 states)."""
        return self.is_scara and self.dimension == len(LATENCY_STATE_NAMES)

    @property
    def state_names(self) -> tuple:
        """The chart coordinates' names with their units."""
        if self.holds_command:
            return LATENCY_STATE_NAMES
        return SCARA_STATE_NAMES if self.is_scara else CAMERA_STATE_NAMES

    def V(self, x) -> np.ndarray:
        """V at chart states x (n,) or (B, n)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        z = np.linalg.solve(self.M, x.T).T
        return np.sum(z * z, axis=1)

    def contains(self, x) -> np.ndarray:
        """Whether chart states x are in the certified set (float V, for checks)."""
        return self.V(x) <= self.rho

    def boundary(self, n: int, seed: int = 0) -> np.ndarray:
        """n chart states on the certified ellipsoid's boundary (V = rho), random directions."""
        u = np.random.default_rng(seed).normal(size=(n, self.dimension))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        return (math.sqrt(self.rho) * u) @ self.M.T

    # ---- camera pose errors and the float step ----------------------------------------------

    def _config(self) -> Scenario:
        if self.scenario_config is None:
            raise ValueError("this certificate has no scenario_config (built by hand?)")
        return self.scenario_config

    def pose_vectors_to_states(self, X7) -> tuple:
        """``(states (B, n), ok (B,))`` of camera pose errors X_C*C (B, 7), pose vectors
        ``[qw, qx, qy, qz, px, py, pz]`` (``geometry.pose_vector`` of ``initial_error``). Free
        camera: the chart (ok: the rotation below 180 deg). SCARA: the loop's inverse kinematics
        of the goal's head pose composed with the error, less q* (ok False, states NaN, where
        the arm cannot reach it or the head would tilt)."""
        X7 = np.atleast_2d(np.asarray(X7, dtype=float))
        if self.is_scara:
            states, ok = scara_pose_to_states(self._config(), X7, np.array(self.goal_joints))
            if self.holds_command:  # at rest: no held command
                states = np.concatenate([states, np.zeros_like(states)], axis=1)
            return states, ok
        x = pose_vectors_to_chart(X7)
        ok = np.all(np.isfinite(x), axis=1) & (np.sum(x[:, 3:] ** 2, axis=1) < 4.0)
        return x, ok

    def states_to_pose_vectors(self, states) -> np.ndarray:
        """The camera pose errors X_C*C (B, 7) at chart states (B, n): the inverse of
        ``pose_vectors_to_states`` (SCARA: the forward kinematics of q* + e, the true head; a
        held command w is not part of the pose)."""
        if self.is_scara:
            e = np.atleast_2d(np.asarray(states, dtype=float))[:, :4]
            return scara_states_to_pose(self._config(), e, np.array(self.goal_joints))
        return chart_to_pose_vectors(states)

    def contains_errors(self, X7) -> np.ndarray:
        """(B,) bool: whether camera pose errors X_C*C (B, 7) are states in the certified set."""
        states, ok = self.pose_vectors_to_states(X7)
        inside = np.zeros(len(ok), dtype=bool)
        if ok.any():
            inside[ok] = self.contains(states[ok])
        return inside

    def contains_error(self, X_err) -> bool:
        """Whether the initial error X_err (a RigidTransform, as ``initial_error``) is inside."""
        from drake_ibvs.geometry import pose_vector

        if not self.is_scara:  # no scenario needed
            return bool(self.contains(pose_vectors_to_chart(pose_vector(X_err)))[0])
        return bool(self.contains_errors(pose_vector(X_err)[None])[0])

    @functools.cached_property
    def _float_step(self):
        return float_step(self._config())

    def first_step_decreases(self, states) -> np.ndarray:
        """(B,) bool: whether the float step map (the loop's own laws) at chart states (B, n)
        runs on (status 0: for the SCARA also its limits inactive) and decreases V."""
        x = np.atleast_2d(np.asarray(states, dtype=float))
        chart = np.all(np.isfinite(x), axis=1)
        if not self.is_scara:
            chart &= np.sum(x[:, 3:] ** 2, axis=1) < 4.0
        x_next, status = self._float_step(np.where(chart[:, None], x, 0.0))
        with np.errstate(invalid="ignore"):
            smaller = self.V(x_next) < self.V(np.where(chart[:, None], x, 0.0))
        return chart & (status == 0) & smaller

    # ---- sizes -------------------------------------------------------------------------------

    @property
    def semi_axes(self) -> list:
        """The ellipsoid's principal semi-axes, longest first: each a dict of its length in
        chart units, its direction and its components (chart units); the free camera also its
        translation (m) and rotation (deg) parts, the SCARA its revolute (deg) and quill (m)."""
        lam, vec = np.linalg.eigh(self.P)
        out = []
        for i in range(self.dimension):
            axis = vec[:, i] * math.sqrt(self.rho / lam[i])
            item = {"length": float(np.linalg.norm(axis))}
            if self.is_scara:
                item["revolute_deg"] = float(np.degrees(np.linalg.norm(axis[[0, 1, 3]])))
                item["quill_m"] = float(abs(axis[2]))
            else:
                item["translation_m"] = float(np.linalg.norm(axis[:3]))
                item["rotation_deg"] = _angle_deg(np.linalg.norm(axis[3:]))
            item["direction"] = [float(v) for v in vec[:, i]]
            item["components"] = [float(v) for v in axis]
            out.append(item)
        return out

    @property
    def extents(self) -> dict:
        """The ellipsoid's half-widths along each chart coordinate: the largest |x_i| in it.
        ``state``: in chart units (``state_names``); the free camera also as ``translation_m``
        and ``rotation_deg`` (x, y, z), the SCARA as ``revolute_deg`` (q1, q2, q4) and
        ``quill_m``."""
        w = np.sqrt(self.rho * np.diag(np.linalg.inv(self.P)))
        if self.is_scara:
            return {
                "state": [float(v) for v in w],
                "revolute_deg": [float(np.degrees(w[i])) for i in (0, 1, 3)],
                "quill_m": float(w[2]),
            }
        return {
            "translation_m": [float(v) for v in w[:3]],
            "rotation_deg": [_angle_deg(v) for v in w[3:]],
            "state": [float(v) for v in w],
        }

    @property
    def radii_method(self) -> str:
        """How ``translation_radius_m`` and ``rotation_radius_deg`` are computed."""
        if not self.is_scara:
            return "closed form (the chart is the camera's pose: exact, up to rounding)"
        return self._scara_radii[2]

    @property
    def translation_radius_m(self) -> float:
        """The largest r: every pure camera translation of norm <= r (no rotation) is inside.
        SCARA: a validated lower bound (``certify_scara.translation_radius_lower_bound``), or
        where that does not apply a dense float sample (``radii_method`` says which)."""
        if self.is_scara:
            return self._scara_radii[0]
        return float(math.sqrt(self.rho / np.linalg.eigvalsh(self.P[:3, :3])[-1]))

    @property
    def rotation_radius_deg(self) -> float:
        """The largest angle: every pure camera rotation (about C's origin) up to it is inside.
        SCARA: a pure yaw about the optical axis, in closed form with the verified M^-1
        (``certify_scara.yaw_radius_lower_bound``), or with a head mounting error a dense float
        sample (``radii_method``)."""
        if self.is_scara:
            return self._scara_radii[1]
        return _angle_deg(math.sqrt(self.rho / np.linalg.eigvalsh(self.P[3:, 3:])[-1]))

    @functools.cached_property
    def _scara_radii(self) -> tuple:
        """(translation radius m, yaw radius deg, the method): validated where the arguments
        apply, else by bisection along rays of pose errors with the float inverse kinematics."""
        from drake_ibvs.stability.certify_scara import (
            translation_radius_lower_bound,
            yaw_radius_lower_bound,
        )

        slice_model = rest_slice_model if self.holds_command else ScaraModel  # w = 0
        model = slice_model(self._config(), self.M, verified_inverse(self.M))
        t = translation_radius_lower_bound(model, self.rho) if self.rho > 0 else 0.0
        theta = yaw_radius_lower_bound(model, self.rho) if self.rho > 0 else 0.0
        sampled = "float inverse kinematics, directional bisection: a dense sample, not a proof"
        methods = [
            "translation: validated lower bound (Taylor models of the forward kinematics over "
            "the certified set's boundary in the yaw-preserving slice, within 1 %)"
            if t is not None
            else f"translation: {sampled} ({RADII_DIRECTIONS} directions)",
            "yaw: validated (closed form, the wrist alone, verified M^-1)"
            if theta is not None
            else f"yaw: {sampled} (both senses)",
        ]
        if t is None:
            u = _sphere_directions(RADII_DIRECTIONS)
            t = _ray_radius(
                lambda r: self.contains_errors(_translations(r[:, None] * u)), len(u), 1.0
            )
        if theta is None:
            sense = np.array([1.0, -1.0])
            theta = _ray_radius(lambda r: self.contains_errors(_yaws(sense * r)), 2, math.pi)
        if self.holds_command:
            methods.append(
                "both of starts at rest (held command w = 0): the slice {V(e, 0) <= rho}"
            )
        return float(t), float(math.degrees(theta)), "; ".join(methods)

    @property
    def joint_radii(self) -> tuple | None:
        """(r_t in m, theta in deg): every error with |p| <= r_t and rotation <= theta together
        is inside (the pure radii scaled by one common factor). Free camera only (None for the
        SCARA)."""
        if self.is_scara:
            return None
        if self.rho <= 0.0:
            return 0.0, 0.0
        r_t = math.sqrt(self.rho / np.linalg.eigvalsh(self.P[:3, :3])[-1])
        r_w = math.sqrt(self.rho / np.linalg.eigvalsh(self.P[3:, 3:])[-1])
        cross = np.linalg.norm(self.P[:3, 3:], 2)
        s = math.sqrt(self.rho / (2 * self.rho + 2 * r_t * r_w * cross))
        return s * r_t, _angle_deg(s * r_w)

    def to_dict(self) -> dict:
        """JSON-ready."""
        joint = self.joint_radii
        return {
            "scenario": self.scenario,
            "jacobian": self.jacobian,
            "robot": self.robot,
            "chart": self.chart,
            "dimension": self.dimension,
            "state_names": list(self.state_names),
            "goal_joints": None if self.goal_joints is None else list(self.goal_joints),
            "method": self.method,
            "lyapunov": self.lyapunov,
            "P": self.P.tolist(),
            "M": self.M.tolist(),
            "rho": self.rho,
            "sampled_rho": self.sampled_rho,
            "rho_over_sampled_rho": self.rho / self.sampled_rho if self.sampled_rho else None,
            "boxes_checked": self.boxes_checked,
            "boxes_passed": self.boxes_passed,
            "wall_time_s": self.wall_time_s,
            "inner_half_width": self.inner_half_width,
            "limited_by": self.limited_by,
            "timed_out": self.timed_out,
            "eigenvalues": [[float(z.real), float(z.imag)] for z in self.eigenvalues],
            "semi_axes": self.semi_axes,
            "extents": self.extents,
            "translation_radius_m": self.translation_radius_m,
            "rotation_radius_deg": self.rotation_radius_deg,
            "radii_method": self.radii_method,
            "joint_radii": None
            if joint is None
            else {"translation_m": joint[0], "rotation_deg": joint[1]},
        }


RADII_DIRECTIONS = 400  # translation directions of the SCARA's radii


def _sphere_directions(n: int) -> np.ndarray:
    """n nearly uniform unit vectors (a Fibonacci sphere)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = math.pi * (1.0 + math.sqrt(5.0)) * i
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _translations(t) -> np.ndarray:
    """Pose vectors (B, 7) of pure translations t (B, 3)."""
    return np.column_stack([np.ones(len(t)), np.zeros((len(t), 3)), t])


def _yaws(theta) -> np.ndarray:
    """Pose vectors (B, 7) of pure rotations by theta (B,) about the camera's z axis."""
    theta = np.asarray(theta, dtype=float)
    zeros = np.zeros(len(theta))
    return np.column_stack(
        [np.cos(theta / 2), zeros, zeros, np.sin(theta / 2), zeros, zeros, zeros]
    )


def first_exits(inside, n, radii, refine=30) -> np.ndarray:
    """Per ray (n), its first exit: ``inside(r)`` (r (n,)) says which rays' points at radius r
    are inside; the increasing ``radii`` are scanned, then each exit is bisected between the last
    radius inside and the first outside (the inner end is returned). A ray inside at every radius
    gets ``radii[-1]``."""
    first = np.full(n, np.nan)
    previous = np.zeros(n)
    for r in radii:
        alive = np.isnan(first)
        if not alive.any():
            break
        ok = inside(np.where(alive, r, 0.0))
        first[alive & ~ok] = r
        previous[alive & ok] = r
    done = ~np.isnan(first)
    r_max = float(radii[-1])
    low, high = previous.copy(), np.where(done, first, r_max)
    for _ in range(refine):
        mid = 0.5 * (low + high)
        ok = inside(np.where(done, mid, 0.0))
        low = np.where(done & ok, mid, low)
        high = np.where(done & ~ok, mid, high)
    return np.where(done, low, r_max)


def _ray_radius(inside, n, r_max, steps=48) -> float:
    """The smallest first exit over n rays (``first_exits``), scanned at geometric radii up to
    r_max."""
    return float(np.min(first_exits(inside, n, np.geomspace(r_max * 1e-6, r_max, steps))))


def _angle_deg(chart_norm) -> float:
    """The rotation angle (deg) of a chart rotation part of norm |2 q_v| = 2 sin(theta / 2)."""
    return float(math.degrees(2.0 * math.asin(min(float(chart_norm) / 2.0, 1.0))))
