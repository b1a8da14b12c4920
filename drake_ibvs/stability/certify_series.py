"""Entire functions of u = theta^2 for ``certify``: the SE(3) exponential's coefficients as power
series with rigorous tail bounds, on Intervals, Jets and Taylor models (``apply_series``)."""

import math
from fractions import Fraction

import numpy as np

from drake_ibvs.stability.certify_interval import Interval, Jet, down, up, upper

# --------------------------------------------------------------------------------------------------


class PowerSeries:
    """f(u) = sum_k c_k u^k for |u| < 1 with |c_{k+1}| <= |c_k| / 8 for every k, evaluated on
    intervals by its first ``terms`` terms (Horner) and a bound of the rest; its derivatives the
    same way.

    The tail after N terms is at most ``|c_N| |u|^N / (1 - |u|/8)``; the first derivative's at most
    ``N |c_N| |u|^(N-1) / (1 - |u|/4)`` (the ratio of successive terms is at most
    ``(k+1)/k / 8``), the second's ``N (N-1) |c_N| |u|^(N-2) / (1 - 3|u|/8)``.
    """

    RATIO = Fraction(1, 8)

    def __init__(self, name, coefficient, terms=10):
        self.name = name
        self.coefficients = [Fraction(coefficient(k)) for k in range(terms + 1)]
        for a, b in zip(self.coefficients, self.coefficients[1:], strict=False):
            assert abs(b) <= self.RATIO * abs(a), name
        self.terms = terms
        self._c = [Interval.exact(c) for c in self.coefficients[:terms]]
        self._dc = [Interval.exact(k * c) for k, c in enumerate(self.coefficients[:terms])][1:]
        self._tail = float(abs(self.coefficients[terms])) * (1 + 1e-9)

    def _horner(self, coefficients, u: Interval) -> Interval:
        p = coefficients[-1]
        for c in coefficients[-2::-1]:
            p = p * u + c
        return p

    def value(self, u: Interval) -> Interval:
        """f on u (NaN outside (-1, 1): the series converges everywhere, the tail bounds hold
        for |u| < 1)."""
        umax = u.mag
        n = self.terms
        with np.errstate(invalid="ignore", over="ignore"):
            tail = upper(self._tail * umax**n / (1.0 - umax / 8.0) * (1 + 1e-9))
        p = self._horner(self._c, u)
        return _poison(Interval(down(p.lo - tail), up(p.hi + tail)), u)

    def derivative(self, u: Interval) -> Interval:
        """f' on u."""
        umax = u.mag
        n = self.terms
        with np.errstate(invalid="ignore", over="ignore"):
            tail = upper(n * self._tail * umax ** (n - 1) / (1.0 - umax / 4.0) * (1 + 1e-9))
        p = self._horner(self._dc, u)
        return _poison(Interval(down(p.lo - tail), up(p.hi + tail)), u)

    def second_derivative(self, u: Interval) -> Interval:
        """f'' on u (the tail after N terms at most ``N (N-1) |c_N| u^(N-2) / (1 - 3u/8)``)."""
        umax = u.mag
        n = self.terms
        with np.errstate(invalid="ignore", over="ignore"):
            tail = upper(n * (n - 1) * self._tail * umax ** (n - 2) / (1.0 - 3.0 * umax / 8.0))
        coefficients = [
            Interval.exact(k * (k - 1) * c) for k, c in enumerate(self.coefficients[: self.terms])
        ][2:]
        p = self._horner(coefficients, u)
        return _poison(Interval(down(p.lo - tail), up(p.hi + tail)), u)

    def third_derivative(self, u: Interval) -> Interval:
        """The third derivative on u (tail at most ``N (N-1) (N-2) |c_N| |u|^(N-3) / (1 - |u|/2)``)."""
        umax = u.mag
        n = self.terms
        with np.errstate(invalid="ignore", over="ignore"):
            tail = upper(n * (n - 1) * (n - 2) * self._tail * umax ** (n - 3) / (1.0 - umax / 2.0))
        coefficients = [
            Interval.exact(k * (k - 1) * (k - 2) * c)
            for k, c in enumerate(self.coefficients[: self.terms])
        ][3:]
        p = self._horner(coefficients, u)
        return _poison(Interval(down(p.lo - tail), up(p.hi + tail)), u)

    def __call__(self, u):
        """f of a float array, an Interval, a Jet or an affine form."""
        if hasattr(u, "apply_series"):
            return u.apply_series(self)
        if isinstance(u, Jet):
            return Jet(self.value(u.v), u.d * self.derivative(u.v).expand())
        if isinstance(u, Interval):
            return self.value(u)
        u = np.asarray(u, dtype=float)
        return sum(float(c) * u**k for k, c in enumerate(self.coefficients))


def _poison(x: Interval, u: Interval) -> Interval:
    bad = ~(u.mag < 1)
    if np.any(bad):
        return Interval(np.where(bad, np.nan, x.lo), np.where(bad, np.nan, x.hi))
    return x


# The SE(3) exponential's coefficients as functions of u = theta^2 (theta the rotation angle).
HALF_COS = PowerSeries(  # cos(theta / 2)
    "cos(theta/2)", lambda k: Fraction((-1) ** k, 4**k * math.factorial(2 * k))
)
HALF_SINC = PowerSeries(  # sin(theta / 2) / theta
    "sin(theta/2)/theta",
    lambda k: Fraction((-1) ** k, 2 ** (2 * k + 1) * math.factorial(2 * k + 1)),
)
VERSINE = PowerSeries(  # (1 - cos theta) / theta^2
    "(1-cos)/theta^2", lambda k: Fraction((-1) ** k, math.factorial(2 * k + 2))
)
SINE_DEFECT = PowerSeries(  # (theta - sin theta) / theta^3
    "(theta-sin)/theta^3", lambda k: Fraction((-1) ** k, math.factorial(2 * k + 3))
)


# --------------------------------------------------------------------------------------------------
# Matrices
