"""Runs the reproduction of the paper's simulation (section 3) and experiment (Fig. 6), and the
comparisons of Jacobian choices (``drake-ibvs reproduce``, ``analysis/reproduce_paper.py``).

Compute, then write:

- ``run_reproduction(out_dir)`` runs the paper's two simulation cases with every Jacobian choice,
  the sweeps of case 2's initial error, the other reading of its sign, the linearisation at the
  goal and the experiment (Fig. 6); it writes each run's files and the figures, and returns a
  ``ReproductionFindings`` (``reporting.reproduction_findings``: plain numbers and statuses;
  ``to_dict()`` is ``reproduce.json``, whose keys its docstring lists).
- ``reproduce(out_dir)`` does that and writes ``report.md``
  (``reporting.reproduce.render_markdown``, from the findings alone) and ``reproduce.json``.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.conventions import JacobianKind
from drake_ibvs.reporting.plotting import plot_comparison
from drake_ibvs.reporting.reproduce import render_markdown
from drake_ibvs.reporting.reproduction_findings import (
    CaseFindings,
    ErrorSweepFindings,
    ExperimentFindings,
    GoalLinearizationFindings,
    ReadingFindings,
    RealismFindings,
    ReproductionFindings,
    RunFindings,
)
from drake_ibvs.scenarios import Scenario, load_scenario
from drake_ibvs.simulation import simulate, simulate_batch
from drake_ibvs.stability.linearization import linearize, with_latency

PAPER_CASES = ("paper-case1", "paper-case2")
# The experiment's miscalibration: the head's f and d assumed wrong, its mounting off.
MISCALIBRATION = {
    "focal_factor": 1.15,
    "baseline_factor": 0.85,
    "mounting_translation": (0.004, -0.003, 0.002),
    "mounting_rpy": (0.0, 0.0, 0.05),
}
# "Noise and the paper's timing": Gaussian noise of one 10 um pixel on each image coordinate (half
# a pixel of the rendered experiment's 20 um sensor), and the experiment's latency (its scenario's
# controller.latency: the paper's 36 ms budget), alone and together.
REALISM_NOISE_STD = 10e-6
REALISM_JACOBIANS = ("stereo", "mono_desired", "mono_estimated")
REALISM_EXPERIMENT_JACOBIANS = ("stereo", "mono_desired")


def _error(translation, rpy) -> RigidTransform:
    return RigidTransform(RollPitchYaw(rpy), translation)


def _case_error(scenario: Scenario):
    """(translation, rpy in rad) of the scenario's initial error X_err."""
    X_err = scenario.initial_error.GetDeterministicValue()
    return X_err.translation(), RollPitchYaw(X_err.rotation()).vector()


def scaled_error(scenario: Scenario, scale: float, sign: float = 1.0) -> Scenario:
    """The scenario with its initial error's translation (times sign) and angles scaled."""
    translation, rpy = _case_error(scenario)
    return scenario.with_initial_error(_error(sign * scale * translation, scale * rpy))


def _retreat(scenario: Scenario, dz: float) -> Scenario:
    translation, rpy = _case_error(scenario)
    return scenario.with_initial_error(_error([translation[0], translation[1], -dz], rpy))


def _optical_axis_rotation(scenario: Scenario, yaw_deg: float) -> Scenario:
    return scenario.with_initial_error(_error([0.0, 0.0, 0.0], [0.0, 0.0, np.radians(yaw_deg)]))


# One-dimensional sweeps of case 2's initial error: (key, title, values, (scenario, v) -> scenario).
SWEEPS = (
    (
        "error_scale",
        "Case 2's error scaled (translation and angles times k)",
        (1.0, 1.5, 2.0, 2.5, 3.0),
        scaled_error,
    ),
    (
        "retreat_m",
        "Retreat along the optical axis (m), case 2's lateral error and angles",
        (0.45, 1.0, 2.0, 3.0, 4.0, 6.0),
        _retreat,
    ),
    (
        "optical_axis_rotation_deg",
        "Rotation about the optical axis only (deg)",
        (90.0, 120.0, 135.0, 150.0, 165.0, 175.0, 180.0),
        _optical_axis_rotation,
    ),
)


def run_all_jacobians(scenario: Scenario, max_steps: int | None = None, progress=None) -> list:
    """One run per Jacobian choice, in ``JacobianKind`` order (``max_steps`` as in simulate;
    ``progress``: None, or a function of (the run's scenario) returning ``simulate``'s progress
    callback for it)."""
    runs = []
    for kind in JacobianKind:
        run = scenario.with_jacobian(kind)
        told = None if progress is None else progress(run)
        runs.append(simulate(run, max_steps=max_steps, progress=told))
    return runs


# ---- running ----------------------------------------------------------------------------------


