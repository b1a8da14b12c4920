"""The kinematic SCARA's 50 ms step map with its latency states, for ``certify`` (issue 18): the
joint errors and the held joint command, 8 states.

With a latency tau in (0, T] the command qdot[k] computed from the image at t_k acts from
t_k + tau, the previous one before that (``laws.holds.joint_step``, ``JointIntegrator``)::

    q[k+1] = q[k] + tau qdot[k-1] + (T - tau) qdot[k]        (tau = T: q[k] + T qdot[k-1])

so the loop's state is ``x = (e, w)``: ``e = q - q*`` (rad, rad, m, rad; ``certify_scara``'s
chart) and ``w = qdot[k-1]``, the held command (rad/s, rad/s, m/s, rad/s), with the step

    F(e, w) = (e + tau w + (T - tau) u(e), u(e))

where ``u(e)`` is the arm law's joint command from the image at q* + e: exactly
``ScaraModel.joint_rates`` (the same code, not a copy). F is affine in w. ``T - tau`` is the
float difference the loop computes (``joint_step``).

The step is valid on a box where everything ``ScaraModel`` checks holds at e and u(e) (the
series' domain, e within the position limits, the IBVS law's conditions, the arm's rank, the
velocity limits, the robot controller's own prediction ``e + T u`` within the position limits so
that it stops no joint) and the joints are within their position limits at the breakpoint
``e + tau w`` and at the next joints ``e+``: the joint path over the period is the two straight
segments e -> e + tau w -> e+, inside the (convex) limit box when their ends are.

V: ``|M^-1 x|^2`` with M lower triangular (``lyapunov_factor``), so ``x = M z``, ``z = (zeta,
y)``, gives ``e = M_ee zeta`` and ``w = M_we zeta + M_ww y``. The default weight is modal
(``held_weight``): with K = du/de = kappa I at the goal (every exact Jacobian and calibration),
P is a Kronecker product ``P2 (x) P_e``, the loop's two poles per joint weighed alike for every
joint, so the search's linear part is a multiple of the identity as in the 4-D chart.

Proof: the held command enters affinely, so it is eliminated exactly instead of searched over
(an 8-D branch and bound needs the square of the 4-D one's boxes). With ``a(zeta) = G(zeta, 0)``,
the step from y = 0 (``ScaraModel.joint_rates`` at e = M_ee zeta), and ``C = M^-1 [tau M_ww;
0]``, the step in z is exactly ``G(zeta, y) = a(zeta) + C y``, and for a float B with ``[[B^T B
- I, -C], [-C^T, I - C^T C]]`` positive definite for every C in its enclosure (proved by
interval arithmetic: ``LatencySearchModel``)

    |G(zeta, y)|^2 - |z|^2 = |a + C y|^2 - |y|^2 - |zeta|^2 <= |B a(zeta)|^2 - |zeta|^2

for every y (the completed square; B is ``(I - C C^T)^(-1/2)`` inflated by 1e-6). The branch and
bound then proves ``|B a(zeta)| < |zeta|`` over 4-D boxes of zeta, by the same search and box
checks as the other charts, with the loop's validity checked on each box's whole fibre: the
conditions on e and u(e) over the box, those on w (the breakpoint and the next joints) for every
``|y|^2 <= level_cap - |zeta|^2``, ``level_cap`` the level at which the e-ellipsoid first touches
a joint's position limit (the search starts at most there, so every certified level is below
it). Every z with ``0 < |z|^2 <= rho`` has ``|zeta|^2 <= rho`` (|z|^2 = |zeta|^2 + |y|^2), so
``|G(z)| < |z|`` there (and for zeta = 0, ``|C y| < |y|`` by the same positive definiteness).

What is proved is the 8-D set ``{V(e, w) <= rho}``; every simulated run starts with a zero held
command (the loop's default state), so the camera pose radii are those of the slice at rest,
``{V(e, 0) <= rho}`` (``rest_slice_model``), and the sampled runs start there
(``rest_states``); ``run_held_starts`` runs the loop from held commands w != 0 as well.
"""

import dataclasses

import numpy as np

