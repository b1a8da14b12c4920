"""Comparisons of Jacobian choices and the reproduction of the paper's simulation (section 3).

``reproduce`` runs the paper's two simulation cases with every Jacobian choice, draws the Fig. 5
analogue, and writes ``report.md`` and ``reproduce.json``: what the paper claims beside what the
model shows, with the numbers, plus two checks of how robust the answer is (larger initial errors;
the other reading of the initial error's sign) and the linearisation at the goal.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs import geometry
from drake_ibvs.conventions import JacobianKind, Status
from drake_ibvs.reporting.plotting import plot_comparison
from drake_ibvs.reporting.records import write_run
from drake_ibvs.scenarios import Scenario, load_scenario
from drake_ibvs.simulation import Result, simulate
from drake_ibvs.stability.linearization import linearize

PAPER_CASES = ("paper-case1", "paper-case2")


def _error(translation, rpy_deg) -> RigidTransform:
    return RigidTransform(RollPitchYaw(np.radians(rpy_deg)), translation)


# One-dimensional sweeps of case 2's initial error: (key, title, values, value -> X_err).
SWEEPS = (
    (
        "error_scale",
        "Case 2's error scaled (translation and angles times k)",
        (1.0, 1.5, 2.0, 2.5, 3.0),
        lambda k: _error([-0.15 * k, -0.15 * k, -0.45 * k], [20 * k, 20 * k, 20 * k]),
    ),
    (
        "retreat_m",
        "Retreat along the optical axis (m), case 2's lateral error and angles",
        (0.45, 1.0, 2.0, 3.0, 4.0, 6.0),
        lambda dz: _error([-0.15, -0.15, -dz], [20, 20, 20]),
    ),
    (
        "optical_axis_rotation_deg",
        "Rotation about the optical axis only (deg)",
        (90.0, 120.0, 135.0, 150.0, 165.0, 175.0, 180.0),
        lambda yaw: _error([0.0, 0.0, 0.0], [0.0, 0.0, yaw]),
    ),
)


def run_all_jacobians(scenario: Scenario) -> list:
    """One run per Jacobian choice, in ``JacobianKind`` order."""
    return [simulate(scenario.with_jacobian(kind)) for kind in JacobianKind]


def run_metrics(result: Result) -> dict:
    """Figures of merit of one run, beyond its summary."""
    e = result.error_norms / max(result.initial_error_norm, 1e-300)
    below = np.nonzero(e <= 0.01)[0]
    p_WP = result.X_WO.multiply(result.scenario.p_OP.T).T
    depths = np.array([geometry.points_in_camera(x, p_WP)[:, 2].min() for x in result.x_WC])
    path = np.sum(np.linalg.norm(np.diff(result.p_OC, axis=0), axis=1))
    return {
        "time_to_1_percent": float(result.times[below[0]]) if below.size else None,
        "peak_error_ratio": float(e.max()),
        "min_point_depth": float(depths.min()),
        "camera_path_length": float(path),
        "straight_line_distance": float(np.linalg.norm(result.p_OC[-1] - result.p_OC[0])),
    }


def scaled_error(scenario: Scenario, scale: float, sign: float = 1.0) -> Scenario:
    """The scenario with its initial error's translation (times sign) and angles scaled."""
    X_err = scenario.initial_error.GetDeterministicValue()
    rpy = RollPitchYaw(X_err.rotation()).vector()
    return scenario.with_initial_error(
        RigidTransform(RollPitchYaw(scale * rpy), sign * scale * X_err.translation())
    )


def _fmt(value, spec=".3g"):
    return "n/a" if value is None else format(value, spec)


def _run_row(result: Result, metrics: dict) -> str:
    return (
        f"| `{result.jacobian}` | **{result.status.label}** | {result.steps} | "
        f"{result.initial_error_norm * 1e3:.3f} | {result.final_error_norm * 1e3:.3g} | "
        f"{_fmt(metrics['time_to_1_percent'])} | {metrics['peak_error_ratio']:.3g} | "
        f"{metrics['min_point_depth']:.3f} | {metrics['camera_path_length']:.3f} |"
    )


RUN_TABLE_HEADER = (
    "| Jacobian | status | steps | initial error (mm) | final error (mm) | t to 1 % (s) | "
    "peak error / initial | min point depth (m) | camera path (m) |\n"
    "|---|---|---|---|---|---|---|---|---|"
)


