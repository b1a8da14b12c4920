"""Geometric stereo and monocular cameras: the target's points projected from the camera pose.

The stereo head follows paper eq. 1 (two pinhole cameras, parallel optical axes, baseline d along
C's x axis, C at the baseline's midpoint). The monocular camera is one pinhole camera centred at C,
so that monocular and stereo runs move the same frame. By default the image plane is unbounded, as
in the paper's simulation (and ViSP's and Corke's simulators); an optional finite ``ImageSensor``
reports features that leave the image.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.geometry import ImageSensor  # noqa: F401 (re-exported: part of the camera's API)
from drake_ibvs.laws.view import ViewRule
from drake_ibvs.systems.cache import declare_cache_entry
from drake_ibvs.systems.ports import explained_sample, from_batch, to_batch


@TemplateSystem.define("GeometricCamera_", T_list=[float, AutoDiffXd])
def GeometricCamera_(T):
    class Impl(LeafSystem_[T]):
        """Projects the target's points into a stereo head (or one camera) at the pose X_WC, for
        B samples (B = 1: one run).

        .. pydrake_system::

            name: GeometricCamera
            input_ports:
            - X_WC
            output_ports:
            - image_points
            - image_status
            - point_depths
            - in_view

        What a camera measures; the ``GeometricFeatureExtractor`` turns it into the controller's
        features. Ports carry B samples component-major (``systems.ports``); per sample:

        - ``X_WC``: the head frame C in the world W, ``[qw, qx, qy, qz, px, py, pz]``.
        - ``image_points``: each camera's image of the points, ``(x1, y1, ..., xn, yn)`` of the
          left image then of the right one (stereo, 4n), or of the one image (2n); metric image
          coordinates (m).
        - ``image_status``: ``Status.RUNNING`` (0) when every point is at least ``min_depth`` in
          front of the camera (and, with a sensor, inside both images), else
          ``POINT_BEHIND_CAMERA`` or ``FEATURE_OUT_OF_VIEW`` (``laws.view``). The image points
          are still finite.
        - ``point_depths``: each point's Z in C (m): what a monocular simulation's oracle uses.
        - ``in_view``: 1 for each point in front of the camera and (with a sensor) inside every
          image, else 0.

        Args:
            p_WP: target points in W, n x 3 (m).
            focal_length: f (m).
            baseline: d (m) for a stereo head; None for one camera centred at C.
            sensor: an ``ImageSensor``, or None for an unbounded image plane.
            min_depth: a point nearer than this along the optical axis counts as behind the camera
                (m); it keeps the projection's 1/Z away from its pole.
            batch_size: B.
        """

        def _construct(
            self,
            p_WP,
            focal_length,
            baseline=None,
            sensor=None,
            min_depth=1e-3,
            batch_size=1,
            converter=None,
        ):
            LeafSystem_[T].__init__(self, converter)
            self.p_WP = np.array(p_WP, dtype=float).reshape(-1, 3)
            self.focal_length = float(focal_length)
            self.baseline = None if baseline is None else float(baseline)
            self.sensor = sensor
            self.min_depth = float(min_depth)
            self.batch_size = B = int(batch_size)
            self.view_rule = ViewRule(self.focal_length, self.baseline, sensor, self.min_depth)
            n = self.num_points = self.p_WP.shape[0]
            self.is_stereo = self.baseline is not None
            self.num_features = (4 if self.is_stereo else 2) * n
            self._X_WC = self.DeclareVectorInputPort("X_WC", 7 * B)
            # Image points from the stereo projection reordered, so they are bitwise the same
            # numbers as the paper's features (the extractor only reorders them back).
            self._image_order = image_point_order(n, self.is_stereo)
            # What the camera sees at a pose, computed once per pose for every output: p_CoP_C
            # of every point (B, n, 3), and the image points' and the status ports' vectors.
            self._view = declare_cache_entry(
                self,
                "view",
                (np.zeros((B, n, 3)), np.zeros(self.num_features * B), np.zeros(B)),
                self._calc_view,
                {self.input_port_ticket(self._X_WC.get_index())},
            )
            after_points = {self.cache_entry_ticket(self._view)}
            self.DeclareVectorOutputPort(
                "image_points",
                self.num_features * B,
                lambda context, out: out.SetFromVector(self._view_of(context)[1]),
                prerequisites_of_calc=after_points,
            )
            self.DeclareVectorOutputPort(
                "image_status",
                B,
                lambda context, out: out.SetFromVector(self._view_of(context)[2]),
                prerequisites_of_calc=after_points,
            )
            self.DeclareVectorOutputPort(
                "point_depths",
                n * B,
                lambda context, out: out.SetFromVector(from_batch(self.points(context)[:, :, 2])),
                prerequisites_of_calc=after_points,
            )
            self.DeclareVectorOutputPort(
                "in_view",
                n * B,
                lambda context, out: out.SetFromVector(
                    self._as_T(from_batch(self.view_rule.in_view(self.point_values(context))))
                ),
                prerequisites_of_calc=after_points,
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other.p_WP,
                other.focal_length,
                other.baseline,
                other.sensor,
                other.min_depth,
                other.batch_size,
                converter=converter,
            )

        def _calc_view(self, context, value):
            p_CP = points_in_camera(to_batch(self._X_WC.Eval(context), 7), self.p_WP)
            values = p_CP if p_CP.dtype != object else geometry.values(p_CP)
            status = self._as_T(self.view_rule.status(values))
            value.set_value((p_CP, from_batch(self.image_points_of(p_CP)), status))

        def _view_of(self, context):
            return self.get_cache_entry(self._view).Eval(context)

        @staticmethod
        def _as_T(codes):
            codes = np.asarray(codes, dtype=float)
            return codes if T is float else np.array([AutoDiffXd(c) for c in codes])

        def project(self, p_CP):
            """The features (paper eq. 2 order) of points ``p_CoP_C``: (n, 3) gives (nf,), a
            batch (B, n, 3) gives (B, nf)."""
            p_CP = np.asarray(p_CP)
            if p_CP.ndim == 2:
                return self.view_rule.project(p_CP[None])[0]
            return self.view_rule.project(p_CP)

        def points(self, context):
            """``p_CoP_C`` (B, n, 3) at the input poses (cached)."""
            return self._view_of(context)[0]

        def point_values(self, context):
            p_CP = self.points(context)
            return p_CP if p_CP.dtype != object else geometry.values(p_CP)

        def image_points_of(self, p_CP):
            """The image points (``image_points`` port layout per sample) of points ``p_CoP_C``
            (B, n, 3): (B, nf)."""
            return self.project(p_CP)[:, self._image_order]

        def status_codes(self, context) -> np.ndarray:
            """Each sample's image status code (B, float)."""
            return self.view_rule.status(self.point_values(context))

        def in_view(self, p_CP) -> np.ndarray:
            """Which points (n, float p_CoP_C) are in front and, with a sensor, in every image."""
            return self.view_rule.in_view(np.asarray(p_CP)[None])[0]

        def status_of(self, p_CP) -> Status:
            """The image status of one sample's points at ``p_CoP_C`` (n x 3, float)."""
            return Status.from_code(self.view_rule.status(np.asarray(p_CP)[None])[0])

        def failure_reason(self, context, sample: int | None = None) -> str | None:
            """Why sample ``sample``'s (default: the first stopped sample's) image status is not
            RUNNING (which point, which image), or None."""
            codes = self.status_codes(context)
            b = explained_sample(codes != 0.0, sample)
            if b is None:
                return None
            p_CP = self.point_values(context)[b]
            status = Status.from_code(codes[b])
            if status is Status.POINT_BEHIND_CAMERA:
                i = int(np.argmin(p_CP[:, 2]))
                return (
                    f"target point {i + 1} is at depth Z = {p_CP[i, 2]:.4g} m, nearer than "
                    f"camera.min_depth = {self.min_depth:g} m"
                )
            if status is Status.FEATURE_OUT_OF_VIEW:
                s = self.project(p_CP)
                x, y = geometry.image_points(s, self.is_stereo)
                inside = self.sensor.contains(x, y)  # (cameras, n)
                names = ("left", "right") if self.is_stereo else ("the",)
                camera, i = (int(k) for k in np.argwhere(~inside)[0])
                u, v = self.sensor.to_pixels(x[camera, i], y[camera, i])
                return (
                    f"target point {i + 1} left {names[camera]} image (pixel ({u:.1f}, {v:.1f}) "
                    f"outside {self.sensor.width} x {self.sensor.height})"
                )
            return None

    return Impl


