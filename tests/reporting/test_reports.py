"""Reports are findings, then Markdown: change a number in the findings and the verdicts and
sentences change with it; the findings are JSON as they are."""

import copy
import dataclasses
import json

import numpy as np

from drake_ibvs.reporting import analysis_figures, reproduce, stability_report
from drake_ibvs.reporting.analysis_findings import EXACT_JACOBIAN_TOLERANCE, AnalysisFindings
from drake_ibvs.reporting.reproduction_findings import (
    CaseFindings,
    ErrorSweepFindings,
    ExperimentFindings,
    GoalLinearizationFindings,
    ReadingFindings,
    ReproductionFindings,
    RunFindings,
)
from drake_ibvs.stability.sweep_spec import SLICES
from drake_ibvs.studies import stability_study

KINDS = ("stereo", "mono_desired", "mono_current", "mono_mean")


def _run(jacobian, status="converged", label=None, final_error=1e-11, position_error=1e-7):
    summary = {
        "jacobian": jacobian,
        "status": status,
        "converged": status == "converged",
        "steps": 400 if status == "converged" else 37,
        "initial_error_norm": 0.02,
        "final_error_norm": final_error,
        "joint_limit_hits": 0,
    }
    metrics = {
        "time_to_1_percent": 4.5 if status == "converged" else None,
        "peak_error_ratio": 1.0,
        "min_point_depth": 0.5,
        "initial_min_point_depth": 0.8,
        "camera_path_length": 0.5,
        "straight_line_distance": 0.5,
        "final_position_error": position_error,
    }
    return RunFindings(label or jacobian, summary, metrics)


def _pairs(values):
    return [[v, 0.0] for v in values]


def reproduction_findings(case2_statuses=None, gain_T=0.05) -> ReproductionFindings:
    statuses = {kind: "converged" for kind in KINDS}
    statuses.update(case2_statuses or {})
    cases = [
        CaseFindings("paper-case1", "case one", [_run(k) for k in KINDS], ["a_errors.png"]),
        CaseFindings("paper-case2", "case two", [_run(k, statuses[k]) for k in KINDS], []),
    ]
    sweeps = [
        ErrorSweepFindings(
            "retreat_m",
            "Retreat",
            [1.0, 3.0],
            {k: {"1": "converged", "3": "converged"} for k in KINDS},
        )
    ]
    reading = ReadingFindings(
        [_run(k, "point_behind_camera") for k in KINDS], 0.95, 0.05, 0.83, -0.03, 1e-3
    )
    pose = 1.0 - gain_T
    linear = GoalLinearizationFindings(
        gain_T,
        {
            k: {
                "eigenvalues": _pairs([0.0] + [pose] * 6),
                "spectral_radius": pose,
                "method": "Linearize",
            }
            for k in ("stereo", "mono_desired")
        },
    )
    mis_label = "geometric, `stereo`, miscalibrated"
    experiment = ExperimentFindings(
        robot="scara_dynamic",
        latency=0.036,
        disc_radius=0.02,
        point_spacing=[0.087, 0.087],
        num_points=3,
        desired_translation=[0.0, 0.0, 0.5],
        initial_error_translation=[0.05, 0.05, 0.05],
        initial_error_rpy_deg=[0.0, 0.0, 0.0],
        runs=[_run(k, label=f"geometric, `{k}`") for k in KINDS]
        + [_run("stereo", label="rendered", final_error=2e-6), _run("stereo", label=mis_label)],
        rendered_label="rendered",
        miscalibrated_label=mis_label,
        rendered_convergence_tolerance=1e-3,
        rendered_pixel_size=20e-6,
        miscalibration={
            "focal_factor": 1.15,
            "baseline_factor": 0.85,
            "mounting_mm": 5.4,
            "mounting_deg": 2.9,
        },
        figures=["paper-experiment_errors.png"],
    )
    model = {
        "robot": "free_camera",
        "focal_length": 0.016,
        "baseline": 0.13,
        "period": 0.05,
        "gain": gain_T / 0.05,
        "latency": 0.0,
        "desired_translation": [0.1, 0.1, 0.5],
        "desired_rpy_deg": [0.0, 0.0, 0.0],
        "sensor": None,
        "duration": 20.0,
        "convergence_tolerance": 1e-6,
        "duration_override": None,
    }
    return ReproductionFindings(model, cases, sweeps, reading, linear, experiment)


