"""Validated numerics for ``certify``: interval arrays with outward rounding, and interval jets.

``Interval`` is an array of closed intervals ``[lo, hi]`` (numpy float64 arrays of one shape,
broadcasting as numpy does). Every operation returns an interval that contains the exact real
result for every choice of real numbers inside its operands: numpy's ``+ - * /`` and ``sqrt`` are
IEEE-754 operations rounded to nearest, so the exact result of one operation on floats lies within
one ulp of the computed one, and each computed bound is moved one ulp outward
(``np.nextafter``). Sums over an axis use numpy's summation and add the a-priori bound
``gamma_{n-1} sum |x_i|`` of any summation order's rounding error. NaN is poison: an operation
that is not defined on an interval (a reciprocal of an interval containing 0, the square root of
one reaching below 0) returns NaN bounds, which every later operation keeps and every check
reads as "not certified".

``Jet`` is a first-order interval Taylor form over a box: the value's range and the range of its
gradient with respect to the box's k coordinates (trailing axis of ``d``). Its arithmetic is
forward-mode differentiation with intervals, so ``d`` encloses the Jacobian of the computed
function at every point of the box (the mean-value form's ``F'(X)``).

Constants: floats given by the scenario are exact; a rational constant that is not a float (1/6,
the series' coefficients) enters as the two floats around it (``Interval.exact``).
"""

from fractions import Fraction

import numpy as np

_INF = np.inf
_U = 2.0**-53  # the unit roundoff of float64


def down(x):
    """The float below x (a sound lower bound of an exact result rounded to x)."""
    return np.nextafter(x, -_INF)


def up(x):
    """The float above x."""
    return np.nextafter(x, _INF)