from drake_ibvs.conventions import Status
from drake_ibvs.laws.holds import check_latency, joint_step
from drake_ibvs.stability.certify_errors import CertificationError
from drake_ibvs.stability.certify_interval import Interval, Jet, down, up
from drake_ibvs.stability.certify_linalg import certified_negative_definite, matvec, value
from drake_ibvs.stability.certify_model import StepEvaluation, evaluation
from drake_ibvs.stability.certify_quadratic import stack_any
from drake_ibvs.stability.certify_scara import STATE_NAMES as JOINT_STATE_NAMES
from drake_ibvs.stability.certify_scara import FloatScaraStep, ScaraModel

STATE_NAMES = (*JOINT_STATE_NAMES, "w1 [rad/s]", "w2 [rad/s]", "w3 [m/s]", "w4 [rad/s]")
JOINTS = 4


def has_latency_states(scenario) -> bool:
    """Whether the scenario's certified state includes the held command: a SCARA with a
    latency (``certify`` supports the kinematic one)."""
    return bool(scenario.is_scara and scenario.latency > 0.0)


def without_latency(scenario):
    """The same scenario with latency 0 (the joint chart's pieces: q*, the law's weights)."""
    controller = dataclasses.replace(scenario.controller, latency=0.0, latency_periods=0)
    return dataclasses.replace(scenario, controller=controller)


# ---- the validated step ----------------------------------------------------------------------


class ScaraLatencyModel:
    """The step map of a kinematic SCARA loop with a latency in ``z`` coordinates,
    ``(e, w) = M z`` (see the module).

    Args:
        scenario: a validated ``scara_kinematic`` scenario with 0 < latency <= period.
        M: (8, 8) float, x = M z.
        M_inverse: (8, 8) Interval enclosing M^-1.
    """

    dim = 2 * JOINTS

    def __init__(self, scenario, M=None, M_inverse=None):
        self.scenario = scenario
        self.joints = ScaraModel(scenario)  # u(e): the camera, the IBVS law and the arm law
        self.q_star = self.joints.q_star
        self.period, self.latency = check_latency(scenario.controller.period, scenario.latency)
        if not self.latency > 0.0:
            raise ValueError("ScaraLatencyModel: a latency in (0, period] (else ScaraModel)")
        self.gap = self.period - self.latency  # T - tau, as joint_step computes it
        n = self.dim
        self.M = np.eye(n) if M is None else np.asarray(M, float)
        self.M_inverse = Interval(np.eye(n)) if M_inverse is None else M_inverse

    def step(self, z) -> StepEvaluation:
        """The step map over boxes z (B, 8): Intervals, Jets, affine forms or Taylor models."""
        x = matvec(self.M, z)
        e = [x[:, i] for i in range(JOINTS)]
        w = [x[:, JOINTS + i] for i in range(JOINTS)]
        qdot, checks, error = self.joints.joint_rates(x[:, :JOINTS])
        breakpoint_ = [e[i] + self.latency * w[i] for i in range(JOINTS)]
        if self.gap > 0.0:
            e_next = [breakpoint_[i] + self.gap * qdot[i] for i in range(JOINTS)]
        else:  # tau = T: the new command waits for the next period
            e_next = breakpoint_
        z_next = matvec(self.M_inverse, stack_any([*e_next, *qdot], 1))
        checks = [*checks, *held_command_checks(self.joints, breakpoint_, e_next)]
        return evaluation(z_next, checks, error)


def held_command_checks(joints, breakpoint_, e_next) -> list:
    """The checks the held command adds: the joints within their position limits at the
    breakpoint e + tau w and at the next joints (``joints``: the ``ScaraModel``)."""
    return [
        (
            "the joints at the held command's end, e + tau w, at a position limit",
            joints._within_limits(breakpoint_),
        ),
        (
            "the next joints, e + tau w + (T - tau) u, at a position limit",
            joints._within_limits(e_next),
        ),
    ]


def modes(A, tolerance=1e-9):
    """``(kappa, (mu_slow, mu_fast))`` of a linearisation A (8, 8) of this form whose
    ``K = du/de`` (its lower-left block) is ``kappa I`` (every exact Jacobian and calibration at
    the goal: ``kappa = -lambda``) with two real, distinct, nonzero poles per joint, the roots of
    ``mu^2 - (1 + (T - tau) kappa) mu - tau kappa = 0``, the slow one first; else None.

    Each pole's eigenspace is ``E(mu) = {(a, kappa a / mu)}``: A acts on it as ``mu I``."""
    A = np.asarray(A, dtype=float)
    K = A[JOINTS:, :JOINTS]
    kappa = float(np.trace(K)) / JOINTS
    if not np.all(np.abs(K - kappa * np.eye(JOINTS)) <= tolerance * max(1.0, abs(kappa))):
        return None
    b, tau_kappa = float(A[0, 0]), float(A[0, JOINTS]) * kappa
    disc = b * b + 4.0 * tau_kappa
    if not disc > tolerance or tau_kappa == 0.0:
        return None
    roots = sorted([0.5 * (b + np.sqrt(disc)), 0.5 * (b - np.sqrt(disc))], key=abs, reverse=True)
    return kappa, tuple(float(mu) for mu in roots)


