"""``report.md`` of the reproduction: ``render_markdown(findings)``, every verdict and every sentence
about an outcome computed from a ``ReproductionFindings`` (``reporting.reproduction_findings``)
alone."""

from pathlib import Path

import numpy as np

from drake_ibvs.reporting.reproduction_findings import (
    EIGENVALUE_TOLERANCE,
    GOAL_POSITION_TOLERANCE,
    ErrorSweepFindings,
    ExperimentFindings,
    GoalLinearizationFindings,
    ReadingFindings,
    RealismFindings,
    ReproductionFindings,
    RunFindings,
)


def _fmt(value, spec=".3g"):
    return "n/a" if value is None else format(value, spec)


def _mm(vector) -> str:
    return "(" + ", ".join(f"{v * 1e3:.4g}" for v in vector) + ") mm"


def _deg(vector) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in vector) + ") deg"


def _complex(z: complex) -> str:
    return f"{z.real:.4g}" if abs(z.imag) < EIGENVALUE_TOLERANCE else f"{z:.4g}"


RUN_TABLE_HEADER = (
    "| Jacobian | status | steps | initial error (mm) | final error (mm) | t to 1 % (s) | "
    "peak error / initial | min point depth (m) | camera path (m) |\n"
    "|---|---|---|---|---|---|---|---|---|"
)


def _run_row(run: RunFindings) -> str:
    s, m = run.summary, run.metrics
    return (
        f"| `{run.jacobian}` | **{run.status}** | {s['steps']} | "
        f"{s['initial_error_norm'] * 1e3:.3f} | {s['final_error_norm'] * 1e3:.3g} | "
        f"{_fmt(m['time_to_1_percent'])} | {m['peak_error_ratio']:.3g} | "
        f"{m['min_point_depth']:.3f} | {m['camera_path_length']:.3f} |"
    )


def _model_text(model: dict) -> str:
    sensor = model["sensor"]
    image = (
        "unbounded image plane"
        if sensor is None
        else f"{sensor['width']} x {sensor['height']} px sensor ({sensor['pixel_size'] * 1e6:g} um)"
    )
    rotation = (
        "zero rotation"
        if np.allclose(model["desired_rpy_deg"], 0.0)
        else f"rotation {_deg(model['desired_rpy_deg'])}"
    )
    latency = "" if not model["latency"] else f", latency {model['latency'] * 1e3:g} ms"
    return (
        f"Model: free-flying stereo head (the paper's 6-DoF simulation), "
        f"f = {model['focal_length'] * 1e3:g} mm, d = {model['baseline'] * 1e3:g} mm, "
        f"T = {model['period'] * 1e3:g} ms, lambda = {model['gain']:g} 1/s{latency}, desired object "
        f"position {_mm(model['desired_translation'])} in the head frame, {rotation}, {image}."
    )


def _override_text(model: dict) -> str:
    if model.get("duration_override") is None:
        return ""
    return (
        f" **Smoke run:** every run lasts {model['duration_override']:g} s instead of its "
        "scenario's duration, so the outcomes below are not the paper's."
    )


def _case2_finding(findings: ReproductionFindings) -> str:
    verdict = findings.verdict()
    case2 = findings.case("paper-case2")
    mono, stereo = case2.run("mono_desired"), case2.run("stereo")

    def outcome(run):
        s = run.summary
        return (
            f"ends `{run.status}` after {s['steps']} steps (final error "
            f"{s['final_error_norm'] * 1e3:.3g} mm from {s['initial_error_norm'] * 1e3:.3g} mm)"
        )

    head = "**Reproduced.**" if verdict["reproduced"] else "**Not reproduced.**"
    text = (
        f"{head} In case 2 the monocular loop with the Jacobian fixed at the desired location "
        f"{outcome(mono)}, and the stereo loop {outcome(stereo)}."
    )
    if not verdict["reproduced"]:
        missing = []
        if not verdict["mono_desired_diverges"]:
            missing.append("the monocular loop does not fail")
        if not verdict["stereo_converges"]:
            missing.append("the stereo loop does not converge")
        text += f" What the claim needs and the run does not show: {' and '.join(missing)}."
    return (
        text + " The paper's Fig. 5 is not available (only its text), so its plotted divergence "
        "cannot be compared; nothing in this model was tuned to force either outcome."
    )