def test_reproduce_case2_verdict_follows_the_statuses():
    both_converge = reproduction_findings()
    text = reproduce.render_markdown(both_converge)
    assert both_converge.verdict()["reproduced"] is False
    assert "**Not reproduced.**" in text and "the monocular loop does not fail" in text

    mono_diverges = reproduction_findings({"mono_desired": "diverged"})
    text = reproduce.render_markdown(mono_diverges)
    assert mono_diverges.verdict() == {
        **mono_diverges.verdict(),
        "reproduced": True,
        "mono_desired_diverges": True,
        "stereo_converges": True,
    }
    assert "**Reproduced.**" in text
    assert "ends `diverged` after 37 steps" in text

    stereo_fails = reproduction_findings({"mono_desired": "diverged", "stereo": "converging"})
    text = reproduce.render_markdown(stereo_fails)
    assert stereo_fails.verdict()["reproduced"] is False
    assert "the stereo loop does not converge" in text


def test_reproduce_sentences_follow_sweeps_reading_linearisation_and_experiment():
    findings = reproduction_findings()
    text = reproduce.render_markdown(findings)
    assert "end alike at every value" in text
    assert "not a feasible start" in text
    assert "linearisations coincide" in text and "0.95 (6 of them)" in text
    assert "All 4 Jacobian choices converge" in text
    assert "**Confirmed.** With f x 1.15" in text and "**Reproduced.**" not in text
    assert "each command acts 36 ms after the images it comes from" in text
    assert "lambda = 1 1/s, desired" in text  # the free camera's model: no latency

    changed = copy.deepcopy(findings)
    changed.error_sweeps[0].statuses["mono_desired"]["3"] = "stalled"
    changed.sign_flipped.flipped_min_depth = 0.2
    changed.linearization.by_jacobian["mono_desired"]["eigenvalues"][1] = [0.9, 0.0]
    changed.experiment.runs[1].summary["status"] = "joint_limit"
    changed.experiment.runs[-1].summary["status"] = "diverged"
    changed.experiment.latency = 0.0125
    changed.model["latency"] = 0.05
    text = reproduce.render_markdown(changed)
    assert "each command acts 12.5 ms after" in text and "lambda = 1 1/s, latency 50 ms" in text
    assert "end differently at 3 (stereo `converged`, mono_desired `stalled`)" in text
    assert "so the reading is feasible" in text and "not a feasible start" not in text
    assert "linearisations differ" in text
    assert "3 of 4 Jacobian choices converge" in text and "`mono_desired` `joint_limit`" in text
    assert "**Not confirmed.** With f x 1.15" in text
    assert changed.experiment.verdict()["confirmed"] is False

    # The pose eigenvalue is 1 - lambda T of the findings, not a constant.
    text = reproduce.render_markdown(reproduction_findings(gain_T=0.1))
    assert "1 - lambda T = 0.9 (6 of them)" in text and "lambda = 2 1/s" in text


def test_reproduction_findings_are_json():
    data = json.loads(json.dumps(reproduction_findings().to_dict()))
    for key in ("cases", "error_sweeps", "sign_flipped_reading", "linearization_at_goal"):
        assert key in data
    assert set(data["verdict"]) == {
        "claim",
        "stereo_converges",
        "mono_desired_diverges",
        "reproduced",
    }
    assert data["cases"]["paper-case2"]["mono_desired"]["status"] == "converged"
    assert data["error_sweeps"]["retreat_m"]["stereo"] == {"1": "converged", "3": "converged"}
    assert set(data["sign_flipped_reading"]) == set(KINDS)
    assert data["sign_flipped_start"]["feasible"] is False
    assert data["experiment_verdict"]["confirmed"] is True


def _loop(robot, eigenvalues, gain_T=0.05, limits=None):
    return {
        "robot": robot,
        "gain_T": gain_T,
        "method": "Linearize",
        "eigenvalues_at_goal": _pairs(eigenvalues),
        "spectral_radius_at_goal": max(abs(v) for v in eigenvalues),
        "linearization_s": 0.01,
        "max_stable_gain_T": limits or {"0": 1.99995, "1": 0.99995},
    }


