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
import math
import time

from drake_ibvs.stability.certify_certificate import Certificate
from drake_ibvs.stability.certify_degree_certificate import QuarticCertificate
from drake_ibvs.stability.certify_degree_proof import (
    FloatQuartic,
    QuarticEvaluator,
    evaluate_quartic_in_worker,
    sampled_quartic_level,
    validate_quartic,
)
from drake_ibvs.stability.certify_degree_search import OUTER, SCALES, FloatStepZ, search_quartic
from drake_ibvs.stability.certify_polynomial import Polynomial
from drake_ibvs.stability.certify_quadratic import Quadratic

DEGREES = (2, 4)  # the degrees certify supports
QUADRATIC_SHARE = 0.5  # the quadratic core's share of certify's budgets at degree 4


def refuse_degree(degree) -> None:
    """Raises ValueError (``degree: ...``) for a degree ``certify`` does not support."""
    if degree not in DEGREES:
        raise ValueError(
            f"degree: 2 (a quadratic V) or 4 (a quartic V over the quadratic core) only (got "
            f"{degree}): no other degree has a search and a validated check here"
        )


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
