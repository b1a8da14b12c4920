"""``report.md`` of the stability analysis: ``render_markdown(findings)``, computed from an
``AnalysisFindings`` (``reporting.analysis_findings``) alone, and its sections' text."""

from pathlib import Path

import numpy as np

from drake_ibvs.conventions import Robot
from drake_ibvs.reporting.analysis_findings import (
    CONVERGED,
    PAPER_LATENCY_RATIO,
    AnalysisFindings,
    _failure_text,
    _gain_T_text,
    _ratio_key,
)
from drake_ibvs.reporting.certificate_report import certificate_lines
from drake_ibvs.stability import points_noise
from drake_ibvs.stability.sweep_spec import SLICES

# A servo pole "is" its prediction (or 1) when within this (the step map is exact, by AutoDiffXd).
POLE_TOLERANCE = 1e-6


def _closed_form_text(findings: AnalysisFindings) -> str:
    closed = findings.closed_forms["max_stable_gain_T"]
    exact_loops = {
        k: e for k, e in findings.loops.items() if e["robot"] != Robot.SCARA_DYNAMIC.value
    }
    deviations = [
        abs(e["max_stable_gain_T"][ratio] - closed[ratio])
        for e in exact_loops.values()
        for ratio in e["max_stable_gain_T"]
        if ratio in closed
    ]
    text = (
        "Closed forms for an exact Jacobian with latency tau (each mode's poles: the roots of "
        "z^2 - (1 - lambda (T - tau)) z + lambda tau; Jury): lambda T < T / tau, and also "
        "lambda T < 2 / (1 - 2 tau / T) when tau < T / 2; "
        f"{closed['0']:g} without latency, {closed['1']:g} at tau = T."
    )
    if deviations:
        worst = max(deviations)
        names = ", ".join(f"`{k}`" for k in exact_loops)
        # The bisection stops within its tolerance (1e-4, or 1e-3 with --quick) of the limit.
        tolerance = 1e-3 if findings.quick else 1e-4
        text += f" The single-rate loops ({names}), over {len(closed)} latencies, " + (
            f"match them to {worst:.1g} (the bisection's tolerance)."
            if worst <= tolerance
            else f"differ from them by up to {worst:.3g}."
        )
    for key, e in findings.loops.items():
        if key not in exact_loops:
            limit = e["max_stable_gain_T"]["0"]
            side = "above" if limit > closed["0"] else "below"
            text += (
                f" The dynamic SCARA (`{key}`) is stable up to lambda T = {limit:.4g} without "
                f"latency, {side} the kinematic closed form {closed['0']:g}."
            )
    return text


def _latency_lines(findings: AnalysisFindings) -> list:
    """The gain limit against tau / T: a table and what it shows (computed)."""
    closed = findings.closed_forms["max_stable_gain_T"]
    keys = list(findings.loops)
    lines = [
        "## Gain limit against latency",
        "",
        "The command from the image at t_k acts from t_k + tau (`controller.latency`). Largest "
        "stable lambda T at the goal:",
        "",
        "| tau / T | closed form | " + " | ".join(f"`{k}`" for k in keys) + " |",
        "|---" * (len(keys) + 2) + "|",
    ]
    for ratio, value in closed.items():
        cells = [
            f"{findings.loops[k]['max_stable_gain_T'][ratio]:.4f}"
            if ratio in findings.loops[k]["max_stable_gain_T"]
            else "n/a"
            for k in keys
        ]
        lines.append(f"| {ratio} | {value:.4f} | " + " | ".join(cells) + " |")
    peak = max(closed, key=closed.get)
    text = (
        f"Latency does not only lower the limit: the closed form rises from {closed['0']:g} "
        f"(tau = 0) to {closed[peak]:.4g} at tau / T = {peak} (where both Jury bounds bind) "
        f"and falls to {closed['1']:g} at tau = T."
        if closed[peak] > closed["0"]
        else f"The closed form is largest without latency ({closed['0']:g})."
    )
    paper = _ratio_key(PAPER_LATENCY_RATIO)
    if paper in closed:
        largest = max(e["gain_T"] for e in findings.loops.values())
        text += (
            f" At the paper's budget (36 ms of 50 ms, tau / T = {paper}) it is "
            f"{closed[paper]:.4g}, {closed[paper] / largest:.3g} times the largest lambda T "
            f"analysed ({largest:g})"
        )
        for key, e in findings.loops.items():
            if e["robot"] == Robot.SCARA_DYNAMIC.value and paper in e["max_stable_gain_T"]:
                text += f"; the dynamic SCARA (`{key}`) reaches {e['max_stable_gain_T'][paper]:.4g}"
        text += "."
    return lines + ["", text, ""]


