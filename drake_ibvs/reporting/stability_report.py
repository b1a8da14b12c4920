"""``drake-ibvs analyse``: the stability analysis report, its figures and ``analysis.json``.

Compute, then write: ``run_analysis(out_dir, ...)`` runs the linearisations, the eq. 18 maps, the
runs along case 2 and the basin sweeps, draws the figures and returns an ``AnalysisFindings``
(plain numbers and statuses); its ``claims()`` are the paper's claims with verdicts computed from
those numbers; ``render_markdown(findings)`` writes ``report.md`` from the findings alone, and
``findings.to_dict()`` is ``analysis.json``. ``analyse(out_dir, ...)`` (``drake-ibvs analyse``,
``analysis/stability_analysis.py``) does both.

``analysis.json`` keys:

- ``loops``: per loop (``free_camera/stereo``, ``free_camera/mono_desired``,
  ``scara_kinematic/stereo``, ``scara_dynamic/stereo``): ``method`` (``Linearize`` or
  ``step_map_simulated``), ``eigenvalues_at_goal`` (complex, as [re, im] pairs),
  ``spectral_radius_at_goal``, ``max_stable_gain_T`` (the largest stable lambda T at the goal
  per latency, keyed by tau / T as text: ``"0"``, ``"0.1"``, ..., ``"0.72"`` (the paper's 36 ms),
  ..., ``"1"``; see ``LATENCY_RATIOS``), ``linearization_s`` (wall time of one linearisation),
  ``gain_T`` (the loop's own lambda T), ``latency_s`` (its own tau), ``robot``; the dynamic loop
  also ``servo_poles_1ms``, ``servo_velocity_gain`` (Kv, 1/s) and ``servo_time_step`` (s).
- ``closed_forms``: ``max_stable_gain_T`` of an exact Jacobian per tau / T (the same keys),
  ``T / tau``, and ``min(T / tau, 2 / (1 - 2 tau / T))`` for tau < T / 2
  (``linearization.max_stable_gain_closed_form``), and
  ``latency_ratios`` (the tau / T studied).
- ``gain_sweep``: ``gains_T`` and, per loop and tau / T (``GAIN_SWEEP_RATIOS``),
  ``spectral_radius``.
- ``condition``: per slice and Jacobian, ``min_eigenvalue`` statistics over the grid
  (``fraction_positive``, ``minimum``, ``maximum``, ``max_deviation_from_1``: max |eig - 1|,
  ``grid``), and at the paper's case 2 start, ``case2_initial``.
- ``calibration``: per (focal factor, baseline factor), the stereo condition's
  ``fraction_positive`` and ``minimum`` over the depth-roll slice and the basin's
  ``fraction_converged``.
- ``sweeps``: per sweep name, ``fraction_converged`` ({jacobian: {unbounded, sensor}}),
  ``counts``, ``runs_per_second``, ``num_runs``, ``stereo_vs_mono_desired`` (per image setting,
  how many runs converge with one and not the other, with example initial errors), ``failures``
  (per Jacobian, unbounded image: how many runs did not converge, their statuses and the range of
  each coordinate over them).
- ``basins_6d``: the 6-D basin study (``drake_ibvs.stability.basins.basin_study_6d``: per
  Jacobian and image, the fraction of ``samples`` feasible random starts that converge with its
  95 % interval, the feasible fraction of the box, counts, the fraction by size of the initial
  error; stereo against mono_desired, with example scenario files in ``basins_6d_examples/``).
- ``points_noise``: the number of points against noise (``drake_ibvs.stability.points_noise``):
  ``steady_state`` rows (points, coplanar, jacobian, noise_std, quantize; ``measured`` and
  ``predicted`` RMS position, rotation and true image errors of the loop at rest at the goal) and
  ``basins`` rows (points, coplanar, noise_std; per Jacobian the converged fraction of random
  6-D starts with its 95 % interval, and the status counts).
- ``trajectory_spectral_radius``: per Jacobian, the largest and final spectral radius of the
  Taylor approximation along the case 2 run, and the run's ``status``.
- ``claims``: the paper's claims with ``verdict`` and ``evidence`` (and the numbers behind them).
- ``grid``, ``samples``, ``quick``, ``elapsed_s``, ``stage_s`` (wall time of each stage).
"""

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure  # figures without pyplot: no backend is selected
from matplotlib.lines import Line2D