def _eigenspace(kappa, mu) -> np.ndarray:
    """E(mu) (8, 4): the columns (a, kappa a / mu) for the unit vectors a."""
    return np.vstack([np.eye(JOINTS), (kappa / mu) * np.eye(JOINTS)])


def held_weight(scenario, Q_e) -> np.ndarray:
    """Q (8, 8) of the Lyapunov equation from the joints' named weight Q_e (4, 4)
    (``lyapunov_weight`` without latency).

    Modal (when ``modes`` applies to the linearisation, K = kappa I): V is ``|y_s|^2 + |y_f|^2``
    in the coordinates of ``x = E(mu_s) M_e y_s + c E(mu_f) M_e y_f`` (``e^T Q_e e = |M_e^-1
    e|^2``, ``c = sqrt(|mu_f / mu_s|)``): each pole's mode weighed by Q_e in its joint part, the
    fast mode's scaled by c; Q = P - A^T P A for that P, a Kronecker product ``P2 (x) P_e``
    (every joint alike). Measured on the paper's experiment it gives the largest slice at rest
    of the weights tried (``blockdiag(Q_e, s T^2 Q_e)`` for s = 1/4 to 16: 43 % to 96 % of its
    translation radius). Otherwise ``blockdiag(Q_e, T^2 Q_e)``: w weighed as the joint
    displacement T w it makes in one period."""
    Q_e = 0.5 * (np.asarray(Q_e, dtype=float) + np.asarray(Q_e, dtype=float).T)
    A = closed_form_linearization(scenario)
    found = modes(A)
    if found is None:
        Q = np.zeros((2 * JOINTS, 2 * JOINTS))
        Q[:JOINTS, :JOINTS] = Q_e
        Q[JOINTS:, JOINTS:] = float(scenario.controller.period) ** 2 * Q_e
        return Q
    kappa, (slow, fast) = found
    M_e = np.linalg.inv(np.linalg.cholesky(Q_e).T)
    c = np.sqrt(abs(fast / slow))
    M = np.hstack([_eigenspace(kappa, slow) @ M_e, c * _eigenspace(kappa, fast) @ M_e])
    M_inverse = np.linalg.inv(M)
    P = M_inverse.T @ M_inverse
    Q = P - A.T @ P @ A
    return 0.5 * (Q + Q.T)


def lyapunov_factor(P) -> np.ndarray:
    """M (8, 8) with ``M M^T = P^-1``, lower triangular (the Cholesky factor of P^-1): e =
    M_ee zeta depends on z's first four coordinates only, as ``LatencySearchModel`` needs (any
    factor gives the same V(x) = |M^-1 x|^2 = x^T P x). For P a Kronecker product ``P2 (x)
    P_e`` (``held_weight``'s, with K = kappa I) it is ``L2 (x) L_e``: every joint alike."""
    P = 0.5 * (P + P.T)
    return np.linalg.cholesky(np.linalg.inv(P))


def closed_form_linearization(scenario) -> np.ndarray:
    """``[[I + (T - tau) K, tau I], [K, 0]]`` (8, 8), K = du/de at the goal by interval jets of
    ``ScaraModel.joint_rates`` (the midpoints)."""
    model = ScaraModel(scenario)
    zero = np.zeros((1, JOINTS))
    qdot, _, _ = model.joint_rates(Jet.seeds(zero, zero))
    K = np.array([v.d.mid[0] for v in qdot])
    T, tau = check_latency(scenario.controller.period, scenario.latency)
    eye = np.eye(JOINTS)
    return np.block([[eye + (T - tau) * K, tau * eye], [K, np.zeros((JOINTS, JOINTS))]])


# ---- the search over the joints' coordinates ----------------------------------------------


