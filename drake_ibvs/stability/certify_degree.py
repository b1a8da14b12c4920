"""Degree 4: a quartic Lyapunov function over the quadratic certificate (issue 18, ``certify(...,
degree=4)``).

The quadratic certificate (``certify``, degree 2) proves, in z coordinates (x = M z), that every
state of the closed core ball ``K = {|z|^2 <= rho2}`` keeps the loop defined and decreases
``|z|^2``: K is invariant and every run from it converges. Its level is often set by one
direction (the kinematic SCARA's quill end stop: the ball cannot grow past it), while the loop
converges much further in the others. Degree 4 looks for a larger certified set of another shape.

1. **Search (heuristic, not part of the proof).** ``V4(z) = |z|^2 + W(z)``, W a polynomial with
   the monomials of degree 3 and 4 in z. In the core's scale ``u = z / sqrt(rho2)``, a linear
   program (``pydrake.solvers.MathematicalProgram``, Clarabel) over samples of the ball
   ``|u| <= 1.25 k`` (uniform in the target ball ``|u| <= k``, in the shell beyond it and on its
   sphere), with the float step map G (the loop's own laws): where the loop runs on,
   ``V4(u) >= |u|^2 / 2`` and ``V4(G(u)) - V4(u) <= -eps |u|^2`` (eps half the linearisation's
   rate ``kappa = 1 - a^2``), the latter binding only where V4 is at most ``c (1 + 2 m)`` (V4
   need not decrease outside the set: a disjunction the rows follow from solve to solve); where
   it fails, ``V4(u) >= c (1 + m)``; the target level ``c = 0.45 k^2``, the coefficients bounded,
   the objective the mean of W over the target ball's good samples (a larger set). Solved by
   constraint generation over the samples, then again with the rows fresh samples violate
   (``FRESH_ROUNDS``). k steps up (``SCALES``) while the program is feasible (and the search
   within half the remaining time); the last feasible W is kept.
2. **Validation (the proof).** A branch and bound over boxes Z of the cube ``[-R, R]^n``
   (``R = 1.25 k sqrt(rho2)``), which holds the ball ``D = {|z| <= R}``, less the core, started
   from nested cubic shells (``certify_search.shell_boxes``) and bisected as
   ``certify_search.search`` bisects, the lowest lower bound of V4 first. A box is discarded
   when an enclosure proves it inside the open core (``|z|^2 < rho2``), outside D, or outside
   the set (``V4 > rho4`` on Z: the lower bound of a Taylor model of V4 over Z). Every other box
   must pass, by the second-order Taylor models of the step (``model.step(Quadratic.seeds)``)
   composed with V4 (``certify_polynomial.Polynomial.enclose_difference``: V4's exact Taylor
   expansion in ``G(z) - z``, its first and second order as Taylor models): Z
   inside the open ball ``|z| < R``, the loop defined on Z (``evaluation.valid``),
   ``V4(G(z)) - V4(z) < 0`` on Z (the upper bound of the difference's model) and ``|G(z)| < R``
   there. A box that fails is bisected; one that fails at the smallest size, holds a float
   counterexample (the float step failing or V4 not decreasing at its centre, in D outside the
   core) or remains when the budget ends lowers rho4 below its lower bound of V4 (below V4 at
   the counterexample): rho4 is the largest level for which every box meeting the set passed,
   exactly as ``search`` sets rho. The boxes meeting D's sphere never pass, so V4 > rho4 is
   proved on it.

**What is proved.** Let ``S = {z in D : V4(z) <= rho4} union K``, compact. Every z of S outside
the open core lies in a box that passed: the loop is defined at z, ``|G(z)| < R`` and
``V4(G(z)) < V4(z) <= rho4``, so G(z) is in S; for z in K, G(z) is in K (the quadratic
certificate). S is invariant. Over the finitely many boxes that passed, the upper bounds of
``V4(G(z)) - V4(z)`` are below some ``-delta < 0``: a run from S decreases V4 by delta at each
step outside K, so it enters K within finitely many steps (V4 is bounded below on the compact S),
and from K it converges. So S lies in the region of attraction, and holds the core. V4 need not
be positive: nothing above uses it. V4 > rho4 on D's sphere, so S less K is a union of
components of the sublevel set {V4 <= rho4}, not a set cut by the ball.

**Assumptions** are the quadratic certificate's (exact floats for the scenario's constants,
exact arithmetic of the map). **Conservatism**: the heuristic W (sampled: a poor W only lowers
rho4), the Taylor models' remainders (now also through W's products), and the budget (the
validation's boxes cover a shell of the state space outside the core). When the validated set
is no larger than the core in any sampled direction, the answer is the quadratic certificate
(``extends_core`` False in the report), not a failure.

``QuarticCertificate``: the ``Certificate`` of S, with V4 in the states' own coordinates
(``lyapunov_polynomial``: x = M z), the core's own certificate, and S's sampled and validated
sizes.
"""

import dataclasses
import functools
import itertools
import math
import time

import numpy as np

from drake_ibvs.stability.certify_certificate import Certificate, _angle_deg
from drake_ibvs.stability.certify_interval import Interval, down, up
from drake_ibvs.stability.certify_lyapunov import float_step
from drake_ibvs.stability.certify_polynomial import Polynomial, monomial_exponents
from drake_ibvs.stability.certify_quadratic import Quadratic, stack_any
from drake_ibvs.stability.certify_search import _split, dist2_lower, shell_boxes