def points_in_camera(x_WC, p_WP):
    """``p_CoP_C`` (B, n, 3) of the points from the poses x_WC (B, 7): the single kernel for one
    sample or AutoDiffXd, the batch form otherwise."""
    if len(x_WC) == 1:
        return geometry.points_in_camera(x_WC[0], p_WP)[None]
    if x_WC.dtype == object:
        return np.array([geometry.points_in_camera(x, p_WP) for x in x_WC])
    return geometry.points_in_camera_batch(x_WC, p_WP)


GeometricCamera = GeometricCamera_[None]


def image_point_order(num_points: int, stereo: bool) -> np.ndarray:
    """Indices that take features (paper eq. 2 order) to image points (per camera, x and y of each
    point): ``image_points = features[order]``."""
    if not stereo:
        return np.arange(2 * num_points)
    # Features of point i: 4i + (Lx, Rx, Ly, Ry) = 4i + (0, 1, 2, 3).
    left = [4 * i + k for i in range(num_points) for k in (0, 2)]
    right = [4 * i + k for i in range(num_points) for k in (1, 3)]
    return np.array(left + right)


def StereoCamera(p_WP, focal_length, baseline, sensor=None, min_depth=1e-3, T=float, batch_size=1):
    """The geometric stereo head (paper eq. 1-2): a ``GeometricCamera_[T]`` with a baseline."""
    return GeometricCamera_[T](p_WP, focal_length, baseline, sensor, min_depth, batch_size)


def MonoCamera(p_WP, focal_length, sensor=None, min_depth=1e-3, T=float, batch_size=1):
    """One geometric pinhole camera centred at the head frame's origin C."""
    return GeometricCamera_[T](p_WP, focal_length, None, sensor, min_depth, batch_size)
