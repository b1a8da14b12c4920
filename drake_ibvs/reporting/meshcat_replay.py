"""A 3D view of a run: Drake's Meshcat, replayed from the log, saved as standalone HTML.

Every run shows the target (its board and discs), the camera frame C (a triad and the two camera
centres) moving along its logged path (a line), the goal camera frame, and opens on a view framed
on all of them (``Meshcat.SetCameraPose``). A SCARA run shows the arm too, replayed from its
logged joints (a ``MeshcatVisualizer`` of the plant); a free-camera run shows the camera alone.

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
from drake_ibvs.simulation import Result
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
VIEW_DIRECTION = np.array([1.0, -1.6, 1.0])  # from the scene towards the viewer, in W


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


def framed_view(result: Result) -> tuple:
    """(camera position, target position) in W (m) of a view that holds the target, the camera's
    path, its goal and (for a SCARA) the arm's base: it looks at the centre of their bounding box
    from ``VIEW_DIRECTION``, far enough for a 75 deg field of view (Meshcat's default)."""
    X_WO = result.X_WO
    goal = X_WO @ result.scenario.X_CO_desired.inverse()
    points = [X_WO.multiply(result.scenario.p_OP.T).T, camera_positions(result)]
    points.append(goal.translation()[None, :])
    if result.joint_positions is not None:
        points.append(np.zeros((1, 3)))  # the SCARA's base is W's origin
    points = np.vstack(points)
    low, high = points.min(axis=0), points.max(axis=0)
    centre = (low + high) / 2
    radius = max(float(np.linalg.norm(high - low)) / 2, 0.1)
    distance = 1.3 * radius / np.sin(np.radians(75.0) / 2)
    direction = VIEW_DIRECTION / np.linalg.norm(VIEW_DIRECTION)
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomically(path, meshcat.StaticHtml())
