"""Degree 4's certificate: ``QuarticCertificate``, the set S = {V4 <= rho4 in D} union the core, with
its sampled and validated sizes (``certify_degree`` has the argument)."""

import dataclasses
import functools
import itertools
import math

import numpy as np

from drake_ibvs.stability.certify_certificate import Certificate, _angle_deg, first_exits
from drake_ibvs.stability.certify_degree_search import _directions
from drake_ibvs.stability.certify_interval import Interval
from drake_ibvs.stability.certify_polynomial import Polynomial
from drake_ibvs.stability.certify_quadratic import Quadratic, stack_any
from drake_ibvs.stability.certify_search import dist2_lower

# ---- the certificate -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class QuarticCertificate(Certificate):
    """A degree-4 certificate: ``S = {x : V4(x) <= rho, |M^-1 x| <= R} union the quadratic core``
    (see the module). ``rho`` is rho4, ``V`` is V4 (``lyapunov_polynomial``, in the
    chart's states x), ``contains`` is membership of S, ``P`` and ``M`` the core's; ``core``
    is the quadratic certificate itself. The ellipsoid's sizes (``semi_axes``, ``extents``,
    ``joint_radii``) are the core's; the radii are S's where validated (``radii_method``)."""

    core: Certificate | None = None
    polynomial: Polynomial | None = None  # V4 in z coordinates
    radius: float = 0.0  # R: D = {|z| <= R}
    quartic: dict = dataclasses.field(default_factory=dict)  # the search's and the proof's record

    @property
    def degree(self) -> int:
        return 4

    @property
    def core_rho(self) -> float:
        return self.core.rho

    @functools.cached_property
    def lyapunov_polynomial(self) -> Polynomial:
        """V4 in the chart's states x (x = M z: z = M^-1 x; float coefficients, a report)."""
        return self.polynomial.compose(np.linalg.inv(self.M))

    def _z(self, x) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        return np.linalg.solve(self.M, x.T).T

    def V(self, x) -> np.ndarray:
        """V4 at chart states x (n,) or (B, n)."""
        return self.polynomial(self._z(x))

    def ratio(self, x) -> np.ndarray:
        """A gauge of S (B,): at most 1 exactly on S (float): the smaller of ``V4 / rho`` (inside
        D) and ``|z|^2 / rho2``."""
        z = self._z(x)
        with np.errstate(invalid="ignore", divide="ignore"):
            core = np.sum(z * z, axis=1) / self.core.rho if self.core.rho > 0 else np.inf
            in_D = np.sum(z * z, axis=1) <= self.radius**2
            if self.rho > 0:
                level = np.where(in_D, self.polynomial(z) / self.rho, np.inf)
            else:
                level = np.full(len(z), np.inf)
        out = np.minimum(core, level)
        return np.where(np.isnan(out), np.inf, out)

    def contains(self, x) -> np.ndarray:
        return self.ratio(x) <= 1.0

    def inside_states(self, n: int, seed: int = 0) -> np.ndarray:
        """n chart states drawn uniformly in S (by rejection from the ball D)."""
        rng = np.random.default_rng(seed)
        d, R = self.dimension, self.radius
        found, total = [], 0
        for _ in range(2000):
            size = max(4 * n, 10_000)
            z = _directions(rng, size, d) * R * rng.uniform(size=(size, 1)) ** (1.0 / d)
            x = z @ self.M.T
            x = x[self.contains(x)]
            found.append(x)
            total += len(x)
            if total >= n:
                break
        x = np.concatenate(found)[:n]
        if len(x) < n:
            raise RuntimeError("inside_states: S is too small a part of D to sample")
        return x

    def boundary(self, n: int, seed: int = 0) -> np.ndarray:
        """n chart states on S's boundary: the first exit along random directions from the goal
        (bisection of the gauge)."""
        u = np.random.default_rng(seed).normal(size=(n, self.dimension))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        directions = u @ self.M.T  # x per unit z
        t_max = self.radius
        r = _first_exit(lambda t: self.contains(t[:, None] * directions), n, t_max)
        return r[:, None] * directions

    def first_step_decreases(self, states) -> np.ndarray:
        """(B,) bool: the certificate's claim at chart states (B, n): the float step runs on and
        decreases V4 outside the core, |z|^2 in it."""
        x = np.atleast_2d(np.asarray(states, dtype=float))
        chart = np.all(np.isfinite(x), axis=1)
        if not self.is_scara:
            chart &= np.sum(x[:, 3:] ** 2, axis=1) < 4.0
        safe = np.where(chart[:, None], x, 0.0)
        x_next, status = self._float_step(safe)
        z, z_next = self._z(safe), self._z(x_next)
        with np.errstate(invalid="ignore"):
            in_core = np.sum(z * z, axis=1) <= self.core.rho
            smaller = np.where(
                in_core,
                np.sum(z_next**2, axis=1) < np.sum(z * z, axis=1),
                self.polynomial(z_next) < self.polynomial(z),
            )
        return chart & (status == 0) & smaller

    def V4_decreases(self, states) -> np.ndarray:
        """(B,) bool: the float step runs on and decreases V4 (in the core too: sampled, not
        claimed there)."""
        x = np.atleast_2d(np.asarray(states, dtype=float))
        x_next, status = self._float_step(x)
        with np.errstate(invalid="ignore"):
            return (status == 0) & (self.V(x_next) < self.V(x))

    # ---- sizes: the core's ellipsoid, S's radii -----------------------------------------------

    @property
    def semi_axes(self) -> list:
        return self.core.semi_axes

    @property
    def extents(self) -> dict:
        return self.core.extents

    @property
    def joint_radii(self) -> tuple | None:
        return self.core.joint_radii

    @functools.cached_property
    def _radii(self) -> tuple:
        """(translation m, rotation deg, method, sampled translation m, sampled rotation deg)."""
        from drake_ibvs.stability.certify_certificate import (
            _ray_radius,
            _sphere_directions,
            _translations,
            _yaws,
        )
        from drake_ibvs.stability.certify_lyapunov import verified_inverse

        M_inverse = verified_inverse(self.M)
        core_t, core_r = self.core.translation_radius_m, self.core.rotation_radius_deg
        u = _sphere_directions(400)
        sampled_t = _ray_radius(
            lambda r: self.contains_errors(_translations(r[:, None] * u)), len(u), 1.0
        )
        notes = []
        if self.is_scara:
            sense = np.array([1.0, -1.0])
            sampled_r = math.degrees(
                _ray_radius(lambda r: self.contains_errors(_yaws(sense * r)), 2, math.pi)
            )
            t = core_t
            notes.append(
                "translation: the quadratic core's validated radius (S's through the inverse "
                f"kinematics is sampled only: {sampled_t:.4g} m)"
            )
            r = core_r
            model = self._scara_model(M_inverse)
            if model.mounting is None:  # a yaw is e = (0, 0, 0, -theta): a line of states
                E = np.array([[0.0], [0.0], [0.0], [-1.0]])
                cap = math.pi - abs(float(model.q_star[3]))
                proved = slice_radius(self, M_inverse, E, min(math.radians(sampled_r), cap))
                r = max(core_r, math.degrees(min(proved, cap)))
                notes.append("yaw: validated (boxes of the wrist's line of states in S)")
            else:
                notes.append("yaw: the quadratic core's radius (a mounted head: S's not proved)")
        else:
            w_dirs = _sphere_directions(400)
            sampled_w = _ray_radius(
                lambda r: self.contains(np.column_stack([np.zeros((len(r), 3)),
                                                        r[:, None] * w_dirs])),
                len(w_dirs), 2.0,
            )  # fmt: skip
            sampled_r = _angle_deg(sampled_w)
            E_t = np.vstack([np.eye(3), np.zeros((3, 3))])
            E_w = np.vstack([np.zeros((3, 3)), np.eye(3)])
            t = max(core_t, slice_radius(self, M_inverse, E_t, sampled_t))
            r = max(core_r, _angle_deg(slice_radius(self, M_inverse, E_w, sampled_w)))
            notes.append(
                "translation and rotation: validated (boxes of the 3-D slices of pure "
                "translations and of the chart's rotation part proved in S; the core's where "
                "larger)"
            )
        return float(t), float(r), "; ".join(notes), float(sampled_t), float(sampled_r)

    def _scara_model(self, M_inverse):
        from drake_ibvs.stability.certify_scara import ScaraModel

        return ScaraModel(self._config(), self.M, M_inverse)

    @property
    def translation_radius_m(self) -> float:
        return self._radii[0] if self.rho > 0 or self.core.rho > 0 else 0.0

    @property
    def rotation_radius_deg(self) -> float:
        return self._radii[1] if self.rho > 0 or self.core.rho > 0 else 0.0

    @property
    def radii_method(self) -> str:
        return self._radii[2]

    @functools.cached_property
    def reach(self) -> dict:
        """S against the core along 2000 random directions of z (float): the first exit's radius
        over the core's, its smallest, median and largest, and the fraction of directions beyond
        the core (by 0.1 %); and a Monte Carlo estimate of S's volume (chart units)."""
        n, k = 2000, self.dimension
        u = np.random.default_rng(5).normal(size=(n, k))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        directions = u @ self.M.T
        t_max = self.radius
        r = _first_exit(lambda t: self.contains(t[:, None] * directions), n, t_max)
        ratio = r / math.sqrt(self.core.rho) if self.core.rho > 0 else np.zeros(n)
        rng = np.random.default_rng(6)
        z = _directions(rng, 200_000, k) * self.radius * rng.uniform(size=(200_000, 1)) ** (1 / k)
        inside = self.contains(z @ self.M.T)
        ball = math.pi ** (k / 2) / math.gamma(k / 2 + 1) * self.radius**k
        volume = ball * abs(float(np.linalg.det(self.M)))  # D's, in the states' units
        return {
            "directions": n,
            "min": float(ratio.min()),
            "median": float(np.median(ratio)),
            "max": float(ratio.max()),
            "fraction_beyond_core": float(np.mean(ratio > 1.001)),
            "volume": float(np.mean(inside) * volume),
            "volume_samples": int(len(z)),
        }

    @property
    def extends_core(self) -> bool:
        """Whether S reaches beyond the core in a sampled direction (else the quadratic
        certificate stands)."""
        return self.rho > 0 and self.reach["fraction_beyond_core"] > 0.0

    @property
    def volume(self) -> float:
        """S's volume in the states' units (a Monte Carlo estimate: ``reach``)."""
        return self.reach["volume"]

    @property
    def meaning(self) -> str:
        return (
            "S = {x : V(x) <= rho, |M^-1 x| <= radius_z} union the quadratic core {x^T P x <= "
            "core_rho}: every state of S outside the core keeps the loop defined and has "
            "V(F(x)) < V(x) with F(x) in S (F: the 50 ms step map), the core is the quadratic "
            "certificate's, so S is invariant and every run from it converges to the goal"
        )

    def lyapunov_document(self) -> dict:
        """certificate.json's ``lyapunov_function``: V4's monomials in the states x, and the
        quadratic core's."""
        from drake_ibvs.stability.certify_document import monomials

        V = self.lyapunov_polynomial
        return {
            "form": "V(x) = sum of coefficient * prod(x_i ** exponents_i) (degrees 2 to 4)",
            "degree": 4,
            "monomials": [
                {"exponents": [int(v) for v in e], "coefficient": float(c)}
                for e, c in zip(V.exponents, V.coefficients, strict=True)
            ],
            "set": "{x : V(x) <= rho and |M^-1 x| <= radius_z} union the core",
            "radius_z": self.radius,
            "core": {
                "form": "V2(x) = x^T P x",
                "degree": 2,
                "monomials": monomials(self.P),
                "rho": self.core.rho,
            },
            "extends_core": self.extends_core,
        }

    def to_dict(self) -> dict:
        data = super().to_dict()
        data["degree"] = 4
        data["core_rho"] = self.core.rho
        data["radius_z"] = self.radius
        data["extends_core"] = self.extends_core
        data["reach"] = self.reach
        data["sampled_translation_radius_m"] = self._radii[3]
        data["sampled_rotation_radius_deg"] = self._radii[4]
        data["quartic"] = self.quartic
        data["core"] = self.core.to_dict()
        return data


