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
  the goal's, ``e = q - q*`` (see ``certify_scara``), 4 states; with a latency
  (``CHART_SCARA_LATENCY``) also the held joint command, ``(e, w)``, 8 states (see
  ``certify_latency``). The dynamic SCARA (a second-order servo under a 1 ms continuous-time
  plant) and the free camera with a latency (12 states) are not supported.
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
- Degree 4 (``degree=4``): a quartic V4 over the quadratic certificate, searched by a linear
  program and proved by its own branch and bound outside the quadratic core (``certify_degree``).
- Result: ``Certificate`` with its coordinate maps and sizes (``certify_certificate``); the
  step maps, Q, the verified M^-1 and the sampled level (``certify_lyapunov``). This module holds
  what is supported and the entry point, ``certify``.

A sampled check is not a certificate; the tests sample anyway (runs from the certified set's
boundary converge; points where the loop fails are never inside).
"""

import time

import numpy as np
import scipy.linalg

from drake_ibvs.conventions import JacobianKind, Robot, Vision
from drake_ibvs.scenarios import Scenario, validate
from drake_ibvs.stability.certify_affine import Affine
from drake_ibvs.stability.certify_certificate import Certificate, chart_of
from drake_ibvs.stability.certify_degree import QUADRATIC_SHARE, extend_to_quartic, refuse_degree
from drake_ibvs.stability.certify_latency import has_latency_states, lyapunov_factor
from drake_ibvs.stability.certify_lyapunov import (
    CertificationError,
    FloatDecrease,
    chart_linearization,
    lyapunov_weight,
    sampled_level,
    search_model,
    step_model,
    verified_inverse,
)
from drake_ibvs.stability.certify_quadratic import Quadratic
from drake_ibvs.stability.certify_search import BoxEvaluator, evaluate_in_worker, search

# A spectral radius within this of 1 is marginal (lambda T at 0 or 2, to rounding).
MARGINAL_TOLERANCE = 1e-9
METHODS = ("taylor2", "affine")  # second-order Taylor models (default), affine forms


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
    if scenario.latency > 0.0 and not scenario.is_scara:
        raise ValueError(
            "controller.latency: the free camera's held twist is not supported (latency 0 only; "
            "the kinematic SCARA's is): with it the state has 12 dimensions and each shell of "
            "the branch and bound 3^12 - 1 = 531,440 boxes"
        )
    if scenario.measurement.is_active:
        raise ValueError(
            "measurement: noise, rounding and dropped frames are a disturbance, not dynamics: "
            "certify the scenario without its measurement section"
        )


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
    degree: int = 2,
    quartic: dict | None = None,
) -> Certificate:
    """A certified inner estimate of the region of attraction of the scenario's goal.

    Args:
        scenario: a validated geometric free-camera or kinematic SCARA scenario, constant
            gain, no measurement model, a latency only on the SCARA (``check_supported``).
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
        degree: 2 (V = |z|^2) or 4 (a quartic V4 over the quadratic certificate, which gets
            ``certify_degree.QUADRATIC_SHARE`` of the budgets: ``certify_degree``, a
            ``QuarticCertificate``).
        quartic: degree 4's options (``certify_degree.extend_to_quartic``'s ``scales``,
            ``samples``).

    Raises:
        ValueError: an unsupported field (``check_supported``), an unknown method or Q, a
            degree other than 2 and 4.
        CertificationError: the proof's own machinery failed.
    """
    start = time.perf_counter()
    validate(scenario, max_steps=max_steps)
    check_supported(scenario)
    refuse_degree(degree)
    if degree != 2 and has_latency_states(scenario):
        raise ValueError(
            "degree: only 2 with controller.latency (the quartic's search and proof are over the "
            "states without the held command)"
        )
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
            robot=scenario.robot_kind.value, chart=chart_of(scenario),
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
    if has_latency_states(scenario):  # e = M_ee zeta: a search over 4-D boxes (certify_latency)
        M = lyapunov_factor(P)
    else:
        M = np.linalg.inv(np.linalg.cholesky(P).T)
    model = search_model(scenario, M, verified_inverse(M))
    decreases = (
        model.float_decrease() if has_latency_states(scenario) else FloatDecrease(scenario, M)
    )
    sampled = min(sampled_level(decreases), getattr(model, "level_cap", np.inf))
    A_z = np.linalg.solve(M, A @ M)
    kappa = float(np.linalg.eigvalsh(np.eye(len(A)) - A_z.T @ A_z)[0])
    kappa = getattr(model, "kappa", kappa)
    seeds = {"taylor2": Quadratic, "affine": Affine}[method]
    share = 1.0 if degree == 2 else QUADRATIC_SHARE
    options = dict(
        float_decreases=decreases,
        seeds=seeds,
        time_budget_s=share * time_budget_s - (time.perf_counter() - start),
        max_boxes=None if max_boxes is None else max(1, int(share * max_boxes)),
        min_half_width=min_half_width,
        chunk=chunk,
        progress=progress,
    )
    rho_start = sampled if level is None else min(float(level), getattr(model, "level_cap", np.inf))
    if workers > 1:
        from pydrake.common.yaml import yaml_dump_typed

        from drake_ibvs.stability.pool import study_executor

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
    certificate = Certificate(
        scenario=scenario.name,
        jacobian=scenario.jacobian_kind.value,
        robot=scenario.robot_kind.value,
        chart=chart_of(scenario),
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
    if degree == 2:
        return certificate
    return extend_to_quartic(
        certificate, scenario, model, kappa=kappa, seeds=seeds, chunk=chunk, workers=workers,
        time_budget_s=time_budget_s - (time.perf_counter() - start), progress=progress,
        max_boxes=None if max_boxes is None else max(1, max_boxes - result.boxes_checked),
        **(quartic or {}),
    )  # fmt: skip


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
    "certify",
    "check_supported",
]
