"""Certified regions of attraction of the goal: a proof, not a sample (issue 18).

At the goal every loop linearises to ``1 - lambda T`` (``linearize``), so which loop is "more
stable" is a question about the nonlinear step map. ``certify(scenario)`` answers part of it with a
proof: a quadratic Lyapunov function ``V(x) = x^T P x`` of the discrete-time closed loop (the 50 ms
step map the project simulates) and a level rho such that, for every state with
``0 < V(x) <= rho``, the loop is defined (every point at least ``camera.min_depth`` in front, the
image Jacobian of full rank with ``sigma_min / sigma_max`` above ``controller.rank_tolerance``, the
disparities positive, every image point on the sensor when there is one) and
``V(F(x)) < V(x)``. The sublevel set is then invariant and every run from it converges to the goal
(V decreases strictly on a compact set without other equilibria).

- Chart: the free camera (``CHART``): ``x = (p_C*C, 2 q_v)`` of the camera's pose relative to the
  goal (see ``certify_model``), 6 states; the kinematic SCARA (``CHART_SCARA``): the joints less
  the goal's, ``e = q - q*`` (see ``certify_scara``), 4 states. The dynamic SCARA (a second-order
  servo under a 1 ms continuous-time plant) is not supported.
- V: ``P`` solves the discrete Lyapunov equation ``A^T P A - P = -Q`` of the linearisation in the
  chart (``scipy.linalg.solve_discrete_lyapunov``; A is checked against ``linearize``). Q is a
  choice (``lyapunov``): ``depth`` (translations over the mean goal depth, rotations in rad),
  ``image`` (the law's Jacobian at the goal, ``J*^T J*``: V about the image error's square),
  ``blend`` (their sum, each scaled to a unit largest eigenvalue; the default: the largest
  certificates of the paper's cases), ``identity``, or a matrix. For the SCARA the named Qs are
  the free camera's pulled back to the joints, ``K^T Q K`` with K the camera chart's derivative
  in e at the goal (``identity`` is the joints' own). At the goal A = (1 - lambda T) I for every
  exact-Jacobian loop, so every Q gives a Lyapunov function of the linearisation; Q only shapes
  the ellipsoid.
- Proof: validated numerics on the true step map (``certify_model``), by branch and bound over the
  ellipsoid in coordinates where V is round (``certify_search``): intervals with outward rounding
  and interval jets (``certify_interval``, ``certify_linalg``, ``certify_series``), second-order
  Taylor models over boxes (``certify_quadratic``, the default method ``taylor2``) or affine forms
  (``certify_affine``, ``affine``).

A sampled check is not a certificate; the tests sample anyway (runs from the certified set's
boundary converge; points where the loop fails are never inside).
"""

import dataclasses
import functools
import math
import time

import numpy as np
import scipy.linalg

from drake_ibvs.conventions import JacobianKind, Robot, Vision
from drake_ibvs.scenarios import Scenario, validate
from drake_ibvs.stability.certify_affine import Affine
from drake_ibvs.stability.certify_interval import Interval, Jet, down, up
from drake_ibvs.stability.certify_linalg import row_sums_upper
from drake_ibvs.stability.certify_model import (
    FloatStep,
    FreeCameraModel,
    chart_to_pose_vectors,
    pose_vectors_to_chart,
)
from drake_ibvs.stability.certify_quadratic import Quadratic
from drake_ibvs.stability.certify_scara import STATE_NAMES as SCARA_STATE_NAMES
from drake_ibvs.stability.certify_scara import FloatScaraStep, ScaraModel, goal_joints
from drake_ibvs.stability.certify_scara import pose_vectors_to_states as scara_pose_to_states
from drake_ibvs.stability.certify_scara import states_to_pose_vectors as scara_states_to_pose
from drake_ibvs.stability.certify_search import BoxEvaluator, evaluate_in_worker, search

# A spectral radius within this of 1 is marginal (lambda T at 0 or 2, to rounding).
MARGINAL_TOLERANCE = 1e-9


