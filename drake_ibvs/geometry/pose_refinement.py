"""The pose minimising the reprojection error of B images, by Levenberg-Marquardt on SE(3).

The residual and its models in the chart at the current pose are ``reprojection``'s (the
Jacobian there is ``-L(s, Z)``, minus the monocular interaction matrix); the chart moves to every
accepted pose, so the models are always taken at a chart's centre.

One solver for one image and for B images: ``refine_pose_batch`` runs the iteration on every
sample at once (numpy over the batch axis; per-sample damping, model, acceptance and convergence,
and a sample that has converged leaves the active set), and ``refine_pose`` is its B = 1 case.
Every operation acts on each sample's rows alone, so a sample's iterates do not depend on the
batch it is in. The iteration (Nielsen's damping schedule, Madsen, Nielsen & Tingleff, "Methods
for non-linear least squares problems", 2004, sec. 3.2): solve ``(H + mu I) h = -J^T r``, try
X_CO(h), keep it if the cost drops (then mu shrinks by up to 3, by the gain ratio), else grow mu.
H is Gauss-Newton's J^T J while the residual can still go to zero. Where it cannot (a noisy image:
2n > 6 coordinates, six parameters), Gauss-Newton converges only linearly, by the ratio of the
residuals' curvature to J^T J (about 1e-2 per step for 10 um of noise), and once an accepted,
barely damped step removes at most ``NEWTON_SWITCH`` of the cost, H is Newton's ``J^T J + S``,
``S = sum_k r_k Hess(r_k)`` (analytic), which converges quadratically: the book's hybrid of
Levenberg-Marquardt and quasi-Newton (sec. 3.4), with the exact S for the quasi-Newton update. A
Newton step that the cost rejects returns the sample to Gauss-Newton for good.

Convergence. An exact image gives the pose to round-off (~1e-15, which finite differences of the
loop rely on), a noisy one its least-squares minimiser to ~1e-11 of the noise's effect. A sample
has converged when its next step is below ``SOLVER_TOLERANCE`` in absolute terms (m and rad), or
would change the residual by at most ``ORTHOGONALITY_TOLERANCE`` of it (a nonzero residual
orthogonal to the Jacobian's range: the minimum of a noisy image; either step is not taken); when
an accepted step's successor, extrapolated from the last two steps' contraction, would meet the
latter; when a step is rejected and the cost cannot decrease further (the predicted decrease is
below ``SOLVER_TOLERANCE`` of the cost, or the residual is at round-off, eps (f + |s|) per
coordinate); or when a step is too small for the cost to judge (its predicted decrease, and its
actual change, below the cost's round-off, ``sum |r| eps (f + |s|)``) and not below a quarter of
the last one's (such steps are taken while they contract: they still converge). It gives up, not
converged, at its budget of residual evaluations. A trial step with a non-finite residual (a point
at Z = 0) is rejected like one that raises the cost; a seed whose residual is not finite is not
refined (not converged, rms inf).

Float only.
"""

import numpy as np

from drake_ibvs.geometry.pose_estimates import PoseEstimates
from drake_ibvs.geometry.reprojection import _points_in_camera, _Refinement

# Levenberg-Marquardt's tolerance: on the step (m and rad, absolute: a seed is often exact, h = 0
# when the loop has converged, where a relative test never holds) and on a rejected step's
# predicted decrease relative to the cost. The refinement runs to round-off (an exact image gives
# the pose to ~1e-15), so finite differences of the loop through it stay accurate.
SOLVER_TOLERANCE = 1e-15
# The stopping rule of a nonzero residual r (a noisy image, where steps of ~1e-10 m are already
# below what the cost's round-off can judge): converged when the step's model decrease is at most
# tol^2 of the cost, |J h|^2 + 2 mu |h|^2 <= tol^2 |r|^2, i.e. the step would change the residual
# by at most tol of it, and r is orthogonal to the Jacobian's range to within tol. This is
# MINPACK's gtol (the cosine of r with each column of J) measured against the range instead: with
# J^T J's condition up to 1e10 a small cosine with every column does not bound the step. With the
# noise estimated from the residual, sigma^2 ~ |r|^2 / (2n - 6), the step left is at most
# tol sqrt(2n - 6) standard errors of the estimate: the estimate is the minimiser to ~tol of the
# noise's effect, above the step's round-off (|J h| ~ eps |s|, ~1e-14 |r| for 10 um of noise).
ORTHOGONALITY_TOLERANCE = 1e-11
# Newton's model replaces Gauss-Newton's after an accepted step, damped by at most half its
# Gauss-Newton decrease (mu |h|^2 <= |J h|^2 / 2), that removes at most this fraction of the cost:
# the iterate is near a minimum whose residual is not zero (a step far from one, or towards a
# zero residual, removes more). Tracking a noisy image switches after its second step.
NEWTON_SWITCH = 1e-2
# The most residual evaluations of one refinement (a converging refinement from a previous
# sample's estimate needs fewer than ten).
MAX_EVALUATIONS = 100
# The first damping as a fraction of the largest diagonal entry of J^T J: nearly Gauss-Newton (a
# seed from the previous sample is close, and the three points' J^T J can have a condition number
# of 1e10); a seed far off costs about ten rejected steps (mu grows by 2, 4, 8, ... on each).
INITIAL_DAMPING = 1e-12
_EPS = np.finfo(float).eps