def _interval_matmul(A: Interval, B: Interval) -> Interval:
    return (A[:, :, None] * B[None, :, :]).sum(1)


class LatencySearchModel:
    """What the branch and bound checks for the 8-D loop, over 4-D boxes (see the module's
    "Proof"): ``G~(zeta) = B a(zeta)``, ``a(zeta) = G(zeta, 0)`` the step from y = 0, with its
    validity on the whole fibre ``{(zeta, y) : |y|^2 <= level_cap - |zeta|^2}``.

    Args:
        scenario: a validated ``scara_kinematic`` scenario with 0 < latency <= period.
        M: (8, 8) float, x = M z, its upper-right block exactly 0 (e = M_ee zeta).
        M_inverse: (8, 8) Interval enclosing M^-1.

    Attributes:
        level_cap: the largest level it is valid for (a search must start at most there):
            where the e-ellipsoid ``{M_ee zeta : |zeta|^2 <= level_cap}`` first touches a joint's
            position limit.
        kappa: ``1 - ||A~||^2`` of G~'s linearisation A~ at 0 (the search's margin).

    Raises:
        CertificationError: M's upper-right block is not 0, or the completed square's matrix is
            not proved positive definite.
    """

    dim = JOINTS

    def __init__(self, scenario, M, M_inverse):
        self.scenario = scenario
        self.M = np.asarray(M, dtype=float)
        self.M_inverse = M_inverse
        if np.any(self.M[:JOINTS, JOINTS:]):
            raise CertificationError("the latency chart's M must have e = M_ee zeta (block 0)")
        self.joints = ScaraModel(scenario)
        self.q_star = self.joints.q_star
        self.period, self.latency = check_latency(scenario.controller.period, scenario.latency)
        self.gap = self.period - self.latency  # T - tau, as joint_step computes it
        self.M_ee, self.M_we = self.M[:JOINTS, :JOINTS], self.M[JOINTS:, :JOINTS]
        M_ww = self.M[JOINTS:, JOINTS:]
        # C = M^-1 [tau M_ww; 0]: G(zeta, y) = a(zeta) + C y.
        held = np.vstack([M_ww, np.zeros((JOINTS, JOINTS))])
        C = _interval_matmul(M_inverse, Interval(held)) * self.latency
        # B: B^T B = (1 + 1e-6)^2 (I - C C^T)^-1 for C's midpoint; then, for every C in the
        # enclosure, [[B^T B - I, -C], [-C^T, I - C^T C]] is proved positive definite, which is
        # |a + C y|^2 - |y|^2 <= |B a|^2 for all a, y.
        C0 = C.mid
        lam, vec = np.linalg.eigh(np.eye(2 * JOINTS) - C0 @ C0.T)
        if not lam[0] > 0.0:
            raise CertificationError("the held command's linear map is not a contraction in V")
        self.B = (1.0 + 1e-6) * (vec / np.sqrt(lam)) @ vec.T
        BI = Interval(self.B)
        n = 2 * JOINTS
        top = _interval_matmul(BI.swapaxes(0, 1), BI) - Interval(np.eye(n))
        corner = Interval(np.eye(JOINTS)) - _interval_matmul(C.swapaxes(0, 1), C)
        S = _block(top, -C, -C.swapaxes(0, 1), corner)
        if not bool(certified_negative_definite(-S)):
            raise CertificationError(
                "the completed square over the held command was not proved (B^T B too small)"
            )
        # The level cap: |e_i| <= sqrt(level) |row_i(M_ee)| reaches the nearest limit of joint i.
        limits = self.joints.limits
        gaps = np.minimum(self.q_star - limits.lower, limits.upper - self.q_star)
        rows = np.sum(self.M_ee**2, axis=1)
        self.level_cap = float(np.min(gaps**2 / rows))
        self.w_rows = Interval(M_ww).square().sum(1).sqrt().hi  # |row_i(M_ww)| (upper)
        zero = np.zeros((1, JOINTS))
        A = self.step(Jet.seeds(zero, zero)).z_next.d.mid[0]
        self.kappa = float(np.linalg.eigvalsh(np.eye(JOINTS) - A.T @ A)[0])

    def _spread(self, zeta) -> Interval:
        """|M_ww y|_i for |y|^2 <= level_cap - |zeta|^2 over each box (B, 4): intervals."""
        box = value(zeta)
        gap = np.where(box.lo > 0, box.lo, np.where(box.hi < 0, -box.hi, 0.0))
        d2 = down(np.sum(down(gap * gap), axis=-1) * (1 - 2.0**-40))  # min |zeta|^2 (lower)
        r = up(np.sqrt(up(np.maximum(self.level_cap - d2, 0.0) * (1 + 2.0**-40))))
        s = up(r[:, None] * self.w_rows[None, :] * (1 + 2.0**-40))
        return Interval(-s, s)

    def step(self, zeta) -> StepEvaluation:
        """G~ over boxes zeta (B, 4) with the checks on their whole fibres."""
        e = matvec(self.M_ee, zeta)
        w0 = matvec(self.M_we, zeta)
        qdot, checks, error = self.joints.joint_rates(e)
        start = [e[:, i] + self.latency * w0[:, i] for i in range(JOINTS)]  # e + tau w at y = 0
        if self.gap > 0.0:
            nxt = [start[i] + self.gap * qdot[i] for i in range(JOINTS)]
        else:  # tau = T: the new command waits for the next period
            nxt = start
        a = matvec(self.M_inverse, stack_any([*nxt, *qdot], 1))
        z_next = matvec(self.B, a)
        spread = self._spread(zeta) * self.latency  # tau M_ww y
        widen = [value(v) + spread[:, i] for i, v in enumerate(start)]
        widen_next = [value(v) + spread[:, i] for i, v in enumerate(nxt)]
        checks = [*checks, *held_command_checks(self.joints, widen, widen_next)]
        return evaluation(z_next, checks, error)

    def float_decrease(self):
        """The float counterpart of ``step``'s proof: ``LatencyFloatDecrease``."""
        return LatencyFloatDecrease(self)


