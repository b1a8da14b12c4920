"""Closed-form poses of a known point set from one image: the seeds of the refinement.

A homography (DLT, Hartley-normalised) for >= 4 coplanar points (``H ~ [r1 r2 t]`` in the plane's
frame), the camera matrix's DLT for >= 6 non-coplanar ones (``P ~ [R | t]``); none for fewer
points, where a seed is needed. Exact for exact features; for noisy ones a seed for
``pose_refinement``. Float only.
"""

import numpy as np

# Points are coplanar when their spread off their best-fit plane is below this fraction of their
# largest spread (the homography then applies; round-off of a planar target is ~1e-16).
COPLANAR_TOLERANCE = 1e-9


def is_coplanar(p_OP) -> bool:
    """Whether the points lie on one plane (always, for three)."""
    centred = np.asarray(p_OP, dtype=float) - np.mean(p_OP, axis=0)
    sigma = np.linalg.svd(centred, compute_uv=False)
    return len(sigma) < 3 or sigma[2] <= COPLANAR_TOLERANCE * sigma[0]


def _normalising_transforms(points):
    """Hartley's similarities (B, k+1, k+1) taking each of B point sets (B, n, k) to zero mean and
    mean norm sqrt(k)."""
    B, _, k = points.shape
    centre = points.mean(axis=1)
    scale = np.sqrt(k) / np.linalg.norm(points - centre[:, None], axis=2).mean(axis=1)
    T = np.zeros((B, k + 1, k + 1))
    T[:, :k, :k] = scale[:, None, None] * np.eye(k)
    T[:, :k, k] = -scale[:, None] * centre
    T[:, k, k] = 1.0
    return T


def _dlt(model, images):
    """The (B, 3, k+1) projective maps ``image ~ M model`` (homogeneous) of one model (n, k) and B
    images (B, n, 2), by normalised DLT."""
    B, n, _ = images.shape
    k = model.shape[1]
    T_model, T_image = _normalising_transforms(model[None])[0], _normalising_transforms(images)
    X = np.broadcast_to(np.hstack([model, np.ones((n, 1))]) @ T_model.T, (B, n, k + 1))
    u = np.concatenate([images, np.ones((B, n, 1))], axis=2) @ T_image.transpose(0, 2, 1)
    zeros = np.zeros_like(X)
    A = np.concatenate([
        np.concatenate([X, zeros, -u[..., :1] * X], axis=2),
        np.concatenate([zeros, X, -u[..., 1:2] * X], axis=2),
    ], axis=1)  # fmt: skip
    M = np.linalg.svd(A)[2][:, -1].reshape(B, 3, k + 1)
    return np.linalg.solve(T_image, M @ T_model)


def _nearest_rotations(M):
    """(B, 3, 3) the rotations nearest the matrices M (B, 3, 3) (Frobenius norm)."""
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    flip = np.linalg.det(R) < 0
    if flip.any():
        R[flip] = U[flip] @ np.diag([1.0, 1.0, -1.0]) @ Vt[flip]
    return R


def linear_poses(p_OP, s, f):
    """Closed-form poses ``(R_CO (B, 3, 3), p_CO (B, 3))`` of B images ``s`` (B, 2n) of exact or
    near-exact features, or None where the points allow none (``linear_pose`` of each image, at
    once: the DLT's and the rotations' SVDs are stacked)."""
    p_OP = np.asarray(p_OP, dtype=float)
    s = np.asarray(s, dtype=float)
    n = len(p_OP)
    images = s.reshape(len(s), n, 2) / f  # normalised image coordinates
    if is_coplanar(p_OP):
        if n < 4:
            return None
        centre = p_OP.mean(axis=0)
        axes = np.linalg.svd(p_OP - centre)[2]  # rows: the plane's x, y and its normal
        if np.linalg.det(axes) < 0:
            axes[2] = -axes[2]
        plane = (p_OP - centre) @ axes[:2].T
        H = _dlt(plane, images)
        H /= (
            0.5
            * (np.linalg.norm(H[:, :, 0], axis=1) + np.linalg.norm(H[:, :, 1], axis=1))[
                :, None, None
            ]
        )
        H = np.where(H[:, 2:, 2:] < 0, -H, H)  # the plane's centre in front of the camera
        h1, h2 = H[:, :, 0], H[:, :, 1]
        R = _nearest_rotations(np.stack([h1, h2, np.cross(h1, h2)], axis=2)) @ axes
        return R, H[:, :, 2] - R @ centre
    if n < 6:
        return None
    P = _dlt(p_OP, images)
    P = np.where((np.linalg.det(P[:, :, :3]) < 0)[:, None, None], -P, P)
    R = _nearest_rotations(P[:, :, :3])
    scale = np.mean(np.linalg.svd(P[:, :, :3], compute_uv=False), axis=1)
    return R, P[:, :, 3] / scale[:, None]


def linear_pose(p_OP, s, f):
    """A closed-form pose ``(R_CO, p_CO)`` from exact or near-exact features, or None.

    A homography for >= 4 coplanar points (``H ~ [r1 r2 t]`` in the plane's frame), the camera
    matrix's DLT for >= 6 non-coplanar points (``P ~ [R | t]``); None for fewer points, where a
    seed is needed. The result is exact for exact features, and a seed for ``refine_pose``
    otherwise (``linear_poses`` of one image).
    """
    poses = linear_poses(p_OP, np.asarray(s, dtype=float)[None], f)
    return None if poses is None else (poses[0][0], poses[1][0])
