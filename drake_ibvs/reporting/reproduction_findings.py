"""The reproduction's findings: a class per part of ``reproduce.json`` (runs, the cases, the error
sweeps, the other sign reading, the goal linearisation, the experiment, noise and timing), each
run's ``run_metrics``, and the tolerances of their verdicts.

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
from pathlib import Path

import numpy as np

from drake_ibvs.conventions import Status
from drake_ibvs.reporting.derived import point_depths
from drake_ibvs.reporting.records import write_run
from drake_ibvs.results import Result

CONVERGED = Status.CONVERGED.label

# Two linearisations at the goal "coincide" when their sorted eigenvalues differ by less than
# this: both are computed by the same method on the same state, so anything above round-off is a
# real difference.
EIGENVALUE_TOLERANCE = 1e-9
# The largest final distance of the experiment's camera from the taught goal (m) that still counts
# as "at the goal": the convergence tolerance on the image is 1e-6 of the initial error, i.e.
# micrometres at 0.5 m.
GOAL_POSITION_TOLERANCE = 1e-3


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
