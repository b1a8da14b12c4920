"""The reprojection residual of a known point set at a pose, and its models in a chart of SE(3).

The residual of B images is ``proj(p_CP_i) - s_i`` (the monocular convention of
``image_model.mono_project``: ``x = f X / Z``, ``y = f Y / Z``) with ``p_CP = R_CO p_OP +
p_CoOo_C``. ``pose_refinement`` minimises it; the unknown is a correction ``h = (delta, phi)`` at
the current pose X_CO::

    p_CP(h) = exp([phi]x) p_CP + delta,    i.e.  X_CO(h) = (exp([phi]x), delta) X_CO,

a chart of SE(3) centred at X_CO whose differential at 0 is the twist (v, w) = (delta, phi)
acting on the points in C. The chart moves to every accepted pose (the correction is composed
into it), so the models are always taken at a chart's centre, where the residual's Jacobian is
``-L(s, Z)``, minus the monocular interaction matrix (a camera twist V moves the points by ``-v -
w x p``). The rotation uses the SE(3) exponential's coefficients of ``se3`` (exact, with their
small-angle series).

``_Refinement`` holds B samples' residuals and gives their quadratic models (J^T J, J^T r and the
residuals' curvature S) at the charts' centres; every operation acts on each sample's rows alone.
Float only.
"""

import numpy as np

from drake_ibvs.geometry.se3 import _screw_coefficients_batch

_IDENTITY = np.eye(3).reshape(9)  # row-major


def _points_in_camera(p_OP, R_CO, p_CO) -> np.ndarray:
    """(B, n, 3) ``p_CoP_C`` of the model points seen from B poses."""
    return np.asarray(p_OP, dtype=float) @ R_CO.transpose(0, 2, 1) + p_CO[:, None, :]


def _image(p_CP, f) -> np.ndarray:
    """(B, 2n) monocular features of points in C (B, n, 3)."""
    return (f * p_CP[..., :2] / p_CP[..., 2:]).reshape(len(p_CP), -1)


def project_batch(p_OP, R_CO, p_CO, f) -> np.ndarray:
    """Monocular features (B, 2n) of the model points seen from B poses (R_CO (B, 3, 3), p_CO
    (B, 3))."""
    return _image(_points_in_camera(p_OP, np.asarray(R_CO), np.asarray(p_CO)), f)


def project(p_OP, R_CO, p_CO, f) -> np.ndarray:
    """Monocular features ``(x1, y1, ...)`` (2n) of the model points seen from X_CO."""
    return project_batch(p_OP, np.asarray(R_CO)[None], np.asarray(p_CO)[None], f)[0]


# The skew matrix [phi]x, row-major, as phi @ _SKEW (each entry is +-1 times one component: exact).
_SKEW = np.zeros((3, 9))
_SKEW[2, 1] = _SKEW[1, 6] = _SKEW[0, 5] = -1.0
_SKEW[1, 2] = _SKEW[2, 3] = _SKEW[0, 7] = 1.0


def _exp_batch(phi) -> np.ndarray:
    """(B, 3, 3) ``exp([phi]x) = I + c [phi]x + a [phi]x^2`` of rotation vectors phi (B, 3), with
    se3's screw coefficients c = sin(theta) / theta and a = (1 - cos theta) / theta^2 (exact,
    with their small-angle series)."""
    wx, wy, wz = phi[:, 0], phi[:, 1], phi[:, 2]
    theta2 = wx * wx + wy * wy + wz * wz
    half_cos, half_sinc, a, _ = _screw_coefficients_batch(theta2)
    K = phi @ _SKEW
    # [phi]x^2 = phi phi^T - theta^2 I.
    K2 = (phi[:, :, None] * phi[:, None, :]).reshape(-1, 9) - theta2[:, None] * _IDENTITY
    c = (2.0 * half_cos * half_sinc)[:, None]
    return (_IDENTITY + c * K + a[:, None] * K2).reshape(-1, 3, 3)


