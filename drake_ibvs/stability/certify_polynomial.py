"""Polynomials in the states for ``certify``'s higher-degree Lyapunov functions (issue 18).

``Polynomial`` is a sum of monomials ``coefficient * prod(z_i ** exponents_i)`` with float
coefficients (exact constants of the proof). It evaluates in floats (``__call__``, and
``features``: the monomials' values, the columns of the search's linear program), encloses its
values over boxes from second-order Taylor models of its arguments (``enclose``: the
``certify_quadratic.Quadratic`` arithmetic, so every rounding and every neglected term is
bounded), and changes coordinates by a linear map (``compose``: x = M z to report V in the
states' own coordinates).

``enclose`` groups the monomials to keep the Taylor models' products few: the products
``z_i z_j`` once each, then every monomial of degree 3 or 4 as ``(z_i z_j) * t`` with t a linear
combination of the ``z_k`` and ``z_k z_l``, one product per pair (i, j).
"""

import itertools
import math

import numpy as np

_ROUND = 2.0**-50  # a bound of the relative rounding of a derivative's coefficients


def monomial_exponents(n: int, degrees) -> np.ndarray:
    """Every exponent vector (m, n) over n variables whose total degree is in ``degrees``, by
    degree, then in the order of the variables' sorted index tuples."""
    rows = []
    for d in sorted(degrees):
        for combo in itertools.combinations_with_replacement(range(n), d):
            e = [0] * n
            for i in combo:
                e[i] += 1
            rows.append(e)
    return np.array(rows, dtype=int).reshape(-1, n)


def _indices(exponent) -> tuple:
    """The sorted index tuple of an exponent vector ((0, 0, 2) for z_0^2 z_2)."""
    return tuple(i for i, k in enumerate(exponent) for _ in range(int(k)))