def _servo_text(entry: dict) -> str:
    kv, h = entry["servo_velocity_gain"], entry["servo_time_step"]
    poles = [complex(re, im) for re, im in entry["servo_poles_1ms"]]
    predicted = entry.get("servo_poles_predicted", [1.0 - kv * h])
    at_servo = sum(any(abs(z - p) < POLE_TOLERANCE for p in predicted) for z in poles)
    at_one = sum(abs(z - 1.0) < POLE_TOLERANCE for z in poles)
    others = [
        z
        for z in poles
        if all(abs(z - p) >= POLE_TOLERANCE for p in predicted) and abs(z - 1.0) >= POLE_TOLERANCE
    ]
    listed = ", ".join(
        f"{z.real:.5f}" + (f"{z.imag:+.5f}j" if abs(z.imag) > 1e-9 else "")
        for z in sorted(poles, key=lambda z: (z.real, z.imag))
        if abs(z - 1.0) >= POLE_TOLERANCE
    )
    text = (
        f"Dynamic SCARA servo poles (one {h * 1e3:g} ms plant step between control samples, "
        f"Kv = {kv:g} 1/s): {listed} and {at_one} at 1 (held states and the joint positions). "
        f"{at_servo} of them match 1 - Kv h / (1 + h lambda_i) = "
        + ", ".join(f"{p:.5f}" for p in predicted)
        + " (lambda_i the eigenvalues of M^-1 D: SAP's step makes the joint damping implicit; "
        f"an explicit step would give 1 - Kv h = {1.0 - kv * h:.4g})"
    )
    if others:
        text += "; the others (" + ", ".join(f"{z:.4g}" for z in others) + ") are neither"
    return text + "."


def _trajectory_text(trajectory: dict) -> str:
    listed = ", ".join(f"`{k}` {v['max']:.4f} ({v['status']})" for k, v in trajectory.items())
    below = [k for k, v in trajectory.items() if v["max"] < 1.0]
    above = [k for k, v in trajectory.items() if v["max"] >= 1.0]
    text = f"Largest spectral radius of the Taylor approximation along the case 2 run: {listed}."
    if below:
        text += (
            " It stays below 1 all along for "
            + ", ".join(f"`{k}`" for k in below)
            + " (locally contracting at every sample)"
        )
    if above:
        text += (
            ("; it" if below else " It")
            + " reaches 1 or more for "
            + ", ".join(f"`{k}`" for k in above)
            + " (locally expanding somewhere on the way"
        )
        converged = [k for k in above if trajectory[k]["status"] == CONVERGED]
        text += (
            ", yet " + ", ".join(f"`{k}`" for k in converged) + " converges)" if converged else ")"
        )
    return text + "."


def _percent(fraction: dict) -> str:
    if not fraction["feasible"]:
        return "n/a (no feasible start)"
    lo, hi = fraction["interval_95"]
    return f"{fraction['converged']:.1%} [{lo:.1%}, {hi:.1%}]"


def _holds_up_to(bins: list, level: float = 0.95):
    """The upper edge of the last bin before the first (non-empty) one whose fraction converged
    falls below ``level`` (None when the first does; the last edge when none does)."""
    edge = None
    for b in bins:
        if b["feasible"] and b["converged"] < level:
            return edge
        edge = b["range"][1]
    return edge