class CertificationError(RuntimeError):
    """The proof's own machinery failed (not the loop, not the user's input): the chart's
    linearisation disagrees with ``linearize``'s, the Lyapunov matrix is too ill-conditioned to
    invert with a proof, or the linearisation is not finite. ``certify``'s command writes it as
    the status ``solver_failed``."""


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
CAMERA_STATE_NAMES = ("x [m]", "y [m]", "z [m]", "2 qx [rad]", "2 qy [rad]", "2 qz [rad]")
METHODS = ("taylor2", "affine")  # second-order Taylor models (default), affine forms
LYAPUNOV_WEIGHTS = ("blend", "depth", "identity", "image")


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
    def state_names(self) -> tuple:
        """The chart coordinates' names with their units."""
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
            return scara_pose_to_states(self._config(), X7, np.array(self.goal_joints))
        x = pose_vectors_to_chart(X7)
        ok = np.all(np.isfinite(x), axis=1) & (np.sum(x[:, 3:] ** 2, axis=1) < 4.0)
        return x, ok

    def states_to_pose_vectors(self, states) -> np.ndarray:
        """The camera pose errors X_C*C (B, 7) at chart states (B, n): the inverse of
        ``pose_vectors_to_states`` (SCARA: the forward kinematics of q* + e, the true head)."""
        if self.is_scara:
            return scara_states_to_pose(self._config(), states, np.array(self.goal_joints))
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

        model = ScaraModel(self._config(), self.M, verified_inverse(self.M))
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


def _ray_radius(inside, n, r_max, steps=48, refine=30) -> float:
    """The smallest first exit radius over n rays: ``inside(r)`` (r (n,)) says which rays' points
    at radius r are inside; a geometric scan of radii up to r_max, then bisection of each ray's
    first exit."""
    radii = np.geomspace(r_max * 1e-6, r_max, steps)
    first = np.full(n, np.inf)
    previous = np.zeros(n)
    for r in radii:
        alive = np.isinf(first)
        if not alive.any():
            break
        ok = inside(np.where(alive, r, 0.0))
        exits = alive & ~ok
        first[exits] = r
        previous[alive & ok] = r
    if not np.isfinite(first).any():
        return float(r_max)
    low, high = (
        np.where(np.isfinite(first), previous, r_max),
        np.where(np.isfinite(first), first, r_max),
    )
    for _ in range(refine):
        mid = 0.5 * (low + high)
        ok = inside(mid)
        low, high = np.where(ok, mid, low), np.where(ok, high, mid)
    return float(np.min(low))


def float_step(scenario: Scenario):
    """The float step map of the scenario's chart (``FloatStep`` or ``FloatScaraStep``)."""
    return FloatScaraStep(scenario) if scenario.is_scara else FloatStep(scenario)


def step_model(scenario: Scenario, M=None, M_inverse=None):
    """The validated step map of the scenario's chart (``FreeCameraModel`` or ``ScaraModel``)."""
    model = ScaraModel if scenario.is_scara else FreeCameraModel
    return model(scenario, M, M_inverse)


def _angle_deg(chart_norm) -> float:
    """The rotation angle (deg) of a chart rotation part of norm |2 q_v| = 2 sin(theta / 2)."""
    return float(math.degrees(2.0 * math.asin(min(float(chart_norm) / 2.0, 1.0))))


# ---- what is supported -------------------------------------------------------------------------


def check_supported(scenario: Scenario) -> None:
    """Raises ValueError, naming the field, for what ``certify`` does not support."""
    if scenario.vision_kind is not Vision.GEOMETRIC:
        raise ValueError("vision: rendered images have no closed-form step map; use geometric")
    if scenario.robot_kind is Robot.SCARA_DYNAMIC:
        raise ValueError(
            "robot: scara_dynamic is not supported (a second-order velocity servo under a 1 ms "
            "continuous-time plant has no 50 ms step map here); use scara_kinematic"
        )
    if scenario.jacobian_kind is JacobianKind.MONO_ESTIMATED:
        raise ValueError(
            "controller.jacobian: mono_estimated's depths come from an iterative pose estimator, "
            "which has no enclosure here"
        )
    if scenario.controller.adaptive_gain is not None:
        raise ValueError("controller.adaptive_gain: only a constant gain is supported")
    if scenario.latency > 0.0:
        raise ValueError(
            "controller.latency: the held command's states are not supported (latency 0 only)"
        )
    if scenario.measurement.is_active:
        raise ValueError(
            "measurement: noise, rounding and dropped frames are a disturbance, not dynamics: "
            "certify the scenario without its measurement section"
        )


# ---- the pieces --------------------------------------------------------------------------------


def chart_linearization(model) -> np.ndarray:
    """dF/dx at the goal (n, n) in the chart, by interval jets at the goal (a thin box)."""
    zero = np.zeros((1, model.dim))
    evaluation = model.step(Jet.seeds(zero, zero))
    D = evaluation.z_next.d
    return D.mid[0]


