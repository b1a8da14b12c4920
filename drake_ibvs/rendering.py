"""The rendered stereo head: Drake ``RgbdSensor`` colour cameras looking at the target's model.

- ``HeadPoseSource`` registers the head frame C with a SceneGraph and poses it from ``X_WC`` (the
  free camera's state or the SCARA's head kinematics), so the same cameras serve every robot.
- ``add_rendered_head`` adds the SceneGraph (``RenderEngineVtk``, offscreen, black background), the
  target (``targets.target_sdf`` welded at ``X_WO``) and one ``RgbdSensor`` per camera: at
  x = -d/2 and +d/2 in C for a stereo head (parallel optical axes), at C for one camera. Only the
  colour images are ever evaluated: depth is rendered on demand, so never here.

Pixel convention, measured and pinned by the tests (``tests/test_vision.py``, to 0.1 px, with
centred and off-centre principal points): with ``CameraInfo(width, height, f/px, f/px, cx, cy)``,
the image of a point whose pinhole projection is ``u = cx + f X / (Z px)`` is centred half a pixel
before u in pixel indices: the renderer's pixel i spans [i, i + 1) of the pinhole coordinates, its
centre at i + 0.5 (Drake's CameraInfo documents the centre at i; the images differ by the half
pixel DRAKE_NOTES warned about). The feature extractor converts with
``x = (u_index + 0.5 - cx) px``, so extracted and geometric features agree.
"""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    FramePoseVector,
    GeometryFrame,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
    SceneGraph,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from drake_ibvs import geometry, targets
from drake_ibvs.camera import ImageSensor

RENDERER = "vtk"
# The index of a pixel is half a pixel before the continuous image coordinate of its centre.
PIXEL_CENTRE_OFFSET = 0.5


class HeadPoseSource(LeafSystem):
    """Poses the head frame C in a SceneGraph from the 7-vector X_WC.

    .. pydrake_system::

        name: HeadPoseSource
        input_ports:
        - X_WC
        output_ports:
        - geometry_pose
    """

    def __init__(self, scene_graph: SceneGraph):
        super().__init__()
        self.source_id = scene_graph.RegisterSource("stereo_head")
        self.frame_id = scene_graph.RegisterFrame(self.source_id, GeometryFrame("stereo_head"))
        self._X_WC = self.DeclareVectorInputPort("X_WC", 7)
        self.DeclareAbstractOutputPort(
            "geometry_pose",
            lambda: AbstractValue.Make(FramePoseVector()),
            self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._X_WC.get_index())},
        )

    def _calc(self, context, output):
        poses = FramePoseVector()
        poses.set_value(
            self.frame_id, geometry.transform_from_pose_vector(self._X_WC.Eval(context))
        )
        output.set_value(poses)


def camera_info(sensor: ImageSensor, focal_length: float) -> CameraInfo:
    focal_px = focal_length / sensor.pixel_size
    return CameraInfo(sensor.width, sensor.height, focal_px, focal_px, sensor.cx, sensor.cy)


@dataclasses.dataclass
class RenderedHead:
    scene_graph: SceneGraph
    head_pose: HeadPoseSource
    sensors: list  # RgbdSensor per camera: [left, right] or [mono]
    X_CS: list  # each camera's pose in C


def camera_offsets(baseline: float | None) -> list:
    """X_CS of each camera: left and right at -d/2 and +d/2 along C's x, or C itself."""
    if baseline is None:
        return [RigidTransform()]
    return [RigidTransform([-0.5 * baseline, 0.0, 0.0]), RigidTransform([0.5 * baseline, 0.0, 0.0])]


