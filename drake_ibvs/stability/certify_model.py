"""The 50 ms step map of a geometric free-camera loop in a chart, for ``certify``: one code path for
``Interval``s and ``Jet``s (``certify_interval``), affine forms (``certify_affine``) and
second-order Taylor models (``certify_quadratic``) over boxes; ``FloatStep``, the same step by
the loop's own laws in floats, is the reference the tests and the search's counterexamples use.

Chart (the free camera): the camera's pose relative to the goal, ``X_C*C = X_WC*^-1 X_WC`` (the
scenario's ``X_err``), as ``x = (p_C*C, 2 q_v)``: the translation (m) and twice the vector part of
the unit quaternion of ``R_C*C`` with ``q_w > 0`` (``2 sin(theta / 2) n``: the rotation vector to
first order, rad; rotations below 180 deg). Its inverse is rational (``q_w = sqrt(1 - |q_v|^2)``),
so the next state's coordinates need no logarithm. Certificates work in ``z = M^-1 x`` (``M`` a
float matrix, ``V(x) = |M^-1 x|^2``); ``M^-1`` enters as a verified interval inverse.

One step, exactly as the loop computes it (``laws.view``, ``laws.ibvs``, ``laws.holds`` with tau =
0), in exact real arithmetic:

    p_CP = R^T (p_C*P - p)                          the points in the camera (true pose)
    s = project(p_CP; f, d)                         true calibration; e = s - s*
    J = the law's Jacobian (assumed f, d)           stereo: from the disparities; mono: Z*, Z
    E = (J^T J)^-1 J^T e                            = J^+ e for a full column rank J
    (dR, dp) = exp(-lambda T E)                     SE(3)'s closed form (series in theta^2)
    x+ = (p + R dp, 2 vec(q (x) dq))

Two algebraic identities of the model are used where they tighten the intervals: the disparity
``Lx - Rx = f d / Z`` and the midpoint ``(Lx + Rx) / 2 = f X / Z`` (the law computes them from the
features; they are equal in exact arithmetic). So the disparity is positive wherever the depths
are at least ``min_depth`` (> 0), which the step checks. The law's least squares is solved in the
basis of twists about the points' centroid (``law_twist``). The quaternion of the next pose is
unit in exact arithmetic, so the loop's renormalisation is the identity there.

``FreeCameraModel.law`` (the points in the camera to the law's twist, with the law's validity
conditions) is the part the kinematic SCARA's model (``certify_scara``) reuses.
"""

import dataclasses

import numpy as np

from drake_ibvs.conventions import JacobianKind
from drake_ibvs.geometry.se3 import points_in_camera_batch
from drake_ibvs.laws.holds import pose_step
from drake_ibvs.laws.ibvs import IbvsLaw
from drake_ibvs.laws.view import ViewRule
from drake_ibvs.stability.certify_affine import (
    Affine,
    solve_interval_least_squares,
    solve_least_squares,
)
from drake_ibvs.stability.certify_interval import Interval, Jet, sqrt, up, upper
from drake_ibvs.stability.certify_linalg import (
    matmul,
    matvec,
    solve_normal_equations,
    transpose,
    value,
)
from drake_ibvs.stability.certify_quadratic import (
    Quadratic,
    solve_least_squares_quadratic,
    stack_any,
)
from drake_ibvs.stability.certify_series import HALF_COS, HALF_SINC, SINE_DEFECT, VERSINE


def _exact(x):
    return Interval(np.asarray(x, dtype=float))


