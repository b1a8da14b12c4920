"""Affine forms (first-order Taylor models) over a box, for ``certify``.

An ``Affine`` array is, for each entry, ``c + sum_k a_k delta_k + [-r, r]`` over the box's
normalised coordinates ``delta`` in [-1, 1]^k: the centre value c, the linear coefficients a
(trailing axis) and a remainder radius r. Each operation returns a form that encloses the exact
result at every point of the box for every function inside its operands' forms: the linear parts
combine exactly (the correlations an interval loses, e.g. between the image error and the
Jacobian's pseudo-inverse, are kept), and what is not linear goes into r with a bound: products
``(A_x + r_x)(A_y + r_y)`` (``A = sum_k |a_k|``), a unary function f by Taylor's theorem with
``sup |f''|`` over the operand's range. Float rounding of c and a is bounded by ``2 u`` of each
computed value (u = 2^-53, IEEE round to nearest) and added to r; r itself is computed with a
relative slack of 2^-40 and one ulp up, which covers its own rounding (every formula for r is a
sum of fewer than 10^4 non-negative rounded terms).
"""

import itertools

import numpy as np

from drake_ibvs.stability.certify_interval import Interval, down, up
from drake_ibvs.stability.certify_linalg import (
    eigenvalue_lower_bound,
    krawczyk,
    matmul,
    matvec,
    transpose,
)

_U2 = 2.0**-52  # 2 u
_TINY = 2.0**-1060  # absolute slack for underflowing products


def _bound(x):
    """An upper bound of the exact value of a float formula of non-negative terms."""
    return up(np.asarray(x, dtype=float) * (1.0 + 2.0**-40) + _TINY)


def _abs_sum(a):
    return np.sum(np.abs(a), axis=-1)


