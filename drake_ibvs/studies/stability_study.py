"""Runs the stability analysis (``drake-ibvs analyse``, ``analysis/stability_analysis.py``).

Compute, then write: ``stability_findings(out_dir, ...)`` runs the linearisations, the eq. 18 maps, the
runs along case 2, the basin sweeps and studies, the calibration errors and the certificates,
draws the figures (``reporting.analysis_figures``) and returns an ``AnalysisFindings``
(``reporting.analysis_findings``: plain numbers and statuses, ``to_dict()`` is ``analysis.json``,
whose keys its docstring lists); ``analyse(out_dir, ...)`` also writes ``analysis.json`` and
``report.md`` (``reporting.stability_report.render_markdown``).
"""

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from drake_ibvs.conventions import Robot
from drake_ibvs.loop import build_loop
from drake_ibvs.reporting.analysis_figures import (
    plot_condition_maps,
    plot_max_stable_gain_vs_latency,
    plot_points_noise,
    plot_poles_and_gains,
    plot_spectral_radius_along,
)
from drake_ibvs.reporting.analysis_findings import CONVERGED, AnalysisFindings, _ratio_key
from drake_ibvs.reporting.figure_style import figure_path, save_figure
from drake_ibvs.reporting.stability_report import render_markdown
from drake_ibvs.reporting.sweep_figures import plot_sweep
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate
from drake_ibvs.stability import condition, linearization, points_noise
from drake_ibvs.stability.basins import run_sweep
from drake_ibvs.stability.noisy_basins import noisy_basin_study_6d
from drake_ibvs.stability.sweep_result import save_sweep
from drake_ibvs.stability.sweep_spec import RANDOM_BOX, SLICES, SweepSpec
from drake_ibvs.studies.basins_6d import basin_study_6d, save_basin_study
from drake_ibvs.studies.certificates import (
    BUDGET_S,
    BUDGET_S_QUICK,
    CHECK_SAMPLES,
    CHECK_SAMPLES_QUICK,
    MAX_BOXES_QUICK,
    certificate_study,
)

CONDITION_KINDS = ("stereo", "mono_desired", "mono_mean")
CALIBRATION_FACTORS = ((0.7, 1.0), (1.3, 1.0), (1.0, 0.7), (1.0, 1.3), (0.7, 1.3), (1.3, 0.7))
# The latency study: tau / T from none to a whole period, with the paper's 36 ms of 50 ms.
LATENCY_RATIOS = (0.0, 0.1, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.72, 0.8, 0.9, 1.0)
LATENCY_RATIOS_QUICK = (0.0, 0.25, 0.5, 0.72, 1.0)
GAIN_SWEEP_RATIOS = (0.0, 0.72, 1.0)


def _pairs(values):
    return [[float(np.real(z)), float(np.imag(z))] for z in np.sort_complex(np.asarray(values))]


def _gain_T(scenario) -> float:
    return scenario.controller.gain * scenario.controller.period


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
    """Eigenvalues of the dynamic SCARA's plant step at the goal, between control samples (the
    servo and plant alone, the held command constant)."""
    loop = build_loop(scenario, loggers=False)
    context = linearization.state_context(loop)
    context.SetTime(0.5 * scenario.scara.plant_time_step)  # no control sample in the step
    A = linearization.step_map_jacobian_by_simulation(loop, context, scenario.scara.plant_time_step)
    return np.linalg.eigvals(A)


def predicted_servo_poles(scenario) -> np.ndarray:
    """The velocity servo's poles over one plant step at the goal, in closed form for Drake's SAP
    step (kLagged): ``1 - Kv h / (1 + h lambda_i)``, lambda_i the eigenvalues of ``M^-1 D`` (the
    joint damping D is implicit in the step, the computed-torque servo cancels it explicitly;
    M at the goal). TAMSI's explicit damping gave exactly ``1 - Kv h``."""
    loop = build_loop(scenario, loggers=False)
    plant = loop.plant
    M = plant.CalcMassMatrix(plant.GetMyContextFromRoot(linearization.state_context(loop)))
    damping = [
        plant.get_joint(index).default_damping()
        for index in plant.GetJointIndices()
        if plant.get_joint(index).num_velocities() == 1
    ]
    lam = np.linalg.eigvals(np.linalg.solve(M, np.diag(damping))).real
    kv, h = scenario.scara.velocity_gain, scenario.scara.plant_time_step
    return np.sort(1.0 - kv * h / (1.0 + h * lam))


