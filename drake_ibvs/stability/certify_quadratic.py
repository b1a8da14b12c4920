"""Second-order Taylor models over a box, for ``certify``.

A ``Quadratic`` array is, for each entry, ``c + a . delta + delta^T q delta + [-r, r]`` over the
box's normalised coordinates ``delta`` in [-1, 1]^k (q symmetric). The constant, linear and
quadratic parts combine exactly (up to float rounding, bounded and added to r), so the image
error's quadratic terms pass through the law's pseudo-inverse with their correlations: what an
affine form loses (its remainder, amplified by the pseudo-inverse's large gains in the weak
directions) is now third order. Products bound the cubic and quartic terms by
``A_x Q_y + A_y Q_x + Q_x Q_y`` (A, Q: the sums of |a|, |q|); a unary f by Taylor's theorem to
third order with ``sup |f'''|`` over the operand's range. Rounding: as ``certify_affine``.
"""

import numpy as np

from drake_ibvs.stability.certify_affine import (
    _TINY,
    _U2,
    Affine,
    _bound,
    poison,
    solve_interval_least_squares,
    stack_forms,
    vertex_min_eigenvalue,
)
from drake_ibvs.stability.certify_interval import Interval, Jet, down, jet_stack, stack, up
from drake_ibvs.stability.certify_linalg import matmul, matvec, transpose


def _asum(a):
    return np.sum(np.abs(a), axis=-1)


def _qsum(q):
    return np.sum(np.abs(q), axis=(-2, -1))


def _outer(a, b):
    """sym(a b^T) over the last axis (..., k) -> (..., k, k): ``(a . delta)(b . delta) =
    delta^T sym(a b^T) delta``. Every q is kept symmetric, the form's one canonical matrix, so
    that equal quadratic parts cancel coefficient by coefficient (``e - J y~``)."""
    o = a[..., :, None] * b[..., None, :]
    return 0.5 * (o + np.swapaxes(o, -1, -2))