def _basins_6d_sentences(study: dict) -> list:
    """Sentences about the 6-D basins, each computed from the study's numbers."""
    groups = study["groups"]
    sentences = []
    for image, label in (("unbounded", "an unbounded image"), ("sensor", "the finite sensor")):
        ranked = sorted(
            (
                (k, g[image]["fraction"])
                for k, g in groups.items()
                if g[image]["fraction"]["feasible"]
            ),
            key=lambda kv: -kv[1]["converged"],
        )
        if not ranked:
            continue
        best, worst = ranked[0], ranked[-1]
        sentences.append(
            f"With {label}, `{best[0]}` has the largest basin ({_percent(best[1])} of its "
            f"{best[1]['feasible']} feasible starts converge) and `{worst[0]}` the smallest "
            f"({_percent(worst[1])})."
        )
    if "stereo" in groups and "mono_desired" in groups:
        stereo, mono = groups["stereo"]["sensor"], groups["mono_desired"]["sensor"]
        sentences.append(
            f"The finite sensor admits {stereo['feasible_fraction']:.1%} of the box's starts for "
            f"the stereo head (both images must hold every point) against "
            f"{mono['feasible_fraction']:.1%} for one camera: basins are compared over each "
            "loop's own feasible starts."
        )
        for image, d in study["stereo_vs_mono_desired"].items():
            failures = {}
            for example in d["stereo_only_examples"]:
                failures[example["mono_desired"]] = failures.get(example["mono_desired"], 0) + 1
            counts = groups["mono_desired"][image]["counts"]
            main_failure = max(
                (s for s in counts if s not in ("converged", "infeasible_start")),
                key=lambda s: counts[s],
            )
            sentences.append(
                f"Over the {d['compared']} starts feasible for both ({image} image), stereo "
                f"converges where mono_desired does not from {d['stereo_only']} and the reverse "
                f"from {d['mono_desired_only']}; mono_desired's most frequent failure is "
                f"`{main_failure}` ({counts[main_failure]} runs)."
            )
    for kind, g in groups.items():
        bins = g["unbounded"]["by_rotation"]
        edge = _holds_up_to(bins)
        nonempty = [b for b in bins if b["feasible"]]
        last = nonempty[-1]
        if edge is None:
            text = "below 95 % already in the smallest rotation bin"
        elif edge == bins[-1]["range"][1]:
            text = "at least 95 % at every rotation size"
        else:
            text = f"at least 95 % for rotations up to {edge:g} deg"
        sentences.append(
            f"`{kind}` (unbounded image) converges from {text}; from rotations of "
            f"{last['range'][0]:g}-{last['range'][1]:g} deg, {_percent(last)}."
        )
    return sentences