class Polynomial:
    """``sum_j c_j prod_i z_i ** e_ji`` (see the module).

    Args:
        exponents: (m, n) non-negative integers, the monomials (each once).
        coefficients: (m,) floats.
    """

    def __init__(self, exponents, coefficients):
        self.coefficients = np.asarray(coefficients, dtype=float).reshape(-1)
        exponents = np.asarray(exponents, dtype=int)
        n = (
            exponents.shape[-1]
            if exponents.ndim == 2
            else len(exponents) // max(1, len(self.coefficients))
        )
        self.exponents = exponents.reshape(len(self.coefficients), n)
        if len({tuple(e) for e in self.exponents}) != len(self.exponents):
            raise ValueError("a monomial appears twice")
        if np.any(self.exponents < 0):
            raise ValueError("negative exponents")

    @property
    def n(self) -> int:
        return int(self.exponents.shape[1])

    @property
    def degree(self) -> int:
        return int(self.exponents.sum(axis=1).max()) if len(self.exponents) else 0

    @classmethod
    def squared_norm(cls, n: int) -> "Polynomial":
        """|z|^2."""
        return cls(2 * np.eye(n, dtype=int), np.ones(n))

    def __add__(self, other: "Polynomial") -> "Polynomial":
        terms = self.as_dict()
        for e, c in other.as_dict().items():
            terms[e] = terms.get(e, 0.0) + c
        return Polynomial.from_dict(terms, self.n)

    def scaled(self, factor: float) -> "Polynomial":
        return Polynomial(self.exponents, self.coefficients * float(factor))

    def as_dict(self) -> dict:
        pairs = zip(self.exponents, self.coefficients, strict=True)
        return {tuple(int(v) for v in e): float(c) for e, c in pairs}

    @classmethod
    def from_dict(cls, terms: dict, n: int) -> "Polynomial":
        items = sorted(terms.items(), key=lambda t: (sum(t[0]), _indices(t[0])))
        if not items:
            return cls(np.zeros((0, n), int), np.zeros(0))
        return cls([e for e, _ in items], [c for _, c in items])

    # ---- floats ------------------------------------------------------------------------------

    def features(self, z) -> np.ndarray:
        """The monomials' values (B, m) at points z (B, n)."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        out = np.ones((len(z), len(self.exponents)))
        top = int(self.exponents.max()) if self.exponents.size else 0
        for i in range(self.n):
            powers = self.exponents[:, i]
            if np.any(powers):
                table = np.ones((len(z), top + 1))
                for p in range(1, top + 1):
                    table[:, p] = table[:, p - 1] * z[:, i]
                out *= table[:, powers]
        return out

    def __call__(self, z) -> np.ndarray:
        """The values (B,) at points z (B, n)."""
        return self.features(z) @ self.coefficients

    # ---- coordinates -------------------------------------------------------------------------

    def compose(self, N) -> "Polynomial":
        """The polynomial p(N x) in x (N (n, n'), float): the coefficients of the expansion
        (to float rounding: a report, not part of a proof)."""
        N = np.asarray(N, dtype=float)
        n_new = N.shape[1]
        linear = [{tuple(int(j == k) for j in range(n_new)): float(N[i, k]) for k in range(n_new)}
                  for i in range(self.n)]  # fmt: skip
        total: dict = {}
        for e, c in self.as_dict().items():
            term = {(0,) * n_new: c}
            for i in _indices(e):
                term = _multiply(term, linear[i])
            for k, v in term.items():
                total[k] = total.get(k, 0.0) + v
        return Polynomial.from_dict({k: v for k, v in total.items() if v != 0.0}, n_new)

    # ---- enclosures --------------------------------------------------------------------------

    def derivative(self, i: int) -> "Polynomial":
        """d/dz_i (exact: integer factors of float coefficients)."""
        terms: dict = {}
        for e, c in self.as_dict().items():
            if e[i] > 0:
                f = list(e)
                f[i] -= 1
                terms[tuple(f)] = terms.get(tuple(f), 0.0) + c * e[i]
        return Polynomial.from_dict(terms, self.n)

    def enclose(self, Z, pairs=None):
        """A Taylor model (B,) of the polynomial over Taylor models Z (B, n) of its arguments
        (``Quadratic``): it holds the polynomial's value at every point the models hold.
        ``pairs``: a dict shared by calls over the same Z (its products z_i z_j)."""
        B = Z.shape[0]
        columns = [Z[:, i] for i in range(self.n)]
        pairs = {} if pairs is None else pairs

        def pair(i, j):
            if (i, j) not in pairs:
                pairs[(i, j)] = columns[i].square() if i == j else columns[i] * columns[j]
            return pairs[(i, j)]

        total = None
        groups: dict = {}
        for e, c in zip(self.exponents, self.coefficients, strict=True):
            if c == 0.0:
                continue
            idx = _indices(e)
            if len(idx) > 4:
                raise ValueError("enclose: degree 4 at most")
            if len(idx) <= 2:
                if len(idx) == 0:
                    term = columns[0] * 0.0 + c
                elif len(idx) == 1:
                    term = columns[idx[0]] * c
                else:
                    term = pair(*idx) * c
                total = term if total is None else total + term
                continue
            rest = idx[2:]
            factor = columns[rest[0]] if len(rest) == 1 else pair(*rest)
            key = idx[:2]
            groups[key] = factor * c if key not in groups else groups[key] + factor * c
        for (i, j), t in groups.items():
            term = pair(i, j) * t
            total = term if total is None else total + term
        if total is None:
            return columns[0] * 0.0
        return total.reshape(B)

    def enclose_difference(self, Z, E):
        """A Taylor model (B,) of ``p(z + e) - p(z)`` over Taylor models Z and E (B, n), by the
        polynomial's exact Taylor expansion at z: ``sum_i p_i(z) e_i + sum_{i <= j} (p_ij(z) /
        (1 + [i = j])) e_i e_j`` as Taylor models (p_i, p_ij its derivatives), the terms of
        degree 3 and 4 in e by magnitudes: ``sum_|b|=3,4 |d^b p / b!| |e|^b``, each factor's
        largest value over the models. Tighter than ``enclose(Z + E) - enclose(Z)`` when e is
        small against z (a step that contracts a little): the remainders of z's powers do not
        enter twice, and those of e's powers are e's."""
        from drake_ibvs.stability.certify_affine import _bound

        first, second, rest_terms = self._difference_plan()
        pairs: dict = {}
        E_cols = [E[:, i] for i in range(self.n)]
        magnitude = E.range().mag  # (B, n)
        z_mag = Z.range().mag
        total = None
        # The derivatives' coefficients are floats of the exact ones (integer multiples): their
        # rounding, at most 2^-50 of each, enters r through each term's magnitude.
        rounding = np.zeros(Z.shape[0])
        for i, d in first:
            term = d.enclose(Z, pairs) * E_cols[i]
            total = term if total is None else total + term
            rounding = rounding + _bound(_rounding(d, z_mag) * magnitude[:, i])
        for i, j, h in second:
            e2 = E_cols[i].square() if i == j else E_cols[i] * E_cols[j]
            term = h.enclose(Z, pairs) * e2
            total = term if total is None else total + term
            e2_mag = _bound(magnitude[:, i] * magnitude[:, j])
            rounding = rounding + _bound(_rounding(h, z_mag) * e2_mag)
        if total is None:
            return Z[:, 0] * 0.0
        rest = np.zeros(Z.shape[0])
        if rest_terms is not None:
            combos, constant, linear = rest_terms  # d^b p / b! = constant + linear . z
            ones = np.ones((len(magnitude), 1))  # the padding of third-order index tuples
            factor = _bound(np.abs(constant)[None, :] + z_mag @ np.abs(linear).T)  # (B, C)
            powers = _bound(np.prod(np.concatenate([magnitude, ones], axis=1)[:, combos], axis=2))
            rest = _bound(np.sum(_bound(factor * powers), axis=1))
        r = _bound(total.r + _bound(rest + _bound(rounding)))
        return type(total)(total.c, total.a, total.q, r)

    def _difference_plan(self):
        """The derivatives ``enclose_difference`` uses (computed once)."""
        if getattr(self, "_plan", None) is None:

            def nonzero(q):
                return len(q.coefficients) and np.any(q.coefficients)

            n = self.n
            d1 = [self.derivative(i) for i in range(n)]
            first = [(i, d1[i]) for i in range(n) if nonzero(d1[i])]
            second = []
            for i in range(n):
                for j in range(i, n):
                    h = d1[i].derivative(j)
                    if nonzero(h):
                        second.append((i, j, h.scaled(0.5) if i == j else h))
            combos, constant, linear = [], [], []
            for order in (3, 4):
                for combo in itertools.combinations_with_replacement(range(n), order):
                    d = self
                    for i in combo:
                        d = d.derivative(i)
                    if not nonzero(d):
                        continue
                    if d.degree > 1:
                        raise ValueError("enclose_difference: degree 4 at most")
                    counts = [combo.count(i) for i in set(combo)]
                    factorial = float(np.prod([math.factorial(k) for k in counts]))
                    terms = d.as_dict()
                    combos.append(combo if order == 4 else (*combo, n))  # n: a factor 1
                    constant.append(terms.get((0,) * n, 0.0) / factorial)
                    linear.append([terms.get(tuple(int(j == k) for j in range(n)), 0.0)
                                   / factorial for k in range(n)])  # fmt: skip
            rest = None
            if combos:
                rest = (np.array(combos), np.array(constant), np.array(linear).reshape(-1, n))
            self._plan = (first, second, rest)
        return self._plan


def _rounding(d: Polynomial, z_mag) -> np.ndarray:
    """A bound (B,) of ``|d~(z) - d(z)|`` over boxes where ``|z_i| <= z_mag`` (B, n), d~ the
    float coefficients of an exact derivative d (each within ``_ROUND`` of its own)."""
    from drake_ibvs.stability.certify_affine import _bound

    return _bound(_ROUND * _bound(d.features(z_mag) @ np.abs(d.coefficients)))


def _multiply(a: dict, b: dict) -> dict:
    out: dict = {}
    for ea, ca in a.items():
        for eb, cb in b.items():
            e = tuple(x + y for x, y in zip(ea, eb, strict=True))
            out[e] = out.get(e, 0.0) + ca * cb
    return out


__all__ = ["Polynomial", "monomial_exponents"]
