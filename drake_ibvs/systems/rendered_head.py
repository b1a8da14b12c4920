"""The rendered stereo head: Drake ``RgbdSensor`` colour cameras looking at the target's model.

- ``HeadPoseSource`` registers the head frame C with a SceneGraph and poses it from ``X_WC`` (the
  free camera's state or the SCARA's head kinematics), so the same cameras serve every robot.
- ``add_rendered_head`` adds the SceneGraph (``RenderEngineVtk``, offscreen, black background), the
  target (``targets.target_sdf`` welded at ``X_WO``) and one ``RgbdSensor`` per camera: at
  x = -d/2 and +d/2 in C for a stereo head (parallel optical axes), at C for one camera. Only the
  colour images are ever evaluated: depth is rendered on demand, so never here.

The cameras' ``CameraInfo`` is ``(width, height, f/px, f/px, cx, cy)`` of the scenario's sensor; the
pixel convention of the images they render is measured and written down in
``geometry.image_sensor``.
"""

import dataclasses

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
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from drake_ibvs import geometry
from drake_ibvs.geometry import ImageSensor
from drake_ibvs.paths import make_parser
from drake_ibvs.systems import targets

RENDERER = "vtk"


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
    make_parser(target).AddModelsFromString(
        targets.target_sdf(p_OP, disc_radius, static=False), "sdf"
    )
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
