"""Matrices for ``certify``: products of Intervals, Jets and Taylor models, Krawczyk's operator for
linear systems, and rigorous eigenvalue bounds (congruence and Gershgorin, Ostrowski)."""

import numpy as np

from drake_ibvs.stability.certify_interval import _U, Interval, Jet, as_interval, down, total, up


def value(x) -> Interval:
    """The range of a Jet's value, an affine form, a second-order model, an Interval or a float
    array."""
    if isinstance(x, Jet):
        return value(x.v)
    if hasattr(x, "range"):  # an affine form or a second-order model
        return x.range()
    return as_interval(x)


# --------------------------------------------------------------------------------------------------


def matmul(A, B):
    """A @ B over the last two axes of floats, Intervals or Jets (leading axes broadcast)."""
    if isinstance(A, np.ndarray) and isinstance(B, np.ndarray):
        return A @ B
    return total(A[..., :, :, None] * B[..., None, :, :], -2)


def matvec(A, x):
    """A @ x over the last axes (A (..., m, k), x (..., k))."""
    if isinstance(A, np.ndarray) and isinstance(x, np.ndarray):
        return np.einsum("...ij,...j->...i", A, x)
    return total(A * x[..., None, :], -1)


def transpose(A):
    """A^T over the last two axes."""
    if isinstance(A, np.ndarray):
        return np.swapaxes(A, -1, -2)
    n = len(A.shape)
    return A.swapaxes(n - 1, n - 2)


def row_sums_upper(A: Interval) -> np.ndarray:
    """Upper bounds of ``sum_j mag(A_ij)`` (..., m)."""
    m = A.mag
    n = m.shape[-1]
    return up(np.sum(m, axis=-1) * (1.0 + 2.0 * n * _U))


def gram_minus_identity(D: Interval) -> Interval:
    """``D^T D - I`` of interval matrices D (..., k, k), the diagonal as sums of squares."""
    S = matmul(transpose(D), D)
    diagonal = D.square().sum(-2) - 1.0  # (..., k)
    eye = np.eye(D.shape[-1], dtype=bool)
    return Interval(
        np.where(eye, diagonal.lo[..., None, :], S.lo),
        np.where(eye, diagonal.hi[..., None, :], S.hi),
    )


def certified_negative_definite(S: Interval) -> np.ndarray:
    """Whether every symmetric matrix in each interval matrix S (..., k, k) is negative definite.

    By congruence (Sylvester's law of inertia: ``Q^T S Q`` has the inertia of S for any
    nonsingular Q): with Q the float eigenvectors of mid(S), ``Q^T S Q`` is enclosed by interval
    arithmetic and tested by Gershgorin's discs (every disc left of 0). A singular Q would make
    ``Q^T S Q`` singular, which the test cannot pass, so Q needs no separate check.
    """
    mid = S.mid
    mid = 0.5 * (mid + np.swapaxes(mid, -1, -2))
    ok = np.all(np.isfinite(mid), axis=(-2, -1))
    _, Q = np.linalg.eigh(np.where(ok[..., None, None], mid, 0.0))
    C = matmul(transpose(Q), matmul(S, Q))
    eye = np.eye(S.shape[-1], dtype=bool)
    diagonal_hi = np.where(eye, C.hi, -np.inf).max(axis=-1)
    off = Interval(np.where(eye, 0.0, C.lo), np.where(eye, 0.0, C.hi))
    return ok & np.all(up(diagonal_hi + row_sums_upper(off)) < 0.0, axis=-1)


# --------------------------------------------------------------------------------------------------
# Linear systems: Krawczyk's operator with a float preconditioner
# --------------------------------------------------------------------------------------------------


def krawczyk(G: Interval, C: np.ndarray, b: Interval):
    """An enclosure of ``x = G^-1 b`` for every G in the interval matrices G (B, k, k) and every b
    in b (B, k, m), with C (B, k, k) an approximate inverse of mid(G).

    With R = I - C G and beta >= ||R||_inf for every G in the interval: beta < 1 proves every G
    nonsingular, ``|x - x~|_inf <= ||C (b - G x~)||_inf / (1 - beta)`` for x~ = C mid(b), and one
    Krawczyk step ``x~ + C (b - G x~) + R [-eta, eta]`` intersected with that ball encloses x.

    Returns:
        (x (B, k, m) Interval, NaN where beta >= 1; beta (B,) upper bounds of ||I - C G||_inf).
    """
    k = G.shape[-1]
    R = np.eye(k) - matmul(C, G)
    beta = row_sums_upper(R).max(axis=-1)
    beta = np.where(np.isfinite(beta), beta, np.inf)
    x_approx = np.einsum("bij,bjm->bim", C, b.mid)
    residual = b - total(G[..., :, :, None] * x_approx[..., None, :, :], -2)
    correction = total(C[..., :, :, None] * residual[..., None, :, :], -2)
    with np.errstate(invalid="ignore", divide="ignore"):
        eta = up(up(correction.mag.max(axis=-2)) / down(1.0 - beta)[..., None])  # (B, m)
    eta = np.where((beta < 1.0)[..., None], eta, np.nan)
    ball = Interval(
        np.broadcast_to(-eta[..., None, :], b.shape), np.broadcast_to(eta[..., None, :], b.shape)
    )
    step = correction + total(R[..., :, :, None] * ball[..., None, :, :], -2)
    return step.intersect(ball) + x_approx, beta


