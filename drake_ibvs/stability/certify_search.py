"""The branch and bound behind ``certify``: boxes in z coordinates (where V(z) = |z|^2), each
checked by validated numerics, and the largest level rho whose sublevel set they cover.

Two kinds of checks prove ``|G(z)| < |z|`` (G the step map in z coordinates, G(0) = 0):

- near the goal, one box ``[-s0, s0]^n`` by contraction: the interval jets enclose G' on it, and
  ``D^T D - I`` negative definite for every D in the enclosure gives ``|G(z)| < |z|`` along every
  segment from 0 (``_contraction_box``); then cubes ``[-s, s]^n`` for s = 2 s0, 4 s0, ...: the
  Taylor model ``G(z) = g0 + A z / s + Qd + [-r, r]`` over the cube proves ``|G(z)| < |z|``
  wherever ``|z|_inf >= s / 2`` (``_annulus``), so the cube is covered annulus by annulus;
- elsewhere, boxes Z that do not contain 0, by the Taylor model of G over Z (``box_decreases``):
  with ``z = c + h delta``, ``|G(z)|^2 - |z|^2 = -kappa |z|^2 + (a quadratic in delta) + (cubic
  and remainder terms)``, the first term at most ``-kappa dist(0, Z)^2``, the quadratic bounded
  coefficient by coefficient (small: it is the map's deviation from its linearisation, kappa =
  1 - a^2 for the linear part ``a I`` at the goal).

The boxes outside the inner cube start as nested cubic shells (each the 3^n - 1 boxes of a
3-grid of the cube twice the size, less the inner cube); a box that fails is bisected (across
its widest side, or every long side when it missed by a factor of 2 or more), down to a size
relative to its distance from the goal; one that fails there, or contains a point where the float
step map itself does not decrease V, lowers rho below the box's nearest point, as do the boxes
left when the time budget ends. Boxes nearest the goal are checked first. Every box that passed
covers its points whatever rho becomes, so at the end every z with |z|^2 < rho is in a passed box
or the inner cube.
"""

import dataclasses
import itertools
import time

import numpy as np

from drake_ibvs.stability.certify_interval import Interval, Jet, down, up
from drake_ibvs.stability.certify_linalg import certified_negative_definite, gram_minus_identity
from drake_ibvs.stability.certify_quadratic import Quadratic


@dataclasses.dataclass
class SearchResult:
    """What the branch and bound found (z coordinates)."""

    rho: float  # the certified level: every z with |z|^2 <= rho decreases
    inner_half_width: float  # the inner cube [-s, s]^n certified near the goal
    contraction_half_width: float  # the innermost cube, by contraction
    boxes_checked: int
    boxes_passed: int
    wall_time: float
    timed_out: bool
    limited_by: str  # what set rho: a counterexample, a box at the smallest size, the budget


def dist2_lower(lo, hi) -> np.ndarray:
    """A lower bound of min |z|^2 over boxes [lo, hi] (B, k)."""
    gap = np.where(lo > 0, lo, np.where(hi < 0, -hi, 0.0))
    return down(np.sum(down(gap * gap), axis=-1) * (1 - 2.0**-40))