def _condition(deviation=1e-9, fraction=1.0):
    return {
        "stereo": {
            "fraction_positive": fraction,
            "minimum": 1.0 - deviation,
            "maximum": 1.0 + deviation / 2,
            "max_deviation_from_1": deviation,
            "grid": [27, 27],
        },
        "mono_desired": {
            "fraction_positive": 0.2,
            "minimum": -12.0,
            "maximum": 13.0,
            "max_deviation_from_1": 14.0,
            "grid": [27, 27],
        },
    }


def _sweep(stereo=0.9, mono=0.8):
    def failures(fraction):
        if fraction == 1.0:
            return {"count": 0, "statuses": {}, "ranges": {}}
        return {
            "count": 3,
            "statuses": {"singular_jacobian": 3},
            "ranges": {"tz": [-1.5, 0.35], "yaw": [165.0, 180.0]},
        }

    return {
        "fraction_converged": {
            "stereo": {"unbounded": stereo, "sensor": 0.7},
            "mono_desired": {"unbounded": mono, "sensor": 0.5},
        },
        "counts": {"stereo/sensor": {"converged": 7, "feature_out_of_view": 3}},
        "runs_per_second": 30.0,
        "num_runs": 40,
        "stereo_vs_mono_desired": {"unbounded": {"stereo_only": 1, "mono_desired_only": 0}},
        "failures": {"stereo": failures(stereo), "mono_desired": failures(mono)},
    }


def analysis_findings() -> AnalysisFindings:
    pose = [0.0] + [0.95] * 6
    servo = {
        "servo_poles_1ms": _pairs([0.9] * 4 + [1.0] * 11),
        "servo_velocity_gain": 100.0,
        "servo_time_step": 0.001,
    }
    loops = {
        "free_camera/stereo": _loop("free_camera", pose),
        "free_camera/mono_desired": _loop("free_camera", pose),
        "scara_kinematic/stereo": _loop("scara_kinematic", [0.95] * 4),
        "scara_dynamic/stereo": {
            **_loop("scara_dynamic", [0.0156] * 4 + [0.9495] * 4, limits={"0": 3.31}),
            **servo,
        },
    }
    calibration = {
        f"f{f:g}_d{d:g}": {
            "focal_factor": f,
            "baseline_factor": d,
            "condition_fraction_positive": 1.0,
            "condition_minimum": 1.0 if f == d == 1.0 else 0.3,
            "fraction_converged": 0.92 if f == d == 1.0 else 0.9,
        }
        for f, d in ((1.0, 1.0), (0.7, 1.0), (1.0, 1.3))
    }
    return AnalysisFindings(
        grid=13,
        samples=200,
        quick=False,
        loops=loops,
        closed_forms={"max_stable_gain_T": {"0": 2.0, "1": 1.0}},
        gain_sweep={"gains_T": [0.05, 1.0], **{k: {"0": [0.95, 0.5]} for k in loops}},
        condition={
            "depth_roll": _condition(),
            "lateral_tilt": _condition(),
            "case2_initial": {"stereo": [1.0] * 6, "mono_desired": [-0.16, 0.5]},
        },
        trajectory_spectral_radius={
            "stereo": {"max": 0.95, "final": 0.95, "status": "converged"},
            "mono_desired": {"max": 0.98, "final": 0.95, "status": "converged"},
        },
        sweeps={"depth_roll": _sweep(), "random": _sweep(0.94, 0.7)},
        calibration=calibration,
        figures=["poles_and_gains.png"],
        elapsed_s=100.0,
        stage_s={"loops": 10.0},
    )


def _claim(findings, words):
    return next(c for c in findings.claims() if words in c["claim"])