from drake_ibvs.conventions import Robot, Status
from drake_ibvs.loop import build_loop
from drake_ibvs.reporting.certificate_study import (
    BUDGET_S,
    BUDGET_S_QUICK,
    CHECK_SAMPLES,
    CHECK_SAMPLES_QUICK,
    MAX_BOXES_QUICK,
    certificate_lines,
    certificate_study,
)
from drake_ibvs.reporting.plotting import figure_path, plot_sweep, save_figure, styled
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate
from drake_ibvs.stability import condition, linearization, points_noise
from drake_ibvs.stability.basins import (
    RANDOM_BOX,
    SLICES,
    SweepSpec,
    basin_study_6d,
    run_sweep,
    save_basin_study,
    save_sweep,
)
from drake_ibvs.stability.noisy_basins import noisy_basin_study_6d

CONDITION_KINDS = ("stereo", "mono_desired", "mono_mean")
CALIBRATION_FACTORS = ((0.7, 1.0), (1.3, 1.0), (1.0, 0.7), (1.0, 1.3), (0.7, 1.3), (1.3, 0.7))
CONVERGED = Status.CONVERGED.label
MONO_DESIRED = "mono_desired"

# The "exact Jacobian" check compares the controller's stereo Jacobian with J_true, the central
# differences of the camera's projection (stability.condition, step FD_STEP = 1e-6): an exact
# Jacobian gives eigenvalues 1 up to the differences' truncation error, which grows as
# (FD_STEP / depth)^2 and is amplified by J's conditioning. Measured with grid 13 (27 x 27 poses)
# on both slices of paper-case1, paper-case2 and paper-experiment: max |eig - 1| = 4.7e-9 on
# depth_roll and 1.3e-6 on lateral_tilt (at a pose with two points 2.4 mm in front of the camera,
# cond(J) = 7e4; it drops 100x per 10x smaller step, so it is the differences', not the
# Jacobian's). 1e-5 leaves a margin of about 8; a Jacobian with f or d wrong by 1 % is off by 1e-2.
EXACT_JACOBIAN_TOLERANCE = 1e-5
# Two linearisations at the goal behave alike when their sorted eigenvalues agree to this (both
# come from the same method on the same state: anything above round-off is a real difference).
EIGENVALUE_TOLERANCE = 1e-9
# A servo pole "is" its prediction (or 1) when within this (the step map is exact, by AutoDiffXd).
POLE_TOLERANCE = 1e-6
# The calibration claim holds when no basin shrinks by more than this fraction of the slice.
BASIN_SHRINK_TOLERANCE = 0.05
# The latency study: tau / T from none to a whole period, with the paper's 36 ms of 50 ms.
LATENCY_RATIOS = (0.0, 0.1, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.72, 0.8, 0.9, 1.0)
LATENCY_RATIOS_QUICK = (0.0, 0.25, 0.5, 0.72, 1.0)
PAPER_LATENCY_RATIO = 0.72
GAIN_SWEEP_RATIOS = (0.0, 0.72, 1.0)


def _ratio_key(ratio: float) -> str:
    return f"{ratio:g}"


def _pairs(values):
    return [[float(np.real(z)), float(np.imag(z))] for z in np.sort_complex(np.asarray(values))]


def _gain_T(scenario) -> float:
    return scenario.controller.gain * scenario.controller.period


# ---- findings ---------------------------------------------------------------------------------


@dataclasses.dataclass
class AnalysisFindings:
    """Everything ``report.md`` and ``analysis.json`` say, as numbers and statuses.

    The fields are the sections of ``analysis.json`` (see the module docstring), as plain dicts
    and lists; ``claims()`` derives the verdicts from them.
    """

    grid: int
    samples: int
    quick: bool
    loops: dict
    closed_forms: dict
    gain_sweep: dict
    condition: dict
    trajectory_spectral_radius: dict
    sweeps: dict
    calibration: dict
    basins_6d: dict = dataclasses.field(default_factory=dict)  # basins.basin_study_6d, saved
    basins_6d_noisy: dict = dataclasses.field(default_factory=dict)  # noisy_basin_study_6d
    points_noise: dict = dataclasses.field(default_factory=dict)  # points_noise_study
    certificates: dict = dataclasses.field(default_factory=dict)  # certificate_study
    figures: list = dataclasses.field(default_factory=list)  # file names
    elapsed_s: float = 0.0
    stage_s: dict = dataclasses.field(default_factory=dict)

    def claims(self) -> list:
        """The paper's claims, each with a verdict and evidence computed from the numbers."""
        return [
            _exact_jacobian_claim(self),
            _alike_at_goal_claim(self),
            _case2_claim(self),
            _large_errors_claim(self),
            _calibration_claim(self),
        ]

    def to_dict(self) -> dict:
        data = dataclasses.asdict(self)
        data["claims"] = self.claims()
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "AnalysisFindings":
        """The findings of an ``analysis.json`` (its claims are recomputed, not read)."""
        return cls(
            **{
                field.name: data[field.name]
                for field in dataclasses.fields(cls)
                if field.name in data
            }
        )