def _first_exit(inside, n, t_max, steps=64) -> np.ndarray:
    """Per ray (n), the first t in (0, t_max] where ``inside(t)`` is False (t_max if none):
    ``first_exits`` over a uniform scan."""
    return first_exits(inside, n, np.linspace(0.0, t_max, steps + 1)[1:])


def slice_radius(certificate, M_inverse, E, r_guess, *, max_boxes=60_000) -> float:
    """A validated r (0 if none): every x = E s with |s| <= r is in S (E (n, m), m <= 3, slice
    coordinates s). Tries r = 0.99 r_guess, then 0.95 of it, and so on (8 times): the cube
    [-r, r]^m bisected until each box meeting the ball is proved in the core (|z|^2 <= rho2) or
    in the sublevel set (V4 <= rho4, z in D), by Taylor models of z = M^-1 E s (an interval
    matrix: verified) and of V4."""
    c = certificate
    E = np.asarray(E, dtype=float)
    m = E.shape[1]
    N = Interval(
        np.asarray(M_inverse.lo, float), np.asarray(M_inverse.hi, float)
    )  # (n, n) enclosure of M^-1
    NE = (N[:, :, None] * Interval(E)[None, :, :]).sum(1)  # (n, m)
    r = 0.99 * float(r_guess)
    for _ in range(8):
        if not r > 0:
            return 0.0
        if _slice_proved(c, NE, r, m, max_boxes):
            return float(r * (1 - 1e-12))
        r *= 0.95
    return 0.0