class Affine:
    """Arrays of affine forms ``c + a . delta + [-r, r]`` (see the module).

    Args:
        c: centre values (shape S).
        a: linear coefficients (S + (k,)).
        r: remainder radii (S), >= 0.
    """

    __slots__ = ("a", "c", "r")
    FIELDS = ("c", "a", "r")  # the constructor's arguments, in order
    __array_ufunc__ = None

    def __init__(self, c, a, r):
        self.c = np.asarray(c, dtype=float)
        self.a = np.asarray(a, dtype=float)
        self.r = np.asarray(r, dtype=float)

    @classmethod
    def seeds(cls, lo, hi) -> "Affine":
        """The coordinates of boxes [lo, hi] (B, k): ``z_j = m_j + h_j delta_j``, with the float
        midpoint m and a half-width h that covers [lo, hi] (the rounding of m and h goes into
        r)."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        m = 0.5 * lo + 0.5 * hi
        h = up(np.maximum(hi - m, m - lo))
        k = lo.shape[-1]
        a = np.zeros((*lo.shape, k))
        idx = np.arange(k)
        a[..., idx, idx] = h
        return cls(m, a, np.zeros(lo.shape))

    @classmethod
    def constant(cls, x, k) -> "Affine":
        x = x if isinstance(x, Interval) else Interval(x)
        m = x.mid
        r = _bound(np.maximum(x.hi - m, m - x.lo))
        return cls(m, np.zeros((*np.shape(m), k)), r)

    # ---- shape -------------------------------------------------------------------------------

    @property
    def shape(self):
        return self.c.shape

    @property
    def k(self) -> int:
        return self.a.shape[-1]

    def __getitem__(self, index) -> "Affine":
        index = index if isinstance(index, tuple) else (index,)
        return Affine(self.c[index], self.a[(*index, slice(None))], self.r[index])

    def reshape(self, *shape) -> "Affine":
        return Affine(
            self.c.reshape(*shape), self.a.reshape(*shape, self.k), self.r.reshape(*shape)
        )

    def broadcast_to(self, shape) -> "Affine":
        return Affine(
            np.broadcast_to(self.c, shape),
            np.broadcast_to(self.a, (*shape, self.k)),
            np.broadcast_to(self.r, shape),
        )

    def expand(self) -> "Affine":
        """A trailing value axis of length 1 (before the coefficients' axis)."""
        return Affine(self.c[..., None], self.a[..., None, :], self.r[..., None])

    def swapaxes(self, i, j) -> "Affine":
        return Affine(
            np.swapaxes(self.c, i, j), np.swapaxes(self.a, i, j), np.swapaxes(self.r, i, j)
        )

    # ---- ranges ------------------------------------------------------------------------------

    @property
    def radius(self) -> np.ndarray:
        """An upper bound of the largest deviation from c over the box: A + r."""
        return _bound(_abs_sum(self.a) + self.r)

    def range(self) -> Interval:
        """The interval each form spans over the box."""
        w = self.radius
        return Interval(down(self.c - w), up(self.c + w))

    @property
    def mid(self) -> np.ndarray:
        return self.c

    # ---- arithmetic --------------------------------------------------------------------------

    def _with_rounding(self, c, a, r_exact_terms) -> "Affine":
        """A form from computed c, a and the radius terms, plus the rounding of c and a."""
        return Affine(c, a, _bound(r_exact_terms + _U2 * (np.abs(c) + _abs_sum(a)) + _TINY))

    def __neg__(self) -> "Affine":
        return Affine(-self.c, -self.a, self.r)

    def __add__(self, other) -> "Affine":
        if isinstance(other, Affine):
            return self._with_rounding(self.c + other.c, self.a + other.a, self.r + other.r)
        if isinstance(other, Interval):
            m = other.mid
            rad = np.maximum(other.hi - m, m - other.lo)
            c = self.c + m
            return self._with_rounding(c, np.broadcast_to(self.a, (*c.shape, self.k)), self.r + rad)
        if hasattr(other, "d"):  # a Jet
            return NotImplemented
        k = np.asarray(other, dtype=float)
        c = self.c + k
        return self._with_rounding(c, np.broadcast_to(self.a, (*c.shape, self.k)), self.r + 0.0 * c)

    __radd__ = __add__

    def __sub__(self, other) -> "Affine":
        if isinstance(other, Affine | Interval) or not hasattr(other, "d"):
            return self + (-other)
        return NotImplemented

    def __rsub__(self, other) -> "Affine":
        return (-self) + other

    def __mul__(self, other) -> "Affine":
        if isinstance(other, Affine):
            x, y = self, other
            c = x.c * y.c
            a = x.c[..., None] * y.a + y.c[..., None] * x.a
            Ax, Ay = _abs_sum(x.a), _abs_sum(y.a)
            terms = (
                np.abs(x.c) * y.r
                + np.abs(y.c) * x.r
                + (Ax + x.r) * (Ay + y.r)
                + _U2 * (np.abs(x.c) * Ay + np.abs(y.c) * Ax)
            )
            return self._with_rounding(c, a, terms)
        if isinstance(other, Interval):
            m = other.mid
            rad = np.maximum(other.hi - m, m - other.lo)
            out = self * m
            return Affine(out.c, out.a, _bound(out.r + (np.abs(self.c) + self.radius) * rad))
        if hasattr(other, "d"):
            return NotImplemented
        k = np.asarray(other, dtype=float)
        return self._with_rounding(self.c * k, self.a * k[..., None], np.abs(k) * self.r)

    __rmul__ = __mul__

    def square(self) -> "Affine":
        """x^2: the quadratic part ``(a . delta + e)^2`` is in [0, (A + r)^2], so half of it
        moves into the centre."""
        A = _abs_sum(self.a)
        q = (A + self.r) ** 2
        c = self.c * self.c + 0.5 * q
        a = 2.0 * self.c[..., None] * self.a
        terms = 2.0 * np.abs(self.c) * self.r + 0.5 * q + _U2 * (q + np.abs(self.c) * A)
        return self._with_rounding(c, a, terms)

    def _unary(self, f, df, d2f_bound) -> "Affine":
        """f(x) by Taylor's theorem at c: ``f(c) + f'(c) (x - c) + f''(xi) (x - c)^2 / 2``, with
        f(c) and f'(c) as Intervals (thin) and ``d2f_bound`` an upper bound of |f''| over the
        range."""
        fc, dfc = f(Interval(self.c)), df(Interval(self.c))
        A = _abs_sum(self.a)
        w = A + self.r
        c, slope = fc.mid, dfc.mid
        rad_f = np.maximum(fc.hi - c, c - fc.lo)
        rad_df = np.maximum(dfc.hi - slope, slope - dfc.lo)
        terms = rad_f + dfc.mag * self.r + rad_df * A + 0.5 * d2f_bound * w * w
        return self._with_rounding(c, slope[..., None] * self.a, terms)

    def reciprocal(self) -> "Affine":
        """1 / x (NaN where the range contains 0)."""
        X = self.range()
        m = X.mig
        bad = ~((X.lo > 0) | (X.hi < 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            d2 = _bound(2.0 / down(m * m * m))
        out = self._unary(
            lambda t: t.reciprocal(),
            lambda t: -(t.reciprocal().square()),
            np.where(bad, np.nan, d2),
        )
        return poison(out, bad)

    def __truediv__(self, other) -> "Affine":
        if isinstance(other, Affine):
            return self * other.reciprocal()
        if isinstance(other, Interval):
            return self * other.reciprocal()
        if hasattr(other, "d"):
            return NotImplemented
        return self * (1.0 / Interval(np.asarray(other, dtype=float)))

    def __rtruediv__(self, other) -> "Affine":
        return self.reciprocal() * other

    def sqrt(self) -> "Affine":
        """The square root (NaN where the range reaches 0 or below)."""
        X = self.range()
        bad = ~(X.lo > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            lo = np.where(bad, 1.0, X.lo)
            d2 = _bound(0.25 / down(lo * down(np.sqrt(lo))))
        out = self._unary(lambda t: t.sqrt(), lambda t: 0.5 / t.sqrt(), np.where(bad, np.nan, d2))
        return poison(out, bad)

    def apply_series(self, fn) -> "Affine":
        return series(fn, self)

    def sum(self, axis) -> "Affine":
        axis = axis if axis >= 0 else len(self.c.shape) + axis
        n = self.c.shape[axis]
        c, a = np.sum(self.c, axis), np.sum(self.a, axis)
        err = 2.0 * n * _U2 * (np.sum(np.abs(self.c), axis) + np.sum(_abs_sum(self.a), axis))
        return self._with_rounding(c, a, np.sum(self.r, axis) + err)

    def __repr__(self) -> str:
        return f"Affine(c={self.c!r}, r={self.r!r})"


def poison(x, bad):
    """A Taylor form (``Affine``, ``Quadratic``) with its centre and remainder NaN where ``bad``
    (the operation is undefined there: never certified)."""
    if np.any(bad):
        fields = (np.where(bad, np.nan, getattr(x, f)) if f in "cr" else getattr(x, f)
                  for f in type(x).FIELDS)  # fmt: skip
        return type(x)(*fields)
    return x


def stack_forms(cls, items, axis):
    """``np.stack`` of Taylor forms of class ``cls`` (``Affine``, ``Quadratic``; floats and
    Intervals among ``items`` as constants): each of its ``FIELDS`` stacked."""
    k = next(x.k for x in items if isinstance(x, cls))
    forms = [x if isinstance(x, cls) else cls.constant(x, k) for x in items]
    shape = np.broadcast_shapes(*(x.shape for x in forms))
    forms = [x.broadcast_to(shape) for x in forms]
    axis = axis if axis >= 0 else len(shape) + 1 + axis
    return cls(*(np.stack([getattr(x, f) for x in forms], axis) for f in cls.FIELDS))


def series(fn, u: Affine) -> Affine:
    """A ``PowerSeries`` of an affine form (Taylor at the centre, ``f''`` over the range)."""
    U = u.range()
    d2 = fn.second_derivative(U).mag
    out = u._unary(fn.value, fn.derivative, d2)
    return poison(out, ~(U.mag < 1))


# --------------------------------------------------------------------------------------------------
# The law's least squares over a box
# --------------------------------------------------------------------------------------------------


def vertex_min_eigenvalue(W0, Wk) -> np.ndarray:
    """A rigorous lower bound (B,) of ``min_delta lambda_min(W0 + sum_k Wk delta_k)`` over
    ``delta`` in [-1, 1]^k, for symmetric float W0 (B, n, n), Wk (B, n, n, k): lambda_min is
    concave, so its minimum over the cube is at a vertex; each vertex's matrix is formed in
    floats and its rounding bounded (entrywise ``2 k u`` of the sum of magnitudes)."""
    k = Wk.shape[-1]
    if not np.any(Wk):  # a constant matrix: one vertex
        return eigenvalue_lower_bound(W0)
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=k)))  # (2^k, k)
    V = W0[:, None] + np.einsum("bijk,vk->bvij", Wk, signs)
    err = up(
        (np.abs(W0)[:, None] + np.einsum("bijk->bij", np.abs(Wk))[:, None])
        * (2 * (k + 2) * 2.0**-53)
    )
    bound = eigenvalue_lower_bound(V).min(axis=1)
    # The rounding of each vertex matrix, as a symmetric perturbation: its 2-norm <= Frobenius.
    return down(bound - up(np.sqrt(np.sum(np.square(err[:, 0]), axis=(-2, -1)))))


def solve_least_squares(J, e):
    """The law's least squares ``y = (J^T J)^-1 J^T e`` over a box, with J (B or 1, nf, n) and e
    (B, nf) affine forms (J may be a constant Interval).

    ``y~ = y0 + sum_k y_k delta_k`` is the first-order solution at the box's centre (floats);
    the exact y satisfies ``y - y~ = W^-1 rho`` with ``W = J^T J`` and
    ``rho = J^T (e - J y~)`` (formed in the feature space, where its first-order part cancels),
    so ``|y - y~|_2 <= |rho|_2 / lambda_min(W)`` on the box, and lambda_min of W's form is
    bounded below at the vertices of its linear part, less the 2-norm of its remainder.

    Returns:
        (y (B, n) Affine, lambda_low (B,): a lower bound of lambda_min(J^T J) on the box, <= 0
        where the solve is not certified (then y is NaN)).
    """
    k = e.k
    if not isinstance(J, Affine):
        J = Affine.constant(J, k)
    B = e.shape[0]
    JT = transpose(J)
    W = matmul(JT, J)
    b = matvec(JT, e)
    W = W.broadcast_to((B, *W.shape[-2:]))
    W0 = 0.5 * (W.c + np.swapaxes(W.c, -1, -2))
    Wk = 0.5 * (W.a + np.swapaxes(W.a, -2, -3))
    Wr = 0.5 * (W.r + np.swapaxes(W.r, -1, -2))
    finite = np.all(np.isfinite(W0), axis=(-2, -1)) & np.all(np.isfinite(b.c), axis=-1)
    n = W0.shape[-1]
    W0s = np.where(finite[:, None, None], W0, np.eye(n))
    C = np.linalg.inv(W0s)
    y0 = np.einsum("bij,bj->bi", C, np.where(finite[:, None], b.c, 0.0))
    yk = np.einsum("bij,bjk->bik", C, b.a - np.einsum("bijk,bj->bik", W.a, y0))
    y_lin = Affine(y0, yk, np.zeros((B, n)))
    residual = e - matvec(J, y_lin)
    rho = matvec(JT, residual)
    rho_norm = _bound(np.sqrt(np.sum(np.square(rho.range().mag), axis=-1)))
    lam = vertex_min_eigenvalue(W0s, np.where(finite[:, None, None, None], Wk, 0.0))
    lam = down(lam - _bound(np.sqrt(np.sum(np.square(Wr), axis=(-2, -1)))))
    lam = np.where(finite & np.isfinite(lam), lam, -np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        eps = np.where(lam > 0.0, _bound(rho_norm / down(np.where(lam > 0, lam, 1.0))), np.nan)
    return Affine(y0, yk, np.broadcast_to(eps[:, None], (B, n))), lam


def solve_interval_least_squares(J, e):
    """``y = (J^T J)^-1 J^T e`` for Intervals (thin boxes): Krawczyk on the normal equations.

    Returns:
        (y (B, n), lambda_low (B,): a lower bound of lambda_min(J^T J), <= 0 if not certified).
    """
    JT = transpose(J)
    W = matmul(JT, J)
    b = matvec(JT, e)
    B = b.shape[0]
    W = W.broadcast_to((B, *W.shape[-2:]))
    mid = W.mid
    finite = np.all(np.isfinite(mid), axis=(-2, -1))
    C = np.linalg.inv(np.where(finite[:, None, None], mid, np.eye(mid.shape[-1])))
    y, beta = krawczyk(W, C, b.expand())
    norm_C = np.max(np.sum(np.abs(C), axis=-1), axis=-1) * (1 + 1e-12)
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = np.where(beta < 1.0, down((1.0 - beta) / up(norm_C)), -np.inf)
    return y[..., 0], lam
