"""Target models: white discs on a dark board, as SDF, for the rendered cameras.

The discs are flat, double-sided meshes (``models/meshes/disc.obj``, unit radius, in the x-y plane,
``package://drake_ibvs/meshes/disc.obj`` to Drake's parsers: see ``drake_ibvs.paths``):
no side walls, so their image is the image of a circle. The model frame is the target frame O
(the discs' centres at ``p_OP``, z_O into the board); the board lies just behind the discs, so the
camera, on the -z_O side, sees the discs' fronts against it. ``models/targets/*.sdf`` are the
experiment's board and the paper's square targets, written by ``write_builtin_targets``.
"""

import math
from pathlib import Path

import numpy as np

from drake_ibvs.paths import MODELS_DIR, package_uri

DISC_MESH = MODELS_DIR / "meshes" / "disc.obj"
DISC_MESH_URI = package_uri("meshes/disc.obj")  # resolved by a parser from drake_ibvs.paths
TARGETS_DIR = MODELS_DIR / "targets"
BOARD_THICKNESS = 0.005  # m
DISC_OFFSET = 0.0005  # m: the discs in front of the board, against z-fighting
BOARD_MARGIN = 0.06  # m beyond the discs
DISC_COLOUR = (1.0, 1.0, 1.0, 1.0)
BOARD_COLOUR = (0.08, 0.08, 0.09, 1.0)


def disc_mesh_obj(segments: int = 256) -> str:
    """An OBJ of the unit disc in the x-y plane, both faces (fan triangulation)."""
    lines = [
        "# Unit disc in the x-y plane, double-sided (drake_ibvs.targets.disc_mesh_obj)",
        "v 0 0 0",
    ]
    for k in range(segments):
        a = 2 * math.pi * k / segments
        lines.append(f"v {math.cos(a):.9f} {math.sin(a):.9f} 0")
    lines += ["vn 0 0 1", "vn 0 0 -1"]
    for k in range(segments):
        i, j = 2 + k, 2 + (k + 1) % segments
        lines.append(f"f 1//1 {i}//1 {j}//1")  # counter-clockwise seen from +z
        lines.append(f"f 1//2 {j}//2 {i}//2")  # and from -z
    return "\n".join(lines) + "\n"


def target_sdf(points, disc_radius: float, name: str = "target", static: bool = True) -> str:
    """SDF of a target: one disc per point (p_OP, m), on a board behind them.

    The discs' mesh is ``package://drake_ibvs/meshes/disc.obj``: parse the text with a parser from
    ``drake_ibvs.paths.make_parser`` (or ``add_package``), which knows the package.

    ``static``: welded to the world at its model pose by the parser; otherwise the caller welds
    its frame (named ``name``) where the target is (``WeldFrames(world, frame, X_WO)``).
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    low, high = (
        p[:, :2].min(axis=0) - disc_radius - BOARD_MARGIN,
        p[:, :2].max(axis=0) + disc_radius + BOARD_MARGIN,
    )
    centre = 0.5 * (low + high)
    size = high - low
    z_board = p[:, 2].max() + DISC_OFFSET + 0.5 * BOARD_THICKNESS
    visuals = [
        f"""      <visual name="board">
        <pose>{centre[0]:.6f} {centre[1]:.6f} {z_board:.6f} 0 0 0</pose>
        <geometry><box><size>{size[0]:.6f} {size[1]:.6f} {BOARD_THICKNESS}</size></box></geometry>
        <material><diffuse>{" ".join(map(str, BOARD_COLOUR))}</diffuse></material>
      </visual>"""
    ]
    for i, (x, y, z) in enumerate(p):
        visuals.append(
            f"""      <visual name="disc_{i}">
        <pose>{x:.6f} {y:.6f} {z:.6f} 0 0 0</pose>
        <geometry><mesh><uri>{DISC_MESH_URI}</uri><scale>{disc_radius} {disc_radius} 1</scale></mesh></geometry>
        <material><diffuse>{" ".join(map(str, DISC_COLOUR))}</diffuse></material>
      </visual>"""
        )
    body = "\n".join(visuals)
    return f"""<?xml version="1.0"?>
<!-- Written by drake_ibvs.targets.target_sdf: {len(p)} discs of radius {disc_radius} m. -->
<sdf version="1.7">
  <model name="{name}">
    <static>{"true" if static else "false"}</static>
    <link name="{name}">
{body}
    </link>
  </model>
</sdf>
"""


def builtin_targets() -> dict:
    """name -> (points, disc radius): the experiment's board and the paper's squares."""
    r = 0.087 / math.sqrt(3.0)
    triangle = [[r * math.cos(a), r * math.sin(a), 0.0] for a in np.radians([90.0, 210.0, 330.0])]

    def square(side):
        h = side / 2
        return [[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]]

    return {
        "experiment_board": (triangle, 0.020),
        "square_200": (square(0.2), 0.020),
        "square_300": (square(0.3), 0.020),
    }


def write_builtin_targets(directory: Path = TARGETS_DIR) -> list:
    """Writes the disc mesh and the built-in target SDFs (the files committed in models/)."""
    DISC_MESH.parent.mkdir(parents=True, exist_ok=True)
    DISC_MESH.write_text(disc_mesh_obj())
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, (points, radius) in builtin_targets().items():
        path = directory / f"{name}.sdf"
        # A package:// URI: the file stays valid wherever the package is cloned or installed.
        path.write_text(target_sdf(points, radius, name))
        paths.append(path)
    return paths


if __name__ == "__main__":
    for written in write_builtin_targets():
        print(written)
