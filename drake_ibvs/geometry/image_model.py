"""The image model: stereo and monocular projection (paper eqs. 1-2), triangulation (eqs. 8-10)
and the image Jacobians (eqs. 11-15, as corrected in docs/conventions.md, "The Jacobians").

Image coordinates are metric, on the image plane at distance f (m). Stereo features for n points:
``s = (Lx1, Rx1, Ly1, Ry1, ..., Lxn, Rxn, Lyn, Ryn)``; monocular ``s = (x1, y1, ..., xn, yn)``.
Jacobian columns: ``V = (vx, vy, vz, wx, wy, wz)``. Works on floats and ``AutoDiffXd``.
"""

import numpy as np

from drake_ibvs.geometry.scalars import batch_rows


def stereo_project(p_CP, f, d):
    """Stereo features (4n) of points ``p_CoP_C`` (n x 3): paper eq. 1-2, order Lx, Rx, Ly, Ry."""
    half_d = 0.5 * d
    out = []
    for X, Y, Z in p_CP.tolist():
        out += _stereo_point_features(X, Y, Z, f, half_d)
    return np.array(out, dtype=p_CP.dtype)


def stereo_project_batch(p_CP, f, d):
    """``stereo_project`` of B point sets (B, n, 3) at once: (B, 4n), the transpose of a contiguous
    (4n, B) array. Float only."""
    half_d = 0.5 * d
    out = []
    for X, Y, Z in batch_rows(p_CP):
        out += _stereo_point_features(X, Y, Z, f, half_d)
    return np.stack(out).T


def _stereo_point_features(X, Y, Z, f, half_d):
    """One point's ``(Lx, Rx, Ly, Ry)`` (paper eq. 1): scalars, AutoDiffXd or arrays alike."""
    f_inv_Z = f / Z
    Ly = Y * f_inv_Z
    return ((X + half_d) * f_inv_Z, (X - half_d) * f_inv_Z, Ly, Ly)


def mono_project(p_CP, f):
    """Monocular features (2n) of points ``p_CoP_C`` (n x 3), one camera at Co: ``(x1, y1, ...)``.

    Leading batch dimensions are kept: (B, n, 3) gives (B, 2n).
    """
    Z = p_CP[..., 2]
    return (f * p_CP[..., :2] / Z[..., None]).reshape(*p_CP.shape[:-2], -1)


# The monocular forms are numpy-vectorised already: their batch forms are the same functions.
def mono_project_batch(p_CP, f):
    """``mono_project`` of B point sets (B, n, 3) at once: (B, 2n)."""
    return mono_project(np.asarray(p_CP), f)


def stereo_triangulate(s, f, d):
    """Points ``p_CoP_C`` (n x 3) from stereo features (paper eqs. 8-10).

    With disparity ``delta = Lx - Rx``: ``Z = f d / delta``, ``X = d (Lx + Rx) / (2 delta)`` and
    ``Y = d (Ly + Ry) / (2 delta)`` (the mean of eq. 9's two forms, the better estimate under noise).
    The caller checks that every disparity is positive (see ``disparities``).
    """
    Lx, Rx, Ly, Ry = (s.reshape(-1, 4)[:, i] for i in range(4))
    delta = Lx - Rx
    return np.stack(
        [d * (Lx + Rx) / (2.0 * delta), d * (Ly + Ry) / (2.0 * delta), f * d / delta], axis=1
    )


def image_points(s, stereo: bool):
    """Per-image coordinates of features: ``(x, y)``, each of shape (..., cameras, n).

    Stereo features ``(Lx, Rx, Ly, Ry)`` per point give two images (left, right); monocular
    ``(x, y)`` per point give one. Leading dimensions (e.g. one row per sample) are kept.
    """
    s = np.asarray(s)
    if stereo:
        s4 = s.reshape(*s.shape[:-1], -1, 4)
        return np.moveaxis(s4[..., :2], -1, -2), np.moveaxis(s4[..., 2:], -1, -2)
    s2 = s.reshape(*s.shape[:-1], -1, 2)
    return s2[..., None, :, 0], s2[..., None, :, 1]


def features_from_image_points(x, y, stereo: bool) -> np.ndarray:
    """The feature vector of per-image coordinates (cameras, n): the inverse of image_points."""
    if stereo:  # (Lx, Rx, Ly, Ry) per point
        return np.column_stack([x[0], x[1], y[0], y[1]]).reshape(-1)
    return np.column_stack([x[0], y[0]]).reshape(-1)