class Quadratic:
    """Arrays of second-order Taylor models (see the module).

    Args:
        c: centre values (S); a: (S + (k,)); q: (S + (k, k)) symmetric; r: (S) >= 0.
    """

    __slots__ = ("_A", "_Q", "a", "c", "q", "r")
    FIELDS = ("c", "a", "q", "r")  # the constructor's arguments, in order
    __array_ufunc__ = None

    def __init__(self, c, a, q, r):
        self.c = np.asarray(c, dtype=float)
        self.a = np.asarray(a, dtype=float)
        self.q = np.asarray(q, dtype=float)
        self.r = np.asarray(r, dtype=float)
        self._A = self._Q = None

    @property
    def A(self) -> np.ndarray:
        """sum_k |a_k| (cached)."""
        if self._A is None:
            self._A = _asum(self.a)
        return self._A

    @property
    def Q(self) -> np.ndarray:
        """sum_kl |q_kl| (cached): |delta^T q delta| <= Q on the cube."""
        if self._Q is None:
            self._Q = _qsum(self.q)
        return self._Q

    @classmethod
    def seeds(cls, lo, hi) -> "Quadratic":
        """The coordinates of boxes [lo, hi] (B, k), as ``Affine.seeds``."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        m = 0.5 * lo + 0.5 * hi
        h = up(np.maximum(hi - m, m - lo))
        k = lo.shape[-1]
        a = np.zeros((*lo.shape, k))
        idx = np.arange(k)
        a[..., idx, idx] = h
        return cls(m, a, np.zeros((*lo.shape, k, k)), np.zeros(lo.shape))

    @classmethod
    def constant(cls, x, k) -> "Quadratic":
        x = x if isinstance(x, Interval) else Interval(x)
        m = x.mid
        r = _bound(np.maximum(x.hi - m, m - x.lo))
        s = np.shape(m)
        return cls(m, np.zeros((*s, k)), np.zeros((*s, k, k)), r)

    # ---- shape -------------------------------------------------------------------------------

    @property
    def shape(self):
        return self.c.shape

    @property
    def k(self) -> int:
        return self.a.shape[-1]

    def __getitem__(self, index) -> "Quadratic":
        index = index if isinstance(index, tuple) else (index,)
        s = slice(None)
        return Quadratic(self.c[index], self.a[(*index, s)], self.q[(*index, s, s)], self.r[index])

    def reshape(self, *shape) -> "Quadratic":
        k = self.k
        return Quadratic(
            self.c.reshape(*shape),
            self.a.reshape(*shape, k),
            self.q.reshape(*shape, k, k),
            self.r.reshape(*shape),
        )

    def broadcast_to(self, shape) -> "Quadratic":
        k = self.k
        return Quadratic(
            np.broadcast_to(self.c, shape),
            np.broadcast_to(self.a, (*shape, k)),
            np.broadcast_to(self.q, (*shape, k, k)),
            np.broadcast_to(self.r, shape),
        )

    def expand(self) -> "Quadratic":
        return Quadratic(
            self.c[..., None], self.a[..., None, :], self.q[..., None, :, :], self.r[..., None]
        )

    def swapaxes(self, i, j) -> "Quadratic":
        return Quadratic(
            np.swapaxes(self.c, i, j),
            np.swapaxes(self.a, i, j),
            np.swapaxes(self.q, i, j),
            np.swapaxes(self.r, i, j),
        )

    # ---- ranges ------------------------------------------------------------------------------

    def quadratic_bounds(self):
        """Rigorous (lo, hi) bounds of ``delta^T q delta`` over the unit cube (the diagonal
        terms' signs kept: ``q_kk delta_k^2`` lies between 0 and q_kk)."""
        k = self.k
        d = np.diagonal(self.q, axis1=-2, axis2=-1)
        off = _bound(np.sum(np.where(np.eye(k, dtype=bool), 0.0, np.abs(self.q)), axis=(-2, -1)))
        neg = -_bound(-np.sum(np.minimum(d, 0.0), axis=-1))
        pos = _bound(np.sum(np.maximum(d, 0.0), axis=-1))
        return down(neg - off), up(pos + off)

    def range(self) -> Interval:
        qlo, qhi = self.quadratic_bounds()
        w = _bound(self.A + self.r)
        return Interval(down(down(self.c - w) + qlo), up(up(self.c + w) + qhi))

    @property
    def mid(self) -> np.ndarray:
        return self.c

    # ---- arithmetic --------------------------------------------------------------------------

    def _with_rounding(self, c, a, q, terms) -> "Quadratic":
        rounding = _U2 * (np.abs(c) + _asum(a) + _qsum(q))
        return Quadratic(c, a, q, _bound(terms + rounding + _TINY))

    def __neg__(self) -> "Quadratic":
        return Quadratic(-self.c, -self.a, -self.q, self.r)

    def _lift(self, other) -> "Quadratic":
        return other if isinstance(other, Quadratic) else Quadratic.constant(other, self.k)

    def __add__(self, other) -> "Quadratic":
        if not isinstance(other, Quadratic | Interval | np.ndarray | float | int):
            return NotImplemented
        o = self._lift(other)
        c = self.c + o.c
        shape = c.shape
        a = np.broadcast_to(self.a, (*shape, self.k)) + o.a
        q = np.broadcast_to(self.q, (*shape, self.k, self.k)) + o.q
        return self._with_rounding(c, a, q, self.r + o.r)

    __radd__ = __add__

    def __sub__(self, other) -> "Quadratic":
        if not isinstance(other, Quadratic | Interval | np.ndarray | float | int):
            return NotImplemented
        return self + (-self._lift(other))

    def __rsub__(self, other) -> "Quadratic":
        return (-self) + other

    def __mul__(self, other) -> "Quadratic":
        if isinstance(other, Quadratic):
            x, y = self, other
            Ax, Ay, Qx, Qy = x.A, y.A, x.Q, y.Q
            xc, yc = x.c[..., None], y.c[..., None]
            c = x.c * y.c
            a = xc * y.a + yc * x.a
            q = xc[..., None] * y.q + yc[..., None] * x.q + _outer(x.a, y.a)
            mx = np.abs(x.c) + Ax + Qx
            my = np.abs(y.c) + Ay + Qy
            terms = (
                Ax * Qy
                + Ay * Qx
                + Qx * Qy
                + mx * y.r
                + my * x.r
                + x.r * y.r
                + _U2 * (np.abs(x.c) * (Ay + Qy) + np.abs(y.c) * (Ax + Qx) + Ax * Ay)
            )
            return self._with_rounding(c, a, q, terms)
        if isinstance(other, Interval):
            m = other.mid
            rad = np.maximum(other.hi - m, m - other.lo)
            out = self * m
            mag = np.abs(self.c) + self.A + self.Q + self.r
            return Quadratic(out.c, out.a, out.q, _bound(out.r + mag * rad))
        if not isinstance(other, np.ndarray | float | int):
            return NotImplemented
        k = np.asarray(other, dtype=float)
        return self._with_rounding(
            self.c * k, self.a * k[..., None], self.q * k[..., None, None], np.abs(k) * self.r
        )

    __rmul__ = __mul__

    def square(self) -> "Quadratic":
        A, Q = self.A, self.Q
        cc = self.c[..., None]
        c = self.c * self.c
        a = 2.0 * cc * self.a
        q = 2.0 * cc[..., None] * self.q + self.a[..., :, None] * self.a[..., None, :]
        w = Q + self.r
        terms = (
            2.0 * np.abs(self.c) * self.r
            + 2.0 * A * w
            + w * w
            + _U2 * (A * A + 2.0 * np.abs(self.c) * Q + np.abs(c))
        )
        return self._with_rounding(c, a, q, terms)

    def _unary(self, f, df, d2f, d3f_bound) -> "Quadratic":
        """f(x) by Taylor's theorem at c to third order; f, f', f'' as thin Intervals at c and
        ``d3f_bound`` >= |f'''| over the range."""
        C = Interval(self.c)
        f0, f1, f2 = f(C), df(C), d2f(C)
        A, Q = self.A, self.Q
        m0, m1, m2 = f0.mid, f1.mid, f2.mid
        rad = [np.maximum(v.hi - v.mid, v.mid - v.lo) for v in (f0, f1, f2)]
        w = Q + self.r
        c = m0
        a = m1[..., None] * self.a
        q = m1[..., None, None] * self.q + (0.5 * m2)[..., None, None] * (
            self.a[..., :, None] * self.a[..., None, :]
        )
        t = A + w
        terms = (
            rad[0]
            + f1.mag * self.r
            + rad[1] * (A + Q)
            + 0.5 * f2.mag * (2.0 * A * w + w * w)
            + 0.5 * rad[2] * A * A
            + d3f_bound * t * t * t / 6.0
            + _U2 * (np.abs(m1) * (A + Q) + np.abs(m2) * A * A)
        )
        return self._with_rounding(c, a, q, terms)

    def reciprocal(self) -> "Quadratic":
        X = self.range()
        bad = ~((X.lo > 0) | (X.hi < 0))
        m = X.mig
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            d3 = np.where(bad, np.nan, _bound(6.0 / down(down(m * m) * down(m * m))))
        out = self._unary(
            lambda t: t.reciprocal(),
            lambda t: -(t.reciprocal().square()),
            lambda t: 2.0 * t.reciprocal() * t.reciprocal().square(),
            d3,
        )
        return poison(out, bad)

    def __truediv__(self, other) -> "Quadratic":
        if isinstance(other, Quadratic):
            return self * other.reciprocal()
        if isinstance(other, Interval):
            return self * other.reciprocal()
        if not isinstance(other, np.ndarray | float | int):
            return NotImplemented
        return self * (1.0 / Interval(np.asarray(other, dtype=float)))

    def __rtruediv__(self, other) -> "Quadratic":
        return self.reciprocal() * other

    def sqrt(self) -> "Quadratic":
        X = self.range()
        bad = ~(X.lo > 0)
        lo = np.where(bad, 1.0, X.lo)
        d3 = np.where(bad, np.nan, _bound(0.375 / down(lo * lo * down(np.sqrt(lo)))))
        out = self._unary(
            lambda t: t.sqrt(),
            lambda t: 0.5 / t.sqrt(),
            lambda t: -0.25 / (t * t.sqrt()),
            d3,
        )
        return poison(out, bad)

    def apply_series(self, fn) -> "Quadratic":
        U = self.range()
        d3 = fn.third_derivative(U).mag
        out = self._unary(fn.value, fn.derivative, fn.second_derivative, d3)
        return poison(out, ~(U.mag < 1))

    def sum(self, axis) -> "Quadratic":
        axis = axis if axis >= 0 else len(self.c.shape) + axis
        n = self.c.shape[axis]
        c, a, q = np.sum(self.c, axis), np.sum(self.a, axis), np.sum(self.q, axis)
        err = (
            2.0
            * n
            * _U2
            * (np.sum(np.abs(self.c), axis) + np.sum(self.A, axis) + np.sum(self.Q, axis))
        )
        return self._with_rounding(c, a, q, np.sum(self.r, axis) + err)

    def __repr__(self) -> str:
        return f"Quadratic(c={self.c!r}, r={self.r!r})"


def solve_least_squares_quadratic(J, e):
    """The law's least squares ``y = (J^T J)^-1 J^T e`` over a box for second-order models J
    (B or 1, nf, n) (or a constant Interval) and e (B, nf).

    ``y~`` is the second-order Taylor polynomial of the solution at the box's centre (floats:
    ``W0 y0 = b0``, ``W0 y_k = b_k - W_k y0``, ``W0 Y = b_q - sym(W_k y_l) - W_q y0``); the exact
    y satisfies ``y - y~ = W^-1 rho`` with ``rho = J^T (e - J y~)`` (third order), so
    ``|y - y~|_2 <= |rho|_2 / lambda_min(W)``. lambda_min: with ``J = J0 + L + K`` (L the linear
    part, K the rest), ``J^T J >= J0^T J0 + J0^T L + L^T J0 + J0^T K + K^T J0`` (dropping the
    positive semidefinite ``(L + K)^T (L + K)``): the first three at the vertices of the cube
    (``certify_affine.vertex_min_eigenvalue``), the last two by ``2 ||J0||_F ||K||_F``.

    Returns:
        (y (B, n) Quadratic, lambda_low (B,), <= 0 where not certified).
    """
    B = e.shape[0]
    if not isinstance(J, Quadratic):  # a constant Jacobian: y = J^+ e, J^+ enclosed once
        n = J.shape[-1]
        K, lam = solve_interval_least_squares(J[0], Interval(np.eye(J.shape[-2])))
        if not lam[0] > 0:
            return e[:, :n] * np.nan, np.full(B, -np.inf)
        # K (nf, n) holds (J^T J)^-1 J^T e_m in column m... transposed below.
        y = matvec(K.swapaxes(0, 1), e)
        return y, np.full(B, lam[0])
    JT = transpose(J)
    n = J.shape[-1]
    W = matmul(JT, J).broadcast_to((B, n, n))
    b = matvec(JT, e)
    finite = np.all(np.isfinite(W.c), axis=(-2, -1)) & np.all(np.isfinite(b.c), axis=-1)
    W0 = np.where(finite[:, None, None], 0.5 * (W.c + np.swapaxes(W.c, -1, -2)), np.eye(n))
    W1 = np.where(finite[:, None, None, None], W.a, 0.0)
    Wq = np.where(finite[:, None, None, None, None], W.q, 0.0)
    b0 = np.where(finite[:, None], b.c, 0.0)
    b1 = np.where(finite[:, None, None], b.a, 0.0)
    bq = np.where(finite[:, None, None, None], b.q, 0.0)
    C = np.linalg.inv(W0)
    y0 = np.einsum("bij,bj->bi", C, b0)
    y1 = np.einsum("bij,bjk->bik", C, b1 - np.einsum("bijk,bj->bik", W1, y0))
    T = np.einsum("bijk,bjl->bikl", W1, y1)
    T = 0.5 * (T + np.swapaxes(T, -1, -2))
    Y = np.einsum("bij,bjkl->bikl", C, bq - T - np.einsum("bijkl,bj->bikl", Wq, y0))
    Y = 0.5 * (Y + np.swapaxes(Y, -1, -2))
    y_poly = Quadratic(y0, y1, Y, np.zeros((B, n)))
    rho = matvec(JT, e - matvec(J, y_poly))
    rho_norm = _bound(np.sqrt(np.sum(np.square(rho.range().mag), axis=-1)))
    # lambda_min of J0^T J0 + J0^T L + L^T J0 over the cube, from J's centre and linear part.
    J0 = np.broadcast_to(J.c, (B, *J.c.shape[-2:]))
    J1 = np.broadcast_to(J.a, (B, *J.a.shape[-3:]))
    V0 = np.einsum("bmi,bmj->bij", J0, J0)
    V1 = np.einsum("bmi,bmjk->bijk", J0, J1)
    V1 = V1 + np.swapaxes(V1, 1, 2)
    nf = J0.shape[-2]
    # The float rounding of V0 and V1 (entrywise <= 2 nf u of the magnitudes' products).
    round_V = up(
        (np.einsum("bmi,bmj->bij", np.abs(J0), np.abs(J0))
         + 2.0 * np.einsum("bmi,bmjk->bij", np.abs(J0), np.abs(J1)))
        * (4.0 * (nf + 2) * 2.0**-53)
    )  # fmt: skip
    lam = vertex_min_eigenvalue(
        np.where(finite[:, None, None], V0, np.eye(n)),
        np.where(finite[:, None, None, None], V1, 0.0),
    )
    K = np.broadcast_to(_bound(_qsum(J.q) + J.r), J0.shape)  # |K| entrywise
    norm_J0 = _bound(np.sqrt(np.sum(J0 * J0, axis=(-2, -1))))
    norm_K = _bound(np.sqrt(np.sum(K * K, axis=(-2, -1))))
    norm_round = _bound(np.sqrt(np.sum(round_V * round_V, axis=(-2, -1))))
    lam = down(down(lam - _bound(2.0 * norm_J0 * norm_K)) - norm_round)
    lam = np.where(finite & np.isfinite(lam), lam, -np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        eps = np.where(lam > 0.0, _bound(rho_norm / down(np.where(lam > 0, lam, 1.0))), np.nan)
    return Quadratic(y0, y1, Y, np.broadcast_to(eps[:, None], (B, n))), lam


def stack_any(items, axis):
    """Stack numbers of one kind (Jets, affine forms, Intervals or floats) along an axis."""
    if any(isinstance(x, Jet) for x in items):
        return jet_stack(items, axis)
    if any(isinstance(x, Quadratic) for x in items):
        return stack_forms(Quadratic, items, axis)
    if any(isinstance(x, Affine) for x in items):
        return stack_forms(Affine, items, axis)
    if any(isinstance(x, Interval) for x in items):
        return stack(items, axis)
    return np.stack(np.broadcast_arrays(*items), axis)