class Interval:
    """An array of intervals ``[lo, hi]`` with outward-rounded arithmetic (see the module).

    Args:
        lo: lower bounds (array-like).
        hi: upper bounds (array-like, the shape of ``lo``); None: a thin interval ``[lo, lo]``.
    """

    __slots__ = ("hi", "lo")
    __array_ufunc__ = None  # numpy arrays defer to Interval's reflected operators

    def __init__(self, lo, hi=None):
        self.lo = np.asarray(lo, dtype=float)
        self.hi = self.lo if hi is None else np.asarray(hi, dtype=float)

    @classmethod
    def exact(cls, value) -> "Interval":
        """The tightest float interval around an exact rational (a ``Fraction``, an int or a
        ratio string)."""
        value = Fraction(value)
        x = float(value)
        lo = x if Fraction(x) <= value else float(down(x))
        hi = x if Fraction(x) >= value else float(up(x))
        return cls(lo, hi)

    # ---- shape -----------------------------------------------------------------------------

    @property
    def shape(self):
        return np.broadcast_shapes(self.lo.shape, self.hi.shape)

    def __getitem__(self, index) -> "Interval":
        return Interval(self.lo[index], self.hi[index])

    def reshape(self, *shape) -> "Interval":
        return Interval(self.lo.reshape(*shape), self.hi.reshape(*shape))

    def broadcast_to(self, shape) -> "Interval":
        return Interval(np.broadcast_to(self.lo, shape), np.broadcast_to(self.hi, shape))

    def expand(self) -> "Interval":
        """A trailing axis of length 1 (to broadcast against a jet's gradient)."""
        return Interval(self.lo[..., None], self.hi[..., None])

    def swapaxes(self, a, b) -> "Interval":
        return Interval(np.swapaxes(self.lo, a, b), np.swapaxes(self.hi, a, b))

    # ---- derived ---------------------------------------------------------------------------

    @property
    def mid(self) -> np.ndarray:
        """A float inside every interval (its rounded midpoint)."""
        return np.clip(0.5 * self.lo + 0.5 * self.hi, self.lo, self.hi)

    @property
    def mag(self) -> np.ndarray:
        """The largest |x| in each interval (NaN stays NaN)."""
        return np.maximum(np.abs(self.lo), np.abs(self.hi))

    @property
    def mig(self) -> np.ndarray:
        """The smallest |x| in each interval."""
        return np.where(
            (self.lo > 0) | (self.hi < 0), np.minimum(np.abs(self.lo), np.abs(self.hi)), 0.0
        )

    def contains(self, x, slack=0.0) -> np.ndarray:
        """Whether each float x lies in its interval (widened by ``slack``)."""
        return (self.lo - slack <= x) & (x <= self.hi + slack)

    def intersect(self, other) -> "Interval":
        """The intersection (NaN where it is empty: a contradiction is poison too)."""
        other = as_interval(other)
        lo, hi = np.maximum(self.lo, other.lo), np.minimum(self.hi, other.hi)
        empty = lo > hi
        if np.any(empty):
            lo, hi = np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)
        return Interval(lo, hi)

    # ---- arithmetic ------------------------------------------------------------------------

    def __neg__(self) -> "Interval":
        return Interval(-self.hi, -self.lo)

    def __add__(self, other) -> "Interval":
        if isinstance(other, Interval):
            return Interval(down(self.lo + other.lo), up(self.hi + other.hi))
        if not _is_plain(other):
            return NotImplemented
        other = np.asarray(other, dtype=float)
        return Interval(down(self.lo + other), up(self.hi + other))

    __radd__ = __add__

    def __sub__(self, other) -> "Interval":
        if isinstance(other, Interval):
            return Interval(down(self.lo - other.hi), up(self.hi - other.lo))
        if not _is_plain(other):
            return NotImplemented
        other = np.asarray(other, dtype=float)
        return Interval(down(self.lo - other), up(self.hi - other))

    def __rsub__(self, other) -> "Interval":
        return (-self) + other

    def __mul__(self, other) -> "Interval":
        if isinstance(other, Interval):
            a, b, c, d = (
                self.lo * other.lo,
                self.lo * other.hi,
                self.hi * other.lo,
                self.hi * other.hi,
            )
            lo = np.minimum(np.minimum(a, b), np.minimum(c, d))
            hi = np.maximum(np.maximum(a, b), np.maximum(c, d))
            return Interval(down(lo), up(hi))
        if not _is_plain(other):
            return NotImplemented
        k = np.asarray(other, dtype=float)
        a, b = self.lo * k, self.hi * k
        return Interval(down(np.minimum(a, b)), up(np.maximum(a, b)))

    __rmul__ = __mul__

    def reciprocal(self) -> "Interval":
        """1 / x; NaN where the interval contains 0."""
        bad = ~((self.lo > 0) | (self.hi < 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            lo, hi = down(1.0 / self.hi), up(1.0 / self.lo)
        if np.any(bad):
            lo, hi = np.where(bad, np.nan, lo), np.where(bad, np.nan, hi)
        return Interval(lo, hi)

    def __truediv__(self, other) -> "Interval":
        if isinstance(other, Interval):
            return self * other.reciprocal()
        if not _is_plain(other):
            return NotImplemented
        k = np.asarray(other, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = self.lo / k, self.hi / k
        out = Interval(down(np.minimum(a, b)), up(np.maximum(a, b)))
        if np.any(k == 0):
            out = Interval(np.where(k == 0, np.nan, out.lo), np.where(k == 0, np.nan, out.hi))
        return out

    def __rtruediv__(self, other) -> "Interval":
        return self.reciprocal() * other

    def square(self) -> "Interval":
        """x^2 (tighter than x * x: the two factors are the same number)."""
        a, b = self.lo * self.lo, self.hi * self.hi
        hi = up(np.maximum(a, b))
        lo = np.where((self.lo > 0) | (self.hi < 0), np.maximum(down(np.minimum(a, b)), 0.0), 0.0)
        lo = np.where(np.isnan(a + b), np.nan, lo)
        return Interval(lo, hi)

    def sqrt(self) -> "Interval":
        """The square root; NaN where the interval reaches below 0."""
        bad = ~(self.lo >= 0)
        with np.errstate(invalid="ignore"):
            lo = np.maximum(down(np.sqrt(np.maximum(self.lo, 0.0))), 0.0)
            hi = up(np.sqrt(self.hi))
        if np.any(bad):
            lo, hi = np.where(bad, np.nan, lo), np.where(bad, np.nan, hi)
        return Interval(lo, hi)

    def sum(self, axis) -> "Interval":
        """The sum over one axis: numpy's sum and its a-priori rounding bound
        ``gamma_{n-1} sum |x_i|`` (any summation order), doubled against the bound's own
        rounding, then one ulp outward."""
        n = np.shape(self.lo)[axis]
        if n == 1:
            return Interval(np.take(self.lo, 0, axis), np.take(self.hi, 0, axis))
        slack = 2.0 * n * _U
        lo_sum, hi_sum = np.sum(self.lo, axis), np.sum(self.hi, axis)
        lo_err = np.sum(np.abs(self.lo), axis) * slack
        hi_err = np.sum(np.abs(self.hi), axis) * slack
        return Interval(down(lo_sum - lo_err), up(hi_sum + hi_err))

    def __repr__(self) -> str:
        return f"Interval(lo={self.lo!r}, hi={self.hi!r})"


def _is_plain(x) -> bool:
    """Whether x is a float array or a number (not a Jet or an affine form, which take over)."""
    return isinstance(x, np.ndarray | float | int | np.floating | np.integer | list | tuple)


def as_interval(x) -> Interval:
    """x as an Interval (a float array as thin intervals)."""
    return x if isinstance(x, Interval) else Interval(x)


def upper(x) -> np.ndarray:
    """A float array >= the exact value of a float expression's result x (one ulp up)."""
    return up(np.asarray(x, dtype=float))


def stack(items, axis) -> Interval:
    """``np.stack`` of Intervals (or floats)."""
    items = [as_interval(x) for x in items]
    shape = np.broadcast_shapes(*(x.shape for x in items))
    return Interval(
        np.stack([np.broadcast_to(x.lo, shape) for x in items], axis),
        np.stack([np.broadcast_to(x.hi, shape) for x in items], axis),
    )


# --------------------------------------------------------------------------------------------------
# Jets: value and gradient ranges over a box
# --------------------------------------------------------------------------------------------------


class Jet:
    """A first-order interval Taylor form: ``v`` the range of a quantity over a box, ``d`` (one
    more trailing axis, of the box's k coordinates) the range of its gradient there.

    Args:
        v: an Interval (the values).
        d: an Interval of shape ``v.shape + (k,)``.
    """

    __slots__ = ("d", "v")
    __array_ufunc__ = None

    def __init__(self, v: Interval, d: Interval):
        self.v, self.d = v, d

    @classmethod
    def seeds(cls, lo, hi) -> "Jet":
        """The coordinates of boxes ``[lo, hi]`` (B, k) as jets: values the boxes, gradients the
        identity."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        k = lo.shape[-1]
        eye = np.broadcast_to(np.eye(k), (*lo.shape, k))
        return cls(Interval(lo, hi), Interval(eye))

    @property
    def shape(self):
        return self.v.shape

    def __getitem__(self, index) -> "Jet":
        index = index if isinstance(index, tuple) else (index,)
        return Jet(self.v[index], self.d[(*index, slice(None))])

    def reshape(self, *shape) -> "Jet":
        k = self.d.shape[-1]
        return Jet(self.v.reshape(*shape), self.d.reshape(*shape, k))

    def swapaxes(self, a, b) -> "Jet":
        # Axes counted from the front (the gradient's own axis is the last).
        return Jet(self.v.swapaxes(a, b), self.d.swapaxes(a, b))

    def _grad(self, shape) -> Interval:
        return self.d.broadcast_to((*shape, self.d.shape[-1]))

    def __neg__(self) -> "Jet":
        return Jet(-self.v, -self.d)

    def __add__(self, other) -> "Jet":
        if isinstance(other, Jet):
            return Jet(self.v + other.v, self.d + other.d)
        v = self.v + other
        return Jet(v, self._grad(v.shape))

    __radd__ = __add__

    def __sub__(self, other) -> "Jet":
        if isinstance(other, Jet):
            return Jet(self.v - other.v, self.d - other.d)
        v = self.v - other
        return Jet(v, self._grad(v.shape))

    def __rsub__(self, other) -> "Jet":
        return (-self) + other

    def __mul__(self, other) -> "Jet":
        if isinstance(other, Jet):
            return Jet(self.v * other.v, self.d * other.v.expand() + other.d * self.v.expand())
        if isinstance(other, Interval):
            return Jet(self.v * other, self.d * other.expand())
        k = np.asarray(other, dtype=float)
        return Jet(self.v * k, self.d * k[..., None])

    __rmul__ = __mul__

    def reciprocal(self) -> "Jet":
        r = self.v.reciprocal()
        return Jet(r, self.d * (-r.square()).expand())

    def __truediv__(self, other) -> "Jet":
        if isinstance(other, Jet):
            return self * other.reciprocal()
        if isinstance(other, Interval):
            return self * other.reciprocal()
        return self * (1.0 / Interval(np.asarray(other, dtype=float)))

    def __rtruediv__(self, other) -> "Jet":
        return self.reciprocal() * other

    def square(self) -> "Jet":
        return Jet(self.v.square(), self.d * (self.v * 2.0).expand())

    def sqrt(self) -> "Jet":
        r = self.v.sqrt()
        return Jet(r, self.d * (0.5 / r).expand())

    def sum(self, axis) -> "Jet":
        axis = axis if axis >= 0 else len(self.v.shape) + axis
        return Jet(self.v.sum(axis), self.d.sum(axis))


def jet_stack(items, axis) -> Jet:
    """``np.stack`` of Jets (a float or an Interval is a constant); ``axis`` counted from the
    front, within the values' axes."""
    jets = [x for x in items if isinstance(x, Jet)]
    k = jets[0].d.shape[-1]
    shape = np.broadcast_shapes(
        *(as_interval(x.v if isinstance(x, Jet) else x).shape for x in items)
    )
    values, grads = [], []
    for x in items:
        if isinstance(x, Jet):
            values.append(x.v.broadcast_to(shape))
            grads.append(x._grad(shape))
        else:
            values.append(as_interval(x).broadcast_to(shape))
            grads.append(Interval(np.zeros((*shape, k))))
    return Jet(stack(values, axis), stack(grads, axis))


def sqrt(x):
    return np.sqrt(x) if isinstance(x, np.ndarray | float) else x.sqrt()


def total(x, axis):
    """The sum over an axis of a float array, an Interval or a Jet."""
    return np.sum(x, axis) if isinstance(x, np.ndarray) else x.sum(axis)


# --------------------------------------------------------------------------------------------------
# Entire functions of u = theta^2 (the SE(3) exponential's coefficients), with a remainder bound
