"""``drake-ibvs analyse``: the stability analysis report, its figures and ``analysis.json``.

``analysis.json`` keys:

- ``loops``: per loop (``free_camera/stereo``, ``free_camera/mono_desired``,
  ``scara_kinematic/stereo``, ``scara_dynamic/stereo``): ``method`` (``Linearize`` or
  ``step_map_simulated``), ``eigenvalues_at_goal`` (complex, as [re, im] pairs),
  ``spectral_radius_at_goal``, ``max_stable_gain_T`` (the largest stable lambda T, keys ``"0"``
  and ``"1"`` for ``latency_periods``; the dynamic SCARA has ``"0"`` only), ``linearization_s``
  (wall time of one linearisation); the dynamic loop also ``servo_poles_1ms``.
- ``closed_forms``: ``max_stable_gain_T`` of an exact Jacobian, ``{"0": 2.0, "1": 1.0}``.
- ``gain_sweep``: ``gains_T`` and, per loop and latency, ``spectral_radius``.
- ``condition``: per slice and Jacobian, ``min_eigenvalue`` statistics over the grid
  (``fraction_positive``, ``minimum``), and at the paper's case 2 start, ``case2_initial``.
- ``calibration``: per (focal factor, baseline factor), the stereo condition's
  ``fraction_positive`` and ``minimum`` over the depth-roll slice and the basin's
  ``fraction_converged``.
- ``sweeps``: per sweep name, ``fraction_converged`` ({jacobian: {unbounded, sensor}}),
  ``counts``, ``runs_per_second``, ``num_runs``, ``stereo_vs_mono_desired`` (per image setting,
  how many runs converge with one and not the other, with example initial errors).
- ``trajectory_spectral_radius``: per Jacobian, the largest and final spectral radius of the
  Taylor approximation along the case 2 run.
- ``claims``: the paper's claims with ``verdict`` and ``evidence``.
"""

import dataclasses
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drake_ibvs.loop import build_loop  # noqa: E402
from drake_ibvs.scenarios import load_scenario  # noqa: E402
from drake_ibvs.simulation import simulate  # noqa: E402
from drake_ibvs.stability import condition, linearization  # noqa: E402
from drake_ibvs.stability.basins import SLICES, SweepSpec, plot_sweep, run_sweep, save_sweep  # noqa: E402

CONDITION_KINDS = ("stereo", "mono_desired", "mono_mean")
CALIBRATION_FACTORS = ((0.7, 1.0), (1.3, 1.0), (1.0, 0.7), (1.0, 1.3), (0.7, 1.3), (1.3, 0.7))


def _pairs(values):
    return [[float(np.real(z)), float(np.imag(z))] for z in np.sort_complex(np.asarray(values))]


def loop_scenarios():
    """The loops analysed: (key, scenario)."""
    case2 = load_scenario("paper-case2")
    experiment = load_scenario("paper-experiment")
    return [
        ("free_camera/stereo", case2),
        ("free_camera/mono_desired", case2.with_jacobian("mono_desired")),
        ("scara_kinematic/stereo", dataclasses.replace(experiment, robot="scara_kinematic")),
        ("scara_dynamic/stereo", experiment),
    ]


def servo_poles(scenario) -> np.ndarray:
    """Eigenvalues of the dynamic SCARA's 1 ms step at the goal, between control samples (the
    servo and plant alone, the held command constant)."""
    loop = build_loop(scenario, loggers=False)
    context = linearization.state_context(loop)
    context.SetTime(0.5 * scenario.scara.plant_time_step)  # no control sample in the step
    A = linearization.step_map_jacobian_by_simulation(loop, context, scenario.scara.plant_time_step)
    return np.linalg.eigvals(A)