def box_decreases(lo, hi, evaluation, kappa) -> tuple:
    """Whether the Taylor model of G over each box [lo, hi] (B, n) proves |G(z)|^2 < |z|^2 on
    the whole box (boxes containing 0 never pass), and by how much each box misses: the ratio of
    the bound's terms to the margin ``kappa dist(0, Z)^2`` (below 1 where it passes; inf where the
    loop is not certified defined).

    With ``z = c + h delta`` and ``G = g0 + A delta + Qd(delta) + R`` (Qd the quadratic part,
    ``|R_i| <= r_i``; an affine form has no Qd):
    ``|G|^2 - |z|^2 = -kappa |z|^2 + [|g0 + A delta|^2 + 2 g0 . Qd - (1 - kappa) |z|^2]
    + 2 (A delta) . Qd + |Qd|^2 + 2 (g0 + A delta + Qd) . R + |R|^2``: the first term at most
    ``-kappa dist(0, Z)^2``, the bracket a quadratic in delta bounded by its coefficients
    (constant, linear, and the quadratic form's positive diagonal and absolute off-diagonal), the
    rest by the parts' magnitudes.
    """
    G = evaluation.z_next
    m = 0.5 * lo + 0.5 * hi  # the seeds' centres
    h = up(np.maximum(hi - m, m - lo))
    g0, A, r = Interval(G.c), Interval(G.a), G.r  # A (B, 6, 6): column k multiplies delta_k
    q = getattr(G, "q", None)  # None for an affine form
    c, H = Interval(m), Interval(h)
    keep = 1.0 - kappa
    q0 = g0.square().sum(-1) - (c.square().sum(-1) * keep)
    b = (A * g0[..., :, None]).sum(-2) - (H * c) * keep
    linear = 2.0 * np.sum(b.mag, axis=-1)
    S = (A[..., :, :, None] * A[..., :, None, :]).sum(-3)
    diagonal = A.square().sum(-2) - H.square() * keep
    if q is not None:  # + 2 g0 . Qd: the quadratic form sum_i g0_i q_i
        Sq = (Interval(q) * (2.0 * g0)[..., :, None, None]).sum(-3)
        S = S + Sq
        diagonal = diagonal + Interval(
            np.diagonal(Sq.lo, axis1=-2, axis2=-1), np.diagonal(Sq.hi, axis1=-2, axis2=-1)
        )
    eye = np.eye(lo.shape[-1], dtype=bool)
    quadratic = up(
        up(np.sum(np.maximum(diagonal.hi, 0.0), axis=-1) * (1 + 2.0**-40))
        + up(np.sum(np.where(eye, 0.0, S.mag), axis=(-2, -1)) * (1 + 2.0**-40))
    )
    A_rows = up(np.sum(np.abs(G.a), axis=-1) * (1 + 2.0**-40))
    Q_rows = (
        np.zeros_like(A_rows)
        if q is None
        else up(np.sum(np.abs(q), axis=(-2, -1)) * (1 + 2.0**-40))
    )
    y_max = up(up(np.abs(G.c) + A_rows) + Q_rows)
    rest = up(
        np.sum(2.0 * A_rows * Q_rows + Q_rows * Q_rows + 2.0 * y_max * r + r * r, axis=-1)
        * (1 + 2.0**-40)
    )
    margin = down(kappa * dist2_lower(lo, hi))
    bound = up(up(up(up(q0.hi + linear) + quadratic) + rest) - margin)
    with np.errstate(invalid="ignore", divide="ignore"):
        excess = np.where(evaluation.valid, (bound + margin) / margin, np.inf)
    return evaluation.valid & (bound < 0.0), np.where(np.isnan(excess), np.inf, excess)


def _contraction_box(model, s0) -> bool:
    """Whether the interval jets prove ``||G'(w)||_2 < 1`` on ``[-s0, s0]^n``."""
    lo, hi = np.full((1, model.dim), -s0), np.full((1, model.dim), s0)
    evaluation = model.step(Jet.seeds(lo, hi))
    if not evaluation.valid[0]:
        return False
    S = gram_minus_identity(evaluation.z_next.d)
    return bool(certified_negative_definite(S)[0])


def _annulus(model, s, seeds) -> bool:
    """Whether the Taylor model over ``[-s, s]^n`` proves ``|G(z)| < |z|`` where
    ``|z|_inf >= s / 2``: with ``G(z) = c + (A / s) z + Qd + R``, at ``|z|_inf = t s`` (t in
    [1/2, 1]) ``|G(z)| <= |c| + |R| + ||A / s|| |z| + t^2 |Qd|_max`` (Qd is homogeneous of
    degree 2 in z), below |z| >= t s when ``2 (|c| + |R|) + |Qd|_max < (1 - ||A / s||) s``."""
    n = model.dim
    lo, hi = np.full((1, n), -s), np.full((1, n), s)
    evaluation = model.step(seeds.seeds(lo, hi))
    if not evaluation.valid[0]:
        return False
    G = evaluation.z_next
    q = G.q[0] if hasattr(G, "q") else np.zeros((n, n, n))
    A_norm = spectral_norm_upper(G.a[0] / s)  # s a power of 2: A / s is exact
    slack = 1 + 2.0**-40
    offset = up(np.sqrt(up(np.sum(np.square(np.abs(G.c[0]) + G.r[0])) * slack)))
    quadratic = up(np.sqrt(up(np.sum(np.square(np.sum(np.abs(q), axis=(-2, -1)))) * slack)))
    return bool(A_norm < 1.0 and up(2.0 * offset + quadratic) < down(down(1.0 - A_norm) * s))


def spectral_norm_upper(M) -> float:
    """A rigorous upper bound of ||M||_2 of a float matrix: ``t`` slightly above the float
    estimate, proved by ``M^T M - t^2 I`` negative definite (interval arithmetic)."""
    t = float(np.linalg.norm(M, 2)) * (1 + 1e-9) + 1e-300
    S = gram_minus_identity(Interval(M) / t)
    return t if bool(certified_negative_definite(S)) else np.inf