def _model(scenario: Scenario) -> dict:
    X_CO = scenario.X_CO_desired
    sensor = scenario.camera.sensor
    return {
        "robot": scenario.robot,
        "focal_length": scenario.camera.focal_length,
        "baseline": scenario.camera.baseline,
        "period": scenario.controller.period,
        "gain": scenario.controller.gain,
        "latency": scenario.latency,  # s
        "desired_translation": X_CO.translation().tolist(),
        "desired_rpy_deg": np.degrees(RollPitchYaw(X_CO.rotation()).vector()).tolist(),
        "sensor": None if sensor is None else dataclasses.asdict(sensor),
        "duration": scenario.duration,
        "convergence_tolerance": scenario.convergence_tolerance,
    }


def _load(name: str, duration: float | None) -> Scenario:
    scenario = load_scenario(name)
    return scenario if duration is None else dataclasses.replace(scenario, duration=duration)


def _run_case(name: str, out_dir: Path, progress, duration=None, figure_format="png"):
    scenario = _load(name, duration)
    progress(f"{name}: running {len(JacobianKind)} Jacobian choices")
    results = run_all_jacobians(scenario)
    figures = plot_comparison(results, out_dir, name, figure_format)
    runs = [RunFindings.of(r, out_dir=out_dir / f"{name}-{r.jacobian}") for r in results]
    return CaseFindings(name, scenario.description, runs, [Path(f).name for f in figures])


def _run_error_sweeps(case2: Scenario, progress) -> list:
    """How far from the paper's case 2 does each method keep converging? Every start of the
    sweeps runs in one batch per Jacobian choice (only the statuses are reported)."""
    starts = [(key, v, make(case2, v)) for key, _, values, make in SWEEPS for v in values]
    # Each start's error as its scenario holds it (with_initial_error keeps its angles).
    X_errs = [start.initial_error.GetDeterministicValue() for _, _, start in starts]
    statuses = {key: {} for key, *_ in SWEEPS}
    for kind in JacobianKind:
        progress(f"{case2.name}: sweeps of {', '.join(statuses)} ({kind.value})")
        batch = simulate_batch(case2.with_jacobian(kind), X_errs)
        for (key, v, _), status in zip(starts, batch.statuses, strict=True):
            statuses[key].setdefault(kind.value, {})[f"{v:g}"] = status.label
    return [
        ErrorSweepFindings(key, title, list(values), statuses[key])
        for key, title, values, _ in SWEEPS
    ]


def _run_sign_flipped(case2: Scenario, progress) -> ReadingFindings:
    """The other reading of the paper's "initial error": the object moved by it in the camera
    frame, i.e. the camera moved by its opposite (X_err's translation negated)."""
    progress(f"{case2.name}: the sign-flipped reading of the initial error")
    flipped = scaled_error(case2, 1.0, sign=-1.0)
    runs = [RunFindings.of(r) for r in run_all_jacobians(flipped)]

    def start(scenario):
        X_OC = scenario.X_OC_initial
        depths = X_OC.inverse().multiply(scenario.p_OP.T).T[:, 2]
        return abs(float(X_OC.translation()[2])), float(depths.min())

    (d_conv, z_conv), (d_flip, z_flip) = start(case2), start(flipped)
    return ReadingFindings(runs, d_conv, d_flip, z_conv, z_flip, case2.camera.min_depth)


def _linearize_at_goal(case2: Scenario) -> GoalLinearizationFindings:
    by_jacobian = {}
    for kind in (JacobianKind.STEREO, JacobianKind.MONO_DESIRED):
        linear = linearize(case2.with_jacobian(kind))
        data = linear.to_dict()
        by_jacobian[kind.value] = {k: data[k] for k in ("eigenvalues", "spectral_radius", "method")}
    return GoalLinearizationFindings(case2.controller.gain * case2.controller.period, by_jacobian)


def _miscalibrated(scenario: Scenario) -> Scenario:
    m = MISCALIBRATION
    calibration = dataclasses.replace(
        scenario.calibration,
        focal_length=scenario.camera.focal_length * m["focal_factor"],
        baseline=scenario.camera.baseline * m["baseline_factor"],
        head_mounting_error=Transform(
            translation=list(m["mounting_translation"]),
            rotation=Rotation(RollPitchYaw(*m["mounting_rpy"])),
        ),
    )
    return dataclasses.replace(scenario, calibration=calibration)