def lyapunov_weight(scenario: Scenario, lyapunov) -> tuple:
    """(Q (n, n), its name) for the Lyapunov equation (n = 6, or 4 for the SCARA: the free
    camera's named Qs pulled back to the joints, ``K^T Q K``, ``scara_chart_derivative``)."""
    n = 4 if scenario.is_scara else 6
    if not isinstance(lyapunov, str):
        Q = np.asarray(lyapunov, dtype=float)
        if Q.shape != (n, n) or not np.all(np.linalg.eigvalsh(0.5 * (Q + Q.T)) > 0):
            raise ValueError(f"lyapunov: a matrix must be {n} x {n}, symmetric positive definite")
        return 0.5 * (Q + Q.T), "matrix"
    if lyapunov == "identity":
        return np.eye(n), lyapunov
    if scenario.is_scara and lyapunov in LYAPUNOV_WEIGHTS:
        camera = dataclasses.replace(scenario, robot=Robot.FREE_CAMERA.value)
        Q6, _ = lyapunov_weight(camera, lyapunov)
        K = scara_chart_derivative(scenario)
        Q = K.T @ Q6 @ K
        return 0.5 * (Q + Q.T), lyapunov
    if lyapunov == "depth":
        depth = float(np.mean(scenario.X_CO_desired.multiply(scenario.p_OP.T)[2]))
        return np.diag([depth**-2] * 3 + [1.0] * 3), lyapunov
    if lyapunov == "blend":  # each normalised to a unit largest eigenvalue
        Q_image, _ = lyapunov_weight(scenario, "image")
        Q_depth, _ = lyapunov_weight(scenario, "depth")
        Q = Q_image / np.linalg.eigvalsh(Q_image)[-1] + Q_depth / np.linalg.eigvalsh(Q_depth)[-1]
        return Q, lyapunov
    if lyapunov == "image":
        from drake_ibvs.laws.ibvs import IbvsLaw
        from drake_ibvs.loop import controller_parameters

        step = FloatStep(scenario)
        law = IbvsLaw(controller_parameters(scenario))
        J = law.jacobian(
            step.s_desired[None], step.s_desired, step.p_CsP[None, :, 2],
            scenario.assumed_focal_length, scenario.assumed_baseline,
        )[0]  # fmt: skip
        return J.T @ J, lyapunov
    raise ValueError(f"lyapunov: one of {LYAPUNOV_WEIGHTS} or an n x n matrix (got {lyapunov!r})")


def scara_chart_derivative(scenario: Scenario, h: float = 1e-6) -> np.ndarray:
    """K (6, 4): the camera chart's derivative in the SCARA's joint chart at the goal, by central
    differences of the float kinematics (a weight, not part of the proof)."""
    q_star = goal_joints(scenario)
    columns = []
    for i in range(4):
        step = np.zeros((2, 4))
        step[0, i], step[1, i] = h, -h
        x = pose_vectors_to_chart(scara_states_to_pose(scenario, step, q_star))
        columns.append((x[0] - x[1]) / (2 * h))
    return np.column_stack(columns)


def verified_inverse(M: np.ndarray) -> Interval:
    """An interval matrix enclosing M^-1 (M float, well conditioned): X = inv(M) and
    ``R = I - X M`` with ||R||_inf = delta < 1 give ``|M^-1 - X| <= delta / (1 - delta) ||X||``."""
    X = np.linalg.inv(M)
    R = np.eye(len(M)) - _interval_matmul(Interval(X), Interval(M))
    delta = float(row_sums_upper(R).max())
    if not delta < 0.5:
        raise CertificationError(
            "the Lyapunov matrix is too ill-conditioned to invert with a proof"
        )
    norm_X = float(row_sums_upper(Interval(X)).max())
    eps = float(up(up(delta / down(1.0 - delta)) * norm_X))
    return Interval(down(X - eps), up(X + eps))


def _interval_matmul(A: Interval, B: Interval) -> Interval:
    return (A[:, :, None] * B[None, :, :]).sum(1)