def analyse_loops(data, progress, quick):
    gains_T = np.linspace(0.05, 4.0, 12 if quick else 48)
    data["gain_sweep"] = {"gains_T": gains_T.tolist()}
    data["loops"] = {}
    for key, scenario in loop_scenarios():
        progress(f"linearisation and gain limits: {key}")
        start = time.perf_counter()
        linear = linearization.linearize(scenario)
        elapsed = time.perf_counter() - start
        entry = {
            "method": linear.method,
            "eigenvalues_at_goal": _pairs(linear.eigenvalues),
            "spectral_radius_at_goal": linear.spectral_radius,
            "linearization_s": elapsed,
            "max_stable_gain_T": {},
        }
        latencies = (0,) if scenario.robot == "scara_dynamic" else (0, 1)
        sweep = {}
        for latency in latencies:
            # The servo's lag lets the dynamic loop take more gain than 2: scan further.
            upper = 6.0 if scenario.robot == "scara_dynamic" else 3.0
            coarse = np.linspace(
                0.05, upper, 12 if quick or scenario.robot == "scara_dynamic" else 30
            )
            entry["max_stable_gain_T"][str(latency)] = linearization.max_stable_gain(
                scenario, latency, coarse=coarse, tolerance=1e-3 if quick else 1e-4
            )
            sweep[str(latency)] = linearization.gain_sweep(scenario, gains_T, latency).tolist()
        if scenario.robot == "scara_dynamic":
            entry["servo_poles_1ms"] = _pairs(servo_poles(scenario))
        data["loops"][key] = entry
        data["gain_sweep"][key] = sweep
    data["closed_forms"] = {"max_stable_gain_T": {"0": 2.0, "1": 1.0}}


def plot_poles_and_gains(data, out_dir) -> list:
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    ax = axes[0]
    theta = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(theta), np.sin(theta), "k-", lw=0.8)
    markers = ["o", "s", "^", "x"]
    for (key, entry), marker in zip(data["loops"].items(), markers, strict=False):
        eig = np.array(entry["eigenvalues_at_goal"])
        ax.plot(eig[:, 0], eig[:, 1], marker, ms=8, mfc="none", label=key)
    ax.set_aspect("equal")
    ax.set_xlim(-1.1, 1.1)
    ax.set_ylim(-1.1, 1.1)
    ax.grid(alpha=0.3)
    ax.set_title("closed-loop poles at the goal (lambda T = 0.05)")
    ax.legend(fontsize=8)
    ax = axes[1]
    gains_T = data["gain_sweep"]["gains_T"]
    for key in data["loops"]:
        for latency, radii in data["gain_sweep"][key].items():
            ax.plot(
                gains_T, radii, "-" if latency == "0" else "--", label=f"{key}, latency {latency}"
            )
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("lambda T")
    ax.set_ylabel("spectral radius at the goal")
    ax.set_ylim(0, 2)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("gain and latency")
    fig.tight_layout()
    path = Path(out_dir) / "poles_and_gains.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path]


def analyse_condition(data, out_dir, grid, progress) -> list:
    case2 = load_scenario("paper-case2")
    data["condition"] = {}
    files = []
    for slice_name, spec in SLICES.items():
        progress(f"eq. 18 condition maps: {slice_name}")
        (n0, u0, lo0, hi0), (n1, u1, lo1, hi1) = spec.axes
        values = (np.linspace(lo0, hi0, 2 * grid + 1), np.linspace(lo1, hi1, 2 * grid + 1))
        fig, axes = plt.subplots(
            1,
            len(CONDITION_KINDS),
            figsize=(5.0 * len(CONDITION_KINDS), 4.2),
            constrained_layout=True,
        )
        data["condition"][slice_name] = {}
        for ax, kind in zip(axes, CONDITION_KINDS, strict=True):
            m = condition.condition_map(case2.with_jacobian(kind), values, spec.error)
            finite = m[np.isfinite(m)]
            data["condition"][slice_name][kind] = {
                "fraction_positive": float(np.mean(finite > 0)) if finite.size else None,
                "minimum": float(finite.min()) if finite.size else None,
                "grid": [len(values[0]), len(values[1])],
            }
            image = ax.imshow(
                m,
                origin="lower",
                extent=[lo0, hi0, lo1, hi1],
                aspect="auto",
                cmap="RdBu",
                vmin=-1,
                vmax=1,
            )
            ax.contour(values[0], values[1], m, levels=[0.0], colors="k", linewidths=1.2)
            ax.set_title(f"{kind}: min eig sym(J_used+ J_true)", fontsize=9)
            ax.set_xlabel(f"{n0} ({u0})")
            ax.set_ylabel(f"{n1} ({u1})")
        fig.colorbar(image, ax=axes, shrink=0.8)
        fig.suptitle(
            f"paper-case2, eq. 18 condition over {spec.description} (black: 0)", fontsize=10
        )
        path = Path(out_dir) / f"condition_{slice_name}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        files.append(path)
    start = (case2.X_CO_desired.inverse() @ case2.initial_error.GetDeterministicValue()).inverse()
    data["condition"]["case2_initial"] = {
        kind: condition.condition_eigenvalues(case2.with_jacobian(kind), start).tolist()
        for kind in CONDITION_KINDS
    }
    return files