def _exact_jacobian_claim(f: AnalysisFindings) -> dict:
    stereo = {name: f.condition[name]["stereo"] for name in SLICES if name in f.condition}
    deviation = max(v["max_deviation_from_1"] for v in stereo.values())
    all_positive = all(v["fraction_positive"] == 1.0 for v in stereo.values())
    exact = all_positive and deviation <= EXACT_JACOBIAN_TOLERANCE
    slices = " and ".join(stereo)
    evidence = (
        f"with exact calibration, every eigenvalue of sym(J_used+ J_true) over the {slices} "
        f"slices is within {deviation:.2g} of 1 (1 means exact; J_true by central differences "
        f"of the projection, whose error allows {EXACT_JACOBIAN_TOLERANCE:g})"
    )
    if not exact:
        evidence += (
            ": beyond that allowance"
            if all_positive
            else "; the condition even fails at some poses (fraction positive "
            + ", ".join(f"{k} {v['fraction_positive']:.3f}" for k, v in stereo.items())
            + ")"
        )
    return {
        "claim": "Stereo vision gives an exact image Jacobian at any location, not only near the goal.",
        "verdict": "confirmed" if exact else "refuted",
        "evidence": evidence,
        "max_deviation_from_1": deviation,
        "tolerance": EXACT_JACOBIAN_TOLERANCE,
    }


def _alike_at_goal_claim(f: AnalysisFindings) -> dict:
    stereo = f.loops["free_camera/stereo"]
    mono = f.loops["free_camera/mono_desired"]
    a, b = np.array(stereo["eigenvalues_at_goal"]), np.array(mono["eigenvalues_at_goal"])
    difference = float(np.max(np.abs(a - b))) if a.shape == b.shape else float("inf")
    alike = difference < EIGENVALUE_TOLERANCE
    return {
        "claim": "At the goal, the monocular (fixed Jacobian) and stereo loops behave alike.",
        "verdict": "confirmed" if alike else "refuted",
        "evidence": (
            f"spectral radius at the goal {stereo['spectral_radius_at_goal']:.6f} (stereo) and "
            f"{mono['spectral_radius_at_goal']:.6f} (mono_desired); the sorted eigenvalues "
            + (f"agree to {difference:.1e}" if np.isfinite(difference) else "differ in number")
            + ("" if alike else f", more than {EIGENVALUE_TOLERANCE:g}")
        ),
        "max_eigenvalue_difference": difference,
    }


def _case2_claim(f: AnalysisFindings) -> dict:
    runs = f.trajectory_spectral_radius
    stereo, mono = runs["stereo"]["status"], runs["mono_desired"]["status"]
    reproduced = stereo == CONVERGED and mono != CONVERGED
    start = f.condition["case2_initial"]["mono_desired"][0]
    holds = start > 0
    evidence = (
        f"in simulation stereo ends `{stereo}` and mono_desired `{mono}`; at case 2's start the "
        f"eq. 18 condition {'holds' if holds else 'fails'} for mono_desired (smallest eigenvalue "
        f"{start:.3f})"
    )
    if not holds and mono == CONVERGED:
        evidence += " yet the loop converges: the condition is sufficient for a local decrease, not necessary"
    elif holds and mono != CONVERGED:
        evidence += " yet the loop fails: a condition at the start does not decide the whole run"
    elif not holds:
        evidence += ", consistent with its failure"
    return {
        "claim": "In case 2 the monocular loop diverges and the stereo loop converges (Fig. 5).",
        "verdict": "reproduced" if reproduced else "not reproduced",
        "evidence": evidence,
        "stereo_status": stereo,
        "mono_desired_status": mono,
        "mono_desired_condition_at_start": start,
    }