def _block(A, B, C, D) -> Interval:
    """[[A, B], [C, D]] of Intervals."""
    lo = np.block([[A.lo, B.lo], [C.lo, D.lo]])
    hi = np.block([[A.hi, B.hi], [C.hi, D.hi]])
    return Interval(lo, hi)


class LatencyFloatDecrease:
    """Whether ``|B a(zeta)| < |zeta|`` by the loop's own float step from (zeta, y = 0), the loop
    runs on there, and ``|zeta|^2 <= level_cap``, at zeta (B, 4): the search's counterexamples
    (of its criterion, which holds for every held command) and its sampled level."""

    def __init__(self, model: LatencySearchModel):
        self.model = model
        self.step = FloatScaraLatencyStep(model.scenario)
        self.M = np.eye(JOINTS)  # the search's coordinates: zeta

    def __call__(self, zeta) -> np.ndarray:
        m = self.model
        zeta = np.atleast_2d(zeta)
        z = np.concatenate([zeta, np.zeros_like(zeta)], axis=1)
        x_next, status = self.step(z @ m.M.T)
        g = np.linalg.solve(m.M, x_next.T).T @ m.B.T
        norm2 = np.sum(zeta**2, axis=1)
        with np.errstate(invalid="ignore"):
            smaller = np.sum(g**2, axis=1) < norm2
        return (status == 0) & smaller & (norm2 <= m.level_cap)


# ---- the float step ---------------------------------------------------------------------------


class FloatScaraLatencyStep:
    """The loop's step at states x = (e, w) (B, 8), by the loop's own laws
    (``FloatScaraStep.command``, ``laws.holds.joint_step`` with ``qdot_previous = w``):
    ``(x_next (B, 8), status (B,))``, status 0 where the loop runs on with its limits inactive
    (``JOINT_LIMIT`` also where the joints at ``e + tau w`` or the next joints are outside their
    position limits)."""

    def __init__(self, scenario):
        self.arm = FloatScaraStep(scenario)
        self.q_star = self.arm.q_star
        self.limits = self.arm.limits
        self.period, self.latency = check_latency(scenario.controller.period, scenario.latency)
        self._limit = float(Status.JOINT_LIMIT)

    def _inside(self, q):
        return np.all((q >= self.limits.lower) & (q <= self.limits.upper), axis=1)

    def __call__(self, x):
        x = np.atleast_2d(np.asarray(x, dtype=float))
        q, qdot, status = self.arm.command(x[:, :JOINTS])
        w = x[:, JOINTS:]
        q_next = joint_step(q, w, qdot, self.period, self.latency)
        inside = self._inside(q + self.latency * w) & self._inside(q_next)
        status = np.where((status == 0.0) & ~inside, self._limit, status)
        return np.concatenate([q_next - self.q_star, qdot], axis=1), status