def _row_dots(x, y):
    """(B,) the dot products of the rows of x and y (B, k) (numpy's reduction over a short last
    axis is several times slower; a row's sum does not depend on the others)."""
    return np.einsum("ij,ij->i", x, y)


def _row_max_abs(x):
    """(B,) the largest |entry| of each row of x (B, k) (NaN where one is NaN); by columns for a
    large batch, where numpy's reduction over a short last axis is slow (a maximum is exact: the
    order does not matter)."""
    a = np.abs(x)
    if len(a) < 64:
        return a.max(axis=1)
    m = np.maximum(a[:, 0], a[:, 1])
    for k in range(2, a.shape[1]):
        m = np.maximum(m, a[:, k])
    return m


def _cost(residual):
    """Half the squared norm of each row (inf or NaN where a residual is not finite)."""
    return 0.5 * _row_dots(residual, residual)


def _solve(A, b):
    """(B, 6) the solutions of A x = b (A (B, 6, 6), b (B, 6)); where a matrix is singular
    (degenerate points), the least-squares solution (the others' arithmetic unchanged)."""
    try:
        return np.linalg.solve(A, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        pass
    x = np.empty_like(b)
    for k in range(len(b)):
        try:
            x[k] = np.linalg.solve(A[k : k + 1], b[k : k + 1, :, None])[0, :, 0]
        except np.linalg.LinAlgError:
            x[k] = np.linalg.pinv(A[k]) @ b[k]
    return x


def _levenberg_marquardt(refinement: _Refinement, X, max_evaluations: int):
    """The poses minimising the residuals, from the refinement's charts' centres, the poses X =
    ``[R | t]`` (B, 3, 4) (the module's iteration and stopping rules; every array below is over
    the active samples, one row each).

    Returns:
        (X (B, 3, 4), cost (B,) (inf where the seed's is not finite), converged (B,) bool,
        evaluations (B,) int).
    """
    B = len(refinement.s)
    X_out = X.copy()
    cost_out = np.full(B, np.inf)
    converged = np.zeros(B, dtype=bool)
    evaluations = np.ones(B, dtype=np.int64)
    residual, parts = refinement.evaluate_at_centres()
    cost = _cost(residual)
    index = np.arange(B)  # the active samples
    finite = np.isfinite(cost)
    if not finite.all():  # a seed with a point at Z = 0: not refined (rms inf)
        rows = np.flatnonzero(finite)
        index, refinement, X, cost = rows, refinement.take(rows), X[rows], cost[rows]
        residual = residual[rows]
        parts = tuple(part[rows] for part in parts)
    # A residual's round-off: eps (f + |s|) per coordinate (the features' scale); the cost of a
    # residual at round-off, and (below) the round-off of the cost of a residual r, sum |r| delta.
    delta = _EPS * (refinement.f + np.abs(refinement.s))
    floor = 0.5 * _row_dots(delta, delta)
    H, g, S = refinement.normal_equations(residual, parts)  # S: None while every sample is GN
    mu = INITIAL_DAMPING * H.diagonal(axis1=1, axis2=2).max(axis=1)
    nu = np.full(len(index), 2.0)
    newton = np.zeros(len(index), dtype=bool)  # the model includes S
    settled = np.zeros(len(index), dtype=bool)  # a Newton step failed: Gauss-Newton to the end
    last = np.full(len(index), np.inf)  # the predicted decrease of the last accepted step
    used = 1

    def finish(done, ok):
        """Records the samples ``done`` (a mask over the active ones) and drops them; returns the
        rows kept."""
        nonlocal index, refinement, X, cost, delta, floor, H, g, S, mu, nu, newton, settled, last
        gone, rows = np.flatnonzero(done), np.flatnonzero(~done)
        X_out[index[gone]] = X[gone]
        cost_out[index[gone]] = cost[gone]
        converged[index[gone]] = ok
        evaluations[index[gone]] = used
        index, refinement, X, cost = index[rows], refinement.take(rows), X[rows], cost[rows]
        delta, floor, H, g = delta[rows], floor[rows], H[rows], g[rows]
        mu, nu, newton, settled, last = mu[rows], nu[rows], newton[rows], settled[rows], last[rows]
        S = S[rows] if S is not None and newton.any() else None
        return rows

    while len(index):
        A = H.copy() if S is None else H + S
        A.reshape(-1, 36)[:, ::7] += mu[:, None]  # + mu I
        h = _solve(A, -g)
        step = _row_max_abs(h)
        # The model's decrease, 1/2 h^T (mu h - g) = 1/2 h^T (H + S) h + mu |h|^2 (>= 0 for GN).
        predicted = 0.5 * _row_dots(h, mu[:, None] * h - g)
        # Converged: the step is at round-off (the pose is within it), or the residual is
        # orthogonal to the Jacobian's range to within ORTHOGONALITY_TOLERANCE (the step is not
        # taken). A NaN step has failed, and so has every sample at the end of the budget.
        done = ~(step > SOLVER_TOLERANCE) | (
            (predicted > 0.0) & (predicted <= ORTHOGONALITY_TOLERANCE**2 * cost)
        )
        stop = np.ones_like(done) if used >= max_evaluations else done
        if np.count_nonzero(stop):
            rows = finish(stop, done[stop])
            if not len(index):
                break
            h, predicted = h[rows], predicted[rows]
        residual, parts, R_h = refinement.evaluate(h)
        used += 1
        cost_trial = _cost(residual)
        decrease = cost - cost_trial
        accept = decrease > 0.0  # False for a non-finite trial
        if newton.any():  # a Newton model that is not convex along h is not trusted
            accept &= ~newton | (predicted > 0.0)
        # Nielsen's schedule: shrink mu by the gain ratio on success, grow it faster each failure.
        shrink = np.fmax(1.0 / 3.0, 1.0 - (2.0 * (decrease / predicted) - 1.0) ** 3)
        rejected = ~accept
        finished = revert = None  # the samples that have converged, those back to Gauss-Newton
        if np.count_nonzero(rejected):
            # A step the cost cannot judge (its predicted decrease is below the cost's round-off,
            # and so is its change): kept while such steps contract (the iteration still
            # converges; the gain ratio is taken as 1), else the pose is at round-off and the
            # sample has converged.
            roundoff = _row_dots(np.abs(residual), delta)
            blind = (
                rejected
                & (cost > floor)
                & (predicted > 0.0)
                & (predicted < roundoff)
                & (cost_trial <= cost + roundoff)
            )
            at_roundoff = blind & ~(predicted <= 0.25 * last)
            if np.count_nonzero(blind):
                blind &= ~at_roundoff
                accept = accept | blind
                rejected = ~accept
                shrink = np.where(blind, 1.0 / 3.0, shrink)
            # A Newton step the cost rejects returns the sample to Gauss-Newton for good; a
            # rejected Gauss-Newton step ends a sample whose cost cannot decrease further (the
            # predicted decrease is negligible, or the residual is already at round-off).
            revert = rejected & ~at_roundoff & newton
            stuck = (
                rejected
                & ~at_roundoff
                & ~newton
                & ((predicted <= SOLVER_TOLERANCE * cost) | (cost <= floor))
            )
            finished = stuck | at_roundoff
        # Newton from here: after an accepted Gauss-Newton step, damped by at most half its
        # decrease (mu |h|^2 <= |J h|^2 / 2, where -g.h = |J h|^2 + mu |h|^2 and predicted =
        # |J h|^2 / 2 + mu |h|^2), that removes at most NEWTON_SWITCH of the cost.
        candidates = accept & ~(newton | settled) & (predicted <= NEWTON_SWITCH * cost)
        if np.count_nonzero(candidates):
            gh = _row_dots(g, h)
            newton = newton | (candidates & (2.0 * predicted + gh <= -gh - predicted))
        if revert is not None and np.count_nonzero(revert):
            newton = newton & ~revert
            settled = settled | revert
        else:
            revert = None
        # Converged on arrival: an accepted step of a quarter or less of the last one's model
        # decrease d_{k-1} whose successor, extrapolated with the same contraction (d_k^2 /
        # d_{k-1}; Newton's contracts faster), would meet the orthogonality rule, the tail of such
        # steps (at most 4 times the first, in |J h|^2) included: the next solve would stop there.
        landed = accept & (4.0 * predicted <= last) & (last < np.inf)  # after a previous step
        if np.count_nonzero(landed):
            landed &= (predicted > 0.0) & (
                4.0 * predicted * predicted <= ORTHOGONALITY_TOLERANCE**2 * cost * last
            )
            finished = landed if finished is None else finished | landed
        # The accepted poses: the charts move to them.
        X_trial = R_h @ X
        X_trial[:, :, 3] += h[:, :3]
        accepted = np.count_nonzero(accept)
        if accepted == len(index):
            mu = mu * shrink
            nu = np.full_like(nu, 2.0)
            refinement.p, X, cost, last = parts[0], X_trial, cost_trial, predicted
        else:
            mu = np.where(accept, mu * shrink, mu * nu)
            nu = np.where(accept, 2.0, 2.0 * nu)
            if S is not None and revert is not None:
                S = np.where(revert[:, None, None], 0.0, S)
            if accepted:
                refinement.p = np.where(accept[:, None, None], parts[0], refinement.p)
                X = np.where(accept[:, None, None], X_trial, X)
                cost = np.where(accept, cost_trial, cost)
                last = np.where(accept, predicted, last)
        # The samples that have finished leave before their next model is computed.
        if finished is not None and np.count_nonzero(finished):
            rows = finish(finished, True)
            if not len(index):
                break
            residual, accept = residual[rows], accept[rows]
            parts = tuple(part[rows] for part in parts)
            accepted = np.count_nonzero(accept)
        if accepted == len(index):
            H, g, S = refinement.normal_equations(residual, parts, newton)
        elif accepted:
            H_trial, g_trial, S_trial = refinement.normal_equations(
                residual, parts, newton & accept
            )
            H = np.where(accept[:, None, None], H_trial, H)
            g = np.where(accept[:, None], g_trial, g)
            if S_trial is not None:
                S = S_trial if S is None else np.where(accept[:, None, None], S_trial, S)
        if S is not None and not newton.any():
            S = None
    return X_out, cost_out, converged, evaluations


def refine_pose_batch(
    p_OP, s, f, R_seed, p_seed, max_evaluations: int = MAX_EVALUATIONS
) -> PoseEstimates:
    """The poses minimising the reprojection errors of B images, by Levenberg-Marquardt from one
    seed X_CO^0 each (every sample as ``refine_pose`` alone would give it).

    Args:
        p_OP: (n, 3) the model points in O (m), n >= 3.
        s: (B, 2n) the measured features ``(x1, y1, ...)`` of each image (m on the image plane).
        f: the focal length (m).
        R_seed, p_seed: the seeds' R_CO (B, 3, 3) and p_CO (B, 3).
        max_evaluations: each sample's budget of residual evaluations.

    Returns:
        ``PoseEstimates``.
    """
    p_OP = np.asarray(p_OP, dtype=float)
    s = np.asarray(s, dtype=float)
    R_seed = np.asarray(R_seed, dtype=float)
    p_seed = np.asarray(p_seed, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        X, cost, converged, evaluations = _levenberg_marquardt(
            _Refinement(_points_in_camera(p_OP, R_seed, p_seed), s, f),
            np.concatenate([R_seed, p_seed[..., None]], axis=2),
            max_evaluations,
        )
    # R: orthonormal to round-off (a product of exponentials; a tracker stores it as a
    # quaternion).
    R, p = X[:, :, :3].copy(), X[:, :, 3].copy()
    return PoseEstimates(
        R_CO=R,
        p_CO=p,
        depths=_points_in_camera(p_OP, R, p)[..., 2],
        rms_residual=np.sqrt(cost / len(p_OP)),  # cost = sum(r^2) / 2 over 2n coordinates
        converged=converged,
        evaluations=evaluations,
    )


def refine_pose(p_OP, s, f, R_seed, p_seed, max_evaluations: int = MAX_EVALUATIONS):
    """The pose minimising the reprojection error, by Levenberg-Marquardt from a seed X_CO^0
    (``refine_pose_batch`` of one image).

    Args:
        p_OP: (n, 3) the model points in O (m), n >= 3.
        s: (2n,) the measured features ``(x1, y1, ...)`` (m on the image plane).
        f: the focal length (m).
        R_seed, p_seed: the seed's R_CO (3, 3) and p_CO (3,).
        max_evaluations: the solver's budget of residual evaluations.

    Returns:
        a ``PoseEstimate``.
    """
    s = np.asarray(s, dtype=float)[None]
    R_seed = np.asarray(R_seed, dtype=float)[None]
    p_seed = np.asarray(p_seed, dtype=float)[None]
    return refine_pose_batch(p_OP, s, f, R_seed, p_seed, max_evaluations)[0]