def _failure_text(failures: dict) -> str:
    if not failures["count"]:
        return "never fails"
    statuses = ", ".join(f"`{s}` {n}" for s, n in failures["statuses"].items())
    ranges = ", ".join(
        f"{axis} {lo:.3g} to {hi:.3g}" if lo != hi else f"{axis} {lo:.3g}"
        for axis, (lo, hi) in failures["ranges"].items()
    )
    runs = "run" if failures["count"] == 1 else "runs"
    return f"fails in {failures['count']} {runs} ({statuses}) at {ranges}"


def _large_errors_claim(f: AnalysisFindings) -> dict:
    name = "depth_roll" if "depth_roll" in f.sweeps else next(iter(f.sweeps))
    sweep = f.sweeps[name]
    fractions = sweep["fraction_converged"]
    stereo = fractions["stereo"]["unbounded"]
    others = {k: v["unbounded"] for k, v in fractions.items() if k != "stereo"}
    all_stereo = {n: s["fraction_converged"]["stereo"]["unbounded"] for n, s in f.sweeps.items()}
    # "Assured" is absolute: confirmed only if stereo never fails. Where it fails somewhere, the
    # claim still partly holds if stereo keeps at least the basin of the paper's monocular method
    # (the Jacobian fixed at the goal) on every sweep; mono_mean reads the true depths, an oracle
    # the paper does not compare with.
    mono = {
        n: s["fraction_converged"].get(MONO_DESIRED, {}).get("unbounded")
        for n, s in f.sweeps.items()
    }
    if all(v == 1.0 for v in all_stereo.values()):
        verdict = "confirmed"
    elif all(m is None or all_stereo[n] >= m for n, m in mono.items()):
        verdict = "partly confirmed"
    else:
        verdict = "refuted"
    comparison = ", ".join(f"{k} {v:.0%}" for k, v in others.items())
    evidence = (
        f"{name} basin: stereo converges in {stereo:.0%} of the slice ({comparison}); stereo "
        f"{_failure_text(sweep['failures']['stereo'])}"
    )
    if "sensor" in fractions["stereo"]:
        failed = {
            s: n
            for s, n in sweep["counts"].get("stereo", {}).get("sensor", {}).items()
            if s not in (CONVERGED, Status.INFEASIBLE_START.label) and n
        }
        evidence += f"; with a finite sensor {fractions['stereo']['sensor']:.0%} converge"
        if failed:
            status, count = max(failed.items(), key=lambda kv: kv[1])
            evidence += f" (most failures `{status}`: {count} runs)"
    evidence += "; over every sweep stereo converges in " + ", ".join(
        f"{n} {v:.0%}" for n, v in all_stereo.items()
    )
    return {
        "claim": "With stereo, stability is assured even when the initial errors are very large.",
        "verdict": verdict,
        "evidence": evidence,
        "stereo_fraction_converged": all_stereo,
    }


def _calibration_claim(f: AnalysisFindings) -> dict:
    entries = list(f.calibration.values())
    exact = next(v for v in entries if v["focal_factor"] == 1.0 and v["baseline_factor"] == 1.0)
    wrong = [v for v in entries if v is not exact]
    worst = min(wrong, key=lambda v: v["condition_minimum"])
    smallest = min(wrong, key=lambda v: v["fraction_converged"])
    spread = max(max(abs(v["focal_factor"] - 1.0), abs(v["baseline_factor"] - 1.0)) for v in wrong)
    positive = worst["condition_minimum"] > 0
    basin_kept = (
        smallest["fraction_converged"] >= exact["fraction_converged"] - BASIN_SHRINK_TOLERANCE
    )
    if positive and basin_kept:
        verdict = f"confirmed within +-{spread:.0%}"
    elif positive or basin_kept:
        verdict = "partly confirmed"
    else:
        verdict = "refuted"
    if positive:
        condition_text = (
            f"eq. 18 stays positive on the whole depth-roll slice for every f, d error tried (up to "
            f"+-{spread:.0%}; worst f x {worst['focal_factor']:g}, d x {worst['baseline_factor']:g}: "
            f"minimum {worst['condition_minimum']:.3f})"
        )
    else:
        condition_text = (
            f"eq. 18 fails for f x {worst['focal_factor']:g}, d x {worst['baseline_factor']:g} "
            f"(minimum {worst['condition_minimum']:.3f})"
        )
    basin_text = (
        f"the basin shrinks most for f x {smallest['focal_factor']:g}, d x "
        f"{smallest['baseline_factor']:g}: {smallest['fraction_converged']:.0%} converge against "
        f"{exact['fraction_converged']:.0%} exactly calibrated"
        + (
            ""
            if basin_kept
            else f" (more than the {BASIN_SHRINK_TOLERANCE:.0%} of the slice allowed)"
        )
    )
    return {
        "claim": "The loop converges even though the stereo head is not precisely calibrated.",
        "verdict": verdict,
        "evidence": f"{condition_text}; {basin_text}",
        "worst_condition_minimum": worst["condition_minimum"],
        "smallest_fraction_converged": smallest["fraction_converged"],
        "exact_fraction_converged": exact["fraction_converged"],
    }


