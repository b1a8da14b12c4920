"""Comparisons of Jacobian choices and the reproduction of the paper's simulation (section 3).

Compute, then write:

- ``run_reproduction(out_dir)`` runs the paper's two simulation cases with every Jacobian choice,
  the sweeps of case 2's initial error, the other reading of its sign, the linearisation at the
  goal and the experiment (Fig. 6); it writes each run's files and the figures, and returns a
  ``ReproductionFindings`` (plain numbers and statuses; ``to_dict()`` is ``reproduce.json``).
- ``render_markdown(findings)`` writes ``report.md``'s text from the findings alone: every verdict
  and every sentence about an outcome is computed from their numbers.
- ``reproduce(out_dir)`` (``drake-ibvs reproduce``, ``analysis/reproduce_paper.py``) does both and
  writes ``report.md`` and ``reproduce.json``.

``reproduce.json`` keys: ``model`` (the free camera's parameters), ``cases`` (per case, per
Jacobian: the run's ``summary.json`` and ``run_metrics``), ``error_sweeps`` (per sweep, per
Jacobian, per value: the status), ``sign_flipped_reading`` (per Jacobian, as ``cases``),
``sign_flipped_start`` (each reading's initial distance from the target's plane and nearest point
depth, ``feasible``), ``linearization_at_goal`` (per Jacobian: ``eigenvalues`` as [re, im] pairs,
``spectral_radius``, ``method``), ``experiment`` (per run label, as ``cases``), ``verdict`` (the
case 2 claim: ``claim``, ``stereo_converges``, ``mono_desired_diverges``, ``reproduced``) and
``experiment_verdict`` (``claim``, ``miscalibrated_status``, ``final_position_error``,
``goal_position_tolerance``, ``confirmed``).
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.conventions import JacobianKind, Status
from drake_ibvs.reporting.derived import point_depths
from drake_ibvs.reporting.plotting import plot_comparison
from drake_ibvs.reporting.records import write_run
from drake_ibvs.scenarios import Scenario, load_scenario
from drake_ibvs.simulation import Result, simulate
from drake_ibvs.stability.linearization import linearize, with_latency

PAPER_CASES = ("paper-case1", "paper-case2")
CONVERGED = Status.CONVERGED.label

# Two linearisations at the goal "coincide" when their sorted eigenvalues differ by less than
# this: both are computed by the same method on the same state, so anything above round-off is a
# real difference.
EIGENVALUE_TOLERANCE = 1e-9
# The experiment's miscalibration (the head's f and d assumed wrong, its mounting off), and the
# largest final distance from the taught goal (m) that still counts as "at the goal": the
# convergence tolerance on the image is 1e-6 of the initial error, i.e. micrometres at 0.5 m.
MISCALIBRATION = {
    "focal_factor": 1.15,
    "baseline_factor": 0.85,
    "mounting_translation": (0.004, -0.003, 0.002),
    "mounting_rpy": (0.0, 0.0, 0.05),
}
GOAL_POSITION_TOLERANCE = 1e-3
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


def run_all_jacobians(scenario: Scenario, max_steps: int | None = None) -> list:
    """One run per Jacobian choice, in ``JacobianKind`` order (``max_steps`` as in simulate)."""
    return [simulate(scenario.with_jacobian(kind), max_steps=max_steps) for kind in JacobianKind]


def run_metrics(result: Result) -> dict:
    """Figures of merit of one run, beyond its summary."""
    e = result.error_norms / max(result.initial_error_norm, 1e-300)
    below = np.nonzero(e <= 0.01)[0]
    depths = point_depths(result).min(axis=1)
    path = np.sum(np.linalg.norm(np.diff(result.p_OC, axis=0), axis=1))
    goal = result.scenario.X_CO_desired.inverse().translation()
    return {
        "time_to_1_percent": float(result.times[below[0]]) if below.size else None,
        "peak_error_ratio": float(e.max()),
        "min_point_depth": float(depths.min()),
        "initial_min_point_depth": float(depths[0]),
        "camera_path_length": float(path),
        "straight_line_distance": float(np.linalg.norm(result.p_OC[-1] - result.p_OC[0])),
        # The camera's final distance from its goal position (p_OC of X_CO_desired), m.
        "final_position_error": float(np.linalg.norm(result.p_OC[-1] - goal)),
    }


# ---- findings ---------------------------------------------------------------------------------


@dataclasses.dataclass
class RunFindings:
    """One run: its ``summary.json`` and ``run_metrics``, under a label for the tables."""

    label: str
    summary: dict
    metrics: dict

    @classmethod
    def of(cls, result: Result, label: str | None = None, out_dir: Path | None = None):
        """From a run; with ``out_dir``, its ``summary.json`` and ``trajectory.csv`` are written."""
        summary = result.summary() if out_dir is None else write_run(result, out_dir)
        return cls(label or result.jacobian, summary, run_metrics(result))

    @property
    def jacobian(self) -> str:
        return self.summary["jacobian"]

    @property
    def status(self) -> str:
        return self.summary["status"]

    @property
    def converged(self) -> bool:
        return self.status == CONVERGED

    def to_dict(self) -> dict:
        return {**self.summary, **self.metrics}


@dataclasses.dataclass
class CaseFindings:
    """One of the paper's cases, run with every Jacobian choice."""

    name: str
    description: str
    runs: list  # RunFindings, in JacobianKind order
    figures: list  # file names (in the output folder)

    def run(self, jacobian: str) -> RunFindings:
        return next(r for r in self.runs if r.jacobian == jacobian)