def test_analysis_claims_follow_the_numbers():
    base = analysis_findings()
    assert _claim(base, "exact image Jacobian")["verdict"] == "confirmed"
    assert _claim(base, "behave alike")["verdict"] == "confirmed"
    case2 = _claim(base, "In case 2")
    assert case2["verdict"] == "not reproduced"
    assert "yet the loop converges" in case2["evidence"]
    assert _claim(base, "very large")["verdict"] == "partly confirmed"
    assert _claim(base, "not precisely calibrated")["verdict"] == "confirmed within +-30%"

    changed = copy.deepcopy(base)
    # Stereo off by more than the finite differences' error, at the goal a different spectrum,
    # mono_desired failing in case 2, stereo converging everywhere, a calibration breaking eq. 18.
    changed.condition["lateral_tilt"]["stereo"]["max_deviation_from_1"] = 1e-3
    changed.loops["free_camera/mono_desired"]["eigenvalues_at_goal"][1] = [0.9, 0.0]
    changed.trajectory_spectral_radius["mono_desired"]["status"] = "diverged"
    for sweep in changed.sweeps.values():
        sweep["fraction_converged"]["stereo"]["unbounded"] = 1.0
        sweep["failures"]["stereo"] = {"count": 0, "statuses": {}, "ranges": {}}
    changed.calibration["f0.7_d1"]["condition_minimum"] = -0.2
    changed.calibration["f0.7_d1"]["fraction_converged"] = 0.5

    exact = _claim(changed, "exact image Jacobian")
    assert exact["verdict"] == "refuted" and "within 0.001 of 1" in exact["evidence"]
    assert _claim(changed, "behave alike")["verdict"] == "refuted"
    case2 = _claim(changed, "In case 2")
    assert case2["verdict"] == "reproduced" and "mono_desired `diverged`" in case2["evidence"]
    large = _claim(changed, "very large")
    assert large["verdict"] == "confirmed" and "stereo never fails" in large["evidence"]
    worse = copy.deepcopy(base)
    worse.sweeps["random"]["fraction_converged"]["stereo"]["unbounded"] = 0.6
    large = _claim(worse, "very large")
    assert large["verdict"] == "refuted" and "random 60%" in large["evidence"]
    calibration = _claim(changed, "not precisely calibrated")
    assert (
        calibration["verdict"] == "refuted"
        and "eq. 18 fails for f x 0.7" in calibration["evidence"]
    )

    text = stability_report.render_markdown(changed)
    for claim in changed.claims():
        assert f"| {claim['claim']} | **{claim['verdict']}** | {claim['evidence']} |" in text


def test_analysis_sentences_follow_the_numbers():
    base = analysis_findings()
    text = stability_report.render_markdown(base)
    assert "## Linearisation at the goal (lambda T = 0.05)" in text
    assert "0.90000, 0.90000, 0.90000, 0.90000 and 11 at 1" in text and "Kv = 100 1/s" in text
    assert "4 of them match 1 - Kv h / (1 + h lambda_i) = 0.90000" in text
    assert "match them to" in text
    assert "It stays below 1 all along for `stereo`, `mono_desired`" in text

    changed = copy.deepcopy(base)
    for key in changed.loops:
        changed.loops[key]["gain_T"] = 0.1
    dynamic = changed.loops["scara_dynamic/stereo"]
    dynamic["servo_velocity_gain"] = 50.0
    dynamic["servo_poles_1ms"] = _pairs([0.905] * 4 + [1.0] * 11)
    changed.loops["free_camera/stereo"]["max_stable_gain_T"]["0"] = 1.5
    changed.trajectory_spectral_radius["mono_desired"]["max"] = 1.2
    text = stability_report.render_markdown(changed)
    assert "## Linearisation at the goal (lambda T = 0.1)" in text
    assert "0 of them match 1 - Kv h / (1 + h lambda_i) = 0.95000" in text and "Kv = 50 1/s" in text
    assert "differ from them by up to 0.5" in text
    assert "reaches 1 or more for `mono_desired`" in text and "yet `mono_desired` converges" in text


def test_analysis_findings_are_json_with_the_documented_keys():
    data = json.loads(json.dumps(analysis_findings().to_dict()))
    for key in (
        "loops",
        "closed_forms",
        "gain_sweep",
        "condition",
        "calibration",
        "sweeps",
        "trajectory_spectral_radius",
        "claims",
        "elapsed_s",
    ):
        assert key in data
    assert all({"claim", "verdict", "evidence"} <= set(c) for c in data["claims"])
    again = AnalysisFindings.from_dict(data)
    assert again.to_dict() == data
    assert stability_report.render_markdown(again) == stability_report.render_markdown(
        analysis_findings()
    )