def _slice_proved(c, NE, r, m, max_boxes) -> bool:
    lo = np.full((1, m), -r)
    hi = np.full((1, m), r)
    count = 0
    while len(lo):
        count += len(lo)
        if count > max_boxes:
            return False
        s = Quadratic.seeds(lo, hi)
        z = None
        rows = []
        for i in range(NE.shape[0]):
            zi = None
            for j in range(m):
                term = s[:, j] * NE[i, j]
                zi = term if zi is None else zi + term
            rows.append(zi)
        z = stack_any(rows, 1)
        with np.errstate(invalid="ignore", over="ignore"):
            core = z.square().sum(-1).range().hi <= c.core.rho if c.core.rho > 0 else False
            in_D = z.square().sum(-1).range().hi <= c.radius**2
            level = (c.polynomial.enclose(z).range().hi <= c.rho) & in_D if c.rho > 0 else False
        proved = np.asarray(core | level, dtype=bool)
        outside = dist2_lower(lo, hi) > r * r
        todo = ~(proved | outside)
        if not np.any(todo):
            return True
        lo, hi = lo[todo], hi[todo]
        if np.max(hi - lo) < r * 2.0**-12:
            return False
        mid = 0.5 * (lo + hi)
        parts_lo, parts_hi = [], []
        for choice in itertools.product((0, 1), repeat=m):
            sel = np.array(choice, dtype=bool)
            parts_lo.append(np.where(sel, mid, lo))
            parts_hi.append(np.where(sel, hi, mid))
        lo, hi = np.concatenate(parts_lo), np.concatenate(parts_hi)
    return True
