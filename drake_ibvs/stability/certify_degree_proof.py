"""Degree 4's validation (the proof): the branch and bound that proves V4 decreases on every box
meeting {V4 <= rho4} outside the quadratic core (``certify_degree`` has the argument)."""

import dataclasses
import math
import time

import numpy as np

from drake_ibvs.stability.certify_degree_search import FloatStepZ, _directions
from drake_ibvs.stability.certify_interval import Interval, down, up
from drake_ibvs.stability.certify_polynomial import Polynomial
from drake_ibvs.stability.certify_quadratic import Quadratic
from drake_ibvs.stability.certify_search import _split, dist2_lower, shell_boxes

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