# ---- running ----------------------------------------------------------------------------------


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


@styled
def analyse_condition(out_dir, grid, progress, figure_format="png") -> tuple:
    """(condition, figure paths): the eq. 18 maps over the slices and at case 2's start."""
    case2 = load_scenario("paper-case2")
    data, files = {}, []
    for slice_name, spec in SLICES.items():
        progress(f"eq. 18 condition maps: {slice_name}")
        (n0, u0, lo0, hi0), (n1, u1, lo1, hi1) = spec.axes
        values = _slice_values(slice_name, grid)
        fig = Figure(figsize=(5.0 * len(CONDITION_KINDS), 4.2), layout="constrained")
        axes = fig.subplots(1, len(CONDITION_KINDS))
        data[slice_name] = {}
        for ax, kind in zip(axes, CONDITION_KINDS, strict=True):
            low, high = condition_extremes(case2.with_jacobian(kind), values, spec.error)
            data[slice_name][kind] = _condition_stats(low, high, values)
            image = ax.imshow(
                low,
                origin="lower",
                extent=[lo0, hi0, lo1, hi1],
                aspect="auto",
                cmap="RdBu",
                vmin=-1,
                vmax=1,
            )
            ax.contour(values[0], values[1], low, levels=[0.0], colors="k", linewidths=1.2)
            ax.grid(False)  # a map: no grid over the cells
            ax.set_title(f"{kind}: min eig sym(J_used+ J_true)", fontsize=9)
            ax.set_xlabel(f"{n0} ({u0})")
            ax.set_ylabel(f"{n1} ({u1})")
        fig.colorbar(image, ax=axes, shrink=0.8)
        fig.suptitle(
            f"{case2.name}, eq. 18 condition over {spec.description} (black: 0)", fontsize=10
        )
        files.append(
            save_figure(fig, figure_path(out_dir, f"condition_{slice_name}", figure_format))
        )
    start = (case2.X_CO_desired.inverse() @ case2.initial_error.GetDeterministicValue()).inverse()
    data["case2_initial"] = {
        kind: condition.condition_eigenvalues(case2.with_jacobian(kind), start).tolist()
        for kind in CONDITION_KINDS
    }
    return data, files