def test_exact_jacobian_tolerance_sits_between_the_differences_error_and_a_wrong_jacobian(case2):
    """The exact-Jacobian tolerance is above the central differences' error on the analysed
    slice where it is largest (measured here) and far below that of a 1 % error of f."""
    tolerance = EXACT_JACOBIAN_TOLERANCE
    values = stability_study._slice_values("lateral_tilt", 13)
    error = SLICES["lateral_tilt"].error
    low, high = stability_study.condition_extremes(case2, values, error)
    finite = np.isfinite(low)
    deviation = max(np.max(np.abs(low[finite] - 1)), np.max(np.abs(high[finite] - 1)))
    assert deviation < tolerance / 5
    wrong = dataclasses.replace(
        case2, calibration=dataclasses.replace(case2.calibration, focal_length=0.016 * 1.01)
    )
    low, high = stability_study.condition_extremes(wrong, values, error)
    finite = np.isfinite(low)
    assert np.max(np.abs(low[finite] - 1)) > 100 * tolerance


def test_latency_study_sentences_and_figure_follow_the_numbers():
    from matplotlib.figure import Figure

    findings = analysis_findings()
    closed = {"0": 2.0, "0.25": 4.0, "0.72": 1.0 / 0.72, "1": 1.0}
    findings.closed_forms = {"latency_ratios": [0, 0.25, 0.72, 1], "max_stable_gain_T": closed}
    for entry in findings.loops.values():
        entry["max_stable_gain_T"] = dict(closed)
    dynamic = findings.loops["scara_dynamic/stereo"]["max_stable_gain_T"]
    del dynamic["0.25"]  # not a whole number of plant steps
    dynamic["0.72"] = 1.17
    text = "\n".join(stability_report._latency_lines(findings))
    assert "rises from 2 (tau = 0) to 4 at tau / T = 0.25" in text
    assert "tau / T = 0.72) it is 1.389, 27.8 times the largest lambda T analysed (0.05)" in text
    assert "the dynamic SCARA (`scara_dynamic/stereo`) reaches 1.17." in text
    assert "| 0.25 | 4.0000 | 4.0000 | 4.0000 | 4.0000 | n/a |" in text
    dynamic["0.72"] = 0.9
    assert "reaches 0.9." in "\n".join(stability_report._latency_lines(findings))
    figure = analysis_figures.plot_max_stable_gain_vs_latency(findings)
    assert isinstance(figure, Figure)
    (ax,) = figure.axes
    # The closed-form curve, its points, one marker series per loop, the paper's line.
    assert len(ax.get_lines()) == 2 + len(findings.loops) + 1


def _realism(case2_mono_status="converged", experiment_status="converged", rest=4e-4):
    """RealismFindings with made-up runs (two conditions, two laws)."""
    from drake_ibvs.reporting.reproduction_findings import RealismFindings

    conditions = [
        {"label": "exact", "latency": 0.0, "noise_std": 0.0},
        {"label": "noisy", "latency": 0.036, "noise_std": 1e-5},
    ]

    def run(kind, status="converged", position=rest):
        r = _run(kind, status)
        r.summary["time_to_tolerance"] = 5.0 if status == "converged" else None
        r.summary["steady_state"] = {
            "position_error": {"rms": position, "max": 2 * position},
            "true_error_norm": {"mean": 4e-6, "rms": 4e-6, "max": 9e-6},
        }
        return r

    runs = {
        "paper-case2": {
            c["label"]: {
                "stereo": run("stereo"),
                "mono_desired": run("mono_desired", case2_mono_status, 1.5 * rest),
            }
            for c in conditions
        },
        "paper-experiment": {
            c["label"]: {"stereo": run("stereo", experiment_status)} for c in conditions
        },
    }
    return RealismFindings(1e-5, 0.036, conditions, runs)


def test_noise_and_timing_sentences_follow_the_statuses():
    from drake_ibvs.reporting.reproduce import _realism_text

    text = _realism_text(_realism())
    assert "holds under none of these conditions (0 of 2)" in text
    assert "converges under every condition" in text
    assert "`stereo` 0.4, `mono_desired` 0.6 mm (RMS)" in text
    changed = _realism_text(_realism("diverged", "stalled", rest=2e-4))
    assert "holds under exact, noisy (2 of 2)" in changed
    assert "does not converge with exact, noisy" in changed
    assert "`stereo` 0.2, `mono_desired` 0.3 mm" in changed
    data = _realism("diverged").to_dict()
    assert data["case2_reproduced"] == {"exact": True, "noisy": True}
    json.dumps(data)