def analyse_loops(quick: bool, progress) -> tuple:
    """(loops, gain_sweep, closed_forms) of ``AnalysisFindings``."""
    gains_T = np.linspace(0.05, 4.0, 12 if quick else 48)
    gain_sweep = {"gains_T": gains_T.tolist()}
    ratios = LATENCY_RATIOS_QUICK if quick else LATENCY_RATIOS
    loops = {}
    for key, scenario in loop_scenarios():
        progress(f"linearisation and gain limits: {key}")
        dynamic = scenario.robot_kind is Robot.SCARA_DYNAMIC
        start = time.perf_counter()
        linear = linearization.linearize(scenario)
        elapsed = time.perf_counter() - start
        entry = {
            "robot": scenario.robot,
            "gain_T": _gain_T(scenario),
            "latency_s": scenario.latency,
            "method": linear.method,
            "eigenvalues_at_goal": _pairs(linear.eigenvalues),
            "spectral_radius_at_goal": linear.spectral_radius,
            "linearization_s": elapsed,
            "max_stable_gain_T": {},
        }
        sweep = {}
        period = scenario.controller.period
        # The closed form peaks at 4 (tau = T / 4); the dynamic loop takes more gain than the
        # kinematic one: scan further.
        upper = 8.0 if dynamic else 6.0
        coarse = np.linspace(0.05, upper, 16 if quick or dynamic else 30)
        for ratio in ratios:
            steps = ratio * period / scenario.scara.plant_time_step if dynamic else 0.0
            if abs(steps - round(steps)) > 1e-9:
                continue  # the dynamic servo takes a command at its plant steps only (12.5 ms)
            entry["max_stable_gain_T"][_ratio_key(ratio)] = linearization.max_stable_gain(
                scenario,
                latency=ratio * period,
                coarse=coarse,
                upper_T=upper,
                tolerance=1e-3 if quick else 1e-4,
            )
        for ratio in GAIN_SWEEP_RATIOS:
            sweep[_ratio_key(ratio)] = linearization.gain_sweep(
                scenario, gains_T, latency=ratio * period
            ).tolist()
        if dynamic:
            entry["servo_poles_1ms"] = _pairs(servo_poles(scenario))
            entry["servo_poles_predicted"] = predicted_servo_poles(scenario).tolist()
            entry["servo_velocity_gain"] = scenario.scara.velocity_gain
            entry["servo_time_step"] = scenario.scara.plant_time_step
        loops[key] = entry
        gain_sweep[key] = sweep
    closed_forms = {
        "latency_ratios": list(ratios),
        "max_stable_gain_T": {
            _ratio_key(r): linearization.max_stable_gain_closed_form(r) for r in ratios
        },
    }
    return loops, gain_sweep, closed_forms


def _slice_values(slice_name: str, grid: int):
    (_, _, lo0, hi0), (_, _, lo1, hi1) = SLICES[slice_name].axes
    return np.linspace(lo0, hi0, 2 * grid + 1), np.linspace(lo1, hi1, 2 * grid + 1)


def condition_extremes(scenario, axis_values, make_error) -> tuple:
    """(smallest, largest) eq. 18 eigenvalue over a 2-D grid of initial errors (NaN: a point
    behind), as ``condition.condition_map`` but keeping both ends of the spectrum."""
    model = condition.ConditionModel(scenario)
    X_OC_goal = scenario.X_CO_desired.inverse()
    values_0, values_1 = axis_values
    low = np.full((len(values_1), len(values_0)), np.nan)
    high = low.copy()
    for j, v1 in enumerate(values_1):
        for i, v0 in enumerate(values_0):
            eig = model.eigenvalues((X_OC_goal @ make_error(v0, v1)).inverse())
            if eig is not None:
                low[j, i], high[j, i] = eig[0], eig[-1]
    return low, high


