"""The IBVS law ``V = -lambda J^+ (s - s*)`` (paper eqs. 16-20), for B samples at once.

The Jacobian choices follow ViSP's vocabulary (``vpServo``: current / desired / mean interaction
matrix) beside the paper's stereo method (``conventions.JacobianKind``):

- ``stereo``: the exact stereo image Jacobian from the current disparities (the paper's method).
- ``mono_desired``: the monocular interaction matrix at the desired features and depths, fixed.
- ``mono_current``: at the current features with the current depths (true: a simulation oracle;
  ``mono_estimated``: the depths of a pose estimate from the one image).
- ``mono_mean``: the mean of the two (ViSP's ``MEAN``).

The pipeline, in order, per sample: the extractor's (or estimator's) feature status; divergence
(``||e||^2`` above the sample's bound); a non-positive stereo disparity; the Jacobian, restricted
to the twist components the robot can make; the rank refusal (``sigma_min / sigma_max`` below
``rank_tolerance``: never a silent inverse); the gain (constant, or ViSP's adaptive gain at its
argument); the twist. A refused sample gets a zero twist and its status.
"""

import dataclasses
import functools
import math

import numpy as np

from drake_ibvs import geometry
from drake_ibvs.conventions import GainArgument, JacobianKind, Status


@dataclasses.dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's ``vpAdaptiveGain``: ``lambda(x) = a exp(-b x) + c`` with ``a = lambda(0) -
    lambda(inf)``, ``b = lambda'(0) / a``, ``c = lambda(inf)`` (so lambda(0) = at_zero, lambda(x) ->
    at_infinity, and the slope at zero is -slope_at_zero).

    ``argument`` is where it is evaluated (``GainArgument``): ``twist`` (ViSP's ``vpServo``,
    the default): x = ||J^+ e||_inf, the infinity norm of the law's twist at unit gain (ViSP's
    features are normalised image coordinates s / f and its interaction matrix J / f, so its
    ``e1 = (J / f)^+ (e / f)`` is this same twist); ``image_error``: x = ||s - s*||_inf / f.

    Attributes:
        at_zero: lambda(0) (1/s).
        at_infinity: lambda(inf) (1/s), at most at_zero.
        slope_at_zero: -lambda'(0) (1/s per unit of x), >= 0.
        argument: a ``GainArgument``.
    """

    at_zero: float
    at_infinity: float
    slope_at_zero: float
    argument: GainArgument = GainArgument.TWIST

    def __post_init__(self):
        object.__setattr__(self, "argument", GainArgument(self.argument))

    def __call__(self, x):
        """lambda(x), for x a float, an AutoDiffXd or an array."""
        a = self.at_zero - self.at_infinity
        # ViSP: a constant gain when a is zero (b is then undefined).
        b = 0.0 if abs(a) <= np.finfo(float).eps else self.slope_at_zero / a
        return a * np.exp(-b * x) + self.at_infinity


def infinity_norm(e):
    """max_i |e_i| of a float or AutoDiffXd vector (the AutoDiffXd one keeps its derivatives)."""
    if e.dtype != object:
        return np.max(np.abs(e))
    return abs(e[int(np.argmax(np.abs(geometry.values(e))))])


@dataclasses.dataclass(frozen=True, kw_only=True)
class IbvsParameters:
    """What the IBVS law is built with (keyword-only, immutable).

    ``gain``, ``focal_length`` and ``baseline`` are only the defaults of the controller's numeric
    parameters: a context can change them without rebuilding the diagram (gain and calibration
    sweeps, as Drake's ``MonteCarloSimulation`` varies a context).

    Attributes:
        kind: a ``JacobianKind``.
        num_points: n.
        period: the control period T (s).
        gain: lambda (1/s).
        focal_length: the focal length f the law assumes (m).
        baseline: the baseline d it assumes (m); stereo only.
        desired_depths: the depths Z* of the points at the goal (m); monocular only.
        rank_tolerance: the smallest allowed ``sigma_min / sigma_max`` of the Jacobian.
        max_error_norm: ``||s - s_d||`` above which the loop is declared diverged (m); a batch
            may give each sample its own (``IbvsController``'s ``max_error_norms``).
        twist_selection: the twist components the robot can make (indices into
            ``(vx, vy, vz, wx, wy, wz)``; None: all six). The law then uses those columns of the
            Jacobian only, ``V_S = -lambda (J S)^+ e``, and outputs zero in the others (a 4-axis
            SCARA: ``(0, 1, 2, 5)``).
        hold_on_dropped_frames: the controller holds its previous twist on a dropped frame.
        adaptive_gain: an ``AdaptiveGain``, or None for the constant ``gain``.
    """

    kind: JacobianKind
    num_points: int
    period: float
    focal_length: float
    gain: float = 1.0
    baseline: float | None = None
    desired_depths: tuple | None = None
    rank_tolerance: float = 1e-6
    max_error_norm: float = math.inf
    twist_selection: tuple | None = None
    hold_on_dropped_frames: bool = False
    adaptive_gain: AdaptiveGain | None = None

    def __post_init__(self):
        # Normalise the types once (a frozen dataclass sets its fields through object.__setattr__).
        set_field = functools.partial(object.__setattr__, self)
        set_field("kind", JacobianKind(self.kind))
        if self.desired_depths is not None:
            set_field("desired_depths", tuple(float(z) for z in self.desired_depths))
        if self.adaptive_gain is not None and not isinstance(self.adaptive_gain, AdaptiveGain):
            set_field("adaptive_gain", AdaptiveGain(*self.adaptive_gain))
        if self.twist_selection is not None:
            set_field("twist_selection", tuple(int(i) for i in self.twist_selection))
            if len(set(self.twist_selection)) != len(self.twist_selection) or not set(
                self.twist_selection
            ) <= set(range(6)):
                raise ValueError(
                    f"twist_selection must be distinct indices 0..5: {self.twist_selection}"
                )
        if self.kind.is_stereo and self.baseline is None:
            raise ValueError("the stereo Jacobian needs a baseline")
        if not self.kind.is_stereo and self.desired_depths is None:
            raise ValueError(f"the {self.kind.value} Jacobian needs the desired depths")

    @property
    def num_features(self) -> int:
        return (4 if self.kind.is_stereo else 2) * self.num_points


class IbvsLaw:
    """The law of one ``IbvsParameters``, with the desired interaction matrix computed once per
    (s*, f) pair (it is fixed while they are)."""

    def __init__(self, parameters: IbvsParameters):
        self.parameters = parameters
        self.kind = parameters.kind
        self._is_stereo = parameters.kind.is_stereo
        self._selection = (
            None if parameters.twist_selection is None else list(parameters.twist_selection)
        )
        self._desired_depths = (
            None
            if parameters.desired_depths is None
            else np.array(parameters.desired_depths, dtype=float)
        )
        self._desired_cache = None

    # ---- the Jacobian choice -------------------------------------------------------------------

    def jacobian(self, s, s_desired, point_depths, f, d):
        """The image Jacobians (B, nf, 6) this law uses at features s (B, nf), with the assumed
        f and d; ``point_depths`` (B, n) for the current-depth choices."""
        if self.kind is JacobianKind.STEREO:
            if len(s) == 1:
                return geometry.stereo_image_jacobian(s[0], f, d)[None]
            if s.dtype == object:
                return np.array([geometry.stereo_image_jacobian(s_b, f, d) for s_b in s])
            return geometry.stereo_image_jacobian_batch(s, f, d)
        J_desired = self.desired_interaction_matrix(s_desired, f)
        if self.kind is JacobianKind.MONO_DESIRED:
            return np.broadcast_to(J_desired, (len(s), *J_desired.shape))
        J_current = geometry.mono_interaction_matrix(s, point_depths, f)
        if self.kind in (JacobianKind.MONO_CURRENT, JacobianKind.MONO_ESTIMATED):
            return J_current
        return 0.5 * (J_current + J_desired)

    def desired_interaction_matrix(self, s_desired, f):
        """The monocular interaction matrix at s* and the desired depths (2n x 6)."""
        if s_desired.dtype == object or not isinstance(f, float):
            return geometry.mono_interaction_matrix(s_desired, self._desired_depths, f)
        key = (s_desired.tobytes(), f)
        if self._desired_cache is None or self._desired_cache[0] != key:
            J = geometry.mono_interaction_matrix(s_desired, self._desired_depths, f)
            self._desired_cache = (key, J)
        return self._desired_cache[1]

    def selected_jacobian(self, s, s_desired, point_depths, f, d):
        """``jacobian`` restricted to the twist components the robot can make (B, nf, k)."""
        J = self.jacobian(s, s_desired, point_depths, f, d)
        return J if self._selection is None else J[:, :, self._selection]

    # ---- the pipeline --------------------------------------------------------------------------

    def __call__(self, s, s_desired, feature_status, point_depths, gain, f, d, max_error_norms):
        """``(V (B, 6), status codes (B, float))`` for features s (B, nf).

        Args:
            s: (B, nf) float or AutoDiffXd.
            s_desired: (nf,) s*.
            feature_status: (B,) the extractor's (or estimator's) status codes.
            point_depths: (B, n) the current depths (current-depth choices), or None.
            gain: lambda (1/s; unused with an adaptive gain).
            f, d: the calibration the law assumes (m).
            max_error_norms: (B,) each sample's divergence bound on ``||e||`` (m).
        """
        p = self.parameters
        B = len(s)
        is_float = s.dtype != object
        status = np.array(feature_status if is_float else geometry.values(feature_status), float)
        V = np.zeros((B, 6)) if is_float else np.repeat(0.0 * s[:, :1], 6, axis=1)
        e = s - s_desired
        e_values = e if is_float else geometry.values(e)
        diverged = (e_values * e_values).sum(axis=1) > np.square(max_error_norms)
        refused = (status != 0.0) | diverged
        if self._is_stereo:  # a disparity Lx - Rx <= 0: Lx <= Rx
            s_values = s if is_float else geometry.values(s)
            invalid = (s_values[:, 0::4] <= s_values[:, 1::4]).any(axis=1)
            refused |= invalid
        rows = slice(None)  # the samples the law solves for: all, or ``index``
        if refused.any():
            # The first reason in the pipeline's order: the upstream status, divergence, then
            # the disparity.
            pending = status == 0.0
            status[pending & diverged] = float(Status.DIVERGED)
            if self._is_stereo:
                status[pending & ~diverged & invalid] = float(Status.INVALID_DISPARITY)
            rows = np.flatnonzero(~refused)
            if not len(rows):
                return V, status
            s, e = s[rows], e[rows]
            point_depths = None if point_depths is None else point_depths[rows]
        J = self.selected_jacobian(s, s_desired, point_depths, f, d)
        E, ok = pseudo_inverse_apply(J, e, p.rank_tolerance)
        if ok is not _ONE_OK and not ok.all():
            rows = np.arange(B)[rows]
            status[rows[~ok]] = float(Status.SINGULAR_JACOBIAN)
            rows, E, e = rows[ok], E[ok], e[ok]
            if not len(rows):
                return V, status
        if p.adaptive_gain is not None:  # one lambda per sample, at its own argument
            gain = self._adaptive_gains(E, e, f)
        if self._selection is None:
            V[rows] = -gain * E
        elif isinstance(rows, slice):
            V[:, self._selection] = -gain * E
        else:
            V[np.ix_(rows, self._selection)] = -gain * E
        return V, status

    def _adaptive_gains(self, E, e, f):
        """lambda of each sample (B, 1) at the adaptive gain's argument."""
        adaptive = self.parameters.adaptive_gain
        twist = adaptive.argument is GainArgument.TWIST
        x = E if twist else e
        if x.dtype == object:
            norms = [infinity_norm(x_b) for x_b in x]
            return np.array([[adaptive(n if twist else n / f)] for n in norms])
        norms = np.max(np.abs(x), axis=1)
        return adaptive(norms if twist else norms / f)[:, None]

    def error_explanation(
        self, status: Status, s, s_desired, point_depths, f, d, max_error_norm
    ) -> str | None:
        """Why the law refused one sample's features (float), or None."""
        p = self.parameters
        if status is Status.DIVERGED:
            return (
                f"||s - s*|| = {np.linalg.norm(s - s_desired):.4g} m, above divergence_ratio "
                f"times the initial error ({max_error_norm:.4g} m)"
            )
        if status is Status.INVALID_DISPARITY:
            disparities = geometry.disparities(s)
            i = int(np.argmin(disparities))
            return f"target point {i + 1}'s disparity Lx - Rx = {disparities[i]:.4g} m <= 0"
        if status is Status.SINGULAR_JACOBIAN:
            depths = None if point_depths is None else point_depths[None]
            J = self.selected_jacobian(s[None], s_desired, depths, f, d)[0]
            return (
                f"the image Jacobian's sigma_min / sigma_max = "
                f"{geometry.singular_value_ratio(J):.3g} is below controller.rank_tolerance = "
                f"{p.rank_tolerance:g}"
            )
        return None


_ONE_OK = np.ones(1, dtype=bool)
_ONE_OK.flags.writeable = False


def pseudo_inverse_apply(J, e, rank_tolerance):
    """``(E (B, k), ok (B,))``: ``J^+ e`` of each sample where J passes the rank test (zero where
    it does not). One sample or AutoDiffXd: the single solve sample by sample; a float batch: the
    batched solve (the same rank test, ``geometry.pseudo_inverse_apply_batch``)."""
    if len(J) > 1 and J.dtype != object and e.dtype != object:
        return geometry.pseudo_inverse_apply_batch(J, e, rank_tolerance)
    if len(J) == 1:  # a single run
        x = geometry.pseudo_inverse_apply(J[0], e[0], rank_tolerance)
        if x is not None:
            return x[None], _ONE_OK
    solutions = [
        geometry.pseudo_inverse_apply(J_b, e_b, rank_tolerance)
        for J_b, e_b in zip(J, e, strict=True)
    ]
    ok = np.array([x is not None for x in solutions], dtype=bool)
    if len(solutions) == 1 and ok[0]:
        return solutions[0][None], ok
    E = np.repeat(0.0 * e[:, :1], J.shape[-1], axis=1)
    for b, x in enumerate(solutions):
        if x is not None:
            E[b] = x
    return E, ok