@dataclasses.dataclass
class ErrorSweepFindings:
    """The status of each run of a one-dimensional sweep of case 2's initial error."""

    key: str
    title: str
    values: list  # floats
    statuses: dict  # jacobian -> {f"{value:g}": status}

    def differences(self, a: str = "stereo", b: str = "mono_desired") -> list:
        """The values (as labels) where Jacobians a and b end differently."""
        return [v for v in self.statuses[a] if self.statuses[a][v] != self.statuses[b][v]]


@dataclasses.dataclass
class ReadingFindings:
    """The other reading of the initial error's sign, beside the project's convention."""

    runs: list  # RunFindings of the sign-flipped reading
    convention_distance: float  # the camera's initial distance from the target's plane (m)
    flipped_distance: float
    convention_min_depth: float  # the nearest target point's depth at the start (m)
    flipped_min_depth: float
    min_depth: float  # camera.min_depth: nearer counts as behind the camera

    @property
    def feasible(self) -> bool:
        return self.flipped_min_depth >= self.min_depth


@dataclasses.dataclass
class GoalLinearizationFindings:
    """The closed loop linearised at the goal, per Jacobian choice."""

    gain_T: float  # lambda T of the scenario
    by_jacobian: dict  # jacobian -> {"eigenvalues": [[re, im]], "spectral_radius", "method"}

    @property
    def pose_eigenvalue(self) -> float:
        """1 - lambda T: an exact Jacobian's pose eigenvalue, without latency."""
        return 1.0 - self.gain_T

    def max_difference(self) -> float:
        """The largest difference between the sorted eigenvalues of any two Jacobian choices."""
        spectra = [np.array(v["eigenvalues"]) for v in self.by_jacobian.values()]
        return max(
            (float(np.max(np.abs(a - b))) for a in spectra for b in spectra if a.shape == b.shape),
            default=0.0,
        )

    def coincide(self) -> bool:
        shapes = {len(v["eigenvalues"]) for v in self.by_jacobian.values()}
        return len(shapes) == 1 and self.max_difference() < EIGENVALUE_TOLERANCE

    def split(self, jacobian: str):
        """(number of eigenvalues at 1 - lambda T, the other eigenvalues as complex numbers)."""
        eig = [complex(re, im) for re, im in self.by_jacobian[jacobian]["eigenvalues"]]
        at_pose = [z for z in eig if abs(z - self.pose_eigenvalue) < EIGENVALUE_TOLERANCE]
        others = [z for z in eig if abs(z - self.pose_eigenvalue) >= EIGENVALUE_TOLERANCE]
        return len(at_pose), others


@dataclasses.dataclass
class ExperimentFindings:
    """The paper's experiment (Fig. 6) on the SCARA."""

    robot: str
    disc_radius: float  # m
    point_spacing: list  # [min, max] distance between the target's points (m)
    num_points: int
    desired_translation: list  # X_CO at the goal (m)
    initial_error_translation: list  # m
    initial_error_rpy_deg: list
    runs: list  # RunFindings: every Jacobian (geometric), rendered stereo, miscalibrated stereo
    rendered_label: str
    miscalibrated_label: str
    rendered_convergence_tolerance: float
    rendered_pixel_size: float | None  # m
    miscalibration: dict  # focal_factor, baseline_factor, mounting (mm, deg)
    figures: list
    latency: float = 0.0  # s: the command from the image at t_k acts from t_k + latency

    def run(self, label: str) -> RunFindings:
        return next(r for r in self.runs if r.label == label)

    def verdict(self) -> dict:
        run = self.run(self.miscalibrated_label)
        error = run.metrics["final_position_error"]
        confirmed = run.converged and error <= GOAL_POSITION_TOLERANCE
        return {
            "claim": "paper-experiment: the arm converges although the stereo head is not "
            "precisely calibrated",
            "miscalibrated_status": run.status,
            "final_position_error": error,
            "goal_position_tolerance": GOAL_POSITION_TOLERANCE,
            "confirmed": confirmed,
        }