def analyse_trajectory(data, out_dir, progress) -> list:
    progress("spectral radius along the case 2 trajectories")
    case2 = load_scenario("paper-case2")
    fig, ax = plt.subplots(figsize=(7, 4))
    data["trajectory_spectral_radius"] = {}
    for kind in CONDITION_KINDS:
        scenario = case2.with_jacobian(kind)
        loop = build_loop(scenario)
        result = simulate(scenario, loop)
        times, radii = linearization.spectral_radius_along(loop, result, stride=4)
        ax.plot(times, radii, label=kind)
        data["trajectory_spectral_radius"][kind] = {
            "max": float(radii.max()),
            "final": float(radii[-1]),
            "status": result.status.label,
        }
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("spectral radius of the Taylor approximation")
    ax.set_title("paper-case2: local contraction along the run")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(out_dir) / "spectral_radius_along_case2.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path]


def analyse_sweeps(data, out_dir, grid, samples, workers, progress) -> list:
    case2 = load_scenario("paper-case2")
    data["sweeps"] = {}
    files = []
    specs = {name: SweepSpec(slice=name, grid=grid) for name in SLICES}
    specs["random"] = SweepSpec(slice="random", samples=samples)
    for name, spec in specs.items():
        progress(f"basin sweep: {name}")
        result = run_sweep(case2, spec, workers=workers)
        save_sweep(result, out_dir, f"sweep_{name}")
        if spec.slice != "random":
            files.append(plot_sweep(result, Path(out_dir) / f"sweep_{name}.png"))
        meta = result.metadata()
        keys = (
            "fraction_converged",
            "counts",
            "runs_per_second",
            "num_runs",
            "stereo_vs_mono_desired",
        )
        data["sweeps"][name] = {k: meta[k] for k in keys}
    return files


def analyse_calibration(data, grid, workers, progress):
    case2 = load_scenario("paper-case2")
    spec_slice = SLICES["depth_roll"]
    (_, _, lo0, hi0), (_, _, lo1, hi1) = spec_slice.axes
    values = (np.linspace(lo0, hi0, 2 * grid + 1), np.linspace(lo1, hi1, 2 * grid + 1))
    data["calibration"] = {}
    for focal, baseline in ((1.0, 1.0), *CALIBRATION_FACTORS):
        progress(f"calibration: f x {focal}, d x {baseline}")
        calibration = dataclasses.replace(
            case2.calibration, focal_length=0.016 * focal, baseline=0.130 * baseline
        )
        scenario = dataclasses.replace(case2, calibration=calibration)
        m = condition.condition_map(scenario, values, spec_slice.error)
        finite = m[np.isfinite(m)]
        spec = SweepSpec(
            slice="depth_roll",
            grid=grid,
            jacobians=("stereo",),
            sensors=(False,),
            focal_factor=focal,
            baseline_factor=baseline,
        )
        sweep = run_sweep(case2, spec, workers=workers, progress=False)
        data["calibration"][f"f{focal:g}_d{baseline:g}"] = {
            "focal_factor": focal,
            "baseline_factor": baseline,
            "condition_fraction_positive": float(np.mean(finite > 0)),
            "condition_minimum": float(finite.min()),
            "fraction_converged": sweep.fraction_converged()["stereo"]["unbounded"],
        }


