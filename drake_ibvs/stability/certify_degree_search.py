"""Degree 4's search (heuristic, not part of the proof): the quartic W of ``V4 = |z|^2 + W`` by a
sampled linear program, and the float step in z (``certify_degree`` has the argument)."""

import dataclasses
import math
import time

import numpy as np

from drake_ibvs.stability.certify_lyapunov import float_step
from drake_ibvs.stability.certify_polynomial import Polynomial, monomial_exponents

SCALES = (1.25, 1.5, 2.0, 2.5, 3.0)  # the target balls' radii tried (core radii)
LEVEL_FRACTION = 0.45  # the target level c = LEVEL_FRACTION k^2 (core units)
EXCLUSION_MARGIN = 0.05  # m: V4 >= c (1 + m) where the set must not reach
POSITIVITY = 0.5  # V4 >= POSITIVITY |u|^2 at the good samples
DECREASE_FRACTION = 0.5  # eps = DECREASE_FRACTION kappa
COEFFICIENT_BOUND = 10.0  # |w| <= this, core units
LP_ROUNDS = 12  # linear programs per scale at most (constraint generation over the samples)
FRESH_ROUNDS = 3  # rounds of fresh samples per scale (their violated rows added)
OUTER = 1.25  # D = {|u| <= OUTER k} (core units) around the target ball |u| <= k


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
