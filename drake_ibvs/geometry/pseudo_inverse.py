"""The pseudo-inverse law's solve, with an explicit rank refusal (never a silent inverse)."""

import numpy as np
import pydrake.math as drake_math
from scipy.linalg import lapack

from drake_ibvs.geometry.scalars import is_float_array, values


def singular_value_ratio(J):
    """``sigma_min / sigma_max`` of J's values (0 for a zero matrix). Float result."""
    values_J = values(J)
    sigma = np.linalg.svd(values_J, compute_uv=False)
    return float(sigma[-1] / sigma[0]) if sigma[0] > 0.0 else 0.0


def pseudo_inverse_apply(J, e, rank_tolerance):
    """``J^+ e``, or None when ``sigma_min / sigma_max`` of J is below ``rank_tolerance``.

    A rank-deficient Jacobian is refused, never silently inverted. Float arrays go through one SVD
    (Moore-Penrose; the singular values give the rank check); AutoDiffXd arrays through the normal
    equations ``(J^T J)^-1 J^T e``, which equal it for full column rank and are differentiable.
    """
    if is_float_array(J) and is_float_array(e):
        # LAPACK's divide-and-conquer SVD called directly: numpy's wrapper costs as much again.
        U, sigma, Vt, info = lapack.dgesdd(J, compute_uv=1, full_matrices=0)
        if info != 0 or not sigma[-1] >= rank_tolerance * sigma[0] or sigma[0] == 0.0:
            return None
        return Vt.T @ ((U.T @ e) / sigma)
    if singular_value_ratio(J) < rank_tolerance:
        return None
    JT = J.T
    return drake_math.inv(JT @ J) @ (JT @ e)


def pseudo_inverse_apply_batch(J, e, rank_tolerance):
    """``pseudo_inverse_apply`` of B problems at once: J (B, m, k), e (B, m). Float only.

    Returns ``(E, ok)``: ``E`` (B, k) is ``J^+ e`` where ``ok`` (B, bool) and zero where J was
    refused, by the same test as the single form (``sigma_min >= rank_tolerance * sigma_max`` and
    ``sigma_max > 0``, from a batched SVD).
    """
    J = np.asarray(J, dtype=float)
    e = np.asarray(e, dtype=float)
    E = np.zeros(J.shape[:-2] + J.shape[-1:])
    if J.shape[0] == 0:
        return E, np.zeros(0, dtype=bool)
    U, sigma, Vt = np.linalg.svd(J, full_matrices=False)
    ok = (sigma[:, -1] >= rank_tolerance * sigma[:, 0]) & (sigma[:, 0] != 0.0)
    U, sigma, Vt = U[ok], sigma[ok], Vt[ok]
    E[ok] = np.einsum("bji,bj->bi", Vt, np.einsum("bji,bj->bi", U, e[ok]) / sigma)
    return E, ok