@dataclasses.dataclass
class RealismFindings:
    """The paper's cases and experiment again, with measurement noise and the paper's timing."""

    noise_std: float  # m per image coordinate
    latency: float  # s
    conditions: list  # [{"label", "latency", "noise_std"}], the first the ideal one
    runs: dict  # scenario -> condition label -> jacobian -> RunFindings

    def status(self, scenario: str, condition: str, jacobian: str) -> str:
        return self.runs[scenario][condition][jacobian].status

    def case2_reproduced(self) -> dict:
        """condition -> whether case 2's claim holds there (mono_desired does not converge,
        stereo does)."""
        return {
            c["label"]: self.status("paper-case2", c["label"], "stereo") == CONVERGED
            and self.status("paper-case2", c["label"], "mono_desired") != CONVERGED
            for c in self.conditions
        }

    def experiment_converges(self) -> dict:
        """condition -> whether the stereo experiment converges there."""
        return {
            c["label"]: self.status("paper-experiment", c["label"], "stereo") == CONVERGED
            for c in self.conditions
        }

    def to_dict(self) -> dict:
        return {
            "noise_std": self.noise_std,
            "latency": self.latency,
            "conditions": self.conditions,
            "runs": {
                name: {
                    label: {kind: run.to_dict() for kind, run in by_kind.items()}
                    for label, by_kind in by_condition.items()
                }
                for name, by_condition in self.runs.items()
            },
            "case2_reproduced": self.case2_reproduced(),
            "experiment_converges": self.experiment_converges(),
        }


@dataclasses.dataclass
class ReproductionFindings:
    """Everything ``report.md`` and ``reproduce.json`` say, as numbers and statuses."""

    model: dict  # f, d, T, lambda, desired X_CO, duration, tolerance, sensor of the cases
    cases: list  # CaseFindings
    error_sweeps: list  # ErrorSweepFindings
    sign_flipped: ReadingFindings
    linearization: GoalLinearizationFindings
    experiment: ExperimentFindings
    realism: RealismFindings | None = None

    def case(self, name: str) -> CaseFindings:
        return next(c for c in self.cases if c.name == name)

    def verdict(self) -> dict:
        """The paper's case 2 claim (Fig. 5), from the case 2 runs' statuses."""
        case2 = self.case("paper-case2")
        stereo_ok = case2.run("stereo").converged
        mono_ok = case2.run("mono_desired").converged
        return {
            "claim": "paper-case2: the monocular loop (Jacobian fixed at the desired location) "
            "diverges, the stereo loop converges",
            "stereo_converges": stereo_ok,
            "mono_desired_diverges": not mono_ok,
            "reproduced": stereo_ok and not mono_ok,
        }

    def to_dict(self) -> dict:
        start = {k: v for k, v in dataclasses.asdict(self.sign_flipped).items() if k != "runs"}
        experiment = {r.label: r.to_dict() for r in self.experiment.runs}
        return {
            "model": self.model,
            "cases": {c.name: {r.jacobian: r.to_dict() for r in c.runs} for c in self.cases},
            "error_sweeps": {s.key: s.statuses for s in self.error_sweeps},
            "sign_flipped_reading": {r.jacobian: r.to_dict() for r in self.sign_flipped.runs},
            "sign_flipped_start": {**start, "feasible": self.sign_flipped.feasible},
            "linearization_at_goal": self.linearization.by_jacobian,
            "experiment": experiment,
            "verdict": self.verdict(),
            "experiment_verdict": self.experiment.verdict(),
            "noise_and_timing": None if self.realism is None else self.realism.to_dict(),
        }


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
    """How far from the paper's case 2 does each method keep converging?"""
    sweeps = []
    for key, title, values, make in SWEEPS:
        progress(f"{case2.name}: sweep of {key}")
        statuses = {
            kind.value: {
                f"{v:g}": simulate(make(case2, v).with_jacobian(kind)).status.label for v in values
            }
            for kind in JacobianKind
        }
        sweeps.append(ErrorSweepFindings(key, title, list(values), statuses))
    return sweeps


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
        figure_format: png, svg or pdf (``plotting.FORMATS``).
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


# ---- writing ----------------------------------------------------------------------------------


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