def _claims(data) -> list:
    case2_start = data["condition"]["case2_initial"]
    sweeps = data["sweeps"]
    depth_roll = sweeps["depth_roll"]["fraction_converged"]
    exact = data["condition"]["depth_roll"]["stereo"]
    worst_cal = min(data["calibration"].values(), key=lambda v: v["condition_minimum"])
    smallest_basin = min(data["calibration"].values(), key=lambda v: v["fraction_converged"])
    exact_basin = data["calibration"]["f1_d1"]["fraction_converged"]
    free = data["loops"]["free_camera/stereo"]
    mono = data["loops"]["free_camera/mono_desired"]
    return [
        {
            "claim": "Stereo vision gives an exact image Jacobian at any location, not only near the goal.",
            "verdict": "confirmed"
            if exact["fraction_positive"] == 1.0 and abs(exact["minimum"] - 1.0) < 1e-9
            else "refuted",
            "evidence": f"with exact calibration, sym(J_used+ J_true) has all eigenvalues {exact['minimum']:.12f} over the depth-roll slice (1 means exact)",
        },
        {
            "claim": "At the goal, the monocular (fixed Jacobian) and stereo loops behave alike.",
            "verdict": "confirmed"
            if abs(free["spectral_radius_at_goal"] - mono["spectral_radius_at_goal"]) < 1e-9
            else "refuted",
            "evidence": f"spectral radius at the goal {free['spectral_radius_at_goal']:.6f} (stereo) and {mono['spectral_radius_at_goal']:.6f} (mono_desired)",
        },
        {
            "claim": "In case 2 the monocular loop diverges and the stereo loop converges (Fig. 5).",
            "verdict": "not reproduced",
            "evidence": (
                "both converge in simulation (drake-ibvs reproduce); at case 2's start the eq. 18 "
                f"condition fails for mono_desired (smallest eigenvalue {case2_start['mono_desired'][0]:.3f}) yet "
                "the loop converges: the condition is sufficient for a local decrease, not necessary"
            ),
        },
        {
            "claim": "With stereo, stability is assured even when the initial errors are very large.",
            "verdict": "partly confirmed",
            "evidence": (
                f"depth-roll basin: stereo converges in {depth_roll['stereo']['unbounded']:.0%} of the slice "
                f"(mono_desired {depth_roll['mono_desired']['unbounded']:.0%}, mono_mean {depth_roll['mono_mean']['unbounded']:.0%}); "
                "stereo fails near 180 deg about the optical axis (the camera retreats until the Jacobian "
                f"is singular), and with a finite sensor features leave the image ({depth_roll['stereo']['sensor']:.0%} converge)"
            ),
        },
        {
            "claim": "The loop converges even though the stereo head is not precisely calibrated.",
            "verdict": (
                "confirmed within +-30 %"
                if worst_cal["condition_minimum"] > 0
                and smallest_basin["fraction_converged"] >= exact_basin - 0.05
                else "partly confirmed"
            ),
            "evidence": (
                f"eq. 18 stays positive on the whole depth-roll slice for every f, d error tried (worst "
                f"f x {worst_cal['focal_factor']:g}, d x {worst_cal['baseline_factor']:g}: minimum "
                f"{worst_cal['condition_minimum']:.3f}); the basin shrinks most for f x "
                f"{smallest_basin['focal_factor']:g}, d x {smallest_basin['baseline_factor']:g}: "
                f"{smallest_basin['fraction_converged']:.0%} converge against {exact_basin:.0%} exactly calibrated"
                if worst_cal["condition_minimum"] > 0
                else f"eq. 18 fails for f x {worst_cal['focal_factor']:g}, d x {worst_cal['baseline_factor']:g} "
                f"(minimum {worst_cal['condition_minimum']:.3f})"
            ),
        },
    ]