class FloatDecrease:
    """Whether the float step map decreases V and the loop runs on, at z states (B, n)."""

    def __init__(self, scenario, M):
        self.step = float_step(scenario)
        self.M = M
        self.camera = not scenario.is_scara  # a chart defined below 180 deg

    def __call__(self, z) -> np.ndarray:
        z = np.atleast_2d(z)
        x = z @ self.M.T
        chart = np.sum(x[:, 3:] ** 2, axis=1) < 4.0 if self.camera else np.ones(len(x), bool)
        x_next, status = self.step(np.where(chart[:, None], x, 0.0))
        z_next = np.linalg.solve(self.M, x_next.T).T
        with np.errstate(invalid="ignore"):
            smaller = np.sum(z_next**2, axis=1) < np.sum(z**2, axis=1)
        return chart & (status == 0) & smaller


def sampled_level(decreases: FloatDecrease, *, directions=2000, steps=160, refine=20, seed=0):
    """The smallest |z|^2 along random rays from the goal at which the float step map does not
    decrease V (or the loop fails): an upper estimate of any certificate's level for this V. A
    geometric scan of radii, then bisection of each ray's first failure (``refine`` halvings of
    the bracket)."""
    u = np.random.default_rng(seed).normal(size=(directions, len(decreases.M)))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    radii = np.geomspace(1e-4, 1e2, steps)
    first = np.full(directions, np.inf)
    for t in radii:
        alive = np.isinf(first)
        if not alive.any():
            break
        ok = decreases(t * u[alive])
        first[np.flatnonzero(alive)[~ok]] = t
    failed = np.isfinite(first)
    if not failed.any():
        return float(radii[-1] ** 2)
    low = first[failed] / (radii[1] / radii[0])
    high = first[failed]
    for _ in range(refine):
        mid = 0.5 * (low + high)
        ok = decreases(mid[:, None] * u[failed])
        low, high = np.where(ok, mid, low), np.where(ok, high, mid)
    return float(np.min(high) ** 2)


# ---- the certificate ---------------------------------------------------------------------------