def _condition_stats(low, high, values) -> dict:
    finite = np.isfinite(low)
    if not finite.any():
        return {
            "fraction_positive": None,
            "minimum": None,
            "maximum": None,
            "max_deviation_from_1": None,
            "grid": [len(values[0]), len(values[1])],
        }
    lo, hi = low[finite], high[finite]
    return {
        "fraction_positive": float(np.mean(lo > 0)),
        "minimum": float(lo.min()),
        "maximum": float(hi.max()),
        "max_deviation_from_1": float(max(abs(lo.min() - 1.0), abs(hi.max() - 1.0))),
        "grid": [len(values[0]), len(values[1])],
    }


def analyse_condition(out_dir, grid, progress, figure_format="png") -> tuple:
    """(condition, figure paths): the eq. 18 maps over the slices and at case 2's start."""
    case2 = load_scenario("paper-case2")
    data, files = {}, []
    for slice_name, spec in SLICES.items():
        progress(f"eq. 18 condition maps: {slice_name}")
        values = _slice_values(slice_name, grid)
        data[slice_name], lows = {}, {}
        for kind in CONDITION_KINDS:
            low, high = condition_extremes(case2.with_jacobian(kind), values, spec.error)
            data[slice_name][kind] = _condition_stats(low, high, values)
            lows[kind] = low
        fig = plot_condition_maps(case2.name, spec, values, lows)
        files.append(
            save_figure(fig, figure_path(out_dir, f"condition_{slice_name}", figure_format))
        )
    start = (case2.X_CO_desired.inverse() @ case2.initial_error.GetDeterministicValue()).inverse()
    data["case2_initial"] = {
        kind: condition.condition_eigenvalues(case2.with_jacobian(kind), start).tolist()
        for kind in CONDITION_KINDS
    }
    return data, files


def analyse_trajectory(out_dir, progress, figure_format="png") -> tuple:
    """(trajectory_spectral_radius, figure paths): the case 2 runs and their local contraction."""
    progress("spectral radius along the case 2 trajectories")
    case2 = load_scenario("paper-case2")
    data, curves = {}, {}
    for kind in CONDITION_KINDS:
        scenario = case2.with_jacobian(kind)
        loop = build_loop(scenario)
        result = simulate(scenario, loop)
        times, radii = linearization.spectral_radius_along(loop, result, stride=4)
        curves[kind] = (times, radii)
        data[kind] = {
            "max": float(radii.max()),
            "final": float(radii[-1]),
            "status": result.status.label,
            "steps": result.steps,
            "final_error_norm": result.final_error_norm,
        }
    fig = plot_spectral_radius_along(case2.name, curves)
    path = save_figure(fig, figure_path(out_dir, "spectral_radius_along_case2", figure_format))
    return data, [path]


def sweep_failures(result) -> dict:
    """Per Jacobian, over the unbounded-image runs that did not converge: how many, their
    statuses, and the range of each coordinate of the initial error."""
    spec = result.spec
    axes = list(RANDOM_BOX) if spec.slice == "random" else [a[0] for a in SLICES[spec.slice].axes]
    out = {}
    for kind in spec.jacobians:
        rows = [
            r
            for r in result.rows
            if r["jacobian"] == kind and not r["sensor"] and r["status"] != CONVERGED
        ]
        points = np.array([r["point"] for r in rows]).reshape(len(rows), len(axes))
        statuses = {}
        for r in rows:
            statuses[r["status"]] = statuses.get(r["status"], 0) + 1
        out[kind] = {
            "count": len(rows),
            "statuses": dict(sorted(statuses.items(), key=lambda kv: -kv[1])),
            "ranges": {
                a: [float(points[:, i].min()), float(points[:, i].max())]
                for i, a in enumerate(axes)
            }
            if rows
            else {},
        }
    return out