def _basins_6d_lines(study: dict) -> list:
    if not study:
        return []
    box = ", ".join(
        f"{axis} +-{value:g} {study['box_units'][axis]}" for axis, value in study["box"].items()
    )
    lines = [
        "",
        "## Basins of attraction in 6-D (paper-case2, random starts)",
        "",
        f"X_err uniform in the box {box} (goal camera frame), seed {study['seed']}; for each "
        f"Jacobian choice and image, the first {study['samples']} feasible starts of one stream "
        "(infeasible starts, out of view or behind the camera, are not run); fractions converged "
        "with 95 % Wilson intervals. Files: `basins_6d.json`, re-runnable disagreements in "
        "`basins_6d_examples/`.",
        "",
        "| Jacobian | image | feasible starts | of the box | converged [95 %] | other outcomes |",
        "|---|---|---:|---:|---|---|",
    ]
    for kind, by_image in study["groups"].items():
        for image, g in by_image.items():
            others = ", ".join(
                f"`{s}` {n}"
                for s, n in g["counts"].items()
                if n and s not in ("converged", "infeasible_start")
            )
            lines.append(
                f"| `{kind}` | {image} | {g['fraction']['feasible']} | "
                f"{g['feasible_fraction']:.1%} | {_percent(g['fraction'])} | {others or 'none'} |"
            )
    lines += ["", "Converged by rotation angle of the initial error (unbounded image):", ""]
    edges = [b["range"] for b in next(iter(study["groups"].values()))["unbounded"]["by_rotation"]]
    lines.append("| Jacobian | " + " | ".join(f"{lo:g}-{hi:g} deg" for lo, hi in edges) + " |")
    lines.append("|---|" + "---|" * len(edges))
    for kind, by_image in study["groups"].items():
        cells = [
            f"{b['converged']:.0%} ({b['feasible']})" if b["feasible"] else "n/a"
            for b in by_image["unbounded"]["by_rotation"]
        ]
        lines.append(f"| `{kind}` | " + " | ".join(cells) + " |")
    lines += ["", "Converged by translation of the initial error (unbounded image):", ""]
    edges = [
        b["range"] for b in next(iter(study["groups"].values()))["unbounded"]["by_translation"]
    ]
    lines.append("| Jacobian | " + " | ".join(f"{lo:g}-{hi:g} m" for lo, hi in edges) + " |")
    lines.append("|---|" + "---|" * len(edges))
    for kind, by_image in study["groups"].items():
        cells = [
            f"{b['converged']:.0%} ({b['feasible']})" if b["feasible"] else "n/a"
            for b in by_image["unbounded"]["by_translation"]
        ]
        lines.append(f"| `{kind}` | " + " | ".join(cells) + " |")
    lines += [""] + [f"- {sentence}" for sentence in _basins_6d_sentences(study)]
    examples = [
        e
        for d in study["stereo_vs_mono_desired"].values()
        for key in ("stereo_only_examples", "mono_desired_only_examples")
        for e in d[key]
    ]
    if examples:
        lines += [
            "",
            "Examples (re-run with `drake-ibvs simulate FILE`, `--jacobian` the other):",
            "",
        ]
        for e in examples[:6]:
            other = "mono_desired" if e["converges_with"] == "stereo" else "stereo"
            lines.append(
                f"- `{e['scenario_file']}`: `{e['converges_with']}` converges, `{other}` ends "
                f"`{e[other]}`."
            )
    return lines


def _noisy_basins_lines(study: dict) -> list:
    """The noisy 6-D study's section: one table row per law and measurement, then sentences
    computed from the numbers."""
    if not study:
        return []
    sigma_um = study["noise_std"] * 1e6
    lines = [
        "",
        f"## Basins of attraction in 6-D with {sigma_um:g} um image noise ({study['base']})",
        "",
        f"The first {study['samples']} starts of one stream of X_err uniform in the 6-D box "
        f"(seed {study['seed']}) feasible for every law, run without noise and with Gaussian "
        f"noise of {sigma_um:g} um per image coordinate (each start its own draws); a noisy run "
        "converges when its error falls to, and stays within, the noise floor to the end. At "
        "rest: the camera's final position and rotation error from the goal over the converged "
        "noisy runs, beside the linearised loop's RMS prediction at the goal. File: "
        "`basins_6d_noisy.json`.",
        "",
        "| law | noise | converged [95 %] | other outcomes | position at rest: median / p99 "
        "(predicted RMS) | rotation at rest: median / p99 (predicted RMS) |",
        "|---|---|---|---|---|---|",
    ]
    for kind, entry in study["laws"].items():
        for label in ("exact", "noisy"):
            g = entry[label]
            others = ", ".join(
                f"`{s}` {n}" for s, n in g["counts"].items() if s not in ("converged",)
            )
            rest = g["at_rest"]
            if rest and rest["position_error_m"]:
                predicted = rest["predicted_rms"] or {}
                position = (
                    f"{rest['position_error_m']['median'] * 1e3:.3g} / "
                    f"{rest['position_error_m']['p99'] * 1e3:.3g} mm "
                    f"({predicted.get('position_rms', float('nan')) * 1e3:.3g} mm)"
                )
                rotation = (
                    f"{np.degrees(rest['rotation_error_rad']['median']):.3g} / "
                    f"{np.degrees(rest['rotation_error_rad']['p99']):.3g} deg "
                    f"({np.degrees(predicted.get('rotation_rms', float('nan'))):.3g} deg)"
                )
            else:
                position = rotation = "n/a"
            noise = "none" if label == "exact" else f"{sigma_um:g} um"
            lines.append(
                f"| `{kind}` | {noise} | {_percent(g['fraction'])} | {others or 'none'} | "
                f"{position} | {rotation} |"
            )
    lines.append("")
    for kind, by_label in study["stereo_vs_mono"].items():
        for label, d in by_label.items():
            lines.append(
                f"- {'Without noise' if label == 'exact' else f'With {sigma_um:g} um noise'}: "
                f"stereo converges where `{kind}` does not from {d['stereo_only']} starts, and "
                f"the reverse from {d['mono_only']}."
            )
    return lines


