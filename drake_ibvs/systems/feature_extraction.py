"""Feature extraction: from what the camera measures to the controller's features.

Two extractors sit at the same place in the loop (camera -> feature extraction -> controller), both
with the outputs ``features`` (paper eq. 2 order) and ``feature_status``:

- ``GeometricFeatureExtractor`` (the geometric loops): features from the geometric camera's image
  points. Scalar-convertible, so those loops still ``Linearize``. A port adapter over the
  measurement model (noise, quantisation, dropped frames: ``laws.measurement``).
- ``FeatureExtractor`` (rendered vision): features from colour images, as the paper's experiment
  did it, described below.

Feature extraction from images:

Binary image by a threshold, the centre of gravity of each blob (sub-pixel), the stereo
correspondence given at the first sample (the nominal projection of the scenario's initial pose),
then stereo and temporal correspondence by searching near the previous positions. A feature whose
blob is lost, merged with another, split, or touching the image's border (leaving it), or a stereo
pair off its epipolar line, stops the loop with ``Status.FEATURE_LOST``: never a silent
mis-assignment. Labelling and centroids are ``scipy.ndimage``'s.
"""

import dataclasses

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem
from pydrake.systems.sensors import ImageRgba8U
from scipy import ndimage

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.geometry import ImageSensor
from drake_ibvs.laws.measurement import (
    DrawStreams,
    MeasurementModel,  # noqa: F401 (re-exported: docs name it)
    delivered_features,
)
from drake_ibvs.systems.cache import declare_cache_entry
from drake_ibvs.systems.camera import image_point_order
from drake_ibvs.systems.ports import from_batch, to_batch