def analyse_sweeps(out_dir, grid, samples, workers, progress, figure_format="png") -> tuple:
    """(sweeps, figure paths): the basins over the slices and random samples."""
    case2 = load_scenario("paper-case2")
    data, files = {}, []
    specs = {name: SweepSpec(slice=name, grid=grid) for name in SLICES}
    specs["random"] = SweepSpec(slice="random", samples=samples)
    keys = (
        "fraction_converged",
        "fractions",
        "counts",
        "runs_per_second",
        "num_runs",
        "stereo_vs_mono_desired",
    )
    for name, spec in specs.items():
        progress(f"basin sweep: {name}")
        result = run_sweep(case2, spec, workers=workers)
        save_sweep(result, out_dir, f"sweep_{name}")
        files.append(plot_sweep(result, figure_path(out_dir, f"sweep_{name}", figure_format)))
        meta = result.metadata()
        data[name] = {k: meta[k] for k in keys}
        data[name]["failures"] = sweep_failures(result)
    return data, files


SAMPLES_6D = 100_000  # feasible starts per Jacobian choice and image (issue 10)
SAMPLES_6D_QUICK = 1000
SAMPLES_6D_NOISY = 10_000  # feasible starts per law of the noisy 6-D study (10^5 available)
SAMPLES_6D_NOISY_QUICK = 200


def analyse_basins_6d(out_dir, samples, workers, progress) -> dict:
    """The 6-D basin study of paper-case2 (``basins_6d.basin_study_6d``), saved as
    ``basins_6d.json`` and ``basins_6d_examples/``; returns what ``basins_6d.json`` holds."""
    study = basin_study_6d(
        load_scenario("paper-case2"), samples, workers=workers, progress=progress
    )
    json_path = save_basin_study(study, out_dir)[0]
    return json.loads(Path(json_path).read_text())


def analyse_basins_6d_noisy(out_dir, samples, workers, progress) -> dict:
    """The noisy 6-D basin study of paper-case2 at the paper's 10 um
    (``noisy_basins.noisy_basin_study_6d``), saved as ``basins_6d_noisy.json``."""
    study = noisy_basin_study_6d(
        load_scenario("paper-case2"), samples, workers=workers, progress=progress
    )
    path = Path(out_dir) / "basins_6d_noisy.json"
    path.write_text(json.dumps(study, indent=2) + "\n")
    return study


def analyse_certificates(budget_s, quick, workers, progress) -> dict:
    """A certificate per Jacobian choice of paper-case2 (``certificate_study``)."""
    return certificate_study(
        budget_s=budget_s,
        max_boxes=MAX_BOXES_QUICK if quick else None,
        check_samples=CHECK_SAMPLES_QUICK if quick else CHECK_SAMPLES,
        workers=workers,
        progress=progress,
    )