def _where_they_differ(sweeps: list) -> str:
    """Sentences naming the sweep values where mono_desired and stereo end differently."""
    lines = []
    for sweep in sweeps:
        diff = sweep.differences()
        if diff:
            lines.append(
                f"- {sweep.title}: `stereo` and `mono_desired` end differently at "
                + ", ".join(
                    f"{v} (stereo `{sweep.statuses['stereo'][v]}`, mono_desired "
                    f"`{sweep.statuses['mono_desired'][v]}`)"
                    for v in diff
                )
                + "."
            )
        else:
            lines.append(f"- {sweep.title}: `stereo` and `mono_desired` end alike at every value.")
    return "\n".join(lines)


def _sweep_table(sweep: ErrorSweepFindings) -> str:
    labels = [f"{v:g}" for v in sweep.values]
    header = f"| Jacobian | {' | '.join(labels)} |\n|---|{'---|' * len(labels)}"
    rows = [
        f"| `{kind}` | " + " | ".join(statuses[v] for v in labels) + " |"
        for kind, statuses in sweep.statuses.items()
    ]
    return f"#### {sweep.title}\n\n{header}\n" + "\n".join(rows) + "\n"


def _sign_flipped_text(reading: ReadingFindings) -> str:
    text = (
        "If the paper's error moved the object in the camera frame instead of the camera, the "
        f"camera would start {reading.flipped_distance * 1e3:.0f} mm from the target's plane "
        f"instead of {reading.convention_distance * 1e3:.0f} mm; the nearest target point would "
        f"be at depth {reading.flipped_min_depth * 1e3:.3g} mm instead of "
        f"{reading.convention_min_depth * 1e3:.3g} mm. "
    )
    statuses = sorted({r.status for r in reading.runs})
    if not reading.feasible:
        text += (
            "A target point is then behind the camera (nearer than "
            f"{reading.min_depth * 1e3:g} mm) before the first command: that reading is not a "
            "feasible start, which supports the project convention"
        )
    else:
        text += (
            "Every target point is in front of the camera at the start, so the reading is feasible"
        )
    return text + f" (the runs end: {', '.join(f'`{s}`' for s in statuses)})."


def _linearization_text(lin: GoalLinearizationFindings) -> str:
    listed = ", ".join(
        f"`{k}`: spectral radius {v['spectral_radius']:.6f} ({v['method']})"
        for k, v in lin.by_jacobian.items()
    )
    first = next(iter(lin.by_jacobian))
    at_pose, others = lin.split(first)
    spectrum = f"1 - lambda T = {lin.pose_eigenvalue:.6g} ({at_pose} of them)"
    if others:
        spectrum += " and " + ", ".join(_complex(z) for z in others)
    if lin.coincide():
        return (
            "At the goal the monocular-desired and the stereo Jacobians are both exact, and the "
            f"linearisations coincide (eigenvalues within {lin.max_difference():.1e}): {listed}; "
            f"the eigenvalues are {spectrum} (the free camera's pose has six, and the "
            "quaternion's norm, renormalised by the plant, gives 0). The methods differ only away "
            "from the goal: a local analysis cannot tell them apart, only the nonlinear runs "
            "above can."
        )
    return (
        f"At the goal the linearisations differ (eigenvalues up to {lin.max_difference():.3g} "
        f"apart): {listed}; `{first}` has {spectrum}. The local behaviour already tells the "
        "methods apart."
    )