def reproduce(out_dir: Path, progress=print) -> dict:
    """Runs the paper's simulation cases and writes figures, ``report.md`` and ``reproduce.json``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = {
        "cases": {},
        "error_sweeps": {},
        "sign_flipped_reading": {},
        "linearization_at_goal": {},
    }
    sections = []
    for name in PAPER_CASES:
        scenario = load_scenario(name)
        progress(f"{name}: running {len(JacobianKind)} Jacobian choices")
        results = run_all_jacobians(scenario)
        figures = plot_comparison(results, out_dir, name)
        case = {}
        rows = []
        for result in results:
            metrics = run_metrics(result)
            summary = write_run(result, out_dir / f"{name}-{result.jacobian}")
            case[result.jacobian] = {**summary, **metrics}
            rows.append(_run_row(result, metrics))
        data["cases"][name] = case
        sections.append(
            f"### {name}\n\n{scenario.description}.\n\n{RUN_TABLE_HEADER}\n"
            + "\n".join(rows)
            + "\n\n"
            + "\n".join(f"![{f.stem}]({f.name})" for f in figures)
            + "\n"
        )

    # How far from the paper's case 2 does each method keep converging?
    case2 = load_scenario("paper-case2")
    sweep_tables = []
    for key, title, values, make_error in SWEEPS:
        progress(f"paper-case2: sweep of {key}")
        table = {}
        for kind in JacobianKind:
            table[kind.value] = {
                f"{v:g}": simulate(
                    case2.with_initial_error(make_error(v)).with_jacobian(kind)
                ).status.label
                for v in values
            }
        data["error_sweeps"][key] = table
        header = (
            f"| Jacobian | {' | '.join(f'{v:g}' for v in values)} |\n|---|{'---|' * len(values)}"
        )
        rows = [
            f"| `{kind}` | " + " | ".join(statuses.values()) + " |"
            for kind, statuses in table.items()
        ]
        sweep_tables.append(f"#### {title}\n\n{header}\n" + "\n".join(rows) + "\n")

    # The other reading of the paper's "initial error": the object moved by it in the camera frame,
    # i.e. the camera moved by its opposite (X_err's translation negated).
    progress("paper-case2: the sign-flipped reading of the initial error")
    flipped_rows = []
    flipped = scaled_error(case2, 1.0, sign=-1.0)
    for result in run_all_jacobians(flipped):
        metrics = run_metrics(result)
        data["sign_flipped_reading"][result.jacobian] = {**result.summary(), **metrics}
        flipped_rows.append(_run_row(result, metrics))

    for kind in (JacobianKind.STEREO, JacobianKind.MONO_DESIRED):
        linear = linearize(case2.with_jacobian(kind))
        eig = np.sort_complex(linear.eigenvalues)
        data["linearization_at_goal"][kind.value] = {
            "eigenvalues": [[float(z.real), float(z.imag)] for z in eig],
            "spectral_radius": linear.spectral_radius,
            "method": linear.method,
        }

    experiment_section = _experiment(data, out_dir, progress)

    verdict = _verdict(data)
    data["verdict"] = verdict
    report = _report_markdown(sections, sweep_tables, flipped_rows, data, verdict)
    report += experiment_section
    (out_dir / "report.md").write_text(report)
    (out_dir / "reproduce.json").write_text(json.dumps(data, indent=2) + "\n")
    return data


def _experiment(data, out_dir: Path, progress) -> str:
    """The paper's experiment (Fig. 6): the SCARA, on geometric features and on rendered images,
    exactly calibrated and not."""
    experiment = load_scenario("paper-experiment")
    progress("paper-experiment: every Jacobian choice on the dynamic SCARA")
    results = run_all_jacobians(experiment)
    progress("paper-experiment: on rendered images (stereo)")
    rendered = simulate(load_scenario("paper-experiment-rendered"))
    calibration = dataclasses.replace(
        experiment.calibration,
        focal_length=experiment.camera.focal_length * 1.15,
        baseline=experiment.camera.baseline * 0.85,
        head_mounting_error=Transform(
            translation=[0.004, -0.003, 0.002], rotation=Rotation(RollPitchYaw(0.0, 0.0, 0.05))
        ),
    )
    progress("paper-experiment: with calibration errors (stereo)")
    miscalibrated = simulate(dataclasses.replace(experiment, calibration=calibration))
    figures = plot_comparison(results, out_dir, "paper-experiment")
    figures += plot_comparison([rendered], out_dir, "paper-experiment-rendered")
    rows, table = [], {}
    labelled = [(f"geometric, `{r.jacobian}`", r) for r in results]
    labelled += [("rendered images, `stereo`", rendered)]
    labelled += [
        ("geometric, `stereo`, f x 1.15, d x 0.85, head 5 mm / 2.9 deg off", miscalibrated)
    ]
    for label, result in labelled:
        metrics = run_metrics(result)
        table[label] = {**result.summary(), **metrics}
        rows.append(
            f"| {label} | **{result.status.label}** | {result.initial_error_norm * 1e3:.3f} | "
            f"{result.final_error_norm * 1e3:.3g} | {_fmt(metrics['time_to_1_percent'])} | "
            f"{np.linalg.norm(result.p_OC[-1] - [0, 0, -0.5]) * 1e3:.3g} | {result.joint_limit_hits} |"
        )
    data["experiment"] = table
    return (
        "\n## The experiment (section 3, Fig. 6)\n\n"
        "The SCARA (`models/scara.urdf`, the 1 ms dynamic plant with its velocity servo), three discs "
        "of radius 20 mm on an 87 mm triangle, desired (0, 0, 500) mm, initial error (50, 50, 50) mm. "
        "The paper reports that the arm converges although the head was not precisely calibrated.\n\n"
        "| run | status | initial error (mm) | final error (mm) | t to 1 % (s) | final position error (mm) | joint-limit hits |\n"
        "|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
        "On images the features settle at a sub-pixel floor (rasterised discs): the rendered scenario's "
        "convergence tolerance is 1e-3 of the initial error.\n\n"
        + "\n".join(f"![{f.stem}]({f.name})" for f in figures)
        + "\n"
    )


def _verdict(data) -> dict:
    case2 = data["cases"]["paper-case2"]
    mono_ok = case2["mono_desired"]["status"] == Status.CONVERGED.label
    stereo_ok = case2["stereo"]["status"] == Status.CONVERGED.label
    return {
        "claim": "paper-case2: the monocular loop (Jacobian fixed at the desired location) diverges, "
        "the stereo loop converges",
        "stereo_converges": stereo_ok,
        "mono_desired_diverges": not mono_ok,
        "reproduced": stereo_ok and not mono_ok,
    }


def _where_they_differ(sweeps) -> str:
    """Sentences naming the sweep values where mono_desired and stereo end differently."""
    lines = []
    for key, title, _, _ in SWEEPS:
        table = sweeps[key]
        diff = [v for v in table["stereo"] if table["stereo"][v] != table["mono_desired"][v]]
        if diff:
            lines.append(
                f"- {title}: `stereo` and `mono_desired` end differently at "
                + ", ".join(
                    f"{v} (stereo `{table['stereo'][v]}`, mono_desired "
                    f"`{table['mono_desired'][v]}`)"
                    for v in diff
                )
                + "."
            )
        else:
            lines.append(f"- {title}: `stereo` and `mono_desired` end alike at every value.")
    return "\n".join(lines)


def _report_markdown(sections, sweep_tables, flipped_rows, data, verdict) -> str:
    case2 = data["cases"]["paper-case2"]
    mono, stereo = case2["mono_desired"], case2["stereo"]
    if verdict["reproduced"]:
        finding = (
            f"**Reproduced.** In case 2 the monocular loop ends `{mono['status']}` and the stereo "
            f"loop `{stereo['status']}`."
        )
    else:
        finding = (
            f"**Not reproduced.** In case 2 the monocular loop with the Jacobian fixed at the "
            f"desired location ends `{mono['status']}` (final error {mono['final_error_norm'] * 1e3:.3g} mm "
            f"from {mono['initial_error_norm'] * 1e3:.3g} mm), and the stereo loop ends "
            f"`{stereo['status']}` (final error {stereo['final_error_norm'] * 1e3:.3g} mm). The paper's "
            "Fig. 5 is not available (only its text), so its plotted divergence cannot be compared; "
            "nothing in this model was tuned to force either outcome."
        )
    lin = data["linearization_at_goal"]
    lin_text = ", ".join(
        f"`{k}`: spectral radius {v['spectral_radius']:.6f} ({v['method']})" for k, v in lin.items()
    )
    where = _where_they_differ(data["error_sweeps"])
    return f"""# Reproduction of the paper's simulation (section 3)