def _run_experiment(out_dir: Path, progress, duration=None, figure_format="png"):
    """The paper's experiment (Fig. 6): the SCARA, on geometric features and on rendered images,
    exactly calibrated and not."""
    experiment = _load("paper-experiment", duration)
    rendered_scenario = _load("paper-experiment-rendered", duration)
    progress("paper-experiment: every Jacobian choice on the SCARA")
    results = run_all_jacobians(experiment)
    progress("paper-experiment: on rendered images (stereo)")
    rendered = simulate(rendered_scenario)
    progress("paper-experiment: with calibration errors (stereo)")
    miscalibrated = simulate(_miscalibrated(experiment))
    figures = plot_comparison(results, out_dir, "paper-experiment", figure_format)
    figures += plot_comparison([rendered], out_dir, "paper-experiment-rendered", figure_format)

    m = MISCALIBRATION
    mounting_mm = float(np.linalg.norm(m["mounting_translation"]) * 1e3)
    mounting_deg = float(np.degrees(np.linalg.norm(m["mounting_rpy"])))
    rendered_label = "rendered images, `stereo`"
    miscalibrated_label = (
        f"geometric, `stereo`, f x {m['focal_factor']:g}, d x {m['baseline_factor']:g}, "
        f"head {mounting_mm:.0f} mm / {mounting_deg:.2g} deg off"
    )
    runs = [RunFindings.of(r, f"geometric, `{r.jacobian}`") for r in results]
    runs += [RunFindings.of(rendered, rendered_label)]
    runs += [RunFindings.of(miscalibrated, miscalibrated_label)]

    p = experiment.p_OP
    spacing = [np.linalg.norm(a - b) for i, a in enumerate(p) for b in p[i + 1 :]]
    X_err = experiment.initial_error.GetDeterministicValue()
    sensor = rendered_scenario.camera.sensor
    return ExperimentFindings(
        robot=experiment.robot,
        latency=experiment.latency,
        disc_radius=experiment.target.disc_radius,
        point_spacing=[float(min(spacing)), float(max(spacing))],
        num_points=len(p),
        desired_translation=experiment.X_CO_desired.translation().tolist(),
        initial_error_translation=X_err.translation().tolist(),
        initial_error_rpy_deg=np.degrees(RollPitchYaw(X_err.rotation()).vector()).tolist(),
        runs=runs,
        rendered_label=rendered_label,
        miscalibrated_label=miscalibrated_label,
        rendered_convergence_tolerance=rendered_scenario.convergence_tolerance,
        rendered_pixel_size=None if sensor is None else sensor.pixel_size,
        miscalibration={
            "focal_factor": m["focal_factor"],
            "baseline_factor": m["baseline_factor"],
            "mounting_mm": mounting_mm,
            "mounting_deg": mounting_deg,
        },
        figures=[Path(f).name for f in figures],
    )


def with_conditions(scenario: Scenario, latency: float, noise_std: float) -> Scenario:
    """The scenario with this latency (s) and Gaussian image noise (m per coordinate)."""
    scenario = with_latency(scenario, latency)
    measurement = dataclasses.replace(scenario.measurement, noise_std=noise_std)
    return dataclasses.replace(scenario, measurement=measurement)


def _run_realism(progress, duration=None) -> RealismFindings:
    """Cases 1 and 2 and the experiment with noise, the paper's latency, and both."""
    latency = _load("paper-experiment", duration).latency
    noise = REALISM_NOISE_STD
    conditions = [
        {"label": "exact features, no latency", "latency": 0.0, "noise_std": 0.0},
        {"label": f"{latency * 1e3:g} ms latency", "latency": latency, "noise_std": 0.0},
        {"label": f"noise {noise * 1e6:g} um", "latency": 0.0, "noise_std": noise},
        {
            "label": f"{latency * 1e3:g} ms latency and noise {noise * 1e6:g} um",
            "latency": latency,
            "noise_std": noise,
        },
    ]
    plan = [(name, REALISM_JACOBIANS) for name in PAPER_CASES]
    plan.append(("paper-experiment", REALISM_EXPERIMENT_JACOBIANS))
    runs = {}
    for name, kinds in plan:
        base = _load(name, duration)
        progress(f"{name}: with noise and the paper's timing")
        runs[name] = {
            c["label"]: {
                kind: RunFindings.of(
                    simulate(
                        with_conditions(base.with_jacobian(kind), c["latency"], c["noise_std"])
                    )
                )
                for kind in kinds
            }
            for c in conditions
        }
    return RealismFindings(noise, latency, conditions, runs)


def run_reproduction(
    out_dir: Path, progress=print, duration: float | None = None, figure_format: str = "png"
) -> ReproductionFindings:
    """Runs everything the reproduction reports; writes each run's files and the figures into
    ``out_dir``; returns the findings (no Markdown).

    Args:
        duration: every run's length (s) instead of its scenario's (a smoke run: the outcomes are
            then not the paper's).
        figure_format: png, svg or pdf (``figure_style.FORMATS``).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = [_run_case(name, out_dir, progress, duration, figure_format) for name in PAPER_CASES]
    case2 = _load("paper-case2", duration)
    return ReproductionFindings(
        model={**_model(case2), "duration_override": duration},
        cases=cases,
        error_sweeps=_run_error_sweeps(case2, progress),
        sign_flipped=_run_sign_flipped(case2, progress),
        linearization=_linearize_at_goal(case2),
        experiment=_run_experiment(out_dir, progress, duration, figure_format),
        realism=_run_realism(progress, duration),
    )


def reproduce(
    out_dir: Path, progress=print, duration: float | None = None, figure_format: str = "png"
) -> dict:
    """Runs the paper's simulation cases and writes figures, ``report.md`` and ``reproduce.json``;
    returns ``reproduce.json``'s content (``duration``, ``figure_format``: see
    ``run_reproduction``)."""
    out_dir = Path(out_dir)
    findings = run_reproduction(out_dir, progress, duration, figure_format)
    data = findings.to_dict()
    (out_dir / "report.md").write_text(render_markdown(findings))
    (out_dir / "reproduce.json").write_text(json.dumps(data, indent=2) + "\n")
    return data
