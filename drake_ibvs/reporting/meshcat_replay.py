"""A 3D view of a SCARA run: Drake's Meshcat, replayed from the logged joints, saved as HTML.

Meshcat listens on localhost only (``MeshcatParams(host="localhost")``): never on all interfaces.
The recording holds one frame per control sample; ``StaticHtml`` makes it a standalone file that
any browser plays without a server.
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
    Role,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder
from pydrake.visualization import AddFrameTriadIllustration

from drake_ibvs.simulation import Result
from drake_ibvs.systems import scara

BOARD_MARGIN = 0.06  # m around the target's points


def _add_target(plant, result: Result):
    """The board and one white disc per target point (of the scenario's ``target.disc_radius``),
    welded to the world (visual only)."""
    X_WO = result.X_WO
    p_OP = result.scenario.p_OP
    disc_radius = result.scenario.target.disc_radius
    world = plant.world_body()
    half = np.ptp(p_OP[:, :2], axis=0) / 2 + BOARD_MARGIN
    centre = p_OP.mean(axis=0)
    # O's z axis points into the board: the board lies just beyond the points along +z_O.
    X_OB = RigidTransform(centre + [0.0, 0.0, 0.006])
    plant.RegisterVisualGeometry(
        world, X_WO @ X_OB, Box(2 * half[0], 2 * half[1], 0.01), "board", [0.12, 0.12, 0.14, 1.0]
    )
    for i, p in enumerate(p_OP):
        X_OD = RigidTransform(p + [0.0, 0.0, 0.0005])
        plant.RegisterVisualGeometry(
            world, X_WO @ X_OD, Cylinder(disc_radius, 0.001), f"disc_{i}", [0.95, 0.95, 0.95, 1.0]
        )


def record_html(result: Result, path: Path, meshcat: Meshcat | None = None) -> Path:
    """Replays a SCARA run in Meshcat (one frame per control sample) and writes standalone HTML."""
    if result.joint_positions is None:
        raise ValueError("the 3D view is for SCARA runs (robot: scara_kinematic or scara_dynamic)")
    meshcat = meshcat or Meshcat(MeshcatParams(host="localhost"))
    builder = DiagramBuilder()
    plant, scene_graph = scara.make_scara_plant(
        0.0, builder=builder, before_finalize=lambda p: _add_target(p, result)
    )
    AddFrameTriadIllustration(
        scene_graph=scene_graph,
        frame=plant.GetFrameByName(scara.HEAD_FRAME),
        length=0.08,
        radius=0.003,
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml())
    return path
