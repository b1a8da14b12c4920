"""The pseudo-inverse law's solve, with an explicit rank refusal (never a silent inverse)."""

import numpy as np
import pydrake.math as drake_math
from scipy.linalg import lapack

from drake_ibvs.geometry.scalars import batch_rows, is_float_array, values

_EPS = float(np.finfo(float).eps)


def numerical_rank_floor(J) -> float:
    """The smallest ``sigma_min / sigma_max`` that round-off can tell from zero for a matrix of
    J's shape: ``max(m, n) eps`` (numpy's ``matrix_rank`` tolerance). Below it J is rank-deficient
    whatever ``rank_tolerance`` says (even 0)."""
    return max(np.shape(J)[-2:]) * _EPS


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
        # Above the numerical-rank floor too: with rank_tolerance 0 a singular J is still refused.
        # (Python floats: numpy scalar comparisons cost more than the test.)
        smallest, largest = float(sigma[-1]), float(sigma[0])
        if (
            info != 0
            or not smallest >= rank_tolerance * largest
            or not smallest > max(J.shape) * _EPS * largest
        ):
            return None
        return Vt.T @ ((U.T @ e) / sigma)
    ratio = singular_value_ratio(J)
    if not ratio > numerical_rank_floor(J) or ratio < rank_tolerance:
        return None
    JT = J.T
    return drake_math.inv(JT @ J) @ (JT @ e)


# The batch form's fast path: samples whose certified condition bound c >= cond(J)^2 (below) is at
# most this solve by the normal equations with one refinement step (relative error about
# c * eps before the refinement, cond(J) * eps after it: 1e-12 for the loop's cond(J) of 1e2-1e3).
_NORMAL_EQUATIONS_MAX_BOUND = 1e8


def pseudo_inverse_apply_batch(J, e, rank_tolerance):
    """``pseudo_inverse_apply`` of B problems at once: J (B, m, k), e (B, m). Float only.

    Returns ``(E, ok)``: ``E`` (B, k; the transpose of a contiguous (k, B) array) is ``J^+ e`` where ``ok`` (B, bool) and zero where J was
    refused, by the same test as the single form: ``sigma_min >= rank_tolerance * sigma_max`` and
    ``sigma_min`` above the numerical-rank floor.

    A batched SVD costs about 10 us per 16 x 6 problem, the whole budget of a batched loop step,
    so most samples take a certified shortcut: with G = J^T J (Cholesky, vectorised over the
    batch), ``c = trace(G) trace(G^-1)`` bounds ``sigma_max^2 / sigma_min^2`` from above (within a
    factor k of it). A sample with ``c <= 0.5 / rank_tolerance^2`` certainly passes the rank test;
    if also ``c <= 1e8`` it is solved by the normal equations with one step of iterative
    refinement. Every other sample (ill-conditioned, rank-deficient, or near the tolerance) goes
    through a batched SVD (``np.linalg.svd``), which decides the test exactly as the single form.
    """
    J = np.asarray(J, dtype=float)
    B, k = J.shape[0], J.shape[-1]
    E = np.zeros((k, B))
    ok = np.zeros(B, dtype=bool)
    if B == 0:
        return E.T, ok
    # Component-major (m, k, B) and (m, B): every formula below is vectorised over the last axis.
    J_rows, e_rows = batch_rows(J), batch_rows(e)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        G = _gram(J_rows)
        L_inv = _cholesky_inverse(G)  # NaN where G is not positive definite
        bound = np.einsum("iib->b", G) * np.einsum("ijb,ijb->b", L_inv, L_inv)
        rank_bound = 0.5 / rank_tolerance**2 if rank_tolerance > 0.0 else np.inf
        fast = bound <= min(_NORMAL_EQUATIONS_MAX_BOUND, rank_bound)
    index = np.flatnonzero(fast)
    if len(index):
        if len(index) < B:
            J_rows, e_rows, L_inv = J_rows[..., index], e_rows[..., index], L_inv[..., index]
        x = _gram_solve(L_inv, np.einsum("ikb,ib->kb", J_rows, e_rows))
        residual = e_rows - np.einsum("ikb,kb->ib", J_rows, x)
        x += _gram_solve(L_inv, np.einsum("ikb,ib->kb", J_rows, residual))
        if len(index) == B:
            E, ok = x, fast
        else:
            E[:, index] = x
            ok[index] = True
    rest = np.flatnonzero(~fast)
    if len(rest):
        U, sigma, Vt = np.linalg.svd(J[rest], full_matrices=False)
        floor = numerical_rank_floor(J)
        passed = (sigma[:, -1] >= rank_tolerance * sigma[:, 0]) & (
            sigma[:, -1] > floor * sigma[:, 0]
        )
        U, sigma, Vt = U[passed], sigma[passed], Vt[passed]
        e_passed = np.asarray(e, dtype=float)[rest[passed]]
        E[:, rest[passed]] = np.einsum(
            "bji,bj->ib", Vt, np.einsum("bji,bj->bi", U, e_passed) / sigma
        )
        ok[rest[passed]] = True
    return E.T, ok


def _gram(J):
    """``J^T J`` (k, k, B) of J (m, k, B)."""
    k = J.shape[1]
    G = np.empty((k, k, J.shape[2]))
    for i in range(k):
        for j in range(i + 1):
            G[i, j] = np.einsum("mb,mb->b", J[:, i], J[:, j])
            G[j, i] = G[i, j]
    return G


def _cholesky_inverse(G):
    """``L^-1`` (k, k, B) of the Cholesky factors ``G = L L^T`` of G (k, k, B), vectorised over
    the last axis (NaN where a G is not positive definite). Entry by entry on (B,) arrays: for
    k = 6 that is fewer and cheaper numpy calls than row-wise contractions."""
    k = G.shape[0]
    L = [[None] * k for _ in range(k)]
    inv_diagonal = [None] * k
    for j in range(k):
        pivot = G[j, j]
        for p in range(j):
            pivot = pivot - L[j][p] * L[j][p]
        inv_diagonal[j] = 1.0 / np.sqrt(pivot)
        for i in range(j + 1, k):
            t = G[i, j]
            for p in range(j):
                t = t - L[i][p] * L[j][p]
            L[i][j] = t * inv_diagonal[j]
    # Forward substitution for the columns of L^-1 (lower triangular, diagonal 1 / L_jj).
    L_inv = np.zeros_like(G)
    for j in range(k):
        L_inv[j, j] = inv_diagonal[j]
        for i in range(j + 1, k):
            t = L[i][j] * L_inv[j, j]
            for p in range(j + 1, i):
                t = t + L[i][p] * L_inv[p, j]
            L_inv[i, j] = -t * inv_diagonal[i]
    return L_inv


def _gram_solve(L_inv, g):
    """``G^-1 g = L^-T L^-1 g`` for g (k, B)."""
    return np.einsum("jib,jb->ib", L_inv, np.einsum("ijb,jb->ib", L_inv, g))