@TemplateSystem.define("GeometricFeatureExtractor_", T_list=[float, AutoDiffXd])
def GeometricFeatureExtractor_(T):
    class Impl(LeafSystem_[T]):
        """The controller's features from the geometric camera's image points, for B samples.

        .. pydrake_system::

            name: GeometricFeatureExtractor
            input_ports:
            - image_points
            - image_status
            output_ports:
            - features
            - feature_status
            - frame_dropped (with dropped frames only)

        Ports carry B samples component-major (``systems.ports``); per sample:

        - ``image_points``: per camera, ``(x1, y1, ..., xn, yn)`` (m; left then right for stereo).
        - ``features``: stereo ``(Lx1, Rx1, Ly1, Ry1, ...)`` (4n) or monocular ``(x1, y1, ...)``
          (2n): the stereo correspondence of an ideal extractor (point i in both images).
        - ``feature_status``: the camera's ``image_status`` passed on, on a dropped frame too (the
          true state's failure stops the loop whatever the measurement shows).
        - ``frame_dropped``: 1 when the frame of this sample was lost (the features are then the
          last delivered ones, and the controller holds its previous command), else 0.

        Without a measurement model: direct feedthrough, no state, the features at t_k those of
        the image at t_k. With one (``MeasurementModel``): the image points plus the noise of
        sample k = round(t / T) from each sample's stream (``seeds``), rounded to pixels; with
        dropped frames, the last delivered features are discrete state (updated every T). The
        noise is a constant of each sample, so the AutoDiffXd copy differentiates the noise-free
        map (rounding has no derivative).

        Args:
            num_points: n.
            stereo: two images or one.
            measurement: a ``MeasurementModel``, or None for exact features.
            batch_size: B.
            seeds: each sample's measurement seed (B; default: the model's seed for all).
        """

        def _construct(
            self, num_points, stereo, measurement=None, batch_size=1, seeds=None, converter=None
        ):
            LeafSystem_[T].__init__(self, converter)
            self.num_points = int(num_points)
            self.stereo = bool(stereo)
            self.measurement = measurement
            self.batch_size = B = int(batch_size)
            size = (4 if self.stereo else 2) * self.num_points
            self.num_features = size
            self.seeds = None
            if measurement is not None:
                self.seeds = np.array(
                    [measurement.seed] * B if seeds is None else seeds, dtype=np.int64
                )
                if self.seeds.shape != (B,):
                    raise ValueError(f"seeds must be one per sample ({B})")
                self._streams = DrawStreams(self.seeds, size)
            # features[order] = image_points, so features = image_points[inverse].
            self._from_image_points = np.argsort(image_point_order(self.num_points, self.stereo))
            # The same reordering on the port's component-major vector (size x B): one index.
            self._features_index = (
                self._from_image_points[:, None] * B + np.arange(B)[None, :]
            ).reshape(-1)
            self._image_points = self.DeclareVectorInputPort("image_points", size * B)
            self._image_status = self.DeclareVectorInputPort("image_status", B)
            points_ticket = self.input_port_ticket(self._image_points.get_index())
            status_ticket = self.input_port_ticket(self._image_status.get_index())
            if measurement is None:
                self.DeclareVectorOutputPort(
                    "features",
                    size * B,
                    lambda context, out: out.SetFromVector(
                        self._image_points.Eval(context)[self._features_index]
                    ),
                    prerequisites_of_calc={points_ticket},
                )
                self.DeclareVectorOutputPort(
                    "feature_status",
                    B,
                    lambda context, out: out.SetFromVector(self._image_status.Eval(context)),
                    prerequisites_of_calc={status_ticket},
                )
                return
            prerequisites = {points_ticket, status_ticket, self.time_ticket()}
            self._delivered = None
            if measurement.drops_frames:
                self._delivered = self.DeclareDiscreteState(size * B)
                self.DeclarePeriodicDiscreteUpdateEvent(
                    period_sec=measurement.period, offset_sec=0.0, update=self._deliver
                )
                prerequisites.add(self.discrete_state_ticket(self._delivered))
            self._measured = declare_cache_entry(
                self, "measured", (None, 0.0, 0.0), self._measure, prerequisites
            )
            after = {self.cache_entry_ticket(self._measured)}
            self.DeclareVectorOutputPort(
                "features",
                size * B,
                lambda context, out: out.SetFromVector(self._measured_at(context)[0]),
                prerequisites_of_calc=after,
            )
            self.DeclareVectorOutputPort(
                "feature_status",
                B,
                lambda context, out: out.SetFromVector(self._measured_at(context)[1]),
                prerequisites_of_calc=after,
            )
            if measurement.drops_frames:
                self.DeclareVectorOutputPort(
                    "frame_dropped",
                    B,
                    lambda context, out: out.SetFromVector(self._measured_at(context)[2]),
                    prerequisites_of_calc=after,
                )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other.num_points,
                other.stereo,
                other.measurement,
                other.batch_size,
                other.seeds,
                converter=converter,
            )

        def sample_index(self, context) -> int:
            return int(round(geometry.scalar_value(context.get_time()) / self.measurement.period))

        def _measure(self, context, value):
            """(features, feature statuses, dropped flags) of this sample, as port vectors."""
            m = self.measurement
            size = self.num_features
            dropped, noise = m.sample(self._streams, self.sample_index(context))
            points = m.measured(to_batch(self._image_points.Eval(context), size), noise)
            delivered = None
            if self._delivered is not None:
                delivered = to_batch(
                    context.get_discrete_state(self._delivered).CopyToVector(), size
                )
            features = delivered_features(points[:, self._from_image_points], dropped, delivered)
            # The camera's status whatever was measured (``laws.measurement``).
            status = np.array(self._image_status.Eval(context))
            zero = 0.0 * status
            value.set_value((from_batch(features), status, zero + dropped.astype(float)))

        def _measured_at(self, context):
            """(features, status, dropped) of the current inputs (cached)."""
            return self.get_cache_entry(self._measured).Eval(context)

        def _deliver(self, context, discrete_state):
            discrete_state.get_mutable_vector(self._delivered).SetFromVector(
                self._measured_at(context)[0]
            )

    return Impl


GeometricFeatureExtractor = GeometricFeatureExtractor_[None]


def image_array(image) -> np.ndarray:
    """An RGBA ``ImageRgba8U`` as an (height, width, 3) uint8 array."""
    return np.asarray(image.data)[:, :, :3]