def disparities(s):
    """Disparities ``Lx - Rx`` (n) of stereo features; of a batch (B, 4n): (B, n)."""
    s4 = s.reshape(-1, 4) if s.ndim == 1 else s.reshape(*s.shape[:-1], -1, 4)
    return s4[..., 0] - s4[..., 1]


# --------------------------------------------------------------------------------------------------
# Image Jacobians (rows: features, columns: V = (vx, vy, vz, wx, wy, wz))
# --------------------------------------------------------------------------------------------------


def _zeros(shape, dtype):
    return np.full(shape, 0.0, dtype=object) if dtype is object else np.zeros(shape)


def stereo_image_jacobian(s, f, d):
    """The exact stereo image Jacobian ``J_im`` (4n x 6) from stereo features only
    (docs/conventions.md, "The Jacobians").

    Depth comes from the disparity, ``Z = f d / (Lx - Rx)``, so every entry is a function of the
    current image measurements and the calibration (f, d): the paper's point.
    """
    # Python scalars (tolist) then one array: for 4n x 6 this is about twice as fast as numpy's
    # column-wise small-array operations, and it works for AutoDiffXd scalars unchanged.
    values = s.tolist()
    entries = _stereo_jacobian_entries(values, f, d)
    return np.array(entries, dtype=s.dtype).reshape(len(values), 6)


def stereo_image_jacobian_batch(s, f, d):
    """``stereo_image_jacobian`` of B feature vectors (B, 4n) at once: (B, 4n, 6), a view of a
    contiguous (4n, 6, B) array. Float only."""
    values = batch_rows(s)
    entries = _stereo_jacobian_entries(values, f, d)
    return np.stack(entries).reshape(len(values), 6, -1).transpose(2, 0, 1)


def _stereo_jacobian_entries(values, f, d):
    """The entries of J_im, row by row, from the features' components (Python scalars, AutoDiffXd
    or arrays of a batch alike)."""
    inv_f = 1.0 / f
    inv_fd = 1.0 / (f * d)
    entries = []
    for i in range(0, len(values), 4):
        Lx, Rx, Ly, Ry = values[i : i + 4]
        inv_Z = (Lx - Rx) * inv_fd
        m = 0.5 * (Lx + Rx)
        a = -f * inv_Z
        zero = 0.0 * a
        # Rows Lx, Rx, Ly, Ry of this point, flat.
        entries += (
            a, zero, Lx * inv_Z, Lx * Ly * inv_f, -f - Lx * m * inv_f, Ly,
            a, zero, Rx * inv_Z, Rx * Ly * inv_f, -f - Rx * m * inv_f, Ly,
            zero, a, Ly * inv_Z, f + Ly * Ly * inv_f, -Ly * m * inv_f, -m,
            zero, a, Ry * inv_Z, f + Ry * Ly * inv_f, -Ry * m * inv_f, -m,
        )  # fmt: skip
    return entries


def mono_interaction_matrix(s, Z, f):
    """The monocular interaction matrix (2n x 6) at features ``s`` (2n) and depths ``Z`` (n).

    Paper eqs. 13-15 as corrected in docs/conventions.md; the depths are not measurable with one camera, so
    the caller decides where they come from (desired, true, ...). Leading batch dimensions are kept:
    features (B, 2n) and depths (B, n) (or (n), shared) give (B, 2n, 6).
    """
    x, y = s[..., 0::2], s[..., 1::2]
    inv_Z = 1.0 / np.asarray(Z)
    dtype = object if object in (s.dtype, inv_Z.dtype) else float  # numpy dtypes compare to object
    # Leading (batch) dimensions: the features', or theirs and the depths' together.
    lead = s.shape[:-1] if inv_Z.ndim <= 1 else np.broadcast_shapes(s.shape[:-1], inv_Z.shape[:-1])
    J = _zeros((*lead, s.shape[-1], 6), dtype)
    J[..., 0::2, 0] = J[..., 1::2, 1] = -f * inv_Z
    J[..., 0::2, 2] = x * inv_Z
    J[..., 1::2, 2] = y * inv_Z
    J[..., 0::2, 3] = x * y / f
    J[..., 1::2, 3] = (f * f + y * y) / f
    J[..., 0::2, 4] = -(f * f + x * x) / f
    J[..., 1::2, 4] = -x * y / f
    J[..., 0::2, 5] = y
    J[..., 1::2, 5] = -x
    return J


def mono_interaction_matrix_batch(s, Z, f):
    """``mono_interaction_matrix`` of B feature vectors (B, 2n) and depths (B, n): (B, 2n, 6)."""
    return mono_interaction_matrix(np.asarray(s), Z, f)
