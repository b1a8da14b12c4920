"""Geometric stereo and monocular cameras: the target's points projected from the camera pose.

The stereo head follows paper eq. 1 (two pinhole cameras, parallel optical axes, baseline d along
C's x axis, C at the baseline's midpoint). The monocular camera is one pinhole camera centred at C,
so that monocular and stereo runs move the same frame. By default the image plane is unbounded, as
in the paper's simulation (and ViSP's and Corke's simulators); an optional finite ``ImageSensor``
reports features that leave the image.
"""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem_, ValueProducer
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.geometry import ImageSensor  # noqa: F401 (re-exported: part of the camera's API)


@TemplateSystem.define("GeometricCamera_", T_list=[float, AutoDiffXd])
def GeometricCamera_(T):
    class Impl(LeafSystem_[T]):
        """Projects the target's points into a stereo head (or one camera) at the pose X_WC.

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
        features.

        - ``X_WC``: the head frame C in the world W, ``[qw, qx, qy, qz, px, py, pz]``.
        - ``image_points``: each camera's image of the points, ``(x1, y1, ..., xn, yn)`` of the
          left image then of the right one (stereo, 4n), or of the one image (2n); metric image
          coordinates (m).
        - ``image_status``: ``Status.RUNNING`` (0) when every point is at least ``min_depth`` in
          front of the camera (and, with a sensor, inside both images), else
          ``POINT_BEHIND_CAMERA`` or ``FEATURE_OUT_OF_VIEW``. The image points are still finite.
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
        """

        def _construct(
            self, p_WP, focal_length, baseline=None, sensor=None, min_depth=1e-3, converter=None
        ):
            LeafSystem_[T].__init__(self, converter)
            self.p_WP = np.array(p_WP, dtype=float).reshape(-1, 3)
            self.focal_length = float(focal_length)
            self.baseline = None if baseline is None else float(baseline)
            self.sensor = sensor
            self.min_depth = float(min_depth)
            n = self.p_WP.shape[0]
            self.is_stereo = self.baseline is not None
            self.num_features = (4 if self.is_stereo else 2) * n
            self._X_WC = self.DeclareVectorInputPort("X_WC", 7)
            # p_CoP_C of every point, computed once per pose for all three outputs.
            self._points = self.DeclareCacheEntry(
                "p_CP",
                ValueProducer(
                    allocate=AbstractValue.Make(np.zeros((n, 3))).Clone,
                    calc=lambda context, value: value.set_value(
                        geometry.points_in_camera(self._X_WC.Eval(context), self.p_WP)
                    ),
                ),
                prerequisites_of_calc={self.input_port_ticket(self._X_WC.get_index())},
            )
            after_points = {self._points.ticket()}
            # Image points from the stereo projection reordered, so they are bitwise the same
            # numbers as the paper's features (the extractor only reorders them back).
            self._image_order = image_point_order(n, self.is_stereo)
            self.DeclareVectorOutputPort(
                "image_points",
                self.num_features,
                self._calc_image_points,
                prerequisites_of_calc=after_points,
            )
            self.DeclareVectorOutputPort(
                "image_status", 1, self._calc_image_status, prerequisites_of_calc=after_points
            )
            self.DeclareVectorOutputPort(
                "point_depths", n, self._calc_point_depths, prerequisites_of_calc=after_points
            )
            self.DeclareVectorOutputPort(
                "in_view", n, self._calc_in_view, prerequisites_of_calc=after_points
            )

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other.p_WP,
                other.focal_length,
                other.baseline,
                other.sensor,
                other.min_depth,
                converter=converter,
            )

        def project(self, p_CP):
            """The features (paper eq. 2 order) of points ``p_CoP_C`` (n x 3)."""
            if self.is_stereo:
                return geometry.stereo_project(p_CP, self.focal_length, self.baseline)
            return geometry.mono_project(p_CP, self.focal_length)

        def _p_CP(self, context):
            return self._points.Eval(context)

        def image_points_of(self, p_CP):
            """The image points (``image_points`` port layout) of points ``p_CoP_C``."""
            return self.project(p_CP)[self._image_order]

        def _calc_image_points(self, context, output):
            output.SetFromVector(self.image_points_of(self._p_CP(context)))

        def _calc_point_depths(self, context, output):
            output.SetFromVector(self._p_CP(context)[:, 2])

        def _calc_image_status(self, context, output):
            p_CP = self._p_CP(context)
            if p_CP.dtype == object:
                p_CP = geometry.values(p_CP.reshape(-1)).reshape(-1, 3)
            output.SetAtIndex(0, float(self.status_of(p_CP)))

        def _calc_in_view(self, context, output):
            p_CP = geometry.values(self._p_CP(context).reshape(-1)).reshape(-1, 3)
            output.SetFromVector(self.in_view(p_CP).astype(float))

        def in_view(self, p_CP) -> np.ndarray:
            """Which points (n, float p_CoP_C) are in front and, with a sensor, in every image."""
            visible = p_CP[:, 2] >= self.min_depth
            if self.sensor is not None and np.any(visible):
                s = self.project(np.where(visible[:, None], p_CP, [0.0, 0.0, 1.0]))
                x, y = geometry.image_points(s, self.is_stereo)
                visible &= np.all(self.sensor.contains(x, y), axis=0)
            return visible

        def failure_reason(self, context) -> str | None:
            """Why the image status at this context is not RUNNING (which point, which image), or
            None."""
            p_CP = geometry.values(self._p_CP(context).reshape(-1)).reshape(-1, 3)
            status = self.status_of(p_CP)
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

        def status_of(self, p_CP) -> Status:
            """The image status of points at ``p_CoP_C`` (n x 3, float)."""
            if p_CP[:, 2].min() < self.min_depth:
                return Status.POINT_BEHIND_CAMERA
            if self.sensor is not None and not np.all(self.in_view(p_CP)):
                return Status.FEATURE_OUT_OF_VIEW
            return Status.RUNNING

    return Impl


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


def StereoCamera(p_WP, focal_length, baseline, sensor=None, min_depth=1e-3, T=float):
    """The geometric stereo head (paper eq. 1-2): a ``GeometricCamera_[T]`` with a baseline."""
    return GeometricCamera_[T](p_WP, focal_length, baseline, sensor, min_depth)


def MonoCamera(p_WP, focal_length, sensor=None, min_depth=1e-3, T=float):
    """One geometric pinhole camera centred at the head frame's origin C."""
    return GeometricCamera_[T](p_WP, focal_length, None, sensor, min_depth)