# ---- the slice at rest ------------------------------------------------------------------------


def rest_slice_model(scenario, M, M_inverse) -> ScaraModel:
    """A joint-chart model of the certified set's slice at rest, ``{e : |M^-1 (e, 0)|^2 <=
    rho}``, for ``certify_scara``'s radii: its M_inverse the enclosure of M^-1's first four
    columns (8 x 4: ``|M^-1 (e, 0)| = |M^-1[:, :4] e|``, what the radii's proofs use), its M a
    float 4 x 4 factor of the slice's own matrix (only the radii's choice of a test ellipsoid
    uses it)."""
    P = np.linalg.inv(M @ M.T)
    P_ee = 0.5 * (P[:JOINTS, :JOINTS] + P[:JOINTS, :JOINTS].T)
    M_e = np.linalg.inv(np.linalg.cholesky(P_ee).T)
    model = ScaraModel(without_latency(scenario), M_e)
    model.M_inverse = M_inverse[:, :JOINTS]
    return model


def rest_states(certificate, n: int, seed: int = 0, boundary: bool = False) -> np.ndarray:
    """n states (B, 8) at rest (w = 0) drawn uniformly inside the slice ``{V(e, 0) <= rho}``
    (or on its boundary)."""
    P = certificate.P
    P_ee = 0.5 * (P[:JOINTS, :JOINTS] + P[:JOINTS, :JOINTS].T)
    M_e = np.linalg.inv(np.linalg.cholesky(P_ee).T)  # e = M_e y, V(e, 0) = |y|^2
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, JOINTS))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = 1.0 if boundary else rng.uniform(size=(n, 1)) ** (1.0 / JOINTS)
    e = (np.sqrt(certificate.rho) * r * u) @ M_e.T
    return np.concatenate([e, np.zeros((n, JOINTS))], axis=1)


# ---- runs from a held command -----------------------------------------------------------------


def run_held_starts(scenario, states, chunk: int = 2000) -> np.ndarray:
    """The statuses (B,) of runs of the loop (``simulate_batch``) from states (e, w) (B, 8): the
    joints q* + e and the held command w in the joint integrator's second state group (the
    loop's default is w = 0)."""
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RigidTransform

    from drake_ibvs.loop import LoopSystems, build_loop
    from drake_ibvs.simulation import simulate_batch
    from drake_ibvs.stability.certify_scara import states_to_pose_vectors
    from drake_ibvs.systems.ports import from_batch

    class HeldStart(LoopSystems):
        held: np.ndarray | None = None

        def initialize(self, root_context) -> None:
            super().initialize(root_context)
            self.set_joint_positions(root_context, self.q_initial)
            plant_context = self.plant.GetMyContextFromRoot(root_context)
            plant_context.get_mutable_discrete_state(1).SetFromVector(from_batch(self.held))

    states = np.atleast_2d(np.asarray(states, dtype=float))
    q_star = ScaraModel(scenario).q_star
    out = []
    for i in range(0, len(states), chunk):
        part = states[i : i + chunk]
        X7 = states_to_pose_vectors(scenario, part[:, :JOINTS], q_star)
        X_errs = [RigidTransform(Quaternion(v[:4] / np.linalg.norm(v[:4])), v[4:]) for v in X7]
        loop = build_loop(scenario, X_errs=X_errs, stop_converged=True)
        fields = {f.name: getattr(loop, f.name) for f in dataclasses.fields(LoopSystems)}
        fields["q_initial"] = q_star + part[:, :JOINTS]
        held = HeldStart(**fields)
        held.held = part[:, JOINTS:]
        out.append(np.asarray(simulate_batch(scenario, X_errs, loop=held).status_codes))
    return np.concatenate(out) if out else np.zeros(0, dtype=int)


__all__ = [
    "STATE_NAMES",
    "FloatScaraLatencyStep",
    "LatencyFloatDecrease",
    "LatencySearchModel",
    "ScaraLatencyModel",
    "closed_form_linearization",
    "has_latency_states",
    "held_weight",
    "lyapunov_factor",
    "modes",
    "rest_slice_model",
    "rest_states",
    "run_held_starts",
    "without_latency",
]