DEGREES = (2, 4)  # the degrees certify supports
SCALES = (1.25, 1.5, 2.0, 2.5, 3.0)  # the target balls' radii tried (core radii)
LEVEL_FRACTION = 0.45  # the target level c = LEVEL_FRACTION k^2 (core units)
EXCLUSION_MARGIN = 0.05  # m: V4 >= c (1 + m) where the set must not reach
POSITIVITY = 0.5  # V4 >= POSITIVITY |u|^2 at the good samples
DECREASE_FRACTION = 0.5  # eps = DECREASE_FRACTION kappa
COEFFICIENT_BOUND = 10.0  # |w| <= this, core units
LP_ROUNDS = 12  # linear programs per scale at most (constraint generation over the samples)
FRESH_ROUNDS = 3  # rounds of fresh samples per scale (their violated rows added)
OUTER = 1.25  # D = {|u| <= OUTER k} (core units) around the target ball |u| <= k
QUADRATIC_SHARE = 0.5  # the quadratic core's share of certify's budgets at degree 4


def refuse_degree(degree) -> None:
    """Raises ValueError (``degree: ...``) for a degree ``certify`` does not support."""
    if degree not in DEGREES:
        raise ValueError(
            f"degree: 2 (a quadratic V) or 4 (a quartic V over the quadratic core) only (got "
            f"{degree}): no other degree has a search and a validated check here"
        )


# ---- the float step in z -------------------------------------------------------------------


class FloatStepZ:
    """The float step map (the loop's own laws) at z states (B, n): ``(z_next, ok)``, ok where
    the loop runs on (status 0; the free camera's chart defined)."""

    def __init__(self, scenario, M):
        self.step = float_step(scenario)
        self.M = np.asarray(M, dtype=float)
        self.camera = not scenario.is_scara

    def __call__(self, z):
        z = np.atleast_2d(np.asarray(z, dtype=float))
        if not len(z):
            return z.copy(), np.zeros(0, dtype=bool)
        x = z @ self.M.T
        chart = np.all(np.isfinite(x), axis=1)
        if self.camera:
            chart &= np.sum(x[:, 3:] ** 2, axis=1) < 4.0
        x_next, status = self.step(np.where(chart[:, None], x, 0.0))
        z_next = np.linalg.solve(self.M, x_next.T).T
        ok = chart & (status == 0) & np.all(np.isfinite(z_next), axis=1)
        return np.where(ok[:, None], z_next, np.nan), ok


# ---- the search (heuristic) ------------------------------------------------------------------


@dataclasses.dataclass
class QuarticSearch:
    """The linear programs' result: V4 in z coordinates and what the search tried."""

    V: Polynomial | None  # |z|^2 + W(z); None: no scale was feasible
    scale: float  # k of the kept W (0: none)
    level: float  # its target level c, z units (c rho2 in core units)
    tried: list  # (k, feasible, seconds) per scale
    seconds: float