def render_markdown(findings: AnalysisFindings) -> str:
    """``report.md``: computed from the findings alone (no run, no file)."""
    f = findings
    lines = ["# Stability analysis of the IBVS loops", ""]
    lines += [
        "All figures come from the same Drake Diagrams that simulate (`drake_ibvs.loop.build_loop`):",
        "`Linearize` where Drake can, the exact (AutoDiffXd) Jacobian of the control period's step",
        "map through the simulator for the multi-rate dynamic SCARA. Base cases: `paper-case2` (free",
        "camera) and `paper-experiment` (SCARA). Machine-readable figures: `analysis.json` (keys in",
        "`drake_ibvs/reporting/analysis_findings.py`).",
        "",
        "## The paper's claims",
        "",
        "| claim | verdict | evidence |",
        "|---|---|---|",
    ]
    lines += [f"| {c['claim']} | **{c['verdict']}** | {c['evidence']} |" for c in f.claims()]
    lines += [
        "",
        f"## Linearisation at the goal ({_gain_T_text(f)})",
        "",
        "| loop | lambda T | tau (ms) | method | spectral radius | eigenvalues | max stable lambda T, tau = 0 | tau = T | time (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, e in f.loops.items():
        eig = ", ".join(
            f"{re:.4f}" + (f"{im:+.4f}j" if abs(im) > 1e-9 else "")
            for re, im in e["eigenvalues_at_goal"]
        )
        g = e["max_stable_gain_T"]
        latency_1 = f"{g['1']:.4f}" if "1" in g else "n/a"
        tau_ms = 1e3 * e.get("latency_s", 0.0)
        lines.append(
            f"| `{key}` | {e['gain_T']:g} | {tau_ms:g} | {e['method']} | "
            f"{e['spectral_radius_at_goal']:.6f} | {eig} | {g['0']:.4f} | {latency_1} | "
            f"{e['linearization_s']:.3f} |"
        )
    lines += ["", _closed_form_text(f), ""]
    lines += _latency_lines(f)
    for e in f.loops.values():
        if "servo_poles_1ms" in e:
            lines += [_servo_text(e), ""]
    lines += [
        "## The paper's stability condition (eq. 18)",
        "",
        "Eigenvalues of the symmetric part of `J_used^+ J_true` (smallest positive: the image error",
        "decreases locally; all 1: an exact Jacobian), J_true by central differences of the camera's",
        "projection:",
        "",
        "| slice | Jacobian | fraction positive | minimum | maximum | max abs(eig - 1) |",
        "|---|---|---|---|---|---|",
    ]
    for slice_name in SLICES:
        for kind, v in f.condition.get(slice_name, {}).items():
            if v["minimum"] is None:
                lines.append(f"| {slice_name} | `{kind}` | n/a | n/a | n/a | n/a |")
                continue
            lines.append(
                f"| {slice_name} | `{kind}` | {v['fraction_positive']:.3f} | {v['minimum']:.4f} | "
                f"{v['maximum']:.4f} | {v['max_deviation_from_1']:.2g} |"
            )
    start = f.condition["case2_initial"]
    lines += [
        "",
        "At paper-case2's initial pose: "
        + "; ".join(
            f"`{k}` min {v[0]:.4f} ({'holds' if v[0] > 0 else 'fails'})" for k, v in start.items()
        )
        + ".",
        "",
        "## Basins of attraction (fraction of runs converged)",
        "",
        "| sweep | Jacobian | unbounded image | finite sensor | runs/s |",
        "|---|---|---|---|---|",
    ]
    for name, sweep in f.sweeps.items():
        for kind, fr in sweep["fraction_converged"].items():
            sensor = f"{fr['sensor']:.3f}" if "sensor" in fr else "n/a"
            unbounded = f"{fr['unbounded']:.3f}" if "unbounded" in fr else "n/a"
            lines.append(
                f"| {name} | `{kind}` | {unbounded} | {sensor} | {sweep['runs_per_second']:.1f} |"
            )
    lines += ["", "Where each method fails (unbounded image):", ""]
    for name, sweep in f.sweeps.items():
        for kind, failures in sweep["failures"].items():
            lines.append(f"- {name}, `{kind}`: {_failure_text(failures)}.")
    lines += [
        "",
        "Where one method converges and the other does not (runs of each sweep):",
        "",
        "| sweep | image | stereo converges, mono_desired does not | mono_desired converges, stereo does not |",
        "|---|---|---|---|",
    ]
    for name, sweep in f.sweeps.items():
        for image, d in sweep["stereo_vs_mono_desired"].items():
            lines.append(f"| {name} | {image} | {d['stereo_only']} | {d['mono_desired_only']} |")
    lines += _basins_6d_lines(f.basins_6d)
    lines += _noisy_basins_lines(f.basins_6d_noisy)
    lines += certificate_lines(f.certificates, f.basins_6d)
    lines += _points_noise_lines(f.points_noise)
    lines += [
        "",
        "## Calibration robustness (stereo, depth-roll slice)",
        "",
        "| f factor | d factor | eq. 18 fraction positive | eq. 18 minimum | fraction converged |",
        "|---|---|---|---|---|",
    ]
    for v in f.calibration.values():
        lines.append(
            f"| {v['focal_factor']:g} | {v['baseline_factor']:g} | "
            f"{v['condition_fraction_positive']:.3f} | {v['condition_minimum']:.4f} | "
            f"{v['fraction_converged']:.3f} |"
        )
    lines += ["", "## Along a trajectory", "", _trajectory_text(f.trajectory_spectral_radius), ""]
    lines += ["## Figures", ""] + [f"![{Path(name).stem}]({name})" for name in f.figures]
    stages = ", ".join(f"{k} {v:.1f} s" for k, v in f.stage_s.items())
    lines += ["", f"Total time: {f.elapsed_s:.1f} s ({stages}).", ""]
    return "\n".join(lines)


def _points_noise_lines(study: dict) -> list:
    """The points-against-noise section: computed from the study's rows."""
    if not study:
        return []
    rows = [r for r in study["steady_state"] if not r["quantize"]]
    ratios = np.array(
        [
            r["measured"][key] / r["predicted"][key]
            for r in rows
            for key in ("position_rms", "rotation_rms", "true_image_rms")
            if r["predicted"] is not None and r["predicted"][key] > 0
        ]
    )
    lines = [
        "",
        "## Number of points against noise (the paper's open question)",
        "",
        f"paper-case1's free-camera loop (lambda T = {study['gain_T']:g}) with n points on a circle "
        f"of radius {study['radius'] * 1e3:g} mm, coplanar or alternately "
        f"{study['relief'] * 1e3:g} mm in front of and behind the plane, Gaussian noise sigma on "
        "each image coordinate. At rest at the goal the pose error's covariance is predicted by "
        "lambda T / (2 - lambda T) sigma^2 (J^T J)^-1 (`drake_ibvs.stability.points_noise`); "
        f"measured over {study['steady_state_duration']:g} s, the RMS errors are "
        f"{ratios.min():.2f} to {ratios.max():.2f} times the prediction ({len(ratios)} "
        "comparisons).",
        "",
        "| n | points | Jacobian | sigma (um) | position RMS (mm) | predicted | rotation RMS "
        "(mrad) | predicted | true image RMS (um) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in study["steady_state"]:
        m, p = r["measured"], r["predicted"]
        sigma = "rounding" if r["quantize"] else f"{r['noise_std'] * 1e6:g}"
        lines.append(
            f"| {r['points']} | {'coplanar' if r['coplanar'] else '3-D'} | `{r['jacobian']}` | "
            f"{sigma} | {m['position_rms'] * 1e3:.4g} | "
            f"{'n/a' if p is None else format(p['position_rms'] * 1e3, '.4g')} | "
            f"{m['rotation_rms'] * 1e3:.4g} | "
            f"{'n/a' if p is None else format(p['rotation_rms'] * 1e3, '.4g')} | "
            f"{m['true_image_rms'] * 1e6:.3g} |"
        )
    lines += ["", _points_noise_scaling_text(rows), ""]
    lines += [
        "| n | points | sigma (um) | "
        + " | ".join(f"`{k}` converged [95 %]" for k in points_noise.JACOBIANS)
        + " |",
        "|---|---|---|" + "---|" * len(points_noise.JACOBIANS),
    ]
    for r in study["basins"]:
        cells = []
        for kind in points_noise.JACOBIANS:
            fr = r["fractions"][kind]
            value = "n/a" if fr["converged"] is None else f"{100 * fr['converged']:.0f} %"
            lo, hi = fr["interval_95"]
            cells.append(f"{value} [{100 * lo:.0f}, {100 * hi:.0f}] of {fr['feasible']}")
        lines.append(
            f"| {r['points']} | {'coplanar' if r['coplanar'] else '3-D'} | "
            f"{r['noise_std'] * 1e6:g} | " + " | ".join(cells) + " |"
        )
    return lines


def _points_noise_scaling_text(rows: list) -> str:
    """How the position error scales with n (a least-squares slope on log-log axes, per law, for
    the coplanar sets at the largest noise)."""
    sigma = max(r["noise_std"] for r in rows)
    parts = []
    for kind in points_noise.JACOBIANS:
        chosen = [
            r
            for r in rows
            if r["jacobian"] == kind
            and r["coplanar"]
            and r["noise_std"] == sigma
            and r["measured"]["position_rms"] > 0.0  # a log-log fit
        ]
        if len(chosen) < 2:
            continue
        n = np.log([r["points"] for r in chosen])
        y = np.log([r["measured"]["position_rms"] for r in chosen])
        slope = float(np.polyfit(n, y, 1)[0])
        first, last = chosen[0], chosen[-1]
        parts.append(
            f"`{kind}`: {first['measured']['position_rms'] * 1e3:.3g} mm at n = "
            f"{first['points']} to {last['measured']['position_rms'] * 1e3:.3g} mm at n = "
            f"{last['points']} (slope {slope:.2f} on log-log axes; 1 / sqrt(n) is -0.5)"
        )
    image = [r["measured"]["true_image_rms"] for r in rows if r["noise_std"] == sigma]
    return (
        f"At sigma = {sigma * 1e6:g} um, coplanar points, the RMS position error goes from "
        + "; ".join(parts)
        + f". The true image error stays between {min(image) * 1e6:.3g} and "
        f"{max(image) * 1e6:.3g} um whatever n (predicted sigma sqrt(6 lambda T / (2 - lambda "
        "T))): more points buy pose accuracy, not image accuracy."
    )