@dataclasses.dataclass(frozen=True)
class Blobs:
    """Blobs of one binary image: centroids (m, 2) as (u, v) pixel indices, areas (px), and
    whether each touches the image's border."""

    centroids: np.ndarray
    areas: np.ndarray
    on_border: np.ndarray


def detect_blobs(image: np.ndarray, threshold: float, min_area: int) -> Blobs:
    """Blobs brighter than ``threshold`` (0..1 of full scale) with at least ``min_area`` pixels.

    The binary image is the first channel's (the targets are white on dark: every channel carries
    the same blobs). Centroids are the mean pixel index of each blob, computed inside its bounding
    box: the cost follows the blobs' size, not the image's.
    """
    channel = image[..., 0] if image.ndim == 3 else image
    binary = channel >= threshold * 255.0
    labels, count = ndimage.label(binary)
    height, width = binary.shape
    centroids, areas, on_border = [], [], []
    for label, box in enumerate(ndimage.find_objects(labels), start=1):
        rows, cols = box
        mask = labels[box] == label
        area = int(np.count_nonzero(mask))
        if area < min_area:
            continue
        v, u = np.nonzero(mask)
        centroids.append((cols.start + u.mean(), rows.start + v.mean()))
        areas.append(area)
        on_border.append(
            rows.start == 0 or cols.start == 0 or rows.stop == height or cols.stop == width
        )
    if not centroids:
        return Blobs(np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=bool))
    return Blobs(np.array(centroids), np.array(areas, dtype=float), np.array(on_border))


def match(expected: np.ndarray, blobs: Blobs, radius: float):
    """Assigns one blob to each expected position (n, 2), or explains why not.

    Returns:
        (positions (n, 2), None) or (None, reason): a feature with no blob within ``radius``
        pixels is lost, with two is split (ambiguous); two features on one blob are merged; a blob
        on the border is leaving the image.
    """
    if len(blobs.centroids) == 0:
        return None, "no blob in the image"
    distance = np.linalg.norm(expected[:, None, :] - blobs.centroids[None, :, :], axis=2)
    near = distance < radius
    counts = near.sum(axis=1)
    if np.any(counts == 0):
        return None, f"feature {int(np.argmin(counts)) + 1} lost (no blob within {radius:g} px)"
    if np.any(counts > 1):
        return None, f"feature {int(np.argmax(counts)) + 1} ambiguous (split, or blobs too close)"
    chosen = near.argmax(axis=1)
    if len(set(chosen.tolist())) < len(chosen):
        return None, "two features on one blob (merged)"
    if np.any(blobs.on_border[chosen]):
        return None, "a blob touches the image's border (leaving the image)"
    return blobs.centroids[chosen], None


@dataclasses.dataclass(frozen=True)
class ExtractionParameters:
    threshold: float = 0.5  # of full scale
    min_blob_area: int = 20  # px
    search_radius: float = 40.0  # px: the largest motion of a blob between two samples
    epipolar_tolerance: float = 2.0  # px: |v_left - v_right| of a rectified stereo pair