def certify(
    scenario: Scenario,
    *,
    method: str = "taylor2",
    time_budget_s: float = 600.0,
    max_boxes: int | None = None,
    max_steps: int | None = None,
    lyapunov="blend",
    level: float | None = None,
    min_half_width: float | None = None,
    chunk: int = 256,
    workers: int = 1,
    check_linearization: bool = True,
    progress=None,
) -> Certificate:
    """A certified inner estimate of the region of attraction of the scenario's goal.

    Args:
        scenario: a validated geometric free-camera or kinematic SCARA scenario, constant
            gain, no latency, no measurement model (``check_supported``).
        method: ``taylor2`` (second-order Taylor models over the boxes) or ``affine`` (first
            order: sound, far more conservative).
        time_budget_s: the search's wall-time budget (s); when it ends, rho is lowered below
            every box still unproved.
        max_boxes: a budget of boxes as well: with the same ``workers``, the same certificate on
            any machine, unless the time budget ends first (None: the time alone).
        max_steps: lifts the cap on control steps, as ``validate``'s keyword does.
        lyapunov: Q of the Lyapunov equation (``lyapunov_weight``).
        level: the level to start the search from (default: the sampled level).
        min_half_width: the smallest box the search bisects (z units; default relative).
        chunk: boxes per vectorised evaluation.
        workers: processes that check boxes (a local pool for more than 1).
        check_linearization: compare the chart's linearisation with ``linearize``'s.
        progress: None or a function of (rho, boxes checked, boxes pending).

    Raises:
        ValueError: an unsupported field (``check_supported``), an unknown method or Q.
        CertificationError: the proof's own machinery failed.
    """
    start = time.perf_counter()
    validate(scenario, max_steps=max_steps)
    check_supported(scenario)
    if method not in METHODS:
        raise ValueError(f"method: one of {METHODS} (got {method!r})")
    A = chart_linearization(step_model(scenario))
    eigenvalues = tuple(np.sort_complex(np.linalg.eigvals(A)))
    if check_linearization:
        _check_against_linearize(scenario, eigenvalues)
    radius = float(np.max(np.abs(eigenvalues)))
    if not np.isfinite(radius):
        raise CertificationError(f"the linearisation at the goal is not finite: {eigenvalues}")
    if radius >= 1.0:  # no quadratic Lyapunov function exists: the certified set is empty
        n = len(A)
        return Certificate(
            scenario=scenario.name, jacobian=scenario.jacobian_kind.value,
            robot=scenario.robot_kind.value, chart=CHART_SCARA if scenario.is_scara else CHART,
            method=method, lyapunov="none", P=np.eye(n), M=np.eye(n), rho=0.0, sampled_rho=0.0,
            boxes_checked=0, boxes_passed=0, wall_time_s=time.perf_counter() - start,
            inner_half_width=0.0, timed_out=False, eigenvalues=eigenvalues,
            limited_by=(
                f"the goal: its linearisation's spectral radius is {radius:.6g} > 1 (lambda T "
                "outside (0, 2)), so it is not asymptotically stable"
                if radius > 1.0 + MARGINAL_TOLERANCE
                else "the goal: its linearisation's spectral radius is 1 (lambda T at 0 or 2): "
                "marginal, no quadratic Lyapunov function exists and the linearisation decides "
                "nothing"
            ),
            scenario_config=scenario,
            goal_joints=tuple(float(v) for v in step_model(scenario).q_star)
            if scenario.is_scara else None,
        )  # fmt: skip
    Q, q_name = lyapunov_weight(scenario, lyapunov)
    P = scipy.linalg.solve_discrete_lyapunov(A.T, Q)
    P = 0.5 * (P + P.T)
    P = P / np.linalg.eigvalsh(P)[-1]
    L = np.linalg.cholesky(P)
    M = np.linalg.inv(L.T)
    model = step_model(scenario, M, verified_inverse(M))
    decreases = FloatDecrease(scenario, M)
    sampled = sampled_level(decreases)
    A_z = np.linalg.solve(M, A @ M)
    kappa = float(np.linalg.eigvalsh(np.eye(len(A)) - A_z.T @ A_z)[0])
    seeds = {"taylor2": Quadratic, "affine": Affine}[method]
    options = dict(
        float_decreases=decreases,
        seeds=seeds,
        time_budget_s=time_budget_s - (time.perf_counter() - start),
        max_boxes=max_boxes,
        min_half_width=min_half_width,
        chunk=chunk,
        progress=progress,
    )
    rho_start = sampled if level is None else float(level)
    if workers > 1:
        from pydrake.common.yaml import yaml_dump_typed

        from drake_ibvs.stability.basins import study_executor

        M_inverse = model.M_inverse
        spec = (yaml_dump_typed(scenario), M, M_inverse.lo, M_inverse.hi, kappa, seeds.__name__)
        with study_executor(workers) as pool:

            def evaluate(parts):
                futures = [pool.submit(evaluate_in_worker, spec, lo, hi) for lo, hi in parts]
                return [f.result() for f in futures]

            result = search(model, rho_start, evaluate=evaluate, parallel=workers, **options)
    else:
        evaluate = BoxEvaluator(model, kappa, seeds)
        result = search(model, rho_start, evaluate=evaluate, **options)
    return Certificate(
        scenario=scenario.name,
        jacobian=scenario.jacobian_kind.value,
        robot=scenario.robot_kind.value,
        chart=CHART_SCARA if scenario.is_scara else CHART,
        method=method,
        lyapunov=q_name,
        P=np.linalg.inv(M @ M.T),
        M=M,
        rho=result.rho,
        sampled_rho=sampled,
        boxes_checked=result.boxes_checked,
        boxes_passed=result.boxes_passed,
        wall_time_s=time.perf_counter() - start,
        inner_half_width=result.inner_half_width,
        limited_by=result.limited_by,
        timed_out=result.timed_out,
        eigenvalues=eigenvalues,
        scenario_config=scenario,
        goal_joints=tuple(float(v) for v in model.q_star) if scenario.is_scara else None,
    )


def _check_against_linearize(scenario, eigenvalues) -> None:
    """The chart's eigenvalues equal ``linearize``'s (the free camera's less its quaternion-norm
    0; the SCARA's state is q itself), or raise."""
    from drake_ibvs.stability.linearization import linearize

    theirs = np.sort_complex(linearize(scenario).eigenvalues)
    if not scenario.is_scara:
        theirs = theirs[np.argsort(np.abs(theirs))][1:]  # drop the norm mode (0)
    ours = np.array(eigenvalues)
    if not np.allclose(np.sort_complex(theirs), np.sort_complex(ours), atol=1e-7):
        raise CertificationError(
            f"the chart's linearisation {ours} disagrees with linearize's {np.sort_complex(theirs)}"
        )


__all__ = [
    "CHART",
    "CertificationError",
    "CHART_SCARA",
    "Certificate",
    "certify",
    "check_supported",
    "chart_to_pose_vectors",
    "float_step",
    "pose_vectors_to_chart",
    "step_model",
]
