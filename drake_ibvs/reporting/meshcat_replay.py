"""A 3D view of a run: Drake's Meshcat, replayed from the log, saved as standalone HTML.

Every run shows the target (its board and discs), the camera frame C (a triad and the two camera
centres) moving along its logged path (a line), the goal camera frame, and opens on a view framed
on all of them (``Meshcat.SetCameraPose``; ``framed_view``: the target's discs face the viewer,
the whole arm in view), without Meshcat's metre-long world axes. A SCARA run shows the arm too,
replayed from its logged joints (a ``MeshcatVisualizer`` of the plant); a free-camera run shows
the camera alone.

Meshcat listens on localhost only (``MeshcatParams(host="localhost")``): never on all interfaces.
The recording holds one frame per control sample; ``StaticHtml`` makes it a standalone file that
any browser plays without a server (its scripts come inline; no internet is needed).
"""

from pathlib import Path

import numpy as np
from pydrake.geometry import (
    Box,
    Cylinder,
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
    Sphere,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.visualization import AddFrameTriadIllustration

from drake_ibvs import geometry
from drake_ibvs.reporting.records import write_text_atomically
from drake_ibvs.results import Result
from drake_ibvs.systems import scara

BOARD_MARGIN = 0.06  # m around the target's points
TRIAD_LENGTH = 0.08  # m
TRIAD_RADIUS = 0.003  # m
BOARD_COLOUR = [0.12, 0.12, 0.14, 1.0]
DISC_COLOUR = [0.95, 0.95, 0.95, 1.0]

# Meshcat paths of the replay's own objects (beside the visualizer's /drake).
CAMERA = "/ibvs/camera"
CAMERA_PATH = "/ibvs/camera_path"
GOAL = "/ibvs/goal"
TARGET = "/ibvs/target"


def _target_shapes(result: Result):
    """[(name, shape, X_WG, rgba)]: the board and one white disc per target point (of the
    scenario's ``target.disc_radius``), in W."""
    X_WO = result.X_WO
    p_OP = result.scenario.p_OP
    disc_radius = result.scenario.target.disc_radius
    half = np.ptp(p_OP[:, :2], axis=0) / 2 + BOARD_MARGIN
    centre = p_OP.mean(axis=0)
    # O's z axis points into the board: the board lies just beyond the points along +z_O.
    shapes = [
        (
            "board",
            Box(2 * half[0], 2 * half[1], 0.01),
            X_WO @ RigidTransform(centre + [0.0, 0.0, 0.006]),
            BOARD_COLOUR,
        )
    ]
    for i, p in enumerate(p_OP):
        X_OD = RigidTransform(p + [0.0, 0.0, 0.0005])
        shapes.append((f"disc_{i}", Cylinder(disc_radius, 0.001), X_WO @ X_OD, DISC_COLOUR))
    return shapes


def _add_target_to_plant(plant, result: Result):
    """The target's shapes, welded to the world (visual only)."""
    for name, shape, X_WG, rgba in _target_shapes(result):
        plant.RegisterVisualGeometry(plant.world_body(), X_WG, shape, name, rgba)


def _set_target(meshcat: Meshcat, result: Result):
    for name, shape, X_WG, rgba in _target_shapes(result):
        meshcat.SetObject(f"{TARGET}/{name}", shape, Rgba(*rgba))
        meshcat.SetTransform(f"{TARGET}/{name}", X_WG)


def _set_triad(meshcat: Meshcat, path: str, opacity: float = 1.0):
    """A triad at ``path`` (x red, y green, z blue), as Drake's ``AddFrameTriadIllustration``."""
    for axis, rgb in enumerate(([1, 0, 0], [0, 1, 0], [0, 0, 1])):
        # A cylinder lies along its z: turn it onto the axis, centred half way out.
        R = (RotationMatrix.MakeYRotation(np.pi / 2), RotationMatrix.MakeXRotation(-np.pi / 2))
        rotation = R[axis] if axis < 2 else RotationMatrix()
        offset = np.zeros(3)
        offset[axis] = TRIAD_LENGTH / 2
        name = f"{path}/{'xyz'[axis]}"
        meshcat.SetObject(name, Cylinder(TRIAD_RADIUS, TRIAD_LENGTH), Rgba(*rgb, opacity))
        meshcat.SetTransform(name, RigidTransform(rotation, offset))


def _set_camera(meshcat: Meshcat, result: Result):
    """The head frame C: a triad and the camera centres (at x = -d/2 and +d/2 for stereo)."""
    _set_triad(meshcat, CAMERA)
    stereo = result.scenario.jacobian_kind.is_stereo
    d = result.scenario.camera.baseline
    centres = {"left": -d / 2, "right": d / 2} if stereo else {"mono": 0.0}
    for name, x in centres.items():
        meshcat.SetObject(f"{CAMERA}/{name}", Sphere(0.008), Rgba(0.2, 0.2, 0.2, 1.0))
        meshcat.SetTransform(f"{CAMERA}/{name}", RigidTransform([x, 0.0, 0.0]))


def camera_positions(result: Result) -> np.ndarray:
    """(N+1, 3) p_WC at each sample (m)."""
    return result.x_WC[:, 4:]


def scene_points(result: Result) -> np.ndarray:
    """(k, 3) points in W (m) the view must hold: the target's points, the camera's path, its
    goal and, for a SCARA, the corners of every visual geometry's bounding box at every tenth
    logged joint position (the column and the links whole, not only the head)."""
    X_WO = result.X_WO
    goal = X_WO @ result.scenario.X_CO_desired.inverse()
    points = [X_WO.multiply(result.scenario.p_OP.T).T, camera_positions(result)]
    points.append(goal.translation()[None, :])
    if result.joint_positions is not None:
        points.append(_arm_corners(result.joint_positions[:: max(len(result.times) // 10, 1)]))
    return np.vstack(points)


def _box_corners(half) -> np.ndarray:
    return np.array(np.meshgrid(*[[-h, h] for h in half])).reshape(3, -1).T


def _arm_corners(qs) -> np.ndarray:
    """The corners of the SCARA's visual geometries' bounding boxes in W at joints qs (k, 4)."""
    builder = DiagramBuilder()
    plant, scene_graph = scara.make_scara_plant(0.0, builder=builder)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    inspector = scene_graph.model_inspector()
    local = []  # (body, corners in the body frame)
    for g in inspector.GetAllGeometryIds(Role.kIllustration):
        shape = inspector.GetShape(g)
        if isinstance(shape, Box):
            half = np.array([shape.width(), shape.depth(), shape.height()]) / 2
        elif isinstance(shape, Cylinder):
            half = np.array([shape.radius(), shape.radius(), shape.length() / 2])
        elif isinstance(shape, Sphere):
            half = np.full(3, shape.radius())
        else:  # a mesh: its frame's origin only
            half = np.zeros(3)
        body = plant.GetBodyFromFrameId(inspector.GetFrameId(g))
        corners = inspector.GetPoseInFrame(g).multiply(_box_corners(half).T).T
        local.append((body, corners))
    out = []
    for q in qs:
        plant.SetPositions(plant_context, q)
        for body, corners in local:
            out.append(plant.EvalBodyPoseInWorld(plant_context, body).multiply(corners.T).T)
    return np.vstack(out)


def view_direction(result: Result) -> np.ndarray:
    """The unit vector from the scene towards the viewer, in W: from the target towards the
    camera's start, turned further onto the side the target's discs face (-z_O: the cameras'
    side), so the discs are seen face-on rather than edge-on; tilted off W's vertical, Meshcat's
    up axis, where it would be parallel to it."""
    X_WO = result.X_WO
    facing = -X_WO.rotation().matrix()[:, 2]
    centre = X_WO.multiply(result.scenario.p_OP.mean(axis=0))
    towards_start = camera_positions(result)[0] - centre
    towards_start = towards_start / max(np.linalg.norm(towards_start), 1e-9)
    direction = towards_start + 0.5 * facing
    direction = direction / np.linalg.norm(direction)
    if abs(direction[2]) > 0.9:  # near vertical: lean it sideways so "up" stays defined
        direction = direction + 0.6 * np.array([1.0, -0.6, 0.0]) / np.hypot(1.0, 0.6)
        direction = direction / np.linalg.norm(direction)
    return direction


FIELD_OF_VIEW_DEG = 75.0  # Meshcat's default camera (vertical)
VIEW_MARGIN = 0.8  # every scene point within this fraction of the half field of view


def framed_view(result: Result) -> tuple:
    """(camera position, target position) in W (m) of a view that holds ``scene_points``: it
    looks at the centre of their bounding box from ``view_direction``, at the nearest distance
    that keeps every point within ``VIEW_MARGIN`` of the half field of view."""
    points = scene_points(result)
    low, high = points.min(axis=0), points.max(axis=0)
    centre = (low + high) / 2
    radius = max(float(np.linalg.norm(high - low)) / 2, 0.1)
    direction = view_direction(result)
    limit = np.cos(np.radians(VIEW_MARGIN * FIELD_OF_VIEW_DEG / 2))
    distance = radius
    for _ in range(200):  # grows by 5 % until every point is in view
        camera = centre + distance * direction
        rays = points - camera
        if np.min(rays @ -direction / np.linalg.norm(rays, axis=1)) > limit:
            break
        distance *= 1.05
    return centre + distance * direction, centre


def _scara_replay(meshcat: Meshcat, result: Result):
    """The SCARA, its target and head triad as a plant, replayed from the logged joints."""
    builder = DiagramBuilder()
    plant, scene_graph = scara.make_scara_plant(
        0.0, builder=builder, before_finalize=lambda p: _add_target_to_plant(p, result)
    )
    AddFrameTriadIllustration(
        scene_graph=scene_graph,
        frame=plant.GetFrameByName(scara.HEAD_FRAME),
        length=TRIAD_LENGTH,
        radius=TRIAD_RADIUS,
    )
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration)
    )
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    visualizer.StartRecording(set_transforms_while_recording=False)
    for t, q in zip(result.times, result.joint_positions, strict=True):
        context.SetTime(t)
        plant.SetPositions(plant_context, q)
        diagram.ForcedPublish(context)
    visualizer.StopRecording()
    visualizer.PublishRecording()


def _free_camera_replay(meshcat: Meshcat, result: Result):
    """The target and the camera frame, its pose animated from the logged X_WC."""
    _set_target(meshcat, result)
    _set_camera(meshcat, result)
    meshcat.StartRecording(
        frames_per_second=1.0 / result.scenario.controller.period,
        set_visualizations_while_recording=False,
    )
    for t, x_WC in zip(result.times, result.x_WC, strict=True):
        meshcat.SetTransform(
            CAMERA, geometry.transform_from_pose_vector(x_WC), time_in_recording=float(t)
        )
    meshcat.StopRecording()
    meshcat.PublishRecording()
    meshcat.SetTransform(CAMERA, geometry.transform_from_pose_vector(result.x_WC[0]))


def record_html(result: Result, path: Path, meshcat: Meshcat | None = None) -> Path:
    """Replays a run in Meshcat (one frame per control sample) and writes standalone HTML: the
    SCARA and its head triad for a SCARA run, the camera frame for a free-camera run; for both
    the target, the camera's path, its goal frame and a view framed on the scene."""
    meshcat = meshcat or Meshcat(MeshcatParams(host="localhost"))
    if result.joint_positions is not None:
        _scara_replay(meshcat, result)
    else:
        _free_camera_replay(meshcat, result)
    meshcat.SetLine(
        CAMERA_PATH,
        np.asfortranarray(camera_positions(result).T),
        line_width=2.0,
        rgba=Rgba(0.0, 0.45, 0.7, 1.0),
    )
    _set_triad(meshcat, GOAL, opacity=0.4)
    goal = result.X_WO @ result.scenario.X_CO_desired.inverse()
    meshcat.SetTransform(GOAL, goal)
    camera, target = framed_view(result)
    meshcat.SetCameraPose(camera, target)
    # Meshcat's world axes are a metre long: they dwarf a scene of a few decimetres.
    meshcat.SetProperty("/Axes", "visible", False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomically(path, meshcat.StaticHtml())