def analyse_calibration(grid, workers, progress) -> dict:
    """The stereo condition and basin on the depth-roll slice with the assumed f and d wrong."""
    case2 = load_scenario("paper-case2")
    spec_slice = SLICES["depth_roll"]
    values = _slice_values("depth_roll", grid)
    data = {}
    for focal, baseline in ((1.0, 1.0), *CALIBRATION_FACTORS):
        progress(f"calibration: f x {focal}, d x {baseline}")
        calibration = dataclasses.replace(
            case2.calibration,
            focal_length=case2.assumed_focal_length * focal,
            baseline=case2.assumed_baseline * baseline,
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
        data[f"f{focal:g}_d{baseline:g}"] = {
            "focal_factor": focal,
            "baseline_factor": baseline,
            "condition_fraction_positive": float(np.mean(finite > 0)),
            "condition_minimum": float(finite.min()),
            "fraction_converged": sweep.fraction_converged()["stereo"]["unbounded"],
        }
    return data


def analyse_points_noise(out_dir, quick, workers, progress, figure_format="png") -> tuple:
    """The points-against-noise study on paper-case1's loop, and its figure."""
    progress("number of points against noise (steady state at the goal, basins)")
    study = points_noise.points_noise_study(
        load_scenario("paper-case1"), quick=quick, workers=workers, progress=progress
    )
    path = save_figure(
        plot_points_noise(study), figure_path(out_dir, "points_noise", figure_format)
    )
    return study, [path]


def stability_findings(
    out_dir: Path,
    grid: int = 13,
    samples: int = 200,
    workers=None,
    quick=False,
    progress=print,
    samples_6d: int | None = None,
    figure_format: str = "png",
    samples_6d_noisy: int | None = None,
    certify_budget_s: float | None = None,
) -> AnalysisFindings:
    """Runs the whole analysis and draws its figures in ``out_dir``; returns the findings.

    ``samples_6d``: feasible starts per Jacobian and image of the 6-D basin study (default 10^5;
    10^3 with ``quick``); ``samples_6d_noisy``: feasible starts per law of the noisy 6-D study
    (default 10^4; 200 with ``quick``); ``figure_format``: png, svg or pdf; ``certify_budget_s``:
    the search budget of each certificate (default 120 s; with ``quick``, 2000 boxes under a 600 s
    cap).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    stage_s = {}

    def timed(name, function, *args):
        t = time.perf_counter()
        value = function(*args)
        stage_s[name] = time.perf_counter() - t
        return value

    loops, gain_sweep, closed_forms = timed("loops", analyse_loops, quick, progress)
    condition_data, condition_files = timed(
        "condition", analyse_condition, out_dir, grid, progress, figure_format
    )
    trajectory, trajectory_files = timed(
        "trajectory", analyse_trajectory, out_dir, progress, figure_format
    )
    sweeps, sweep_files = timed(
        "sweeps", analyse_sweeps, out_dir, grid, samples, workers, progress, figure_format
    )
    calibration = timed("calibration", analyse_calibration, grid, workers, progress)
    if samples_6d is None:
        samples_6d = SAMPLES_6D_QUICK if quick else SAMPLES_6D
    basins_6d = timed("basins_6d", analyse_basins_6d, out_dir, samples_6d, workers, progress)
    if samples_6d_noisy is None:
        samples_6d_noisy = SAMPLES_6D_NOISY_QUICK if quick else SAMPLES_6D_NOISY
    basins_6d_noisy = timed(
        "basins_6d_noisy", analyse_basins_6d_noisy, out_dir, samples_6d_noisy, workers, progress
    )
    points_noise, points_noise_files = timed(
        "points_noise", analyse_points_noise, out_dir, quick, workers, progress, figure_format
    )
    if certify_budget_s is None:
        certify_budget_s = BUDGET_S_QUICK if quick else BUDGET_S
    certificates = timed(
        "certificates", analyse_certificates, certify_budget_s, quick, workers, progress
    )
    findings = AnalysisFindings(
        grid=grid,
        samples=samples,
        quick=quick,
        loops=loops,
        closed_forms=closed_forms,
        gain_sweep=gain_sweep,
        condition=condition_data,
        trajectory_spectral_radius=trajectory,
        sweeps=sweeps,
        calibration=calibration,
        basins_6d=basins_6d,
        basins_6d_noisy=basins_6d_noisy,
        points_noise=points_noise,
        certificates=certificates,
        stage_s=stage_s,
    )
    files = plot_poles_and_gains(findings, out_dir, figure_format)
    files.append(
        save_figure(
            plot_max_stable_gain_vs_latency(findings),
            figure_path(out_dir, "max_stable_gain_vs_latency", figure_format),
        )
    )
    files += condition_files + trajectory_files + sweep_files + points_noise_files
    findings.figures = [Path(f).name for f in files]
    findings.elapsed_s = time.perf_counter() - start
    return findings


def analyse(out_dir: Path, **options) -> dict:
    """Runs the whole analysis (``stability_findings``, whose keywords ``options`` are); writes
    its figures, ``report.md`` and ``analysis.json`` in ``out_dir``; returns ``analysis.json``'s
    content."""
    out_dir = Path(out_dir)
    findings = stability_findings(out_dir, **options)
    data = findings.to_dict()
    (out_dir / "analysis.json").write_text(json.dumps(data, indent=2) + "\n")
    (out_dir / "report.md").write_text(render_markdown(findings))
    return data