Model: free-flying stereo head (the paper's 6-DoF simulation), f = 16 mm, d = 130 mm, T = 50 ms,
lambda = 1, desired object position (100, 100, 500) mm in the head frame, zero rotation, unbounded
image plane. The initial pose follows the project convention `X_OC_initial = X_OC_desired * X_err`
(the camera moved by the error, in the desired camera frame; rotation as RollPitchYaw, degrees).
Error norms are ||s - s*|| on the metric image plane (4n features for stereo, 2n for monocular).

## The paper's claim and what the simulation shows

Claim: {verdict["claim"]} (paper, section 3, Fig. 5).

{finding}

{"".join(sections)}
## How robust is that answer?

### One-dimensional sweeps of the initial error (outcome of each run)

`max_time` means still converging at the end of the 20 s run (the error shrank, but not to 1e-6 of
its initial value). Maps over two-dimensional slices, basins and the eq. 18 condition: `drake-ibvs analyse`.

{chr(10).join(sweep_tables)}
{where}

### The other reading of "initial error" (case 2, translation negated)

If the paper's error moved the object in the camera frame instead of the camera, the camera would
start 50 mm from the target's plane instead of 950 mm. With the 20 deg rotations a corner of the
square is then behind the camera before the first command: that reading is not a feasible start,
which supports the project convention.

{RUN_TABLE_HEADER}
{chr(10).join(flipped_rows)}

### Linearisation at the goal

At the goal the monocular-desired and the stereo Jacobians are both exact, so the local behaviour
coincides: {lin_text}; the eigenvalues are 1 - lambda T = 0.95 (six, the pose) and 0 (the
quaternion's norm, renormalised by the plant). The methods differ only away from the goal: a local
analysis cannot tell them apart, only the nonlinear runs above can.

## Files

`<case>-<jacobian>/summary.json` and `trajectory.csv` per run; `<case>_errors.png` (the Fig. 5
analogue: feature errors in x and y against time, every Jacobian choice, the left and right images
for stereo) and `<case>_image_trajectories.png`; `reproduce.json` (all figures above).
"""
