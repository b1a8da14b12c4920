"""The camera's view rule: what a geometric camera at a pose sees, for B samples at once.

A point nearer than ``min_depth`` along the optical axis is behind the camera (it keeps the
projection's 1/Z away from its pole); with a finite sensor, every point must be inside every
image. ``status`` gives each sample's ``Status``: ``POINT_BEHIND_CAMERA`` first, then
``FEATURE_OUT_OF_VIEW``, else ``RUNNING``.
"""

import dataclasses

import numpy as np

from drake_ibvs import geometry
from drake_ibvs.conventions import Status


def project(p_CP, f, d):
    """The features (B, nf; paper eq. 2 order) of points ``p_CoP_C`` (B, n, 3): stereo with a
    baseline d, one camera at C when d is None. One sample or AutoDiffXd: the single kernel."""
    if d is None:
        return geometry.mono_project(p_CP, f)
    if len(p_CP) == 1:
        return geometry.stereo_project(p_CP[0], f, d)[None]
    if p_CP.dtype == object:
        return np.array([geometry.stereo_project(p, f, d) for p in p_CP])
    return geometry.stereo_project_batch(p_CP, f, d)


@dataclasses.dataclass(frozen=True)
class ViewRule:
    """The view rule of one camera.

    Attributes:
        focal_length: f (m).
        baseline: d (m) for a stereo head, None for one camera centred at C.
        sensor: an ``ImageSensor``, or None for an unbounded image plane.
        min_depth: the nearest depth a point may have (m).
    """

    focal_length: float
    baseline: float | None
    sensor: object
    min_depth: float

    @classmethod
    def of(cls, scenario, stereo: bool | None = None) -> "ViewRule":
        """The true camera's rule of a ``Scenario`` (its camera section and sensor): the baseline
        only for a stereo head (default: the scenario's Jacobian kind says which)."""
        cam = scenario.camera
        if stereo is None:
            stereo = scenario.jacobian_kind.is_stereo
        baseline = float(cam.baseline) if stereo else None
        return cls(float(cam.focal_length), baseline, scenario.image_sensor, float(cam.min_depth))

    @property
    def is_stereo(self) -> bool:
        return self.baseline is not None

    def project(self, p_CP):
        """The features (B, nf) of points (B, n, 3). A point nearer than ``min_depth`` (behind
        the camera: ``status`` says so) is projected as if it were at Z = ``min_depth``, so the
        features stay finite (a point at Z = 0 has no image; its sample stops anyway)."""
        depths = p_CP[..., 2] if p_CP.dtype != object else geometry.values(p_CP[..., 2])
        if depths.min() < self.min_depth:
            near = depths < self.min_depth
            p_CP = np.array(p_CP)
            p_CP[..., 2] = np.where(near, self.min_depth, p_CP[..., 2])
        return project(p_CP, self.focal_length, self.baseline)

    def in_view(self, p_CP) -> np.ndarray:
        """Which points (B, n) are in front and, with a sensor, in every image (float p_CP)."""
        visible = p_CP[..., 2] >= self.min_depth
        if self.sensor is not None and np.any(visible):
            s = self.project(np.where(visible[..., None], p_CP, [0.0, 0.0, 1.0]))
            x, y = geometry.image_points(s, self.is_stereo)  # (B, cameras, n)
            visible &= np.all(self.sensor.contains(x, y), axis=-2)
        return visible

    def status(self, p_CP) -> np.ndarray:
        """Each sample's status code (B, float) for points at ``p_CoP_C`` (B, n, 3, float)."""
        behind = p_CP[..., 2].min(axis=1) < self.min_depth
        status = np.where(behind, float(Status.POINT_BEHIND_CAMERA), 0.0)
        if self.sensor is not None and not behind.all():
            in_front = np.flatnonzero(~behind)
            s = self.project(p_CP[in_front])
            x, y = geometry.image_points(s, self.is_stereo)
            in_view = np.all(self.sensor.contains(x, y), axis=(-2, -1))
            status[in_front[~in_view]] = float(Status.FEATURE_OUT_OF_VIEW)
        return status
