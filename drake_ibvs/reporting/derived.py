"""Quantities derived from a logged run after the fact: the target points' depths at each sample,
and the image Jacobian the law used there (with its condition number).

Nothing here re-simulates: every quantity is a function of the ``Result``'s logged arrays and its
scenario, computed with the same functions the loop uses (``geometry.points_in_camera``, the
``IbvsController``'s own ``jacobian``), so a figure shows what the law saw.
"""

import numpy as np

from drake_ibvs import geometry
from drake_ibvs.loop import controller_parameters
from drake_ibvs.results import Result
from drake_ibvs.systems.controller import IbvsController_


def point_depths(result: Result) -> np.ndarray:
    """(N+1, n) each target point's depth Z in the camera frame C at t_k (m), from the logged
    pose: what the geometric camera's ``point_depths`` port gave the monocular oracles."""
    p_WP = result.X_WO.multiply(result.scenario.p_OP.T).T
    return np.array([geometry.points_in_camera(x_WC, p_WP)[:, 2] for x_WC in result.x_WC])


def twist_columns(result: Result) -> list:
    """The twist components the law solves for (indices into (vx, vy, vz, wx, wy, wz)): the
    SCARA's four under the consistent arm law, else all six."""
    selection = controller_parameters(result.scenario).twist_selection
    return list(range(6)) if selection is None else list(selection)


def law_jacobians(result: Result) -> np.ndarray:
    """(N+1, nf, m) the image Jacobian the law inverted at each sample: its Jacobian choice at the
    logged features with the assumed calibration (``calibration.focal_length``, ``baseline``) and,
    for the kinds that need them, the true depths; restricted to ``twist_columns`` (m of 6). NaN
    at a sample where a point is at or behind the camera's centre (depth <= 0: no Jacobian; such
    a sample is an ``infeasible_start`` or the step a run stopped on)."""
    scenario = result.scenario
    law = IbvsController_[float](controller_parameters(scenario))
    depths = point_depths(result) if scenario.jacobian_kind.needs_depths else None
    f, d = scenario.assumed_focal_length, scenario.assumed_baseline
    columns = twist_columns(result)
    out = np.full((len(result.features), len(result.desired_features), len(columns)), np.nan)
    for k, s in enumerate(result.features):
        depths_k = None if depths is None else depths[k]
        if depths_k is not None and not np.all(depths_k > 0.0):
            continue
        out[k] = law.jacobian(s, result.desired_features, depths_k, f, d)[:, columns]
    return out


def jacobian_condition_numbers(result: Result) -> np.ndarray:
    """(N+1,) the 2-norm condition number sigma_max / sigma_min of the law's Jacobian at each
    sample (``law_jacobians``); inf where it is rank-deficient, NaN where it is not defined."""
    J = law_jacobians(result)
    out = np.full(len(J), np.nan)
    # Only finite matrices reach LAPACK (it reports a non-finite one on stderr itself).
    finite = np.all(np.isfinite(J), axis=(1, 2))
    if np.any(finite):
        sigma = np.linalg.svd(J[finite], compute_uv=False)
        with np.errstate(divide="ignore"):
            out[finite] = sigma[:, 0] / sigma[:, -1]
    return out