def rotation_rows(qw, qx, qy, qz):
    """The rotation matrix of a unit quaternion, as rows of entries (any number type)."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (
        (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)),
        (2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)),
        (2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)),
    )


def _cross(a, b):
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def _column(x, i):
    return x[:, i]


@dataclasses.dataclass
class StepEvaluation:
    """One evaluation of the step map on B states or boxes.

    Attributes:
        z_next: the next state in z coordinates (B, 6): floats, Intervals or Jets.
        valid: (B,) bool, every condition of the loop certified on the whole box: the points at
            least ``min_depth`` in front, the Jacobian's Gram matrix nonsingular with
            ``sigma_min / sigma_max`` of J above the rank tolerance, the chart defined before and
            after the step, every image point on the sensor (with a sensor).
        reasons: (B,) str, the first condition not certified ('' where valid).
        error: e = s - s* (B, nf), the same number type.
    """

    z_next: object
    valid: np.ndarray
    reasons: np.ndarray
    error: object


def evaluation(z_next, checks, error) -> StepEvaluation:
    """A ``StepEvaluation`` from the next state and the checks (reason, (B,) bool) in order: the
    first failed check of each box is its reason; a non-finite result (an undefined operation)
    fails last."""
    finite = np.all(np.isfinite(value(z_next).lo) & np.isfinite(value(z_next).hi), axis=1)
    if isinstance(z_next, Jet):
        finite &= np.all(np.isfinite(z_next.d.lo) & np.isfinite(z_next.d.hi), axis=(1, 2))
    checks = [*checks, ("not finite (an undefined operation)", finite)]
    valid = np.ones(len(finite), dtype=bool)
    reasons = np.full(len(finite), "", dtype=object)
    for reason, ok in checks:
        ok = np.asarray(ok, dtype=bool)
        reasons[valid & ~ok] = reason
        valid &= ok
    return StepEvaluation(z_next, valid, reasons, error)


class FreeCameraModel:
    """The step map of a free-camera loop (constant gain, no latency) in ``z`` coordinates.

    Args:
        scenario: a validated free-camera scenario (``certify`` checks what it supports).
        M: (6, 6) float, x = M z (the chart coordinates of a state z).
        M_inverse: (6, 6) Interval enclosing M^-1.
    """

    dim = 6  # the state's dimension (the search's boxes)

    def __init__(self, scenario, M=None, M_inverse=None):
        self.scenario = scenario
        self.kind = scenario.jacobian_kind
        cam = scenario.camera
        self.f, self.d = float(cam.focal_length), float(cam.baseline)
        self.fa, self.da = float(scenario.assumed_focal_length), float(scenario.assumed_baseline)
        self.min_depth = float(cam.min_depth)
        self.sensor = scenario.image_sensor
        self.rank_tolerance = float(scenario.controller.rank_tolerance)
        self.gain_T = _exact(scenario.controller.gain) * _exact(scenario.controller.period)
        # The twist components the law solves for (None: all six; the consistent SCARA's four):
        # the loop's own rule (``controller_parameters``).
        from drake_ibvs.loop import controller_parameters

        selection = controller_parameters(scenario).twist_selection
        self.selection = None if selection is None else list(selection)
        # The points in the goal camera frame C*, as the scenario's transforms give them (float).
        self.p_CsP = scenario.X_CO_desired.multiply(scenario.p_OP.T)  # (3, n)
        self.n = self.p_CsP.shape[1]
        self.M = np.eye(6) if M is None else np.asarray(M, float)
        self.M_inverse = _exact(np.eye(6)) if M_inverse is None else M_inverse
        # s* (the true camera's image at the goal) and the desired depths, enclosed once.
        P = [_exact(self.p_CsP[i])[None] for i in range(3)]
        self.s_star, _, _ = self._features(*P)
        self.s_star = self.s_star[0]
        self.desired_depths = self.p_CsP[2]

    # ---- pieces -------------------------------------------------------------------------------

    def _features(self, X, Y, Z):
        """(s (B, nf), 1/Z (B, n), the normalised coordinates) of points (B, n) each."""
        inv_Z = 1.0 / Z
        xn, yn = X * inv_Z, Y * inv_Z
        f = self.f
        if self.kind is JacobianKind.STEREO:
            fh = _exact(f) * _exact(0.5 * self.d)
            Lx, Rx, Ly = f * xn + fh * inv_Z, f * xn - fh * inv_Z, f * yn
            s = stack_any([Lx, Rx, Ly, Ly], 2)  # (B, n, 4): Lx, Rx, Ly, Ry
        else:
            s = stack_any([f * xn, f * yn], 2)
        return s.reshape(s.shape[0], -1), inv_Z, (xn, yn)

    def _orbit_rows(self, r, w):
        """The Jacobian rows ``[-r, r x w]`` (each entry (B, n)) of a projection row r (the
        feature's gradient with respect to the point) and the point's offset w from the
        basis point c."""
        cross = _cross(r, w)
        return [-r[0], -r[1], -r[2], *cross]

    def _law_rows(self, X, Y, Z, s):
        """The law's Jacobian in the orbit basis as rows per point: a list, per feature of a
        point, of six (B, n) entries, and the law's points (X^, Y^, Z^).

        The law's Jacobian at a point P^ (its own triangulation, or the true depths) is
        ``Pi(P^) [-I, [P^]x]`` with Pi the projection's gradient (``geometry.image_model``'s
        rows, identical in exact arithmetic); in the basis of twists about a point c,
        ``V = (v' + c x w', w')``, it is ``Pi(P^) [-I, [P^ - c]x]``: the law's least squares
        solved for (v', w') has the same solution, mapped back, and with c near the points'
        centroid its Gram matrix is well conditioned (the orbits about the target are no longer a
        near-null combination of a translation and a rotation).
        """
        fa = self.fa
        if self.kind is JacobianKind.STEREO:
            # The law's triangulation with the assumed (fa, da): (da/d X, da/d Y, fa da/(f d) Z).
            kappa = _exact(self.da) / _exact(self.d)
            mu = _exact(fa) / _exact(self.f)
            Xh, Yh, Zh = kappa * X, kappa * Y, (kappa * mu) * Z
            s4 = s.reshape(s.shape[0], -1, 4)
            features = [s4[:, :, 0], s4[:, :, 1], s4[:, :, 2], s4[:, :, 2]]  # Lx, Rx, Ly, Ry
            lateral = [0, 0, 1, 1]
        else:
            ratio = _exact(self.f) / _exact(fa)
            Xh, Yh, Zh = ratio * X, ratio * Y, Z
            s2 = s.reshape(s.shape[0], -1, 2)
            features = [s2[:, :, 0], s2[:, :, 1]]
            lateral = [0, 1]
        inv_Zh = 1.0 / Zh
        a = fa * inv_Zh
        zero = 0.0 * a
        rows = []
        for u, axis in zip(features, lateral, strict=True):
            r = (a, zero, -(u * inv_Zh)) if axis == 0 else (zero, a, -(u * inv_Zh))
            rows.append(r)
        return rows, (Xh, Yh, Zh)

    def _desired_rows(self):
        """``_law_rows`` at the goal (Intervals (1, n)): mono_desired's constant Jacobian."""
        P = [_exact(self.p_CsP[i])[None] for i in range(3)]
        s, _, _ = self._features(*P)
        return self._law_rows(*P, s)

    def law_jacobian(self, X, Y, Z, s, c):
        """The law's Jacobian in the orbit basis about c (B, 3) floats: (B, nf, 6) (mono_desired:
        (1, nf, 6))."""
        if self.kind is JacobianKind.MONO_DESIRED:
            rows, points = self._desired_rows()
        else:
            rows, points = self._law_rows(X, Y, Z, s)
        J = self._assemble(rows, points, c)
        if self.kind is JacobianKind.MONO_MEAN:
            J = 0.5 * (J + self._assemble(*self._desired_rows(), c))
        return J, points

    def _assemble(self, rows, points, c):
        w = [points[i] - c[:, i : i + 1] for i in range(3)]
        per_feature = [stack_any(self._orbit_rows(r, w), 2) for r in rows]  # (B, n, 6) each
        J = stack_any(per_feature, 2)  # (B, n, features, 6)
        return J.reshape(J.shape[0], -1, 6)

    def basis_point(self, X, Y, Z, B):
        """The orbit basis point c of each box (B, 3): the centroid of the law's points at the
        box's midpoint (a float: any c gives the same solution)."""
        if self.kind is JacobianKind.MONO_DESIRED:
            return np.broadcast_to(self.p_CsP.mean(axis=1), (B, 3))
        return np.stack([value(q).mid.mean(axis=1) for q in (X, Y, Z)], axis=1)

    # ---- the step ---------------------------------------------------------------------------

    def law_twist(self, X, Y, Z, s, e):
        """``E = J^+ e`` (B, 6), the law's twist at unit gain, whether J^T J was certified
        nonsingular on each box, and a bound of cond_2(J^T J) (B,). With a twist selection (the
        consistent SCARA's) J is its columns and E is zero in the others, as the law's.

        Solved in the orbit basis about c, with the columns scaled and whitened at the box's
        midpoint: ``J_w = J' N``, ``N = D L^-T`` (``D`` the columns' inverse norms, ``L L^T`` the
        scaled Gram matrix), so that ``J_w^T J_w`` is near the identity over a small box; then
        ``E' = N y`` with ``J_w^T J_w y = J_w^T e``, and ``E = (E'_v + c x E'_w, E'_w)``.
        """
        B = value(e).shape[0]
        c = self.basis_point(X, Y, Z, B)
        J, _ = self.law_jacobian(X, Y, Z, s, c)
        if self.selection is not None:
            # The orbit basis change maps span(vx, vy, vz, wz) onto itself (c x w' is horizontal
            # for w' along z), so the selected columns in the orbit basis solve the same problem.
            J = J[:, :, self.selection]
        N = _whitening(value(J).mid)
        J_w = matmul(J, N)
        if isinstance(e, Quadratic):
            y, lam = solve_least_squares_quadratic(J_w, e)
        elif isinstance(e, Affine):
            y, lam = solve_least_squares(J_w, e)
        elif isinstance(e, Jet):
            JT = transpose(J_w)
            y, beta, inverse_norm = solve_normal_equations(matmul(JT, J_w), matvec(JT, e))
            lam = np.where(beta < 1.0, 1.0 / up(inverse_norm), -np.inf)
        else:
            y, lam = solve_interval_least_squares(J_w, e)
        E1 = matvec(N, y)
        if self.selection is None:
            E6 = [_column(E1, i) for i in range(6)]
        else:  # zero in the components the robot cannot make
            zero = 0.0 * _column(E1, 0)
            E6 = [zero] * 6
            for j, i in enumerate(self.selection):
                E6[i] = _column(E1, j)
        v1, w1 = E6[:3], E6[3:]
        cw = _cross([c[:, i] for i in range(3)], w1)
        E = stack_any([v1[0] + cw[0], v1[1] + cw[1], v1[2] + cw[2], *w1], 1)
        # cond_2(J^T J) <= ||J'||_F^2 (1 + |c|)^4 ||N||_F^2 ||W^-1||_2: J = J' T^-1 with T the
        # basis change (||T||_2, ||T^-1||_2 <= 1 + |c|) and (J^T J)^-1 = T N W^-1 N^T T^T.
        slack = 1.0 + 1e-12
        norm_J2 = upper(np.sum(np.square(value(J).mag), axis=(-2, -1)) * slack)
        norm_N2 = upper(np.sum(np.square(N), axis=(-2, -1)) * slack)
        c_norm = upper(np.sqrt(np.sum(np.square(c), axis=1)) * slack)
        with np.errstate(divide="ignore", invalid="ignore"):
            inverse_norm = np.where(lam > 0.0, upper(1.0 / np.where(lam > 0.0, lam, 1.0)), np.inf)
        cond = upper(norm_J2 * norm_N2 * (1.0 + c_norm) ** 4 * inverse_norm * slack)
        return E, lam > 0.0, cond

    def law(self, X, Y, Z, s_star=None) -> tuple:
        """The IBVS law at the true camera-frame points (X, Y, Z) (each (B, n), any number type):
        ``(E (6 entries (B,), the law's twist at unit gain: V = -lambda E), e = s - s*, checks)``,
        checks a list of (reason, (B,) bool) for everything the law needs: the points at least
        ``min_depth`` in front, the least squares certified, the rank test passed, every image
        point on the sensor (with a sensor). ``s_star`` defaults to the image at the goal."""
        s, _, _ = self._features(X, Y, Z)
        e = s - (self.s_star if s_star is None else s_star)
        E, solved, cond = self.law_twist(X, Y, Z, s, e)
        floor = max(self.rank_tolerance, 4.0 * s.shape[1] * 2.0**-52)
        checks = [
            ("a point nearer than camera.min_depth", value(Z).lo.min(axis=1) >= self.min_depth),
            ("the Jacobian's Gram matrix not certified nonsingular", solved),
            (
                "sigma_min / sigma_max of J not certified above controller.rank_tolerance",
                upper(cond * upper(floor * floor)) < 1.0,
            ),
        ]
        if self.sensor is not None:
            checks.append(("a feature off the sensor", self._on_sensor(s)))
        return [_column(E, i) for i in range(6)], e, checks

    def step(self, z) -> StepEvaluation:
        """The step map over boxes z (B, 6): Intervals (values at thin boxes, say) or Jets."""
        x = matvec(self.M, z)
        p = [_column(x, i) for i in range(3)]
        qv = [0.5 * _column(x, 3 + i) for i in range(3)]
        chart_arg = 1.0 - (qv[0] * qv[0] + qv[1] * qv[1] + qv[2] * qv[2])
        qw = sqrt(chart_arg)
        R = rotation_rows(qw, *qv)
        P = self.p_CsP
        delta = [P[j][None, :] - p[j][:, None] for j in range(3)]  # (B, n)
        X, Y, Z = (
            sum((R[j][i][:, None] * delta[j] for j in range(1, 3)), R[0][i][:, None] * delta[0])
            for i in range(3)
        )
        E, e, law_checks = self.law(X, Y, Z)
        # The twist's exponential over one period: phi = -lambda T w, v_T = -lambda T v.
        gT = -self.gain_T
        v = [gT * E[i] for i in range(3)]
        phi = [gT * E[3 + i] for i in range(3)]
        theta2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
        half_cos, half_sinc = HALF_COS(theta2), HALF_SINC(theta2)
        a, b = VERSINE(theta2), SINE_DEFECT(theta2)
        c = _cross(phi, v)
        cc = _cross(phi, c)
        dp = [v[i] + a * c[i] + b * cc[i] for i in range(3)]
        dq = (half_cos, half_sinc * phi[0], half_sinc * phi[1], half_sinc * phi[2])
        q = (qw, *qv)
        q_next = (
            q[0] * dq[0] - q[1] * dq[1] - q[2] * dq[2] - q[3] * dq[3],
            q[0] * dq[1] + q[1] * dq[0] + q[2] * dq[3] - q[3] * dq[2],
            q[0] * dq[2] - q[1] * dq[3] + q[2] * dq[0] + q[3] * dq[1],
            q[0] * dq[3] + q[1] * dq[2] - q[2] * dq[1] + q[3] * dq[0],
        )
        p_next = [p[i] + R[i][0] * dp[0] + R[i][1] * dp[1] + R[i][2] * dp[2] for i in range(3)]
        x_next = stack_any([*p_next, 2.0 * q_next[1], 2.0 * q_next[2], 2.0 * q_next[3]], 1)
        z_next = matvec(self.M_inverse, x_next)
        checks = [
            ("the chart (rotation below 180 deg)", value(chart_arg).lo > 0.0),
            *law_checks,
            ("the step's rotation above 1 rad (series)", value(theta2).hi < 1.0),
            ("the next rotation at 180 deg or more", value(q_next[0]).lo > 0.0),
        ]
        return evaluation(z_next, checks, e)

    def _on_sensor(self, s) -> np.ndarray:
        """Whether every image point of every box is on the sensor: ``0 <= cx + x / pixel <=
        width`` and the same for y (``ImageSensor.contains``)."""
        sensor = self.sensor
        sv = value(s)
        per = 4 if self.kind is JacobianKind.STEREO else 2
        xs = [sv[:, i::per] for i in ((0, 1) if per == 4 else (0,))]
        ys = [sv[:, (2 if per == 4 else 1) :: per]]
        inv_pixel = 1.0 / _exact(sensor.pixel_size)
        ok = np.ones(sv.shape[0], dtype=bool)
        for coords, centre, size in ((xs, sensor.cx, sensor.width), (ys, sensor.cy, sensor.height)):
            for c in coords:
                u = c * inv_pixel + float(centre)
                ok &= np.all((u.lo >= 0.0) & (u.hi <= float(size)), axis=1)
        return ok


# --------------------------------------------------------------------------------------------------
# The float step, by the loop's own laws (a reference for tests and the search's counterexamples)
# --------------------------------------------------------------------------------------------------


def chart_to_pose_vectors(x) -> np.ndarray:
    """Pose 7-vectors ``[q; p]`` of X_C*C (B, 7) from chart coordinates x (B, 6) (float)."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    qv = 0.5 * x[:, 3:]
    qw = np.sqrt(np.maximum(1.0 - np.sum(qv * qv, axis=1), 0.0))
    return np.column_stack([qw, qv, x[:, :3]])


def pose_vectors_to_chart(x7) -> np.ndarray:
    """Chart coordinates (B, 6) of pose 7-vectors of X_C*C (the quaternion taken with q_w >= 0)."""
    x7 = np.atleast_2d(np.asarray(x7, dtype=float))
    q = x7[:, :4] / np.linalg.norm(x7[:, :4], axis=1, keepdims=True)
    q = q * np.where(q[:, :1] < 0.0, -1.0, 1.0)
    return np.column_stack([x7[:, 4:], 2.0 * q[:, 1:]])


class FloatStep:
    """The loop's step at chart states x (B, 6), by the loop's own laws (``laws.view``,
    ``laws.ibvs``, ``laws.holds``) in the goal camera frame: ``(x_next (B, 6), status (B,))``,
    status 0 where the loop runs on (its other values are ``Status`` codes)."""

    def __init__(self, scenario):
        from drake_ibvs.loop import controller_parameters

        self.scenario = scenario
        self.view = ViewRule.of(scenario)
        self.p_CsP = scenario.X_CO_desired.multiply(scenario.p_OP.T).T  # (n, 3)
        self.s_desired = self.view.project(self.p_CsP[None])[0]
        self.law = IbvsLaw(controller_parameters(scenario))
        self.fa, self.da = scenario.assumed_focal_length, scenario.assumed_baseline
        self.gain, self.period = scenario.controller.gain, scenario.controller.period

    def __call__(self, x):
        x7 = chart_to_pose_vectors(x)
        p_CP = points_in_camera_batch(x7, self.p_CsP)
        if len(x7) == 1:
            p_CP = np.ascontiguousarray(p_CP)
        status = self.view.status(p_CP)
        s = self.view.project(p_CP)
        V, status = self.law(
            s, self.s_desired, status, p_CP[..., 2], self.gain, self.fa, self.da,
            np.full(len(x7), np.inf),
        )  # fmt: skip
        x7_next = pose_step(x7, None, V, self.period, 0.0)
        return pose_vectors_to_chart(x7_next), status


def _whitening(J_mid) -> np.ndarray:
    """N = D L^-T (B, k, k) of float Jacobians (B or 1, nf, k): D scales the columns to unit
    norm and L L^T is the Cholesky factorisation of the scaled Gram matrix (the identity where it
    fails: that box's solve is then not certified, never wrong)."""
    J_mid = np.where(np.isfinite(J_mid), J_mid, 0.0)
    norms = np.sqrt(np.sum(J_mid * J_mid, axis=-2))
    D = 1.0 / np.where(norms > 0.0, norms, 1.0)
    G = np.einsum("bki,bkj->bij", J_mid * D[:, None, :], J_mid * D[:, None, :])
    N = np.broadcast_to(np.eye(G.shape[-1]), G.shape).copy()
    for b in range(len(G)):
        try:
            L = np.linalg.cholesky(G[b])
        except np.linalg.LinAlgError:
            continue
        N[b] = D[b][:, None] * np.linalg.inv(L.T)
    return N