def analyse(
    out_dir: Path, grid: int = 13, samples: int = 200, workers=None, quick=False, progress=print
) -> dict:
    """Runs the whole analysis; writes figures, ``report.md`` and ``analysis.json``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = {"grid": grid, "samples": samples}
    start = time.perf_counter()
    analyse_loops(data, progress, quick)
    files = plot_poles_and_gains(data, out_dir)
    files += analyse_condition(data, out_dir, grid, progress)
    files += analyse_trajectory(data, out_dir, progress)
    files += analyse_sweeps(data, out_dir, grid, samples, workers, progress)
    analyse_calibration(data, grid, workers, progress)
    data["claims"] = _claims(data)
    data["elapsed_s"] = time.perf_counter() - start
    (out_dir / "analysis.json").write_text(json.dumps(data, indent=2) + "\n")
    (out_dir / "report.md").write_text(_report(data, files))
    return data


def _report(data, files) -> str:
    lines = ["# Stability analysis of the IBVS loops", ""]
    lines += [
        "All figures come from the same Drake Diagrams that simulate (`drake_ibvs.diagrams.build_loop`):",
        "`Linearize` where Drake can, the exact (AutoDiffXd) Jacobian of the 50 ms step map through the",
        "simulator for the multi-rate dynamic SCARA. Base cases: `paper-case2` (free camera) and",
        "`paper-experiment` (SCARA). Machine-readable figures: `analysis.json` (keys in",
        "`drake_ibvs/analysis_report.py`).",
        "",
        "## The paper's claims",
        "",
        "| claim | verdict | evidence |",
        "|---|---|---|",
    ]
    lines += [f"| {c['claim']} | **{c['verdict']}** | {c['evidence']} |" for c in data["claims"]]
    lines += [
        "",
        "## Linearisation at the goal (lambda T = 0.05)",
        "",
        "| loop | method | spectral radius | eigenvalues | max stable lambda T, latency 0 | latency 1 | time (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, e in data["loops"].items():
        eig = ", ".join(
            f"{re:.4f}" + (f"{im:+.4f}j" if abs(im) > 1e-9 else "")
            for re, im in e["eigenvalues_at_goal"]
        )
        g = e["max_stable_gain_T"]
        lines.append(
            f"| `{key}` | {e['method']} | {e['spectral_radius_at_goal']:.6f} | {eig} | {g['0']:.4f} | {g.get('1', float('nan')):.4f} | {e['linearization_s']:.3f} |"
        )
    lines += [
        "",
        "Closed forms for an exact Jacobian: lambda T < 2 without latency, lambda T < 1 with one",
        "sample of latency (roots of z^2 - z + lambda T).",
        "",
    ]
    dyn = data["loops"]["scara_dynamic/stereo"]
    servo = ", ".join(f"{re:.4f}" for re, _ in dyn["servo_poles_1ms"])
    lines += [
        f"Dynamic SCARA servo poles (one 1 ms step between samples, Kv = 100 1/s): {servo}.",
        "",
    ]
    lines += [
        "## The paper's stability condition (eq. 18)",
        "",
        "Smallest eigenvalue of the symmetric part of `J_used^+ J_true` (positive: the image error decreases locally):",
        "",
        "| slice | Jacobian | fraction positive | minimum |",
        "|---|---|---|---|",
    ]
    for slice_name in SLICES:
        for kind, v in data["condition"][slice_name].items():
            lines.append(
                f"| {slice_name} | `{kind}` | {v['fraction_positive']:.3f} | {v['minimum']:.4f} |"
            )
    start = data["condition"]["case2_initial"]
    lines += [
        "",
        "At paper-case2's initial pose: "
        + "; ".join(f"`{k}` min {v[0]:.4f}" for k, v in start.items())
        + ".",
        "",
    ]
    lines += [
        "## Basins of attraction (fraction of runs converged)",
        "",
        "| sweep | Jacobian | unbounded image | finite sensor | runs/s |",
        "|---|---|---|---|---|",
    ]
    for name, sweep in data["sweeps"].items():
        for kind, fr in sweep["fraction_converged"].items():
            lines.append(
                f"| {name} | `{kind}` | {fr['unbounded']:.3f} | {fr['sensor']:.3f} | {sweep['runs_per_second']:.1f} |"
            )
    lines += [
        "",
        "Where one method converges and the other does not (runs of each sweep):",
        "",
        "| sweep | image | stereo converges, mono_desired does not | mono_desired converges, stereo does not |",
        "|---|---|---|---|",
    ]
    for name, sweep in data["sweeps"].items():
        for image, d in sweep["stereo_vs_mono_desired"].items():
            lines.append(f"| {name} | {image} | {d['stereo_only']} | {d['mono_desired_only']} |")
    lines += [
        "",
        "## Calibration robustness (stereo, depth-roll slice)",
        "",
        "| f factor | d factor | eq. 18 fraction positive | eq. 18 minimum | fraction converged |",
        "|---|---|---|---|---|",
    ]
    for v in data["calibration"].values():
        lines.append(
            f"| {v['focal_factor']:g} | {v['baseline_factor']:g} | {v['condition_fraction_positive']:.3f} | {v['condition_minimum']:.4f} | {v['fraction_converged']:.3f} |"
        )
    lines += [
        "",
        "## Along a trajectory",
        "",
        "Largest spectral radius of the Taylor approximation along the case 2 run: "
        + ", ".join(
            f"`{k}` {v['max']:.4f} ({v['status']})"
            for k, v in data["trajectory_spectral_radius"].items()
        )
        + ".",
        "",
    ]
    lines += ["## Figures", ""] + [f"![{f.stem}]({f.name})" for f in files]
    lines += ["", f"Total time: {data['elapsed_s']:.1f} s.", ""]
    return "\n".join(lines)