class _Refinement:
    """The residuals of B images and their quadratic models in the charts at B poses.

    The chart at a pose with the model points at p_CP (in C): the correction h = (delta, phi)
    moves them to ``exp([phi]x) p_CP + delta``, i.e. ``X_CO(h) = (exp([phi]x), delta) X_CO``. The
    solver moves each chart to the pose it accepts (``p``), so the models are always taken at a
    chart's centre, h = 0, where the differential of the chart is the twist (v, w) = (delta, phi)
    acting on the points and the Jacobian is ``-L(s, Z)``.

    Args:
        p_CP: (B, n, 3) the model points seen from the charts' centres, ``p`` (m).
        s: (B, 2n) the measured features (m on the image plane).
        f: the focal length (m).
    """

    def __init__(self, p_CP, s, f):
        self.p = p_CP
        self.s = s
        self.f = f

    def take(self, index) -> "_Refinement":
        """The refinement of the samples at ``index``."""
        return _Refinement(self.p[index], self.s[index], self.f)

    def evaluate(self, h):
        """(residuals (B, 2n), the parts the models reuse, exp([phi]x) (B, 3, 3)) at the
        corrections h (B, 6); the parts are those of the chart centred at the corrected pose."""
        R = _exp_batch(h[:, 3:])
        return (*self._project(self.p @ R.transpose(0, 2, 1) + h[:, None, :3]), R)

    def evaluate_at_centres(self):
        """(residuals, parts) at h = 0."""
        return self._project(self.p)

    def residual(self, h) -> np.ndarray:
        """(B, 2n) the residuals at the corrections h (B, 6)."""
        return self.evaluate(h)[0]

    def _project(self, p):
        """(residuals, the models' parts) of the points p in C."""
        inv_Z = 1.0 / p[..., 2]
        uv = p[..., :2] * inv_Z[..., None]  # (X/Z, Y/Z)
        return self.f * uv.reshape(len(p), -1) - self.s, (p, inv_Z, uv)

    def jacobian_of(self, parts) -> np.ndarray:
        """(B, 2n, 6) the residuals' Jacobians at the centres of the charts of ``parts``."""
        p, inv_Z, uv = parts
        B, n = inv_Z.shape
        f = self.f
        fz = f * inv_Z
        u, v = uv[..., 0], uv[..., 1]
        fu, fv = f * u, f * v
        # Rows per point: d_x = (f/Z)(1, 0, -u), d_y = (f/Z)(0, 1, -v) (d proj / d p) times
        # d p / d delta = I and d p / d phi = -[p]x, where -d^T [p]x = (p x d)^T: with X = uZ,
        # Y = vZ, f (-uv, 1 + u^2, -v) and f (-(1 + v^2), uv, u).
        J = np.empty((B, n, 2, 6))
        J[..., 0, 0] = fz
        J[..., 0, 1] = 0.0
        J[..., 0, 2] = -fz * u
        J[..., 0, 3] = -fu * v
        J[..., 0, 4] = f + fu * u
        J[..., 0, 5] = -fv
        J[..., 1, 0] = 0.0
        J[..., 1, 1] = fz
        J[..., 1, 2] = -fz * v
        J[..., 1, 3] = -(f + fv * v)
        J[..., 1, 4] = fu * v
        J[..., 1, 5] = fu
        return J.reshape(B, 2 * n, 6)

    def normal_equations(self, residual, parts, second_order=None):
        """The quadratic model of the cost at the charts' centres.

        Args:
            residual, parts: ``evaluate``'s (or ``evaluate_at_centres``').
            second_order: (B,) bool, the samples that also need the residuals' curvature S, or
                None.

        Returns:
            (J^T J (B, 6, 6), J^T r (B, 6), S (B, 6, 6) or None): S is ``residual_curvature``
            where ``second_order`` holds and 0 elsewhere; None when no sample needs it.
        """
        J = self.jacobian_of(parts)
        # A copy: numpy's J^T J of a view (syrk, then a copy of its triangle) takes twice as long.
        Jt = np.ascontiguousarray(J.transpose(0, 2, 1))
        H, g = Jt @ J, (Jt @ residual[..., None])[..., 0]
        if second_order is None or not second_order.any():
            return H, g, None
        S = np.zeros_like(H)
        if second_order.all():
            S[:] = self.residual_curvature(residual, parts, J)
        else:  # the samples' own rows (a subset does not change a sample's arithmetic)
            parts = tuple(part[second_order] for part in parts)
            S[second_order] = self.residual_curvature(
                residual[second_order], parts, J[second_order]
            )
        return H, g, S

    def residual_curvature(self, residual, parts, J) -> np.ndarray:
        """(B, 6, 6) ``S = sum_k r_k Hess(r_k)``, the cost's Hessian minus J^T J, at the charts'
        centres (from ``evaluate``'s residual and parts and their Jacobian J).

        Per point, the projection's Hessian in p is ``(f / Z^2) [[0, 0, -1], [0, 0, 0], [-1, 0,
        2u]]`` for x (y alike). Contracted with the point's residuals and pulled back by dp = dv -
        [p]x dw, it is ``-(d g^T + g d^T)``, with g the point's J^T r and d = (0, 0, 1/Z, v, -u,
        0) the gradient of log Z; the rotation's own second order, ``1/2 w x (w x p)``, adds
        ``sym(G p^T) - (G . p) I`` to the w block, G the residual-weighted gradient of the
        projection in p, where G . p = 0 (moving a point along its ray leaves its image) and
        ``G p^T = f (r_x, r_y, -(u r_x + v r_y)) (u, v, 1)^T``.
        """
        _, inv_Z, uv = parts
        B, n = inv_Z.shape
        u, v = uv[..., 0], uv[..., 1]
        r = residual.reshape(B, n, 2)
        rx, ry = r[..., 0], r[..., 1]
        # Rows 2, 3, 4 of sum_points d g^T: each residual weighted by its point's d, then @ J.
        d = np.stack([inv_Z, v, -u], axis=1)  # (B, 3, n)
        A = np.zeros((B, 6, 6))
        A[:, 2:5] = (np.repeat(d, 2, axis=2) * residual[:, None, :]) @ J
        S = -(A + A.transpose(0, 2, 1))
        G = np.stack([rx, ry, -(u * rx + v * ry)], axis=1)  # (B, 3, n), over f
        M = G @ np.stack([u, v, np.ones_like(u)], axis=-1)
        S[:, 3:, 3:] += (0.5 * self.f) * (M + M.transpose(0, 2, 1))
        return S


def residual_jacobian(p_OP, R_CO, p_CO, f) -> np.ndarray:
    """The reprojection residual's Jacobian (2n x 6) in the chart at X_CO, at its centre (equal
    to ``-mono_interaction_matrix`` at the projected features and true depths)."""
    p_CP = np.asarray(p_OP, dtype=float) @ np.asarray(R_CO).T + p_CO
    refinement = _Refinement(p_CP[None], np.zeros((1, 2 * len(p_CP))), f)
    return refinement.jacobian_of(refinement.evaluate_at_centres()[1])[0]
