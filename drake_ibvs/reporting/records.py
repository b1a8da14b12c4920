"""A run's files: ``scenario.yaml`` (what ran), ``trajectory.csv`` (one row per control sample)
and ``summary.json`` (written last: its presence marks a complete run).

``trajectory.csv`` columns: ``t``; ``p_OC_x, p_OC_y, p_OC_z`` (camera position in the object
frame, m); ``rpy_OC_roll, rpy_OC_pitch, rpy_OC_yaw`` (R_OC as Drake's RollPitchYaw, rad);
``v_x, v_y, v_z, w_x, w_y, w_z`` (the twist commanded at t_k, in C, m/s and rad/s);
``error_norm`` (||s - s*||, m on the image plane); then the features (m): ``Lx_i, Rx_i, Ly_i,
Ry_i`` for stereo, ``x_i, y_i`` for monocular runs (i from 1); for a SCARA, then
``q_0..q_3`` (joint positions at t_k; rad, m for the quill) and ``qdot_cmd_0..qdot_cmd_3`` (the
joint velocity command computed at t_k). The row for t_k holds the pose at t_k and the twist
computed from it.
"""

import csv
import io
import json
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from drake_ibvs import files
from drake_ibvs.results import Result, versions

POSE_COLUMNS = ["p_OC_x", "p_OC_y", "p_OC_z", "rpy_OC_roll", "rpy_OC_pitch", "rpy_OC_yaw"]
TWIST_COLUMNS = ["v_x", "v_y", "v_z", "w_x", "w_y", "w_z"]


def feature_columns(result: Result) -> list:
    n = len(result.scenario.p_OP)
    names = ("Lx", "Rx", "Ly", "Ry") if result.scenario.jacobian_kind.is_stereo else ("x", "y")
    return [f"{name}_{i + 1}" for i in range(n) for name in names]


def trajectory_table(result: Result):
    """(column names, rows as an array) of ``trajectory.csv``."""
    columns = ["t", *POSE_COLUMNS, *TWIST_COLUMNS, "error_norm", *feature_columns(result)]
    blocks = [result.times, result.p_OC, result.rpy_OC, result.twists, result.error_norms]
    blocks.append(result.features)
    if result.joint_positions is not None:
        columns += [f"q_{i}" for i in range(4)] + [f"qdot_cmd_{i}" for i in range(4)]
        blocks += [result.joint_positions, result.joint_velocity_commands]
    return columns, np.column_stack(blocks)


def write_atomically(path: Path, write) -> Path:
    """Calls ``write(temporary)`` to write a file under a fresh temporary name in path's folder
    (its suffix kept, for writers that choose the format by it), syncs it to disk and renames it
    to ``path``: a reader (or a full disk) never sees a cut file under the real name. An existing
    ``path`` that is not a regular file (a symbolic link, a FIFO) is refused, never followed. On
    failure the temporary file is removed and the OSError names ``path``
    (``drake_ibvs.files.write_atomically``)."""
    return files.write_atomically(path, write)


def write_text_atomically(path: Path, text: str) -> Path:
    """Writes a UTF-8 text file atomically (``write_atomically``)."""
    return files.write_text_atomically(path, text)


def write_trajectory_csv(result: Result, path: Path) -> Path:
    columns, table = trajectory_table(result)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows([[repr(float(v)) for v in row] for row in table])
    return write_text_atomically(path, buffer.getvalue())


def _plain(value):
    """A numpy scalar or array in a summary (a scenario built with ``np.float32`` values, which
    ``validate`` accepts) as the Python number or list JSON writes."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


def write_summary_json(summary: dict, path: Path) -> Path:
    # allow_nan=False: a non-finite number is a bug to report, never "Infinity" in a JSON file.
    text = json.dumps(summary, indent=2, allow_nan=False, default=_plain)
    return write_text_atomically(path, text + "\n")


def write_scenario_yaml(scenario, path: Path) -> Path:
    """The fully resolved scenario (defaults filled in), which ``drake-ibvs simulate PATH``
    re-runs."""
    header = (
        f"# The scenario of this run, every default filled in (drake-ibvs {versions()['drake_ibvs']}, "
        f"Drake {versions()['drake']}).\n# Re-run: drake-ibvs simulate {Path(path).name}\n"
    )
    return write_text_atomically(path, header + yaml_dump_typed(scenario))


def write_run(result: Result, out_dir: Path, extra_files=()) -> dict:
    """Writes ``scenario.yaml``, ``trajectory.csv`` and, last (it marks a complete run),
    ``summary.json`` into out_dir; returns the summary.

    Args:
        extra_files: names of other files of this run in out_dir (figures), listed in the
            summary's ``files``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = result.summary()
    summary["files"] = ["scenario.yaml", "trajectory.csv", *extra_files, "summary.json"]
    write_scenario_yaml(result.scenario, out_dir / "scenario.yaml")
    write_trajectory_csv(result, out_dir / "trajectory.csv")
    write_summary_json(summary, out_dir / "summary.json")
    return summary
