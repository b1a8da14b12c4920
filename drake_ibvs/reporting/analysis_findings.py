"""The stability analysis's findings: ``AnalysisFindings`` (``analysis.json``), the paper's claims
with verdicts computed from its numbers, and their tolerances.

``analysis.json`` keys:

- ``loops``: per loop (``free_camera/stereo``, ``free_camera/mono_desired``,
  ``scara_kinematic/stereo``, ``scara_dynamic/stereo``): ``method`` (``Linearize`` or
  ``step_map_simulated``), ``eigenvalues_at_goal`` (complex, as [re, im] pairs),
  ``spectral_radius_at_goal``, ``max_stable_gain_T`` (the largest stable lambda T at the goal
  per latency, keyed by tau / T as text: ``"0"``, ``"0.1"``, ..., ``"0.72"`` (the paper's 36 ms),
  ..., ``"1"``; see ``studies.stability_study.LATENCY_RATIOS``), ``linearization_s`` (wall time of one
  linearisation), ``gain_T`` (the loop's own lambda T), ``latency_s`` (its own tau), ``robot``; the dynamic loop
  also ``servo_poles_1ms``, ``servo_velocity_gain`` (Kv, 1/s) and ``servo_time_step`` (s).
- ``closed_forms``: ``max_stable_gain_T`` of an exact Jacobian per tau / T (the same keys),
  ``T / tau``, and ``min(T / tau, 2 / (1 - 2 tau / T))`` for tau < T / 2
  (``linearization.max_stable_gain_closed_form``), and
  ``latency_ratios`` (the tau / T studied).
- ``gain_sweep``: ``gains_T`` and, per loop and tau / T
  (``studies.stability_study.GAIN_SWEEP_RATIOS``), ``spectral_radius``.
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
- ``basins_6d``: the 6-D basin study (``drake_ibvs.studies.basins_6d.basin_study_6d``: per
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

import numpy as np

from drake_ibvs.conventions import Status
from drake_ibvs.stability.sweep_spec import SLICES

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
# The calibration claim holds when no basin shrinks by more than this fraction of the slice.
BASIN_SHRINK_TOLERANCE = 0.05
# The paper's latency: 36 ms of its 50 ms period, as tau / T.
PAPER_LATENCY_RATIO = 0.72


def _ratio_key(ratio: float) -> str:
    return f"{ratio:g}"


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
    basins_6d: dict = dataclasses.field(default_factory=dict)  # basins_6d.basin_study_6d, saved
    basins_6d_noisy: dict = dataclasses.field(default_factory=dict)  # noisy_basin_study_6d
    points_noise: dict = dataclasses.field(default_factory=dict)  # points_noise_study
    # studies.certificates.certificate_study
    certificates: dict = dataclasses.field(default_factory=dict)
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


def _gain_T_text(findings: AnalysisFindings) -> str:
    values = sorted({round(e["gain_T"], 12) for e in findings.loops.values()})
    if len(values) == 1:
        return f"lambda T = {values[0]:g}"
    return "lambda T = " + ", ".join(f"{v:g}" for v in values) + " (per loop)"