class FeatureExtractor(LeafSystem):
    """Features (same units and order as the geometric camera) and a status, from colour images.

    .. pydrake_system::

        name: FeatureExtractor
        input_ports:
        - left_image (or image, for one camera)
        - right_image (stereo)
        output_ports:
        - features
        - feature_status

    The features at t_k come from the images at t_k (direct feedthrough, no added latency); the
    tracked pixel positions are discrete state, updated every ``period`` from the current
    measurement (the search at t_k+1 starts from them). After a failure, the output holds the last
    good features (finite) and ``feature_status`` is ``FEATURE_LOST``.

    Args:
        sensor: the cameras' ``ImageSensor`` (pixel size, principal point).
        num_points: n.
        stereo: two images (left, right) or one.
        initial_pixels: (cameras, n, 2) the expected (u, v) pixel indices at the first sample
            (the stereo correspondence given at the start).
        period: T (s).
        parameters: ``ExtractionParameters``.
    """

    def __init__(
        self, sensor: ImageSensor, num_points, stereo, initial_pixels, period, parameters=None
    ):
        super().__init__()
        self.sensor = sensor
        self.n = int(num_points)
        self.stereo = bool(stereo)
        self.parameters = parameters or ExtractionParameters()
        self.cameras = 2 if self.stereo else 1
        initial = np.asarray(initial_pixels, dtype=float).reshape(self.cameras, self.n, 2)
        names = ["left_image", "right_image"] if self.stereo else ["image"]
        self.image_ports = [
            self.DeclareAbstractInputPort(name, AbstractValue.Make(ImageRgba8U())) for name in names
        ]
        # The tracked positions, (cameras, n, 2) flattened.
        self._tracked = self.DeclareDiscreteState(initial.reshape(-1))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=period, offset_sec=0.0, update=self._update
        )
        self._measurement = declare_cache_entry(
            self,
            "measurement",
            (None, None, None, None),
            self._calc_measurement,
            {
                self.all_input_ports_ticket(),
                self.discrete_state_ticket(self._tracked),
            },
        )
        after = {self.cache_entry_ticket(self._measurement)}
        self.DeclareVectorOutputPort(
            "features",
            (4 if self.stereo else 2) * self.n,
            self._calc_features,
            prerequisites_of_calc=after,
        )
        self.DeclareVectorOutputPort(
            "feature_status", 1, self._calc_status, prerequisites_of_calc=after
        )

    def measure(self, images, tracked):
        """(pixels (cameras, n, 2), status, reason) from the images and the tracked positions."""
        p = self.parameters
        found = []
        names = ("left", "right") if self.stereo else ("the",)
        for name, image, expected in zip(names, images, tracked, strict=True):
            positions, reason = match(
                expected, detect_blobs(image, p.threshold, p.min_blob_area), p.search_radius
            )
            if positions is None:
                return tracked, Status.FEATURE_LOST, f"{name} image: {reason}"
            found.append(positions)
        pixels = np.array(found)
        if self.stereo:
            off = np.abs(pixels[0, :, 1] - pixels[1, :, 1]) > p.epipolar_tolerance
            if np.any(off):
                i = int(np.argmax(off))
                return (
                    tracked,
                    Status.FEATURE_LOST,
                    (
                        f"feature {i + 1}'s stereo pair is off its epipolar line "
                        f"(|v_left - v_right| = {abs(pixels[0, i, 1] - pixels[1, i, 1]):.3g} px > "
                        f"{p.epipolar_tolerance:g} px)"
                    ),
                )
            flat = pixels[0, :, 0] <= pixels[1, :, 0]
            if np.any(flat):
                i = int(np.argmax(flat))
                return (
                    tracked,
                    Status.FEATURE_LOST,
                    (f"feature {i + 1}'s stereo pair has no positive disparity"),
                )
        return pixels, Status.RUNNING, None

    def failure_reason(self, context, sample: int | None = None) -> str | None:
        """Why the features at this context are lost (which feature, which image), or None (one
        sample: ``sample`` is 0 or None)."""
        return self._measurement_at(context)[3]

    def _measurement_at(self, context):
        """(pixels, status, features, failure reason) of the current images (cached)."""
        return self.get_cache_entry(self._measurement).Eval(context)

    def _calc_measurement(self, context, value):
        images = [image_array(port.Eval(context)) for port in self.image_ports]
        tracked = context.get_discrete_state(0).CopyToVector().reshape(self.cameras, self.n, 2)
        pixels, status, reason = self.measure(images, tracked)
        value.set_value((pixels, status, self.to_features(pixels), reason))

    def to_features(self, pixels) -> np.ndarray:
        """Metric features from pixel indices (``ImageSensor.features_of_pixels``)."""
        return self.sensor.features_of_pixels(pixels, self.stereo)

    def _calc_features(self, context, output):
        output.SetFromVector(self._measurement_at(context)[2])

    def _calc_status(self, context, output):
        output.SetAtIndex(0, float(self._measurement_at(context)[1]))

    def _update(self, context, discrete_state):
        pixels, status, _, _ = self._measurement_at(context)
        if status == Status.RUNNING:
            discrete_state.get_mutable_vector(0).SetFromVector(pixels.reshape(-1))