def _experiment_text(e: ExperimentFindings) -> str:
    lo, hi = e.point_spacing
    spacing = (
        f"{lo * 1e3:.3g} mm apart"
        if hi - lo < 1e-3 * hi
        else f"{lo * 1e3:.3g} to {hi * 1e3:.3g} mm apart"
    )
    rows = []
    for run in e.runs:
        s, m = run.summary, run.metrics
        rows.append(
            f"| {run.label} | **{run.status}** | {s['initial_error_norm'] * 1e3:.3f} | "
            f"{s['final_error_norm'] * 1e3:.3g} | {_fmt(m['time_to_1_percent'])} | "
            f"{m['final_position_error'] * 1e3:.3g} | {s.get('joint_limit_hits', 0)} |"
        )
    verdict = e.verdict()
    geometric = [r for r in e.runs if r.label.startswith("geometric, `") and r.label.endswith("`")]
    converged = [r.jacobian for r in geometric if r.converged]
    if len(converged) == len(geometric):
        geometric_text = (
            f"All {len(geometric)} Jacobian choices converge on the geometric features."
        )
    else:
        geometric_text = (
            f"On the geometric features {len(converged)} of {len(geometric)} Jacobian choices "
            "converge"
            + (f" ({', '.join(f'`{k}`' for k in converged)})" if converged else "")
            + "; the others end "
            + ", ".join(f"`{r.jacobian}` `{r.status}`" for r in geometric if not r.converged)
            + "."
        )
    rendered = e.run(e.rendered_label)
    rendered_text = (
        f"On rendered images the stereo run ends `{rendered.status}`"
        f" with a final error of {rendered.summary['final_error_norm'] * 1e3:.3g} mm on the image "
        "plane"
    )
    if e.rendered_pixel_size:
        pixels = rendered.summary["final_error_norm"] / e.rendered_pixel_size
        rendered_text += f" ({pixels:.3g} px, the norm over all features)"
    rendered_text += (
        f"; the rendered scenario's convergence tolerance is {e.rendered_convergence_tolerance:g} "
        "of the initial error (rasterised discs leave a floor)."
    )
    mis = e.run(e.miscalibrated_label)
    # "Confirmed", not "Reproduced": the report's "Reproduced" is case 2's verdict alone.
    head = "**Confirmed.**" if verdict["confirmed"] else "**Not confirmed.**"
    claim_text = (
        f"{head} With f x {e.miscalibration['focal_factor']:g}, d x "
        f"{e.miscalibration['baseline_factor']:g} and the head mounted "
        f"{e.miscalibration['mounting_mm']:.0f} mm / {e.miscalibration['mounting_deg']:.2g} deg "
        f"off, the stereo loop ends `{mis.status}`, its camera "
        f"{verdict['final_position_error'] * 1e3:.3g} mm from the taught goal position "
        f"(at most {GOAL_POSITION_TOLERANCE * 1e3:g} mm counts as reaching it)."
    )
    return (
        "\n## The experiment (section 3, Fig. 6)\n\n"
        f"The SCARA (`models/scara.urdf`, robot `{e.robot}`; each command acts "
        f"{e.latency * 1e3:g} ms after the images it comes from), {e.num_points} discs of radius "
        f"{e.disc_radius * 1e3:g} mm, centres {spacing}, desired object position "
        f"{_mm(e.desired_translation)} in the head frame, initial error "
        f"{_mm(e.initial_error_translation)}, {_deg(e.initial_error_rpy_deg)}. "
        "The paper reports that the arm converges although the head was not precisely "
        f"calibrated.\n\n{claim_text}\n\n"
        "| run | status | initial error (mm) | final error (mm) | t to 1 % (s) | "
        "final position error (mm) | joint-limit hits |\n"
        "|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
        f"{geometric_text} {rendered_text}\n\n"
        + "\n".join(f"![{Path(f).stem}]({f})" for f in e.figures)
        + "\n"
    )


