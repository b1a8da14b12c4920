"""A finite image sensor and the pixel convention of Drake's rendered images.

Metric image coordinates map to pinhole pixel coordinates as ``u = cx + x / pixel_size``,
``v = cy + y / pixel_size``; the principal point defaults to ``(width / 2 - 0.5, height / 2 - 0.5)``,
Drake's ``CameraInfo`` convention.

Measured on Drake's renderer and pinned by ``tests/systems/test_vision.py`` (to 0.1 px, centred and
off-centre principal points): the image of a point whose pinhole coordinate is u is centred at
pixel *index* ``u - 0.5``: the renderer's pixel i spans [i, i + 1) of the pinhole coordinates, its
centre at i + 0.5 (CameraInfo documents the centre at i; the images differ by that half pixel,
measured in tests/systems/test_vision.py). So rendered images span ``0 <= u <= width``, a
feature is on the sensor when its pinhole coordinates are in that range, and an extracted
centroid at index u converts back with ``x = (u + 0.5 - cx) pixel_size``.
"""

import dataclasses

import numpy as np

from drake_ibvs.geometry.image_model import features_from_image_points, image_points

# The index of a pixel is half a pixel before the continuous image coordinate of its centre.
PIXEL_CENTRE_OFFSET = 0.5


@dataclasses.dataclass(frozen=True)
class ImageSensor:
    """A finite image sensor (each camera of a stereo head has one)."""

    width: int
    height: int
    pixel_size: float
    principal_point: tuple | None = None  # (cx, cy) in pixels; None: the image centre.

    @property
    def cx(self) -> float:
        return self.principal_point[0] if self.principal_point else self.width / 2.0 - 0.5

    @property
    def cy(self) -> float:
        return self.principal_point[1] if self.principal_point else self.height / 2.0 - 0.5

    def to_pixels(self, x, y):
        """Pinhole pixel coordinates (u, v) of metric image coordinates (x, y)."""
        return self.cx + x / self.pixel_size, self.cy + y / self.pixel_size

    def contains(self, x, y) -> np.ndarray:
        """Which metric image points (arrays x, y) fall on the sensor."""
        u, v = self.to_pixels(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        return (u >= 0.0) & (u <= self.width) & (v >= 0.0) & (v <= self.height)

    def features_of_pixels(self, pixels, stereo: bool) -> np.ndarray:
        """Metric features of pixel indices (cameras, n, 2): ``x = (u + 0.5 - cx) px``."""
        x = (pixels[..., 0] + PIXEL_CENTRE_OFFSET - self.cx) * self.pixel_size
        y = (pixels[..., 1] + PIXEL_CENTRE_OFFSET - self.cy) * self.pixel_size
        return features_from_image_points(x, y, stereo)

    def pixels_of_features(self, features, stereo: bool) -> np.ndarray:
        """(cameras, n, 2) pixel indices of metric features (the inverse of features_of_pixels)."""
        u, v = self.to_pixels(*image_points(np.asarray(features, dtype=float), stereo))
        return np.stack([u, v], axis=-1) - PIXEL_CENTRE_OFFSET
