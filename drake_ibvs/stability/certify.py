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

- Chart (``CHART``): ``x = (p_C*C, 2 q_v)`` of the camera's pose relative to the goal (see
  ``certify_model``); the free camera, 6 states.
- V: ``P`` solves the discrete Lyapunov equation ``A^T P A - P = -Q`` of the linearisation in the
  chart (``scipy.linalg.solve_discrete_lyapunov``; A is checked against ``linearize``). Q is a
  choice (``lyapunov``): ``depth`` (translations over the mean goal depth, rotations in rad),
  ``image`` (the law's Jacobian at the goal, ``J*^T J*``: V about the image error's square),
  ``blend`` (their sum, each scaled to a unit largest eigenvalue; the default: the largest
  certificates of the paper's cases), ``identity``, or a matrix. At the goal A = (1 - lambda T) I
  for every exact-Jacobian loop, so every Q gives a Lyapunov function of the linearisation; Q
  only shapes the ellipsoid.
- Proof: validated numerics on the true step map (``certify_model``), by branch and bound over the
  ellipsoid in coordinates where V is round (``certify_search``): intervals with outward rounding
  and interval jets (``certify_interval``, ``certify_linalg``, ``certify_series``), second-order
  Taylor models over boxes (``certify_quadratic``, the default method ``taylor2``) or affine forms
  (``certify_affine``, ``affine``).

A sampled check is not a certificate; the tests sample anyway (runs from the certified set's
boundary converge; points where the loop fails are never inside).
"""

import dataclasses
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
from drake_ibvs.stability.certify_search import BoxEvaluator, evaluate_in_worker, search

CHART = (
    "x = (p_C*C [m], 2 q_v [rad to first order]): the camera's pose relative to the goal, "
    "X_C*C = X_WC*^-1 X_WC (the scenario's initial_error X_err), as its translation and twice "
    "the vector part of its unit quaternion with q_w > 0 (2 sin(theta/2) n)"
)
METHODS = ("taylor2", "affine")  # second-order Taylor models (default), affine forms
LYAPUNOV_WEIGHTS = ("blend", "depth", "identity", "image")


@dataclasses.dataclass(frozen=True, eq=False)
class Certificate:
    """A certified inner estimate of the goal's region of attraction: ``{x : V(x) <= rho}``.

    ``V(x) = |M^-1 x|^2`` in the chart ``chart`` (``P = M^-T M^-1``, reported to rounding); for
    every x with ``0 < V(x) <= rho`` the loop is defined at x and ``V(F(x)) < V(x)``.

    Attributes:
        scenario, jacobian, robot: what was certified.
        chart: the state coordinates (``CHART``).
        method: how (``METHODS``).
        lyapunov: the Lyapunov equation's right-hand side Q (a name, or "matrix").
        P: (6, 6) the Lyapunov matrix.
        M: (6, 6) float, ``x = M z`` (V(x) = |z|^2).
        rho: the certified level.
        sampled_rho: the level at which sampling (rays from the goal, float step map) first
            finds V not decreasing or the loop failing: no certificate of this V can exceed it.
        boxes_checked, boxes_passed: the branch and bound's boxes.
        wall_time_s: the whole certification (s).
        inner_half_width: the cube around the goal (z units) certified by the inner checks.
        limited_by: what set rho.
        timed_out: whether the time budget ended the search.
        eigenvalues: the linearisation's eigenvalues in the chart.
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

    def V(self, x) -> np.ndarray:
        """V at chart states x (6,) or (B, 6)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        z = np.linalg.solve(self.M, x.T).T
        return np.sum(z * z, axis=1)

    def contains(self, x) -> np.ndarray:
        """Whether chart states x are in the certified set (float V, for checks)."""
        return self.V(x) <= self.rho

    def contains_error(self, X_err) -> bool:
        """Whether the initial error X_err (a RigidTransform, as ``initial_error``) is inside."""
        from drake_ibvs.geometry import pose_vector

        return bool(self.contains(pose_vectors_to_chart(pose_vector(X_err)))[0])

    def boundary(self, n: int, seed: int = 0) -> np.ndarray:
        """n chart states on the certified ellipsoid's boundary (V = rho), random directions."""
        u = np.random.default_rng(seed).normal(size=(n, 6))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        return (math.sqrt(self.rho) * u) @ self.M.T

    # ---- sizes -------------------------------------------------------------------------------

    @property
    def semi_axes(self) -> list:
        """The ellipsoid's principal semi-axes, longest first: each a dict of its length in
        chart units, its translation (m) and rotation (deg) parts."""
        lam, vec = np.linalg.eigh(self.P)
        out = []
        for i in range(6):
            axis = vec[:, i] * math.sqrt(self.rho / lam[i])
            out.append(
                {
                    "length": float(np.linalg.norm(axis)),
                    "translation_m": float(np.linalg.norm(axis[:3])),
                    "rotation_deg": _angle_deg(np.linalg.norm(axis[3:])),
                    "direction": [float(v) for v in vec[:, i]],
                }
            )
        return out

    @property
    def extents(self) -> dict:
        """The ellipsoid's half-widths along each chart coordinate: the largest |x_i| in it
        (x, y, z in m; rotations about x, y, z in deg)."""
        w = np.sqrt(self.rho * np.diag(np.linalg.inv(self.P)))
        return {
            "translation_m": [float(v) for v in w[:3]],
            "rotation_deg": [_angle_deg(v) for v in w[3:]],
        }

    @property
    def translation_radius_m(self) -> float:
        """The largest r: every pure translation of norm <= r (no rotation) is inside."""
        return float(math.sqrt(self.rho / np.linalg.eigvalsh(self.P[:3, :3])[-1]))

    @property
    def rotation_radius_deg(self) -> float:
        """The largest angle: every pure rotation (about C's origin) up to it is inside."""
        return _angle_deg(math.sqrt(self.rho / np.linalg.eigvalsh(self.P[3:, 3:])[-1]))

    @property
    def joint_radii(self) -> tuple:
        """(r_t in m, theta in deg): every error with |p| <= r_t and rotation <= theta together
        is inside (the pure radii scaled by one common factor)."""
        r_t = math.sqrt(self.rho / np.linalg.eigvalsh(self.P[:3, :3])[-1])
        r_w = math.sqrt(self.rho / np.linalg.eigvalsh(self.P[3:, 3:])[-1])
        cross = np.linalg.norm(self.P[:3, 3:], 2)
        s = math.sqrt(self.rho / (2 * self.rho + 2 * r_t * r_w * cross))
        return s * r_t, _angle_deg(s * r_w)

    def to_dict(self) -> dict:
        """JSON-ready."""
        r_t, theta = self.joint_radii
        return {
            "scenario": self.scenario,
            "jacobian": self.jacobian,
            "robot": self.robot,
            "chart": self.chart,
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
            "joint_radii": {"translation_m": r_t, "rotation_deg": theta},
        }


def _angle_deg(chart_norm) -> float:
    """The rotation angle (deg) of a chart rotation part of norm |2 q_v| = 2 sin(theta / 2)."""
    return float(math.degrees(2.0 * math.asin(min(float(chart_norm) / 2.0, 1.0))))


# ---- what is supported -------------------------------------------------------------------------


def check_supported(scenario: Scenario) -> None:
    """Raises ValueError, naming the field, for what ``certify`` does not support."""
    if scenario.vision_kind is not Vision.GEOMETRIC:
        raise ValueError("vision: rendered images have no closed-form step map; use geometric")
    if scenario.robot_kind is not Robot.FREE_CAMERA:
        raise ValueError(
            f"robot: {scenario.robot} is not supported (the free camera only; the SCARA's "
            "certificate is not implemented)"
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
            "controller.latency: the held command's 6 states are not supported (latency 0 only)"
        )
    if scenario.measurement.is_active:
        raise ValueError(
            "measurement: noise, rounding and dropped frames are a disturbance, not dynamics: "
            "certify the scenario without its measurement section"
        )


# ---- the pieces --------------------------------------------------------------------------------


def chart_linearization(model: FreeCameraModel) -> np.ndarray:
    """dF/dx at the goal (6, 6) in the chart, by interval jets at the goal (a thin box)."""
    zero = np.zeros((1, 6))
    evaluation = model.step(Jet.seeds(zero, zero))
    D = evaluation.z_next.d
    return D.mid[0]


def lyapunov_weight(scenario: Scenario, lyapunov) -> tuple:
    """(Q (6, 6), its name) for the Lyapunov equation."""
    if not isinstance(lyapunov, str):
        Q = np.asarray(lyapunov, dtype=float)
        if Q.shape != (6, 6) or not np.all(np.linalg.eigvalsh(0.5 * (Q + Q.T)) > 0):
            raise ValueError("lyapunov: a matrix must be 6 x 6, symmetric positive definite")
        return 0.5 * (Q + Q.T), "matrix"
    if lyapunov == "identity":
        return np.eye(6), lyapunov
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
    raise ValueError(f"lyapunov: one of {LYAPUNOV_WEIGHTS} or a 6 x 6 matrix (got {lyapunov!r})")


def verified_inverse(M: np.ndarray) -> Interval:
    """An interval matrix enclosing M^-1 (M float, well conditioned): X = inv(M) and
    ``R = I - X M`` with ||R||_inf = delta < 1 give ``|M^-1 - X| <= delta / (1 - delta) ||X||``."""
    X = np.linalg.inv(M)
    R = np.eye(len(M)) - _interval_matmul(Interval(X), Interval(M))
    delta = float(row_sums_upper(R).max())
    if not delta < 0.5:
        raise ValueError("the Lyapunov matrix is too ill-conditioned to invert with a proof")
    norm_X = float(row_sums_upper(Interval(X)).max())
    eps = float(up(up(delta / down(1.0 - delta)) * norm_X))
    return Interval(down(X - eps), up(X + eps))


def _interval_matmul(A: Interval, B: Interval) -> Interval:
    return (A[:, :, None] * B[None, :, :]).sum(1)


class FloatDecrease:
    """Whether the float step map decreases V and the loop runs on, at z states (B, 6)."""

    def __init__(self, scenario, M):
        self.step = FloatStep(scenario)
        self.M = M

    def __call__(self, z) -> np.ndarray:
        z = np.atleast_2d(z)
        x = z @ self.M.T
        chart = np.sum(x[:, 3:] ** 2, axis=1) < 4.0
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
    u = np.random.default_rng(seed).normal(size=(directions, 6))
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
        scenario: a validated geometric free-camera scenario, constant gain, no latency, no
            measurement model (``check_supported``).
        method: ``taylor2`` (second-order Taylor models over the boxes) or ``affine`` (first
            order: sound, far more conservative).
        time_budget_s: the search's wall-time budget (s); when it ends, rho is lowered below
            every box still unproved.
        lyapunov: Q of the Lyapunov equation (``lyapunov_weight``).
        level: the level to start the search from (default: the sampled level).
        min_half_width: the smallest box the search bisects (z units; default relative).
        chunk: boxes per vectorised evaluation.
        workers: processes that check boxes (a local pool for more than 1).
        check_linearization: compare the chart's linearisation with ``linearize``'s.
        progress: None or a function of (rho, boxes checked, boxes pending).

    Raises:
        ValueError: an unsupported field (``check_supported``), an unknown method or Q.
    """
    start = time.perf_counter()
    validate(scenario)
    check_supported(scenario)
    if method not in METHODS:
        raise ValueError(f"method: one of {METHODS} (got {method!r})")
    A = chart_linearization(FreeCameraModel(scenario))
    eigenvalues = tuple(np.sort_complex(np.linalg.eigvals(A)))
    if check_linearization:
        _check_against_linearize(scenario, eigenvalues)
    if not np.max(np.abs(eigenvalues)) < 1.0:
        raise ValueError("controller.gain: the loop is not stable at the goal (lambda T >= 2)")
    Q, q_name = lyapunov_weight(scenario, lyapunov)
    P = scipy.linalg.solve_discrete_lyapunov(A.T, Q)
    P = 0.5 * (P + P.T)
    P = P / np.linalg.eigvalsh(P)[-1]
    L = np.linalg.cholesky(P)
    M = np.linalg.inv(L.T)
    model = FreeCameraModel(scenario, M, verified_inverse(M))
    decreases = FloatDecrease(scenario, M)
    sampled = sampled_level(decreases)
    A_z = np.linalg.solve(M, A @ M)
    kappa = float(np.linalg.eigvalsh(np.eye(6) - A_z.T @ A_z)[0])
    seeds = {"taylor2": Quadratic, "affine": Affine}[method]
    options = dict(
        float_decreases=decreases,
        seeds=seeds,
        time_budget_s=time_budget_s - (time.perf_counter() - start),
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
        chart=CHART,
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
    )


def _check_against_linearize(scenario, eigenvalues) -> None:
    """The chart's eigenvalues equal ``linearize``'s (less its quaternion-norm 0), or raise."""
    from drake_ibvs.stability.linearization import linearize

    theirs = np.sort_complex(linearize(scenario).eigenvalues)
    theirs = theirs[np.argsort(np.abs(theirs))][1:]  # drop the norm mode (0)
    ours = np.array(eigenvalues)
    if not np.allclose(np.sort_complex(theirs), np.sort_complex(ours), atol=1e-7):
        raise RuntimeError(
            f"the chart's linearisation {ours} disagrees with linearize's {np.sort_complex(theirs)}"
        )


__all__ = [
    "CHART",
    "Certificate",
    "certify",
    "check_supported",
    "chart_to_pose_vectors",
    "pose_vectors_to_chart",
]