def render_markdown(findings: ReproductionFindings) -> str:
    """``report.md``: computed from the findings alone (no run, no file)."""
    verdict = findings.verdict()
    model = findings.model
    sections = []
    for case in findings.cases:
        sections.append(
            f"### {case.name}\n\n{case.description}.\n\n{RUN_TABLE_HEADER}\n"
            + "\n".join(_run_row(r) for r in case.runs)
            + "\n\n"
            + "\n".join(f"![{Path(f).stem}]({f})" for f in case.figures)
            + "\n"
        )
    sweep_tables = "\n".join(_sweep_table(s) for s in findings.error_sweeps)
    flipped_rows = "\n".join(_run_row(r) for r in findings.sign_flipped.runs)
    return f"""# Reproduction of the paper's simulation (section 3)

{_model_text(model)}{_override_text(model)}
The initial pose follows the project convention `X_OC_initial = X_OC_desired * X_err`
(the camera moved by the error, in the desired camera frame; rotation as RollPitchYaw, degrees).
Error norms are ||s - s*|| on the metric image plane (4n features for stereo, 2n for monocular).

## The paper's claim and what the simulation shows

Claim: {verdict["claim"]} (paper, section 3, Fig. 5).

{_case2_finding(findings)}

{"".join(sections)}
## How robust is that answer?

### One-dimensional sweeps of the initial error (outcome of each run)

`converging` means still on its way at the end of the {model["duration"]:g} s run, at a steady rate
(the error shrank, but not yet to {model["convergence_tolerance"]:g} of its initial value; its
`time_to_tolerance` is extrapolated), `stalled` that it made no steady progress. Maps over two-dimensional
slices, basins and the eq. 18 condition: `drake-ibvs analyse`.

{sweep_tables}
{_where_they_differ(findings.error_sweeps)}

### The other reading of "initial error" (case 2, translation negated)

{_sign_flipped_text(findings.sign_flipped)}

{RUN_TABLE_HEADER}
{flipped_rows}

### Linearisation at the goal

{_linearization_text(findings.linearization)}
{_experiment_text(findings.experiment)}
{_realism_text(findings.realism)}
## Files

`<case>-<jacobian>/summary.json` and `trajectory.csv` per run; `<case>_errors.png` (the Fig. 5
analogue: feature errors in x and y against time, every Jacobian choice, the left and right images
for stereo), `<case>_image_trajectories.png` and `<case>_error_norms.png` (the log error norms of
every run in one panel; `.svg` or `.pdf` with `--format`); `reproduce.json` (all figures above).
"""


def _realism_text(realism: RealismFindings | None) -> str:
    """The "noise and the paper's timing" section: a table and computed sentences."""
    if realism is None:
        return ""
    rows = []
    for name, by_condition in realism.runs.items():
        for label, by_kind in by_condition.items():
            for kind, run in by_kind.items():
                steady = run.summary["steady_state"]
                rows.append(
                    f"| {name} | {label} | `{kind}` | **{run.status}** | "
                    f"{_fmt(run.summary['time_to_tolerance'])} | "
                    f"{steady['position_error']['rms'] * 1e3:.3g} | "
                    f"{steady['true_error_norm']['rms'] * 1e6:.3g} |"
                )
    reproduced = realism.case2_reproduced()
    held = [label for label, ok in reproduced.items() if ok]
    case2 = (
        "Case 2's claim (mono_desired diverges, stereo converges) holds under "
        + (", ".join(held) if held else "none of these conditions")
        + f" ({len(held)} of {len(reproduced)})."
    )
    converges = realism.experiment_converges()
    failing = [label for label, ok in converges.items() if not ok]
    experiment = (
        "The experiment's stereo loop converges under every condition."
        if not failing
        else "The experiment's stereo loop does not converge with " + ", ".join(failing) + "."
    )
    noisy = [c["label"] for c in realism.conditions if c["noise_std"] > 0]
    case2_runs = realism.runs["paper-case2"]

    def rest(kind):
        errors = [
            case2_runs[label][kind].summary["steady_state"]["position_error"] for label in noisy
        ]
        low = f"{min(e['rms'] for e in errors) * 1e3:.3g}"
        high = f"{max(e['rms'] for e in errors) * 1e3:.3g}"
        return f"`{kind}` {low}" + ("" if high == low else f" to {high}")

    kinds = list(next(iter(case2_runs.values())))
    noise_effect = (
        "With noise the runs are judged at the noise floor (3 sigma sqrt(nf)); at rest, case 2's "
        "camera stays " + ", ".join(rest(kind) for kind in kinds) + " mm (RMS) from its goal."
    )
    return (
        f"""
## Noise and the paper's timing

The cases and the experiment again, with Gaussian noise of {realism.noise_std * 1e6:g} um on each
image coordinate (one 10 um pixel), the paper's latency of {realism.latency * 1e3:g} ms (16 ms
capture, 1 ms centroids, 3 ms command, 16 ms to the robot controller: the command from the image
at t_k acts from t_k + {realism.latency * 1e3:g} ms), and both. `mono_estimated` estimates its
depths from the one noisy image (no oracle). Steady state: the last quarter of the run (or from the
sample it converged at, if later); position error of the camera from its goal, true image error
(the noise-free features).

{case2} {experiment} {noise_effect}

| scenario | condition | Jacobian | status | time to tolerance (s) | steady position error RMS (mm) | steady true image error RMS (um) |
|---|---|---|---|---|---|---|
"""
        + "\n".join(rows)
        + "\n"
    )