def inverse_norm_bound(C: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """An upper bound of ||G^-1||_2 for every symmetric G in interval matrices whose Krawczyk
    beta (``krawczyk``) is below 1: ``||C||_inf / (1 - beta)`` (for a symmetric matrix the 2-norm
    is at most the inf-norm, and ``G^-1 = (C G)^-1 C`` with ``||(C G)^-1||_inf <= 1 / (1 - beta)``)."""
    norm_C = row_sums_upper(Interval(C)).max(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        bound = up(norm_C / down(1.0 - beta))
    return np.where(beta < 1.0, bound, np.inf)


def solve_normal_equations(G, g):
    """``E = G^-1 g`` for the Gram matrices G = J^T J and g = J^T e (B, k, k), (B, k): float
    arrays (numpy's solve), Intervals or Jets (Krawczyk; a Jet's gradient solves
    ``G dE = dg - dG E`` by the same operator).

    Returns:
        (E (B, k), beta (B,) as ``krawczyk``'s, (B,) upper bounds of ||G^-1||_2); for floats
        beta = 0 and the float ||G^-1||_2.
    """
    if isinstance(G, np.ndarray) and isinstance(g, np.ndarray):
        E = np.linalg.solve(G, g[..., None])[..., 0]
        return E, np.zeros(len(G)), 1.0 / np.linalg.eigvalsh(G)[..., 0]
    Gv, gv = value(G), value(g)
    B, k = gv.shape[0], gv.shape[-1]
    Gv = Gv.broadcast_to((B, k, k))
    mid = Gv.mid
    finite = np.all(np.isfinite(mid), axis=(-2, -1))
    mid = np.where(finite[:, None, None], mid, np.eye(k))
    try:
        C = np.linalg.inv(mid)
    except np.linalg.LinAlgError:
        C = np.linalg.pinv(mid)
    E, beta = krawczyk(Gv, C, gv.expand())
    E = E[..., 0]
    inverse_norm = inverse_norm_bound(C, beta)
    if not isinstance(g, Jet):
        return E, beta, inverse_norm
    rhs = g.d
    if isinstance(G, Jet):  # dG E
        rhs = rhs - total(G.d * E[:, None, :, None], 2)
    dE, _ = krawczyk(Gv, C, rhs)
    return Jet(E, dE), beta, inverse_norm


def eigenvalue_lower_bound(M: np.ndarray) -> np.ndarray:
    """Rigorous lower bounds of the smallest eigenvalue of symmetric float matrices M (..., k, k).

    With Q the float eigenvectors, ``C = Q^T M Q`` is formed in floats with the a-priori bound
    ``gamma |Q^T| |M| |Q|`` of its rounding (gamma = (4k + 4) u, generous for products of three
    k x k matrices); Gershgorin's discs of C, widened by that bound, give g <= lambda_min(Q^T M Q);
    by Ostrowski's theorem the eigenvalues of ``Q^T M Q`` are those of M scaled by factors in
    ``[1 - eps, 1 + eps]`` with ``eps >= ||Q^T Q - I||_inf`` (bounded the same way), so
    ``lambda_min(M) >= g / (1 + eps)`` for g > 0 and ``g / (1 - eps)`` otherwise. Non-finite input
    gives -inf.
    """
    M = np.asarray(M, dtype=float)
    ok = np.all(np.isfinite(M), axis=(-2, -1))
    M = np.where(ok[..., None, None], M, 0.0)
    _, Q = np.linalg.eigh(M)
    QT = np.swapaxes(Q, -1, -2)
    k = M.shape[-1]
    gamma = (4 * k + 4) * _U
    C = QT @ M @ Q
    E = up((np.abs(QT) @ np.abs(M) @ np.abs(Q)) * gamma)
    eye = np.eye(k, dtype=bool)
    radius = up(np.sum(np.where(eye, E, np.abs(C) + E), axis=-1) * (1.0 + 2.0**-40))
    diagonal = np.diagonal(C, axis1=-2, axis2=-1)
    g = down(diagonal - radius).min(axis=-1)
    O = QT @ Q - np.eye(k)
    E_O = (np.abs(QT) @ np.abs(Q)) * gamma
    eps = up(np.max(np.sum(np.abs(O) + E_O, axis=-1), axis=-1) * (1.0 + 2.0**-40))
    with np.errstate(invalid="ignore", divide="ignore"):
        bound = np.where(g > 0.0, down(g / up(1.0 + eps)), down(g / down(1.0 - eps)))
    return np.where(ok & (eps < 0.5), bound, -np.inf)