def certify_inner(model, s0=2.0**-20, max_half_width=1.0, seeds=Quadratic):
    """The largest cube ``[-s, s]^n`` (s = s0 2^j) the inner checks cover: contraction on the
    innermost cube (halving s0 until it passes), then annuli. Returns (s, s0) or (0, 0)."""
    while s0 > 2.0**-40 and not _contraction_box(model, s0):
        s0 *= 0.5
    if s0 <= 2.0**-40:
        return 0.0, 0.0
    s = s0
    while 2 * s <= max_half_width and _annulus(model, 2 * s, seeds):
        s *= 2
    return s, s0


def shell_boxes(inner, outer, n=6) -> tuple:
    """(lo, hi) of boxes covering ``[-outer, outer]^n`` less ``(-inner, inner)^n``: nested cubic
    shells, each the 3^n - 1 boxes of the 3-grid of a cube of half-width 2s less the middle
    cube of half-width s."""
    cells = [(-2.0, -1.0), (-1.0, 1.0), (1.0, 2.0)]
    pattern = [p for p in itertools.product(range(3), repeat=n) if p != (1,) * n]
    lo_unit = np.array([[cells[i][0] for i in p] for p in pattern])
    hi_unit = np.array([[cells[i][1] for i in p] for p in pattern])
    los, his = [], []
    s = inner
    while s < outer:
        los.append(lo_unit * s)
        his.append(hi_unit * s)
        s *= 2.0
    if not los:
        return np.zeros((0, n)), np.zeros((0, n))
    return np.concatenate(los), np.concatenate(his)


class BoxEvaluator:
    """Checks boxes (``box_decreases``) with one model: in this process, or in a worker of a pool
    (built there once from plain data: the scenario's YAML text, M and M^-1's bounds)."""

    def __init__(self, model, kappa, seeds=Quadratic):
        self.model, self.kappa, self.seeds = model, kappa, seeds

    def __call__(self, lo, hi):
        evaluation = self.model.step(self.seeds.seeds(lo, hi))
        return box_decreases(lo, hi, evaluation, self.kappa)


_WORKER_EVALUATORS = {}


def evaluate_in_worker(spec, lo, hi):
    """``BoxEvaluator`` of ``spec = (scenario_yaml, M, M_inverse lo, hi, kappa, seeds name)`` on
    boxes [lo, hi] (a pool task; the evaluator is cached per spec in the worker)."""
    key = hash((spec[0], spec[1].tobytes(), spec[4], spec[5]))
    if key not in _WORKER_EVALUATORS:
        from drake_ibvs.scenarios import parse_scenario
        from drake_ibvs.stability.certify_affine import Affine
        from drake_ibvs.stability.certify_lyapunov import search_model

        scenario = parse_scenario(spec[0])
        model = search_model(scenario, spec[1], Interval(spec[2], spec[3]))
        seeds = {"Quadratic": Quadratic, "Affine": Affine}[spec[5]]
        _WORKER_EVALUATORS.clear()
        _WORKER_EVALUATORS[key] = BoxEvaluator(model, spec[4], seeds)
    return _WORKER_EVALUATORS[key](lo, hi)


