"""The Lyapunov function's pieces for ``certify``: the chart's step maps (float and validated), its
linearisation at the goal, the weight Q of the Lyapunov equation (``LYAPUNOV_WEIGHTS``), an
enclosure of M^-1 (``verified_inverse``), and the level at which sampling first finds V not
decreasing (``sampled_level``), where the search starts. ``CertificationError`` (defined in
``certify_errors``): the proof's own machinery failed.
"""

import dataclasses

import numpy as np

from drake_ibvs.conventions import Robot
from drake_ibvs.scenarios import Scenario
from drake_ibvs.stability.certify_errors import CertificationError
from drake_ibvs.stability.certify_interval import Interval, Jet, down, up
from drake_ibvs.stability.certify_latency import (
    FloatScaraLatencyStep,
    LatencySearchModel,
    ScaraLatencyModel,
    has_latency_states,
    held_weight,
    without_latency,
)
from drake_ibvs.stability.certify_linalg import row_sums_upper
from drake_ibvs.stability.certify_model import FloatStep, FreeCameraModel, pose_vectors_to_chart
from drake_ibvs.stability.certify_scara import FloatScaraStep, ScaraModel, goal_joints
from drake_ibvs.stability.certify_scara import states_to_pose_vectors as scara_states_to_pose

LYAPUNOV_WEIGHTS = ("blend", "depth", "identity", "image")


def float_step(scenario: Scenario):
    """The float step map of the scenario's chart (``FloatStep``, ``FloatScaraStep`` or, with
    a latency, ``FloatScaraLatencyStep``)."""
    if has_latency_states(scenario):
        return FloatScaraLatencyStep(scenario)
    return FloatScaraStep(scenario) if scenario.is_scara else FloatStep(scenario)


def step_model(scenario: Scenario, M=None, M_inverse=None):
    """The validated step map of the scenario's chart (``FreeCameraModel``, ``ScaraModel`` or,
    with a latency, ``ScaraLatencyModel``)."""
    if has_latency_states(scenario):
        return ScaraLatencyModel(scenario, M, M_inverse)
    model = ScaraModel if scenario.is_scara else FreeCameraModel
    return model(scenario, M, M_inverse)


def search_model(scenario: Scenario, M, M_inverse):
    """What the branch and bound checks: ``step_model``'s map, or with the SCARA's latency the
    4-D ``LatencySearchModel`` (the held command's states eliminated by a completed square)."""
    if has_latency_states(scenario):
        return LatencySearchModel(scenario, M, M_inverse)
    return step_model(scenario, M, M_inverse)


def state_dimension(scenario: Scenario) -> int:
    """The chart's dimension: 6 (free camera), 4 (kinematic SCARA), 8 (with its latency)."""
    return (2 * 4 if has_latency_states(scenario) else 4) if scenario.is_scara else 6


def chart_linearization(model) -> np.ndarray:
    """dF/dx at the goal (n, n) in the chart, by interval jets at the goal (a thin box)."""
    zero = np.zeros((1, model.dim))
    evaluation = model.step(Jet.seeds(zero, zero))
    D = evaluation.z_next.d
    return D.mid[0]


def lyapunov_weight(scenario: Scenario, lyapunov) -> tuple:
    """(Q (n, n), its name) for the Lyapunov equation (n = 6, or 4 for the SCARA: the free
    camera's named Qs pulled back to the joints, ``K^T Q K``, ``scara_chart_derivative``; 8 with
    its latency: the joints' named Q and the held command's, ``held_weight``)."""
    n = state_dimension(scenario)
    if has_latency_states(scenario) and isinstance(lyapunov, str):
        Q_e, name = lyapunov_weight(without_latency(scenario), lyapunov)
        return held_weight(scenario, Q_e), name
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
