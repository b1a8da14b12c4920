"""``certificate.json``: what ``drake-ibvs certify`` writes (issue 18), in one function.

Keys (``document``): ``status`` (``STATUSES``), ``scenario``, ``jacobian``, ``robot``, ``chart``
and ``state_names`` (the state coordinates V is written in), ``lyapunov_function`` (V as
monomials: each ``exponents`` over the states and its ``coefficient``; V(x) = x^T P x, or at
degree 4 V4 with its quadratic core, ``certify_degree``), ``rho``,
``method`` and ``solver`` (what proved it, its status and wall time), ``translation_radius_m``,
``rotation_radius_deg`` (the largest pure translation ball and rotation inside the certified
set), ``volume`` (the ellipsoid's volume in the states' units), the certificate's own fields
(``certificate``: P, M, the boxes, the semi-axes, ...), the sampled checks (``checks``:
``inside``, ``boundary_scale``, ``slices``) and ``versions``.
"""

import math

import numpy as np

from drake_ibvs.results import versions

# certified: rho > 0; rho_zero: no level was proved (a legitimate answer: the proof found no
# level below which V decreases everywhere, or the goal is not stable); solver_failed: the
# certification stopped on an error (its message in solver.status).
STATUSES = ("certified", "rho_zero", "solver_failed")
SOLVER = (
    "drake_ibvs validated branch and bound: interval arithmetic with outward rounding, interval "
    "jets and second-order Taylor models of the step map over boxes"
)


def monomials(P: np.ndarray) -> list:
    """V(x) = x^T P x as monomials: ``{"exponents": [...], "coefficient": c}``, i <= j."""
    n = len(P)
    out = []
    for i in range(n):
        for j in range(i, n):
            exponents = [0] * n
            exponents[i] += 1
            exponents[j] += 1
            c = P[i, i] if i == j else P[i, j] + P[j, i]
            out.append({"exponents": exponents, "coefficient": float(c)})
    return out


def ellipsoid_volume(P: np.ndarray, rho: float) -> float:
    """The volume of {x : x^T P x <= rho} (the states' units)."""
    n = len(P)
    unit_ball = math.pi ** (n / 2) / math.gamma(n / 2 + 1)
    return float(unit_ball * rho ** (n / 2) / math.sqrt(np.linalg.det(P))) if rho > 0 else 0.0


def document(certificate, checks: dict | None = None) -> dict:
    """certificate.json's content for a ``Certificate`` and its sampled checks."""
    c = certificate.to_dict()
    status = "certified" if certificate.rho > 0 else "rho_zero"
    if hasattr(certificate, "lyapunov_document"):  # degree 4 (``certify_degree``)
        status = "certified" if certificate.rho > 0 or certificate.core_rho > 0 else "rho_zero"
    return {
        "status": status,
        "scenario": certificate.scenario,
        "jacobian": certificate.jacobian,
        "robot": certificate.robot,
        "chart": certificate.chart,
        "state_names": list(certificate.state_names),
        "lyapunov_function": None
        if certificate.lyapunov == "none"  # an unstable goal has none
        else certificate.lyapunov_document()
        if hasattr(certificate, "lyapunov_document")
        else {
            "form": "V(x) = x^T P x = sum of coefficient * prod(x_i ** exponents_i)",
            "degree": 2,
            "monomials": monomials(certificate.P),
        },
        "rho": certificate.rho,
        "method": certificate.method,
        "solver": {
            "name": SOLVER,
            "status": "timed_out" if certificate.timed_out else "finished",
            "limited_by": certificate.limited_by,
            "wall_time_s": certificate.wall_time_s,
            "lyapunov_equation": "scipy.linalg.solve_discrete_lyapunov",
        },
        "translation_radius_m": certificate.translation_radius_m,
        "rotation_radius_deg": certificate.rotation_radius_deg,
        "volume": getattr(certificate, "volume", None)
        or ellipsoid_volume(certificate.P, certificate.rho),
        "meaning": getattr(certificate, "meaning", None)
        or (
            "every state x with 0 < V(x) <= rho keeps the loop defined and has V(F(x)) < V(x) "
            "(F: the 50 ms step map), so every run from it converges to the goal"
            if status == "certified"
            else "no level rho > 0 was proved: the certified set is empty (not a failure)"
        ),
        "certificate": c,
        "checks": checks or {},
        "versions": versions(),
    }


def failed_document(scenario, error: BaseException) -> dict:
    """certificate.json's content when the certification stopped on an error."""
    return {
        "status": "solver_failed",
        "scenario": scenario.name,
        "jacobian": scenario.jacobian_kind.value,
        "robot": scenario.robot_kind.value,
        "rho": 0.0,
        "solver": {"name": SOLVER, "status": f"{type(error).__name__}: {error}"},
        "versions": versions(),
    }