def search(
    model,
    rho_start,
    *,
    evaluate,
    float_decreases,
    seeds=Quadratic,
    time_budget_s=600.0,
    max_boxes=None,
    min_half_width=None,
    relative_size=1.0 / 64.0,
    chunk=256,
    parallel=1,
    progress=None,
) -> SearchResult:
    """The branch and bound over the ball |z|^2 <= rho_start (see the module).

    Args:
        model: a step model in z coordinates (``FreeCameraModel``, ``ScaraModel``), for the
            inner checks.
        rho_start: the level to start from (an upper estimate: sampling).
        evaluate: (lo, hi) -> (ok, excess), or a list of such calls' futures' maker:
            ``evaluate(list of (lo, hi))`` -> list of results (``BoxEvaluator`` or a pool's).
        float_decreases: z (B, n) -> bool (B,): whether the float step map decreases V there and
            the loop runs on (a False is a counterexample: rho must stay below |z|^2).
        seeds: the Taylor models of the boxes (``Quadratic`` or ``Affine``).
        time_budget_s: the wall time after which the remaining boxes lower rho.
        max_boxes: the number of boxes after which they do, exactly (None: no such budget);
            unlike the time, it makes the result independent of the machine's speed and load
            (for a given ``parallel``, which sets how many boxes go at once).
        min_half_width: the smallest box (z units) that is still bisected.
        relative_size: a box whose widest half-width is at most this fraction of its distance
            from the goal is not bisected further.
        chunk: boxes per vectorised evaluation.
        parallel: chunks evaluated at once (``evaluate`` takes a list of them).
        progress: None or a function of (rho, boxes checked, boxes pending).
    """
    start = time.perf_counter()
    rho = float(rho_start)
    R = float(np.sqrt(rho))
    inner, s0 = certify_inner(model, max_half_width=R, seeds=seeds)
    min_half_width = R * 2.0**-30 if min_half_width is None else float(min_half_width)
    limited_by = "the starting level (sampling)"
    if inner <= 0.0:
        return SearchResult(0.0, 0.0, 0.0, 0, 0, time.perf_counter() - start, False, "the goal")
    lo, hi = shell_boxes(inner, R, model.dim)
    checked = passed = 0
    timed_out = False
    while len(lo):
        d2 = dist2_lower(lo, hi)
        keep = d2 < rho
        lo, hi, d2 = lo[keep], hi[keep], d2[keep]
        if not len(lo):
            break
        if time.perf_counter() - start > time_budget_s:
            timed_out = True
            rho, limited_by = min(rho, float(d2.min())), "the time budget"
            break
        if max_boxes is not None and checked >= max_boxes:
            rho, limited_by = min(rho, float(d2.min())), "the box budget"
            break
        order = np.argsort(d2, kind="stable")
        size = chunk * parallel if max_boxes is None else min(chunk * parallel, max_boxes - checked)
        take, rest = order[:size], order[size:]
        blo, bhi = lo[take], hi[take]
        lo, hi = lo[rest], hi[rest]
        parts = [(blo[i : i + chunk], bhi[i : i + chunk]) for i in range(0, len(blo), chunk)]
        results = evaluate(parts) if parallel > 1 else [evaluate(*parts[0])]
        ok = np.concatenate([r[0] for r in results])
        excess = np.concatenate([r[1] for r in results])
        checked += len(blo)
        passed += int(ok.sum())
        failed = np.flatnonzero(~ok)
        if not len(failed):
            continue
        flo, fhi, excess = blo[failed], bhi[failed], excess[failed]
        centres = 0.5 * (flo + fhi)
        counter = ~float_decreases(centres)
        if np.any(counter):
            level = float(down(np.min(np.sum(centres[counter] ** 2, axis=1)) * (1 - 1e-9)))
            if level < rho:
                rho, limited_by = level, "a counterexample of the float step map"
        half = 0.5 * (fhi - flo)
        widest = half.max(axis=1)
        # Bisected down to a size relative to the box's distance from the goal (or an absolute
        # floor): smaller boxes would not fit the Taylor models much better.
        floor = np.maximum(min_half_width, relative_size * np.sqrt(dist2_lower(flo, fhi)))
        small = widest <= floor
        if np.any(small):
            level = float(dist2_lower(flo[small], fhi[small]).min())
            if level < rho:
                rho, limited_by = level, "a box at the smallest size"
        split = ~small
        new_lo, new_hi = _split(flo[split], fhi[split], excess[split])
        lo, hi = np.concatenate([lo, new_lo]), np.concatenate([hi, new_hi])
        if progress is not None:
            progress(rho, checked, len(lo))
    # The closed sublevel set {|z|^2 <= rho'} with rho' just below rho is covered.
    rho = float(down(rho * (1 - 1e-12)))
    return SearchResult(
        rho, inner, s0, checked, passed, time.perf_counter() - start, timed_out, limited_by
    )


def _split(lo, hi, excess) -> tuple:
    """Children of failed boxes: a box that missed by a factor of 2 or more (the remainder is
    third order in the size) is halved across every side within 70 % of its widest, else across
    its widest side only."""
    if not len(lo):
        return lo, hi
    half = 0.5 * (hi - lo)
    many = excess >= 1e9
    cut = np.where(many[:, None], half >= 0.7 * half.max(axis=1, keepdims=True), False)
    cut[np.arange(len(lo)), np.argmax(half, axis=1)] = True
    out_lo, out_hi = [], []
    for pattern in np.unique(cut, axis=0):
        rows = np.flatnonzero(np.all(cut == pattern, axis=1))
        axes = np.flatnonzero(pattern)
        l, h = lo[rows], hi[rows]
        m = 0.5 * (l + h)
        for choice in itertools.product((0, 1), repeat=len(axes)):
            cl, ch = l.copy(), h.copy()
            for axis, side in zip(axes, choice, strict=True):
                if side:
                    cl[:, axis] = m[:, axis]
                else:
                    ch[:, axis] = m[:, axis]
            out_lo.append(cl)
            out_hi.append(ch)
    return np.concatenate(out_lo), np.concatenate(out_hi)