def add_rendered_head(
    builder, sensor: ImageSensor, focal_length: float, baseline, p_OP, disc_radius, X_WO
) -> RenderedHead:
    """Adds the SceneGraph, the target and the head's RgbdSensors to ``builder``.

    Connect ``head_pose.GetInputPort("X_WC")``; read each sensor's ``color_image`` port.
    """
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    target = builder.AddNamedSystem("target_model", MultibodyPlant(0.0))
    target.RegisterAsSourceForSceneGraph(scene_graph)
    Parser(target).AddModelsFromString(targets.target_sdf(p_OP, disc_radius, static=False), "sdf")
    target.WeldFrames(target.world_frame(), target.GetFrameByName("target"), X_WO)
    target.Finalize()
    builder.Connect(
        target.get_geometry_pose_output_port(),
        scene_graph.get_source_pose_port(target.get_source_id()),
    )
    scene_graph.AddRenderer(
        RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams(default_clear_color=[0.0, 0.0, 0.0]))
    )
    head = builder.AddNamedSystem("head_pose_source", HeadPoseSource(scene_graph))
    builder.Connect(head.get_output_port(), scene_graph.get_source_pose_port(head.source_id))
    core = RenderCameraCore(
        RENDERER, camera_info(sensor, focal_length), ClippingRange(0.01, 20.0), RigidTransform()
    )
    color = ColorRenderCamera(core, False)
    depth = DepthRenderCamera(core, DepthRange(0.011, 19.0))  # declared, never evaluated
    sensors, offsets = [], camera_offsets(baseline)
    names = ["left_camera", "right_camera"] if baseline is not None else ["camera"]
    for name, X_CS in zip(names, offsets, strict=True):
        rgbd = builder.AddNamedSystem(name, RgbdSensor(head.frame_id, X_CS, color, depth))
        builder.Connect(scene_graph.get_query_output_port(), rgbd.query_object_input_port())
        sensors.append(rgbd)
    return RenderedHead(scene_graph, head, sensors, offsets)


def image_array(image) -> np.ndarray:
    """An RGBA ``ImageRgba8U`` as an (height, width, 3) uint8 array."""
    return np.asarray(image.data)[:, :, :3]


def render_images(result, samples) -> dict:
    """{k: [image per camera]} rendered at the logged poses of samples k of a run."""
    from pydrake.systems.framework import DiagramBuilder

    scenario = result.scenario
    stereo = scenario.jacobian_kind.is_stereo
    builder = DiagramBuilder()
    head = add_rendered_head(
        builder,
        scenario.image_sensor,
        scenario.camera.focal_length,
        scenario.camera.baseline if stereo else None,
        scenario.p_OP,
        scenario.target.disc_radius,
        result.X_WO,
    )
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    head_context = head.head_pose.GetMyContextFromRoot(context)
    images = {}
    for k in samples:
        head.head_pose.GetInputPort("X_WC").FixValue(head_context, result.x_WC[k])
        images[k] = [
            image_array(s.color_image_output_port().Eval(s.GetMyContextFromRoot(context))).copy()
            for s in head.sensors
        ]
    return images


def save_frames(result, out_dir, count: int = 4) -> list:
    """PNGs of ``count`` samples of a run (first to last), each camera's image with the detected
    centroids (+, with their index) and the desired positions (o). Needs ``camera.sensor``."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from drake_ibvs.features import ExtractionParameters, detect_blobs, pixels_of_features

    scenario = result.scenario
    if scenario.image_sensor is None:
        raise ValueError("frames need a finite sensor (camera.sensor)")
    stereo = scenario.jacobian_kind.is_stereo
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    samples = sorted({int(round(i)) for i in np.linspace(0, result.steps, count)})
    desired = pixels_of_features(result.desired_features, scenario.image_sensor, stereo)
    params = ExtractionParameters(scenario.extraction.threshold, scenario.extraction.min_blob_area)
    names = ["left", "right"] if stereo else ["mono"]
    paths = []
    for k, images in render_images(result, samples).items():
        logged = pixels_of_features(result.features[k], scenario.image_sensor, stereo)
        for c, (name, image) in enumerate(zip(names, images, strict=True)):
            blobs = detect_blobs(image, params.threshold, params.min_blob_area)
            fig, ax = plt.subplots(figsize=(image.shape[1] / 100, image.shape[0] / 100), dpi=100)
            ax.imshow(image, interpolation="nearest")
            ax.plot(
                desired[c, :, 0],
                desired[c, :, 1],
                "o",
                mfc="none",
                mec="lime",
                ms=10,
                label="desired",
            )
            ax.plot(
                blobs.centroids[:, 0],
                blobs.centroids[:, 1],
                "+",
                color="red",
                ms=12,
                label="detected",
            )
            for i, (u, v) in enumerate(logged[c]):
                ax.annotate(
                    str(i + 1), (u, v), color="yellow", xytext=(6, -6), textcoords="offset points"
                )
            ax.set_title(f"{name} image, t = {result.times[k]:.2f} s", fontsize=9)
            ax.axis("off")
            ax.legend(loc="lower right", fontsize=7)
            path = out_dir / f"frame_{k:04d}_{name}.png"
            fig.savefig(path, dpi=100, bbox_inches="tight")
            plt.close(fig)
            paths.append(path)
    return paths