@styled
def analyse_trajectory(out_dir, progress, figure_format="png") -> tuple:
    """(trajectory_spectral_radius, figure paths): the case 2 runs and their local contraction."""
    progress("spectral radius along the case 2 trajectories")
    case2 = load_scenario("paper-case2")
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    data = {}
    for kind in CONDITION_KINDS:
        scenario = case2.with_jacobian(kind)
        loop = build_loop(scenario)
        result = simulate(scenario, loop)
        times, radii = linearization.spectral_radius_along(loop, result, stride=4)
        ax.plot(times, radii, label=kind)
        data[kind] = {
            "max": float(radii.max()),
            "final": float(radii[-1]),
            "status": result.status.label,
            "steps": result.steps,
            "final_error_norm": result.final_error_norm,
        }
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("spectral radius of the Taylor approximation")
    ax.set_title(f"{case2.name}: local contraction along the run")
    ax.grid(alpha=0.3)
    ax.legend()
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
    """The 6-D basin study of paper-case2 (``basins.basin_study_6d``), saved as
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


@styled
def plot_poles_and_gains(findings: AnalysisFindings, out_dir, figure_format="png") -> list:
    """Left: each loop's closed-loop poles at the goal in the unit circle (one colour and marker
    per loop, the legend beside the axes so no pole hides under it); right: the spectral radius
    against lambda T, one colour per loop, one dash per latency tau / T."""
    fig = Figure(figsize=(10, 4.8), layout="constrained")
    axes = fig.subplots(1, 2)
    ax = axes[0]
    theta = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(theta), np.sin(theta), "k-", lw=0.8, label="unit circle")
    markers = ["o", "s", "^", "D", "v", "P"]
    colours = {key: f"C{i % 10}" for i, key in enumerate(findings.loops)}
    for (key, entry), marker in zip(findings.loops.items(), markers, strict=False):
        eig = np.array(entry["eigenvalues_at_goal"])
        ax.plot(
            eig[:, 0], eig[:, 1], marker, ms=8, mfc="none", color=colours[key],
            label=f"{key} ($\\lambda T$ = {entry['gain_T']:g})",
        )  # fmt: skip
    ax.set_aspect("equal")
    ax.set_xlim(-1.1, 1.1)
    ax.set_ylim(-1.1, 1.1)
    ax.set_xlabel("Re $z$")
    ax.set_ylabel("Im $z$")
    ax.grid(alpha=0.3)
    ax.set_title(f"closed-loop poles at the goal ({_gain_T_text(findings)})")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    ax = axes[1]
    gains_T = findings.gain_sweep["gains_T"]
    styles = ["-", "--", ":", "-."]
    for key in findings.loops:
        for (ratio, radii), style in zip(findings.gain_sweep[key].items(), styles, strict=False):
            ax.plot(gains_T, radii, style, color=colours[key], label=f"{key}, $\\tau/T$ = {ratio}")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("$\\lambda T$")
    ax.set_ylabel("spectral radius at the goal")
    ax.set_ylim(0, 2)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    ax.set_title("gain and latency")
    return [save_figure(fig, figure_path(out_dir, "poles_and_gains", figure_format))]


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


@styled
def plot_points_noise(study: dict) -> Figure:
    """Left: the RMS camera position error at rest against the number of points (measured:
    markers, the closed form: lines), per law and noise level; right: the converged fraction of
    random starts against the number of points, without noise and at the largest noise."""
    fig = Figure(figsize=(12, 5))
    ax, bx = fig.subplots(1, 2)
    rows = [r for r in study["steady_state"] if not r["quantize"]]
    noises = sorted({r["noise_std"] for r in rows})
    colours = dict(zip(noises, ["C0", "C1", "C2", "C3", "C4"], strict=False))
    handles, labels = [], []
    for kind, style in (("stereo", "-"), (MONO_DESIRED, "--")):
        for coplanar, marker in ((True, "o"), (False, "s")):
            for sigma in noises:
                chosen = [
                    r
                    for r in rows
                    if r["jacobian"] == kind
                    and r["coplanar"] == coplanar
                    and r["noise_std"] == sigma
                ]
                if not chosen:
                    continue
                n = [r["points"] for r in chosen]
                ax.plot(
                    n,
                    [r["measured"]["position_rms"] * 1e3 for r in chosen],
                    marker,
                    color=colours[sigma],
                    mfc="none" if kind == MONO_DESIRED else colours[sigma],
                )
                predicted = [r for r in chosen if r["predicted"] is not None]
                ax.plot(
                    [r["points"] for r in predicted],
                    [r["predicted"]["position_rms"] * 1e3 for r in predicted],
                    style,
                    color=colours[sigma],
                    lw=0.8,
                )
                # One legend entry per set: its marker (o coplanar, s 3-D; hollow for
                # mono_desired) on its line, so coplanar and 3-D sets read apart.
                handles.append(
                    Line2D(
                        [], [], color=colours[sigma], ls=style, lw=0.8, marker=marker,
                        mfc="none" if kind == MONO_DESIRED else colours[sigma],
                    )
                )  # fmt: skip
                labels.append(
                    f"{kind}, {'coplanar' if coplanar else '3-D'}, "
                    f"$\\sigma$ = {sigma * 1e6:g} $\\mu$m"
                )
    ax.set_xscale("log")
    ax.set_yscale("log")
    counts = sorted({r["points"] for r in rows})
    ax.set_xticks(counts, [str(n) for n in counts])
    ax.minorticks_off()
    ax.set_xlabel("number of points n")
    ax.set_ylabel("RMS camera position error at rest (mm)")
    ax.set_title("steady state: measured (markers), closed form (lines)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(handles, labels, fontsize=6, ncol=2)
    for row_noise, style in ((0.0, "-"), (max(r["noise_std"] for r in study["basins"]), "--")):
        for kind, colour in (("stereo", "C0"), (MONO_DESIRED, "C3")):
            for coplanar, marker in ((True, "o"), (False, "s")):
                chosen = [
                    r
                    for r in study["basins"]
                    if r["noise_std"] == row_noise and r["coplanar"] == coplanar
                ]
                if not chosen:
                    continue
                fractions = [r["fractions"][kind]["converged"] or 0.0 for r in chosen]
                bx.plot(
                    [r["points"] for r in chosen],
                    fractions,
                    style + marker,
                    color=colour,
                    label=f"{kind}, {'coplanar' if coplanar else '3-D'}, "
                    f"$\\sigma$ = {row_noise * 1e6:g} $\\mu$m",
                )
    bx.set_xlabel("number of points n")
    bx.set_ylabel("fraction of feasible random starts converged")
    bx.set_ylim(0, 1.05)
    bx.set_title(f"basins ({study['basin_samples']} random 6-D starts each)")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=6)
    return fig


@styled
def plot_max_stable_gain_vs_latency(findings: AnalysisFindings) -> Figure:
    """The largest stable lambda T at the goal against tau / T, per loop, over the closed form."""
    closed = findings.closed_forms["max_stable_gain_T"]
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    fine = np.linspace(0.0, 1.0, 401)
    ax.plot(
        fine,
        [linearization.max_stable_gain_closed_form(r) for r in fine],
        "k-",
        lw=1.0,
        label="closed form: T/tau, and 2/(1 - 2 tau/T) if smaller (tau < T/2)",
    )
    ax.plot([float(k) for k in closed], list(closed.values()), "k.", ms=4)
    markers = ["o", "s", "^", "x"]
    for (key, entry), marker in zip(findings.loops.items(), markers, strict=False):
        limits = entry["max_stable_gain_T"]
        ax.plot(
            [float(k) for k in limits], list(limits.values()), marker, mfc="none", ms=7, label=key
        )
    ax.axvline(PAPER_LATENCY_RATIO, color="0.5", lw=0.8, ls="--", label="the paper's 36 ms / 50 ms")
    ax.set_xlabel("latency tau / T")
    ax.set_ylabel("largest stable lambda T at the goal")
    ax.set_ylim(0, None)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("gain limit against latency")
    return fig


def run_analysis(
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
    """Runs the whole analysis and draws its figures in ``out_dir``; returns the findings."""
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


def analyse(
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
) -> dict:
    """Runs the whole analysis; writes figures, ``report.md`` and ``analysis.json``; returns
    ``analysis.json``'s content. ``samples_6d``: feasible starts per Jacobian and image of the
    6-D basin study (default 10^5; 10^3 with ``quick``); ``samples_6d_noisy``: feasible starts
    per law of the noisy 6-D study (default 10^4; 200 with ``quick``); ``figure_format``: png,
    svg or pdf; ``certify_budget_s``: the search budget of each certificate (default 120 s; with
    ``quick``, 2000 boxes under a 600 s cap)."""
    out_dir = Path(out_dir)
    findings = run_analysis(
        out_dir,
        grid,
        samples,
        workers,
        quick,
        progress,
        samples_6d,
        figure_format,
        samples_6d_noisy,
        certify_budget_s,
    )
    data = findings.to_dict()
    (out_dir / "analysis.json").write_text(json.dumps(data, indent=2) + "\n")
    (out_dir / "report.md").write_text(render_markdown(findings))
    return data


# ---- writing ----------------------------------------------------------------------------------


def _gain_T_text(findings: AnalysisFindings) -> str:
    values = sorted({round(e["gain_T"], 12) for e in findings.loops.values()})
    if len(values) == 1:
        return f"lambda T = {values[0]:g}"
    return "lambda T = " + ", ".join(f"{v:g}" for v in values) + " (per loop)"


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
        "`drake_ibvs/reporting/stability_report.py`).",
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
