"""The measurement model of the geometric loops: what is measured of the true image points.

Each image coordinate gets Gaussian noise, then (``quantize``) moves to the centre of its pixel;
a sample's frame may be lost (never the first). The draws of control sample k of a sample depend
on (its seed, k) only (``DrawStreams``). A lost frame changes nothing new: the extractor delivers
its last features (``delivered_features``), the controller holds its last twist (``held_twist``),
and the camera's status (of the true state) passes through, so a failure still stops the loop.
"""

import dataclasses

import numpy as np

from drake_ibvs import geometry
from drake_ibvs.geometry import ImageSensor

# Samples per block of measurement draws: a sample's stream is one generator per (seed, block).
DRAW_BLOCK = 256


class DrawStreams:
    """The raw draws of B samples' measurement streams, one block of ``DRAW_BLOCK`` control
    samples at a time: for each sample's seed and each block, one generator
    ``default_rng([seed, block])`` draws the block's uniforms (frame drops) and standard normals
    (noise), so the draws of sample k depend on (seed, k) only, whatever the batch, its order or
    its chunking. The current block is kept (B x 256 x size normals)."""

    def __init__(self, seeds, size: int):
        self.seeds = [int(seed) for seed in np.atleast_1d(seeds)]
        self.size = int(size)
        self._block = None

    def at(self, k: int):
        """``(uniforms (B,), normals (B, size))`` of control sample k."""
        block, row = divmod(int(k), DRAW_BLOCK)
        if self._block != block:
            B = len(self.seeds)
            self._uniforms = np.empty((B, DRAW_BLOCK))
            self._normals = np.empty((B, DRAW_BLOCK, self.size))
            for b, seed in enumerate(self.seeds):
                rng = np.random.default_rng([seed, block])
                self._uniforms[b] = rng.random(DRAW_BLOCK)
                self._normals[b] = rng.standard_normal((DRAW_BLOCK, self.size))
            self._block = block
        return self._uniforms[:, row], self._normals[:, row]


# The last streams used per (seed, size), for ``MeasurementModel.draws``.
_streams = {}


@dataclasses.dataclass(frozen=True)
class MeasurementModel:
    """What the geometric extractor adds to the true image points (scenario ``measurement``).

    Attributes:
        noise_std: sigma of the Gaussian noise on each image coordinate (m on the image plane; the
            scenario's ``noise_std`` and ``pixel_noise_std`` combined, independent draws).
        sensor: the ``ImageSensor`` whose pixels ``quantize`` rounds to.
        quantize: round each noisy image point to the centre of its pixel.
        dropout_probability: the probability that a sample's frame is lost (never the first).
        seed: with the sample index k, all a sample's draws depend on (a batch may give each
            sample its own: ``GeometricFeatureExtractor``'s ``seeds``).
        period: T (s): the sample index of a time is k = round(t / T).
    """

    noise_std: float = 0.0
    sensor: ImageSensor | None = None
    quantize: bool = False
    dropout_probability: float = 0.0
    seed: int = 0
    period: float = 0.05

    def __post_init__(self):
        if self.quantize and self.sensor is None:
            raise ValueError("quantize needs a sensor")
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ValueError("dropout_probability must be in [0, 1)")

    @property
    def drops_frames(self) -> bool:
        return self.dropout_probability > 0.0

    def coordinate_std(self) -> float:
        """The standard deviation of the measured minus the true image coordinate (m): the noise
        and, with ``quantize``, the rounding's pixel_size / sqrt(12) (uniform over a pixel)."""
        rounding = self.sensor.pixel_size**2 / 12.0 if self.quantize else 0.0
        return float(np.sqrt(self.noise_std**2 + rounding))

    def sample(self, streams: DrawStreams, k: int):
        """``(dropped (B,), noise (B, size))`` of control sample k for the streams' samples."""
        uniforms, normals = streams.at(k)
        dropped = (uniforms < self.dropout_probability) & (k > 0)
        return dropped, self.noise_std * normals

    def draws(self, k: int, size: int):
        """``(dropped, noise (size,))`` of sample k of this model's own seed."""
        streams = _streams.get((self.seed, size))
        if streams is None:
            streams = _streams[(self.seed, size)] = DrawStreams([self.seed], size)
        dropped, noise = self.sample(streams, k)
        return bool(dropped[0]), noise[0]

    def quantized(self, image_points: np.ndarray) -> np.ndarray:
        """Each (x, y) moved to the centre of the pixel it falls in (``ImageSensor``'s convention:
        pixel i spans [i, i + 1) of the pinhole coordinate u = cx + x / pixel_size); any leading
        batch axes are kept."""
        sensor = self.sensor
        shape = np.shape(image_points)
        xy = np.array(image_points, dtype=float).reshape(-1, 2)
        u, v = sensor.to_pixels(xy[:, 0], xy[:, 1])
        xy[:, 0] = (np.floor(u) + 0.5 - sensor.cx) * sensor.pixel_size
        xy[:, 1] = (np.floor(v) + 0.5 - sensor.cy) * sensor.pixel_size
        return xy.reshape(shape)

    def measured(self, image_points, noise):
        """The measured image points (B, size; float or AutoDiffXd) of the true ones (B, size,
        ``(x1, y1, ...)`` per camera) with the drawn ``noise`` (B, size): noisy, then rounded."""
        points = image_points + noise
        if not self.quantize:
            return points
        if points.dtype != object:
            return self.quantized(points)
        # Rounding is not differentiable: AutoDiffXd keeps the derivatives of the unrounded
        # points (a zero-mean error of at most half a pixel).
        values = geometry.values(points)
        return points + (self.quantized(values) - values)


def delivered_features(features, dropped, delivered):
    """The features (B, nf) the extractor delivers: the measured ones, or on a dropped frame
    (``dropped``, B bool) the last delivered ones (``delivered``, B x nf; None: none drop)."""
    if delivered is None or not np.any(dropped):
        return features
    return np.where(dropped[:, None], delivered, features)


def held_twist(V, status, frame_dropped, feature_status, V_previous):
    """``(V (B, 6), status (B))`` a controller applies: the law's ``(V, status)``, or on a
    dropped frame (``frame_dropped`` != 0) its previous twist ``V_previous`` (B, 6) with the status
    ``RUNNING``, unless the camera's ``feature_status`` (of the true state, passed on by the
    extractor) is a failure: the sample stops with the law's status, as on any frame."""
    dropped = np.asarray(frame_dropped) != 0.0
    if not np.any(dropped):
        return V, status
    upstream = np.asarray(geometry.values(feature_status)) != 0.0
    hold = dropped & ~upstream
    return np.where(hold[:, None], V_previous, V), np.where(hold, 0.0 * status, status)