def _directions(rng, count, n):
    d = rng.normal(size=(count, n))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _samples(rng, n, k, count):
    """Points of the core-scaled ball ``|u| <= OUTER k``: uniform in the target ball |u| <= k,
    uniform in the radii of the shell beyond it, and on the outer sphere."""
    ball = _directions(rng, count, n) * k * rng.uniform(size=(count, 1)) ** (1.0 / n)
    radii = rng.uniform(k, OUTER * k, size=(count // 2, 1))
    shell = _directions(rng, count // 2, n) * radii
    sphere = _directions(rng, count // 4, n) * (OUTER * k)
    return np.concatenate([ball, shell, sphere])


class _Rows:
    """The linear program's sampled rows at one scale (core units), ``A w <= b``: positivity
    (``V4 >= POSITIVITY |u|^2``) where the loop runs on, exclusion (``V4 >= c (1 + m)``) where
    it fails; and decrease (``V4(G(u)) - V4(u) <= -eps |u|^2``) where it runs on, which binds
    only where the current V4 is at most ``c (1 + 2 m)`` (the set and a margin: outside it V4
    need not decrease, a disjunction the rows follow from solve to solve)."""

    def __init__(self, basis, c, eps):
        self.basis, self.c, self.eps = basis, c, eps
        m = len(basis.coefficients)
        self.A, self.b = np.zeros((0, m)), np.zeros(0)  # positivity and exclusion
        self.D, self.d, self.F, self.r2 = (
            np.zeros((0, m)),
            np.zeros(0),
            np.zeros((0, m)),
            np.zeros(0),
        )

    def rows(self, u, u_next, ok):
        """(A, b, D, d, F, r2) of samples u (B, n) with the float step (u_next, ok)."""
        r2 = np.sum(u * u, axis=1)
        F = self.basis.features(u)
        A = -F
        b = np.where(ok, (1.0 - POSITIVITY) * r2, r2 - self.c * (1.0 + EXCLUSION_MARGIN))
        good = np.flatnonzero(ok)
        Fn = self.basis.features(u_next[good])
        D = Fn - F[good]
        d = -self.eps * r2[good] - (np.sum(u_next[good] ** 2, axis=1) - r2[good])
        return A, b, D, d, F[good], r2[good]

    def violated(self, w, rows, tol=1e-6):
        """(the positivity and exclusion rows violated, the decrease rows violated that bind)."""
        A, b, D, d, F, r2 = rows
        a = A @ w - b > tol * (1.0 + np.abs(b))
        inside = r2 + F @ w <= self.c * (1.0 + 2.0 * EXCLUSION_MARGIN)
        return a, (D @ w - d > tol * (1.0 + np.abs(d))) & inside

    def add(self, rows, a=None, e=None):
        A, b, D, d, F, r2 = rows
        a = slice(None) if a is None else a
        e = slice(None) if e is None else e
        if hasattr(self, "work_a"):  # rows added after a fit join its working rows
            self.work_a = np.concatenate([self.work_a, len(self.b) + np.arange(len(b[a]))])
            self.work_d = np.concatenate([self.work_d, len(self.d) + np.arange(len(d[e]))])
        self.A, self.b = np.concatenate([self.A, A[a]]), np.concatenate([self.b, b[a]])
        self.D, self.d = np.concatenate([self.D, D[e]]), np.concatenate([self.d, d[e]])
        self.F, self.r2 = np.concatenate([self.F, F[e]]), np.concatenate([self.r2, r2[e]])

    def fit(self, cost, rng, deadline=None, start=1000, step=1000):
        """The program's solution over every row, by constraint generation from the last fit's
        working rows (None: infeasible, or not settled within ``LP_ROUNDS`` solves or by the
        ``time.perf_counter`` deadline)."""
        if not hasattr(self, "work_a"):
            self.work_a = rng.choice(len(self.b), size=min(start, len(self.b)), replace=False)
            first = np.flatnonzero(self.r2 <= self.c)  # V4 = |u|^2 to begin with
            self.work_d = rng.choice(first, size=min(start, len(first)), replace=False)
        rows = (self.A, self.b, self.D, self.d, self.F, self.r2)
        for _ in range(LP_ROUNDS):
            if deadline is not None and time.perf_counter() > deadline:
                return None
            w = _solve(
                np.concatenate([self.A[self.work_a], self.D[self.work_d]]),
                np.concatenate([self.b[self.work_a], self.d[self.work_d]]),
                cost,
            )
            if w is None:
                return None
            a, e = self.violated(w, rows)
            a[self.work_a] = False  # in the program already: the solver's own tolerance
            e[self.work_d] = False
            if not (a.any() or e.any()):
                return w
            for name, bad, A, b in (("work_a", a, self.A, self.b), ("work_d", e, self.D, self.d)):
                idx = np.flatnonzero(bad)
                worst = idx[np.argsort(-(A[idx] @ w - b[idx]))[:step]]
                setattr(self, name, np.union1d(getattr(self, name), worst))
        return None


def _solve(A, b, cost):
    """``min cost . w`` subject to ``A w <= b`` and the coefficients' bound (Drake's
    ``MathematicalProgram`` with Clarabel, shipped with pip Drake; None: not solved)."""
    from pydrake.solvers import ClarabelSolver, MathematicalProgram

    prog = MathematicalProgram()
    w = prog.NewContinuousVariables(A.shape[1], "w")
    prog.AddLinearConstraint(A, np.full(len(b), -np.inf), b, w)
    prog.AddBoundingBoxConstraint(-COEFFICIENT_BOUND, COEFFICIENT_BOUND, w)
    prog.AddLinearCost(cost, 0.0, w)
    result = ClarabelSolver().Solve(prog)
    return result.GetSolution(w) if result.is_success() else None


def search_quartic(step_z, rho2, n, kappa, *, scales=SCALES, samples=None, seed=0,
                   deadline=None) -> QuarticSearch:  # fmt: skip
    """The largest feasible scale's W (the module's step 1). ``step_z``: ``FloatStepZ``;
    ``samples``: points in each ball (default ``3000 + 30 m``, m the coefficients; 75 % more in
    the shell beyond and on its sphere, and as many fresh ones in each of ``FRESH_ROUNDS``);
    ``deadline``: a ``time.perf_counter`` value after which the search stops (the scale it
    was working on then counts as infeasible)."""
    start = time.perf_counter()
    exponents = monomial_exponents(n, (3, 4))
    basis = Polynomial(exponents, np.zeros(len(exponents)))
    m = len(exponents)
    count = 3000 + 30 * m if samples is None else int(samples)
    rng = np.random.default_rng(seed)
    scale = math.sqrt(rho2)
    eps = DECREASE_FRACTION * kappa

    def sampled_rows(rows, k):
        u = _samples(rng, n, k, count)
        z_next, ok = step_z(u * scale)
        return rows.rows(u, np.where(ok[:, None], z_next / scale, 0.0), ok), u[ok]

    best, tried = None, []
    for k in scales:
        if deadline is not None and time.perf_counter() > deadline:
            break
        t0 = time.perf_counter()
        c = LEVEL_FRACTION * k * k
        rows = _Rows(basis, c, eps)
        first, good_u = sampled_rows(rows, k)
        rows.add(first)
        inside = good_u[np.sum(good_u**2, axis=1) <= k * k]
        cost = basis.features(inside).mean(axis=0) if len(inside) else np.zeros(m)
        w = rows.fit(cost, rng, deadline)
        for _ in range(FRESH_ROUNDS):  # fresh samples: the rows the solution violates join
            if w is None:
                break
            fresh, _ = sampled_rows(rows, k)
            a, e = rows.violated(w, fresh)
            if not (a.any() or e.any()):
                break
            rows.add(fresh, a, e)
            w = rows.fit(
                cost, rng, deadline
            )  # (a few fresh violations may remain: the proof decides)
        tried.append((float(k), w is not None, time.perf_counter() - t0))
        if w is None:
            break
        best = (k, c, w)
    if best is None:
        return QuarticSearch(None, 0.0, 0.0, tried, time.perf_counter() - start)
    k, c, w = best
    # z = scale u: W_z(z) = rho2 W_u(z / scale), a monomial of degree d scaled by scale^(2 - d).
    degrees = basis.exponents.sum(axis=1)
    W = Polynomial(basis.exponents, w * scale ** (2.0 - degrees))
    return QuarticSearch(
        Polynomial.squared_norm(n) + W,
        float(k),
        float(c * rho2),
        tried,
        time.perf_counter() - start,
    )


# ---- the validation (the proof) ----------------------------------------------------------------


@dataclasses.dataclass
class QuarticResult:
    """What the validation's branch and bound found (z coordinates)."""

    rho: float  # rho4: every box meeting {V4 <= rho4} in D outside the open core passed
    radius: float  # R: D = {|z| <= R}
    boxes_checked: int  # boxes whose step was evaluated
    boxes_passed: int
    boxes_discarded: int  # by the enclosures of V4 or |z|^2 alone
    wall_time: float
    timed_out: bool
    limited_by: str


def _norm2_upper(lo, hi) -> np.ndarray:
    """An upper bound of max |z|^2 over boxes [lo, hi] (B, n)."""
    m = np.maximum(np.abs(lo), np.abs(hi))
    return up(np.sum(up(m * m), axis=-1) * (1 + 2.0**-40))


def v_lower(V: Polynomial, lo, hi) -> np.ndarray:
    """A lower bound (B,) of V over boxes [lo, hi] (B, n) (Taylor models of the polynomial;
    -inf where not finite)."""
    if not len(lo):
        return np.zeros(0)
    low = V.enclose(Quadratic.seeds(lo, hi)).range().lo
    return np.where(np.isfinite(low), low, -np.inf)


def quartic_decreases(V: Polynomial, R: float, lo, hi, evaluation) -> tuple:
    """Whether each box [lo, hi] (B, n) passes (the module's step 2: the loop defined, V(G(z)) -
    V(z) < 0 on the box, |G(z)| < R on it) and an excess for the bisection (inf where the loop
    is not certified defined: every long side is then halved)."""
    Z = Quadratic.seeds(lo, hi)
    G = evaluation.z_next
    with np.errstate(invalid="ignore", over="ignore"):
        difference = V.enclose_difference(Z, G - Z).range()
        image = G.square().sum(-1).range()
    inside = image.hi < R * R
    ok = evaluation.valid & (difference.hi < 0.0) & inside
    excess = np.where(evaluation.valid & np.isfinite(difference.hi), 1.0, np.inf)
    return ok, excess


class QuarticEvaluator:
    """Checks boxes (``quartic_decreases``) with one step model (in this process or a pool's
    worker: ``evaluate_quartic_in_worker``)."""

    def __init__(self, model, V: Polynomial, R: float, seeds=Quadratic):
        self.model, self.V, self.R, self.seeds = model, V, float(R), seeds

    def __call__(self, lo, hi):
        evaluation = self.model.step(self.seeds.seeds(lo, hi))
        return quartic_decreases(self.V, self.R, lo, hi, evaluation)


_WORKER_EVALUATORS = {}


def evaluate_quartic_in_worker(spec, lo, hi):
    """``QuarticEvaluator`` of ``spec = (scenario_yaml, M, M_inverse lo, hi, exponents,
    coefficients, R)`` on boxes [lo, hi] (a pool task; cached per spec in the worker)."""
    key = hash((spec[0], spec[1].tobytes(), spec[4].tobytes(), spec[5].tobytes(), spec[6]))
    if key not in _WORKER_EVALUATORS:
        from drake_ibvs.scenarios import parse_scenario
        from drake_ibvs.stability.certify_lyapunov import step_model

        scenario = parse_scenario(spec[0])
        model = step_model(scenario, spec[1], Interval(spec[2], spec[3]))
        _WORKER_EVALUATORS.clear()
        _WORKER_EVALUATORS[key] = QuarticEvaluator(model, Polynomial(spec[4], spec[5]), spec[6])
    return _WORKER_EVALUATORS[key](lo, hi)


def validate_quartic(
    dim, V: Polynomial, rho2, R, rho_start, *, evaluate, float_check, time_budget_s=600.0,
    max_boxes=None, min_half_width=None, relative_size=1.0 / 64.0, chunk=256, parallel=1,
    progress=None,
) -> QuarticResult:  # fmt: skip
    """The branch and bound of the module's step 2 from the level ``rho_start``.

    Args:
        dim: the state's dimension.
        V: V4 in z coordinates.
        rho2: the quadratic core's level (|z|^2 <= rho2 certified).
        R: D's radius (z units), above sqrt(rho2): D = {|z| <= R}.
        rho_start: the level to start from (an upper estimate: sampling).
        evaluate: (lo, hi) -> (ok, excess) (``QuarticEvaluator``), or with ``parallel`` > 1 a
            function of a list of (lo, hi) returning their results.
        float_check: z (B, n) -> (B,) bool, whether the float step runs on and decreases V
            there (False outside the core: a counterexample).
        time_budget_s, max_boxes, min_half_width, relative_size, chunk, parallel, progress: as
            ``certify_search.search``'s (``max_boxes`` counts the boxes whose step was
            evaluated).
    """
    start = time.perf_counter()
    R = float(R)
    if not R > math.sqrt(rho2):
        raise ValueError("validate_quartic: D must reach beyond the core")
    inner = R
    while inner * math.sqrt(dim) >= math.sqrt(rho2) * (1 - 1e-9):
        inner *= 0.5  # the inner cube inside the open core (R / 2^j: the shells end at R)
    lo, hi = shell_boxes(inner, R, dim)  # the cube [-R, R]^n, which holds D
    min_half_width = R * 2.0**-30 if min_half_width is None else float(min_half_width)
    rho = float(rho_start)
    limited_by = "the starting level (sampling)"
    checked = passed = discarded = 0
    timed_out = False
    vlo = v_lower(V, lo, hi)
    while True:
        keep = (vlo <= rho) & (_norm2_upper(lo, hi) >= rho2) & (dist2_lower(lo, hi) <= R * R)
        discarded += int(np.count_nonzero(~keep))
        lo, hi, vlo = lo[keep], hi[keep], vlo[keep]
        if not len(lo):
            break
        if time.perf_counter() - start > time_budget_s:
            timed_out = True
            rho, limited_by = min(rho, float(down(vlo.min()))), "the time budget"
            break
        if max_boxes is not None and checked >= max_boxes:
            rho, limited_by = min(rho, float(down(vlo.min()))), "the box budget"
            break
        order = np.argsort(vlo, kind="stable")
        size = chunk * parallel if max_boxes is None else min(chunk * parallel, max_boxes - checked)
        take, rest = order[:size], order[size:]
        blo, bhi, bv = lo[take], hi[take], vlo[take]
        lo, hi, vlo = lo[rest], hi[rest], vlo[rest]
        edge = _norm2_upper(blo, bhi) >= R * R  # meets D's boundary (or beyond): never passes
        ok = np.zeros(len(blo), dtype=bool)
        excess = np.ones(len(blo))
        inner_rows = np.flatnonzero(~edge)
        if len(inner_rows):
            parts = [
                (blo[inner_rows[i : i + chunk]], bhi[inner_rows[i : i + chunk]])
                for i in range(0, len(inner_rows), chunk)
            ]
            results = evaluate(parts) if parallel > 1 else [evaluate(*parts[0])]
            ok[inner_rows] = np.concatenate([r[0] for r in results])
            excess[inner_rows] = np.concatenate([r[1] for r in results])
            checked += len(inner_rows)
        passed += int(ok.sum())
        failed = np.flatnonzero(~ok)
        if len(failed):
            flo, fhi, fv, fx, fedge = (
                blo[failed],
                bhi[failed],
                bv[failed],
                excess[failed],
                edge[failed],
            )
            centres = 0.5 * (flo + fhi)
            r2 = np.sum(centres**2, axis=1)
            counter = (r2 > rho2) & (r2 <= R * R)  # a centre in D outside the core
            counter[counter] = ~float_check(centres[counter])
            if np.any(counter):
                level = _below(float(np.min(V(centres[counter]))))
                if level < rho:
                    rho, limited_by = level, "a counterexample of the float step map"
            half = 0.5 * (fhi - flo)
            floor = np.maximum(min_half_width, relative_size * np.sqrt(dist2_lower(flo, fhi)))
            small = half.max(axis=1) <= floor
            if np.any(small):
                level = float(down(fv[small].min()))
                if level < rho:
                    rho = level
                    limited_by = (
                        "the set reaching the boundary of D (the sphere |z| = R)"
                        if np.all(fedge[small][fv[small] == fv[small].min()])
                        else "a box at the smallest size"
                    )
            new_lo, new_hi = _split(flo[~small], fhi[~small], fx[~small])
            lo, hi = np.concatenate([lo, new_lo]), np.concatenate([hi, new_hi])
            vlo = np.concatenate([vlo, v_lower(V, new_lo, new_hi)])
        if progress is not None:
            progress(rho, checked, len(lo))
    rho = float(down(rho * (1 - 1e-12))) if rho > 0 else float(down(rho * (1 + 1e-12)))
    return QuarticResult(
        rho, R, checked, passed, discarded, time.perf_counter() - start, timed_out, limited_by
    )


def _below(v: float) -> float:
    """A float below v (a level that excludes a point where V = v)."""
    return float(down(v - 1e-9 * abs(v) - 2.0**-1000))


class FloatQuartic:
    """The float step at z states (B, n): whether the loop runs on and V decreases."""

    def __init__(self, step_z: FloatStepZ, V: Polynomial):
        self.step_z, self.V = step_z, V

    def __call__(self, z) -> np.ndarray:
        z_next, ok = self.step_z(z)
        with np.errstate(invalid="ignore"):
            smaller = self.V(np.where(ok[:, None], z_next, 0.0)) < self.V(z)
        return ok & smaller


def sampled_quartic_level(V, step_z, rho2, R, *, count=100_000, seed=1) -> float:
    """An upper estimate of any validated rho4: the smallest V over sampled points of D outside
    the core where the float step fails or V does not decrease, and over D's boundary sphere."""
    rng = np.random.default_rng(seed)
    n = V.n
    z = _directions(rng, count, n) * R * rng.uniform(size=(count, 1)) ** (1.0 / n)
    sphere = _directions(rng, count // 4, n) * R
    z = z[np.sum(z * z, axis=1) > rho2]
    bad = ~FloatQuartic(step_z, V)(z)
    levels = [np.min(V(sphere))]
    if np.any(bad):
        levels.append(np.min(V(z[bad])))
    return float(min(levels))


# ---- the certificate -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class QuarticCertificate(Certificate):
    """A degree-4 certificate: ``S = {x : V4(x) <= rho, |M^-1 x| <= R} union the quadratic core``
    (see the module). ``rho`` is rho4, ``V`` is V4 (``lyapunov_polynomial``, in the
    chart's states x), ``contains`` is membership of S, ``P`` and ``M`` the core's; ``core``
    is the quadratic certificate itself. The ellipsoid's sizes (``semi_axes``, ``extents``,
    ``joint_radii``) are the core's; the radii are S's where validated (``radii_method``)."""

    core: Certificate | None = None
    polynomial: Polynomial | None = None  # V4 in z coordinates
    radius: float = 0.0  # R: D = {|z| <= R}
    quartic: dict = dataclasses.field(default_factory=dict)  # the search's and the proof's record

    @property
    def degree(self) -> int:
        return 4

    @property
    def core_rho(self) -> float:
        return self.core.rho

    @functools.cached_property
    def lyapunov_polynomial(self) -> Polynomial:
        """V4 in the chart's states x (x = M z: z = M^-1 x; float coefficients, a report)."""
        return self.polynomial.compose(np.linalg.inv(self.M))

    def _z(self, x) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        return np.linalg.solve(self.M, x.T).T

    def V(self, x) -> np.ndarray:
        """V4 at chart states x (n,) or (B, n)."""
        return self.polynomial(self._z(x))

    def ratio(self, x) -> np.ndarray:
        """A gauge of S (B,): at most 1 exactly on S (float): the smaller of ``V4 / rho`` (inside
        D) and ``|z|^2 / rho2``."""
        z = self._z(x)
        with np.errstate(invalid="ignore", divide="ignore"):
            core = np.sum(z * z, axis=1) / self.core.rho if self.core.rho > 0 else np.inf
            in_D = np.sum(z * z, axis=1) <= self.radius**2
            if self.rho > 0:
                level = np.where(in_D, self.polynomial(z) / self.rho, np.inf)
            else:
                level = np.full(len(z), np.inf)
        out = np.minimum(core, level)
        return np.where(np.isnan(out), np.inf, out)

    def contains(self, x) -> np.ndarray:
        return self.ratio(x) <= 1.0

    def inside_states(self, n: int, seed: int = 0) -> np.ndarray:
        """n chart states drawn uniformly in S (by rejection from the ball D)."""
        rng = np.random.default_rng(seed)
        d, R = self.dimension, self.radius
        found, total = [], 0
        for _ in range(2000):
            size = max(4 * n, 10_000)
            z = _directions(rng, size, d) * R * rng.uniform(size=(size, 1)) ** (1.0 / d)
            x = z @ self.M.T
            x = x[self.contains(x)]
            found.append(x)
            total += len(x)
            if total >= n:
                break
        x = np.concatenate(found)[:n]
        if len(x) < n:
            raise RuntimeError("inside_states: S is too small a part of D to sample")
        return x

    def boundary(self, n: int, seed: int = 0) -> np.ndarray:
        """n chart states on S's boundary: the first exit along random directions from the goal
        (bisection of the gauge)."""
        u = np.random.default_rng(seed).normal(size=(n, self.dimension))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        directions = u @ self.M.T  # x per unit z
        t_max = self.radius
        r = _first_exit(lambda t: self.contains(t[:, None] * directions), n, t_max)
        return r[:, None] * directions

    def first_step_decreases(self, states) -> np.ndarray:
        """(B,) bool: the certificate's claim at chart states (B, n): the float step runs on and
        decreases V4 outside the core, |z|^2 in it."""
        x = np.atleast_2d(np.asarray(states, dtype=float))
        chart = np.all(np.isfinite(x), axis=1)
        if not self.is_scara:
            chart &= np.sum(x[:, 3:] ** 2, axis=1) < 4.0
        safe = np.where(chart[:, None], x, 0.0)
        x_next, status = self._float_step(safe)
        z, z_next = self._z(safe), self._z(x_next)
        with np.errstate(invalid="ignore"):
            in_core = np.sum(z * z, axis=1) <= self.core.rho
            smaller = np.where(
                in_core,
                np.sum(z_next**2, axis=1) < np.sum(z * z, axis=1),
                self.polynomial(z_next) < self.polynomial(z),
            )
        return chart & (status == 0) & smaller

    def V4_decreases(self, states) -> np.ndarray:
        """(B,) bool: the float step runs on and decreases V4 (in the core too: sampled, not
        claimed there)."""
        x = np.atleast_2d(np.asarray(states, dtype=float))
        x_next, status = self._float_step(x)
        with np.errstate(invalid="ignore"):
            return (status == 0) & (self.V(x_next) < self.V(x))

    # ---- sizes: the core's ellipsoid, S's radii -----------------------------------------------

    @property
    def semi_axes(self) -> list:
        return self.core.semi_axes

    @property
    def extents(self) -> dict:
        return self.core.extents

    @property
    def joint_radii(self) -> tuple | None:
        return self.core.joint_radii

    @functools.cached_property
    def _radii(self) -> tuple:
        """(translation m, rotation deg, method, sampled translation m, sampled rotation deg)."""
        from drake_ibvs.stability.certify_certificate import (
            _ray_radius,
            _sphere_directions,
            _translations,
            _yaws,
        )
        from drake_ibvs.stability.certify_lyapunov import verified_inverse

        M_inverse = verified_inverse(self.M)
        core_t, core_r = self.core.translation_radius_m, self.core.rotation_radius_deg
        u = _sphere_directions(400)
        sampled_t = _ray_radius(
            lambda r: self.contains_errors(_translations(r[:, None] * u)), len(u), 1.0
        )
        notes = []
        if self.is_scara:
            sense = np.array([1.0, -1.0])
            sampled_r = math.degrees(
                _ray_radius(lambda r: self.contains_errors(_yaws(sense * r)), 2, math.pi)
            )
            t = core_t
            notes.append(
                "translation: the quadratic core's validated radius (S's through the inverse "
                f"kinematics is sampled only: {sampled_t:.4g} m)"
            )
            r = core_r
            model = self._scara_model(M_inverse)
            if model.mounting is None:  # a yaw is e = (0, 0, 0, -theta): a line of states
                E = np.array([[0.0], [0.0], [0.0], [-1.0]])
                cap = math.pi - abs(float(model.q_star[3]))
                proved = slice_radius(self, M_inverse, E, min(math.radians(sampled_r), cap))
                r = max(core_r, math.degrees(min(proved, cap)))
                notes.append("yaw: validated (boxes of the wrist's line of states in S)")
            else:
                notes.append("yaw: the quadratic core's radius (a mounted head: S's not proved)")
        else:
            w_dirs = _sphere_directions(400)
            sampled_w = _ray_radius(
                lambda r: self.contains(np.column_stack([np.zeros((len(r), 3)),
                                                        r[:, None] * w_dirs])),
                len(w_dirs), 2.0,
            )  # fmt: skip
            sampled_r = _angle_deg(sampled_w)
            E_t = np.vstack([np.eye(3), np.zeros((3, 3))])
            E_w = np.vstack([np.zeros((3, 3)), np.eye(3)])
            t = max(core_t, slice_radius(self, M_inverse, E_t, sampled_t))
            r = max(core_r, _angle_deg(slice_radius(self, M_inverse, E_w, sampled_w)))
            notes.append(
                "translation and rotation: validated (boxes of the 3-D slices of pure "
                "translations and of the chart's rotation part proved in S; the core's where "
                "larger)"
            )
        return float(t), float(r), "; ".join(notes), float(sampled_t), float(sampled_r)

    def _scara_model(self, M_inverse):
        from drake_ibvs.stability.certify_scara import ScaraModel

        return ScaraModel(self._config(), self.M, M_inverse)

    @property
    def translation_radius_m(self) -> float:
        return self._radii[0] if self.rho > 0 or self.core.rho > 0 else 0.0

    @property
    def rotation_radius_deg(self) -> float:
        return self._radii[1] if self.rho > 0 or self.core.rho > 0 else 0.0

    @property
    def radii_method(self) -> str:
        return self._radii[2]

    @functools.cached_property
    def reach(self) -> dict:
        """S against the core along 2000 random directions of z (float): the first exit's radius
        over the core's, its smallest, median and largest, and the fraction of directions beyond
        the core (by 0.1 %); and a Monte Carlo estimate of S's volume (chart units)."""
        n, k = 2000, self.dimension
        u = np.random.default_rng(5).normal(size=(n, k))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        directions = u @ self.M.T
        t_max = self.radius
        r = _first_exit(lambda t: self.contains(t[:, None] * directions), n, t_max)
        ratio = r / math.sqrt(self.core.rho) if self.core.rho > 0 else np.zeros(n)
        rng = np.random.default_rng(6)
        z = _directions(rng, 200_000, k) * self.radius * rng.uniform(size=(200_000, 1)) ** (1 / k)
        inside = self.contains(z @ self.M.T)
        ball = math.pi ** (k / 2) / math.gamma(k / 2 + 1) * self.radius**k
        volume = ball * abs(float(np.linalg.det(self.M)))  # D's, in the states' units
        return {
            "directions": n,
            "min": float(ratio.min()),
            "median": float(np.median(ratio)),
            "max": float(ratio.max()),
            "fraction_beyond_core": float(np.mean(ratio > 1.001)),
            "volume": float(np.mean(inside) * volume),
            "volume_samples": int(len(z)),
        }

    @property
    def extends_core(self) -> bool:
        """Whether S reaches beyond the core in a sampled direction (else the quadratic
        certificate stands)."""
        return self.rho > 0 and self.reach["fraction_beyond_core"] > 0.0

    @property
    def volume(self) -> float:
        """S's volume in the states' units (a Monte Carlo estimate: ``reach``)."""
        return self.reach["volume"]

    @property
    def meaning(self) -> str:
        return (
            "S = {x : V(x) <= rho, |M^-1 x| <= radius_z} union the quadratic core {x^T P x <= "
            "core_rho}: every state of S outside the core keeps the loop defined and has "
            "V(F(x)) < V(x) with F(x) in S (F: the 50 ms step map), the core is the quadratic "
            "certificate's, so S is invariant and every run from it converges to the goal"
        )

    def lyapunov_document(self) -> dict:
        """certificate.json's ``lyapunov_function``: V4's monomials in the states x, and the
        quadratic core's."""
        from drake_ibvs.stability.certify_document import monomials

        V = self.lyapunov_polynomial
        return {
            "form": "V(x) = sum of coefficient * prod(x_i ** exponents_i) (degrees 2 to 4)",
            "degree": 4,
            "monomials": [
                {"exponents": [int(v) for v in e], "coefficient": float(c)}
                for e, c in zip(V.exponents, V.coefficients, strict=True)
            ],
            "set": "{x : V(x) <= rho and |M^-1 x| <= radius_z} union the core",
            "radius_z": self.radius,
            "core": {
                "form": "V2(x) = x^T P x",
                "degree": 2,
                "monomials": monomials(self.P),
                "rho": self.core.rho,
            },
            "extends_core": self.extends_core,
        }

    def to_dict(self) -> dict:
        data = super().to_dict()
        data["degree"] = 4
        data["core_rho"] = self.core.rho
        data["radius_z"] = self.radius
        data["extends_core"] = self.extends_core
        data["reach"] = self.reach
        data["sampled_translation_radius_m"] = self._radii[3]
        data["sampled_rotation_radius_deg"] = self._radii[4]
        data["quartic"] = self.quartic
        data["core"] = self.core.to_dict()
        return data


def _first_exit(inside, n, t_max, steps=64, refine=30) -> np.ndarray:
    """Per ray (n), the first t in (0, t_max] where ``inside(t)`` (t (n,)) is False (t_max if
    none): a uniform scan, then bisection."""
    ts = np.linspace(0.0, t_max, steps + 1)[1:]
    first = np.full(n, np.nan)
    previous = np.zeros(n)
    for t in ts:
        alive = np.isnan(first)
        if not alive.any():
            break
        ok = inside(np.where(alive, t, 0.0))
        first[alive & ~ok] = t
        previous[alive & ok] = t
    done = ~np.isnan(first)
    low, high = previous.copy(), np.where(done, first, t_max)
    for _ in range(refine):
        mid = 0.5 * (low + high)
        ok = inside(np.where(done, mid, 0.0))
        low = np.where(done & ok, mid, low)
        high = np.where(done & ~ok, mid, high)
    return np.where(done, low, t_max)


def slice_radius(certificate, M_inverse, E, r_guess, *, max_boxes=60_000) -> float:
    """A validated r (0 if none): every x = E s with |s| <= r is in S (E (n, m), m <= 3, slice
    coordinates s). Tries r = 0.99 r_guess, then 0.95 of it, and so on (8 times): the cube
    [-r, r]^m bisected until each box meeting the ball is proved in the core (|z|^2 <= rho2) or
    in the sublevel set (V4 <= rho4, z in D), by Taylor models of z = M^-1 E s (an interval
    matrix: verified) and of V4."""
    c = certificate
    E = np.asarray(E, dtype=float)
    m = E.shape[1]
    N = Interval(
        np.asarray(M_inverse.lo, float), np.asarray(M_inverse.hi, float)
    )  # (n, n) enclosure of M^-1
    NE = (N[:, :, None] * Interval(E)[None, :, :]).sum(1)  # (n, m)
    r = 0.99 * float(r_guess)
    for _ in range(8):
        if not r > 0:
            return 0.0
        if _slice_proved(c, NE, r, m, max_boxes):
            return float(r * (1 - 1e-12))
        r *= 0.95
    return 0.0


def _slice_proved(c, NE, r, m, max_boxes) -> bool:
    lo = np.full((1, m), -r)
    hi = np.full((1, m), r)
    count = 0
    while len(lo):
        count += len(lo)
        if count > max_boxes:
            return False
        s = Quadratic.seeds(lo, hi)
        z = None
        rows = []
        for i in range(NE.shape[0]):
            zi = None
            for j in range(m):
                term = s[:, j] * NE[i, j]
                zi = term if zi is None else zi + term
            rows.append(zi)
        z = stack_any(rows, 1)
        with np.errstate(invalid="ignore", over="ignore"):
            core = z.square().sum(-1).range().hi <= c.core.rho if c.core.rho > 0 else False
            in_D = z.square().sum(-1).range().hi <= c.radius**2
            level = (c.polynomial.enclose(z).range().hi <= c.rho) & in_D if c.rho > 0 else False
        proved = np.asarray(core | level, dtype=bool)
        outside = dist2_lower(lo, hi) > r * r
        todo = ~(proved | outside)
        if not np.any(todo):
            return True
        lo, hi = lo[todo], hi[todo]
        if np.max(hi - lo) < r * 2.0**-12:
            return False
        mid = 0.5 * (lo + hi)
        parts_lo, parts_hi = [], []
        for choice in itertools.product((0, 1), repeat=m):
            sel = np.array(choice, dtype=bool)
            parts_lo.append(np.where(sel, mid, lo))
            parts_hi.append(np.where(sel, hi, mid))
        lo, hi = np.concatenate(parts_lo), np.concatenate(parts_hi)
    return True


# ---- degree 4 from the quadratic certificate -------------------------------------------------


def extend_to_quartic(core: Certificate, scenario, model, *, kappa, time_budget_s, max_boxes=None,
                      workers=1, seeds=Quadratic, chunk=256, progress=None,
                      scales=SCALES, samples=None) -> QuarticCertificate:  # fmt: skip
    """The degree-4 certificate over the quadratic one ``core`` (its ``M``; ``model``: the step
    model in its z coordinates), within the remaining budgets (the module's steps 1 and 2; the
    search gets at most half the time, ``scales`` and ``samples`` are ``search_quartic``'s)."""
    start = time.perf_counter()
    n = core.dimension
    rho2 = core.rho
    fields = {f.name: getattr(core, f.name) for f in dataclasses.fields(Certificate)}

    def finish(V, rho, R, record, limited_by, checked=0, passed=0, timed_out=False, sampled=0.0):
        fields.update(
            rho=rho, sampled_rho=sampled, limited_by=limited_by, timed_out=core.timed_out or timed_out,
            boxes_checked=core.boxes_checked + checked, boxes_passed=core.boxes_passed + passed,
            wall_time_s=core.wall_time_s + (time.perf_counter() - start),
        )  # fmt: skip
        return QuarticCertificate(**fields, core=core, polynomial=V, radius=R, quartic=record)

    record = {"core_boxes": core.boxes_checked, "core_wall_time_s": core.wall_time_s}
    if rho2 <= 0.0:
        return finish(Polynomial.squared_norm(n), 0.0, 0.0, record,
                      f"the quadratic core is empty ({core.limited_by}): nothing to extend")  # fmt: skip
    step_z = FloatStepZ(scenario, core.M)
    deadline = start + 0.5 * max(time_budget_s, 0.0)
    found = search_quartic(
        step_z, rho2, n, kappa, scales=scales, samples=samples, deadline=deadline
    )
    record["search"] = {
        "method": "linear program on samples (pydrake.solvers.MathematicalProgram, Clarabel); "
        "heuristic, not part of the proof",
        "scales_tried": [{"k": k, "feasible": f, "seconds": s} for k, f, s in found.tried],
        "scale": found.scale,
        "target_level_z": found.level,
        "seconds": found.seconds,
    }
    if found.V is None:
        return finish(Polynomial.squared_norm(n), rho2, math.sqrt(rho2), record,
                      "no quartic found (the linear program infeasible at every scale): the "
                      "quadratic certificate stands", sampled=core.sampled_rho)  # fmt: skip
    V = found.V
    R = OUTER * found.scale * math.sqrt(rho2)
    sampled = sampled_quartic_level(V, step_z, rho2, R)
    record["sampled_level"] = sampled
    remaining = time_budget_s - (time.perf_counter() - start)
    options = dict(
        float_check=FloatQuartic(step_z, V), time_budget_s=remaining, max_boxes=max_boxes,
        chunk=chunk, progress=progress,
    )  # fmt: skip
    if workers > 1:
        from pydrake.common.yaml import yaml_dump_typed

        from drake_ibvs.stability.pool import study_executor

        Mi = model.M_inverse
        spec = (yaml_dump_typed(scenario), core.M, Mi.lo, Mi.hi, V.exponents, V.coefficients, R)
        with study_executor(workers) as pool:

            def evaluate(parts):
                futures = [
                    pool.submit(evaluate_quartic_in_worker, spec, lo, hi) for lo, hi in parts
                ]
                return [f.result() for f in futures]

            result = validate_quartic(n, V, rho2, R, sampled, evaluate=evaluate, parallel=workers,
                                      **options)  # fmt: skip
    else:
        result = validate_quartic(n, V, rho2, R, sampled,
                                  evaluate=QuarticEvaluator(model, V, R, seeds), **options)  # fmt: skip
    record["validation"] = {
        "boxes_checked": result.boxes_checked,
        "boxes_passed": result.boxes_passed,
        "boxes_discarded": result.boxes_discarded,
        "wall_time_s": result.wall_time,
        "limited_by": result.limited_by,
        "timed_out": result.timed_out,
    }
    certificate = finish(V, result.rho, R, record, result.limited_by, result.boxes_checked,
                         result.boxes_passed, result.timed_out, sampled)  # fmt: skip
    if not certificate.extends_core:
        certificate = dataclasses.replace(
            certificate,
            limited_by=f"{result.limited_by}; the quartic's set is no larger than the quadratic "
            "core in any sampled direction: the quadratic certificate stands",
        )
    return certificate


__all__ = [
    "DEGREES",
    "QuarticCertificate",
    "extend_to_quartic",
    "refuse_degree",
    "search_quartic",
    "validate_quartic",
]
