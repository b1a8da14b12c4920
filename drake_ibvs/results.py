"""What a run returns: ``Result`` (one run, every history) and ``BatchResult`` (B runs of one
scenario, per-sample figures and optional histories), and ``versions``, the versions that produced
them. ``simulation`` makes both.
"""

import dataclasses
import importlib.metadata
import platform

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.outcome import horizon_steps, noise_norm, rate_window
from drake_ibvs.scenarios import Scenario
from drake_ibvs.version import __version__


@dataclasses.dataclass
class Result:
    """One simulated run, one row per control sample k = 0..N (``times[k] = k T``).

    The row for t_k holds the pose at t_k and the twist computed from the image at t_k. When a
    failure stops the loop, the last row is the sample at which it was detected (zero twist).

    Attributes:
        scenario: the scenario that ran (validated).
        status: the outcome (see ``classify``; docs/reference/statuses.md).
        times: (N+1,) t_k (s).
        x_WC: (N+1, 7) the camera's pose in the world, ``[qw, qx, qy, qz, px, py, pz]``.
        twists: (N+1, 6) the twist ``(v, w)`` commanded at t_k, in the head frame C (m/s, rad/s).
        features: (N+1, nf) the features the controller read at t_k (m on the image plane; 4n
            stereo, 2n monocular; paper eq. 2 order).
        desired_features: (nf,) s*, the true camera's image at the goal (taught).
        X_WO: the target's pose in the world.
        wall_time: seconds spent simulating (build and post-processing excluded).
        failure_reason: a sentence saying why the run failed (which point, which image, which
            bound), or None when it converged.
        joint_positions: (N+1, 4) SCARA only: q at t_k (rad; m for the quill).
        joint_velocity_commands: (N+1, 4) SCARA only: the joint velocity command computed at t_k.
        limit_flags: (N+1, 2) SCARA only: ``[velocity_scaled, joints_stopped_at_a_position_limit]``
            of the command at t_k.
        contraction_rate: the least-squares slope of log ||e|| against t over the last quarter of
            the run up to the sample it was classified at (``classify``; 1/s, negative when the
            error shrinks), or None.
        time_to_tolerance: the first time the error reached the tolerance (s; converged), or the
            time it would at ``contraction_rate`` (converging), or None.

        true_features: (N+1, nf) the exact features at the logged poses (what a noise-free camera
            sees; equal to ``features`` without a measurement model).
        steady_state_start: the first sample of the steady state (``steady_state()``): the
            start of the last quarter of the run, or the sample it converged at if later.

    Derived: ``steps``, ``error_norms``, ``true_error_norms``, ``steady_state()``, ``initial_error_norm``, ``final_error_norm``,
    ``converged``, ``joint_limit_hits``, ``velocity_limit_hits``, ``p_OC``, ``rpy_OC``, ``X_OC(k)``;
    ``summary()`` is what ``summary.json`` holds.
    """

    scenario: Scenario
    status: Status
    times: np.ndarray
    x_WC: np.ndarray
    twists: np.ndarray
    features: np.ndarray
    desired_features: np.ndarray
    X_WO: RigidTransform
    wall_time: float
    failure_reason: str | None = None
    joint_positions: np.ndarray | None = None
    joint_velocity_commands: np.ndarray | None = None
    limit_flags: np.ndarray | None = None
    contraction_rate: float | None = None
    time_to_tolerance: float | None = None
    true_features: np.ndarray | None = None
    steady_state_start: int | None = None

    @property
    def jacobian(self) -> str:
        return self.scenario.controller.jacobian

    @property
    def label(self) -> str:
        """What distinguishes this run in a comparison: its Jacobian choice, and the adaptive gain
        when it has one (mathtext for lambda)."""
        if self.scenario.controller.adaptive_gain is None:
            return self.jacobian
        return f"{self.jacobian}, adaptive $\\lambda$"

    @property
    def folder_name(self) -> str:
        """The run's folder in a comparison (``stereo``, ``stereo-adaptive_gain``)."""
        adaptive = self.scenario.controller.adaptive_gain is not None
        return f"{self.jacobian}-adaptive_gain" if adaptive else self.jacobian

    @property
    def steps(self) -> int:
        return len(self.times) - 1

    @property
    def error_norms(self) -> np.ndarray:
        return np.linalg.norm(self.features - self.desired_features, axis=1)

    @property
    def true_error_norms(self) -> np.ndarray:
        """||s_true - s*|| at each t_k: the error of the exact features (m)."""
        truth = self.features if self.true_features is None else self.true_features
        return np.linalg.norm(truth - self.desired_features, axis=1)

    def steady_state(self, start: int | None = None) -> dict:
        """Statistics of the run from sample ``start`` (default ``steady_state_start``: the last
        quarter of the run, or from where it converged if later) to its end: the measured and the
        true image error norms (m: mean, rms, max), the camera's pose error from the goal
        (position in m, rotation angle in rad: rms, max), the number of samples and the expected
        noise norm."""
        if start is None:
            start = 0 if self.steady_state_start is None else self.steady_state_start
        X_CO_goal = self.scenario.X_CO_desired
        position, angle = [], []
        for k in range(start, len(self.times)):
            X_err = X_CO_goal @ self.X_OC(k)  # the camera in the goal camera frame
            position.append(np.linalg.norm(X_err.translation()))
            angle.append(abs(X_err.rotation().ToAngleAxis().angle()))

        def stats(x, keys=("mean", "rms", "max")):
            x = np.asarray(x, dtype=float)
            values = {"mean": x.mean(), "rms": np.sqrt(np.mean(x**2)), "max": x.max()}
            return {key: float(values[key]) for key in keys}

        return {
            "from_time": float(self.times[start]),
            "samples": len(self.times) - start,
            "noise_norm": noise_norm(self.scenario),
            "error_norm": stats(self.error_norms[start:]),
            "true_error_norm": stats(self.true_error_norms[start:]),
            "position_error": stats(position, ("rms", "max")),
            "rotation_error": stats(angle, ("rms", "max")),
        }

    @property
    def initial_error_norm(self) -> float:
        return float(self.error_norms[0])

    @property
    def final_error_norm(self) -> float:
        return float(self.error_norms[-1])

    @property
    def converged(self) -> bool:
        return self.status is Status.CONVERGED

    @property
    def joint_limit_hits(self) -> int:
        """Samples at which a joint was stopped at a position limit."""
        return 0 if self.limit_flags is None else int(np.count_nonzero(self.limit_flags[:, 1]))

    @property
    def velocity_limit_hits(self) -> int:
        """Samples at which the joint command was scaled down to the velocity limits."""
        return 0 if self.limit_flags is None else int(np.count_nonzero(self.limit_flags[:, 0]))

    def X_OC(self, k: int) -> RigidTransform:
        return self.X_WO.inverse() @ geometry.transform_from_pose_vector(self.x_WC[k])

    @property
    def p_OC(self) -> np.ndarray:
        """(N+1, 3) camera position in the object frame (m)."""
        return np.array([self.X_OC(k).translation() for k in range(len(self.times))])

    @property
    def rpy_OC(self) -> np.ndarray:
        """(N+1, 3) roll, pitch, yaw of R_OC (rad), Drake's RollPitchYaw."""
        return np.array(
            [RollPitchYaw(self.X_OC(k).rotation()).vector() for k in range(len(self.times))]
        )

    def summary(self) -> dict:
        """The run's figures, as written to ``summary.json`` (keys in docs/reference/outputs.md)."""
        summary = {
            "scenario": self.scenario.name,
            "jacobian": self.jacobian,
            "robot": self.scenario.robot,
            "status": self.status.label,
            "failure_reason": self.failure_reason,
            "converged": self.converged,
            "steps": self.steps,
            "period": self.scenario.controller.period,
            "final_time": float(self.times[-1]),
            "initial_error_norm": self.initial_error_norm,
            "final_error_norm": self.final_error_norm,
            "convergence_tolerance": self.scenario.convergence_tolerance,
            "contraction_rate": self.contraction_rate,
            "time_to_tolerance": self.time_to_tolerance,
            "steady_state": self.steady_state(),
            "final_p_OC": self.p_OC[-1].tolist(),
            "final_rpy_OC": self.rpy_OC[-1].tolist(),
            "desired_features": self.desired_features.tolist(),
            "wall_time": self.wall_time,
            "camera": {
                "focal_length": self.scenario.camera.focal_length,
                "baseline": self.scenario.camera.baseline,
            },
            "measurement": dataclasses.asdict(self.scenario.measurement),
            "gain": self.scenario.controller.gain,
            "adaptive_gain": None
            if self.scenario.controller.adaptive_gain is None
            else dataclasses.asdict(self.scenario.controller.adaptive_gain),
            "assumed_calibration": {
                "focal_length": self.scenario.assumed_focal_length,
                "baseline": self.scenario.assumed_baseline,
            },
            "versions": versions(),
        }
        if self.joint_positions is not None:
            summary.update({
                "arm_law": self.scenario.scara.law,
                "joint_limit_hits": self.joint_limit_hits,
                "velocity_limit_hits": self.velocity_limit_hits,
                "final_joint_positions": self.joint_positions[-1].tolist(),
            })  # fmt: skip
        return summary


def versions() -> dict:
    """The versions that produced a result: drake-ibvs, Drake, Python."""
    return {
        "drake_ibvs": __version__,
        "drake": _distribution_version("drake"),
        "python": platform.python_version(),
    }


def _distribution_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


@dataclasses.dataclass
class BatchResult:
    """B simulated runs of one scenario; sample b is ``simulate(scenario.with_initial_error(X_b))``
    (with its measurement seed, ``seeds[b]``), and ``sample(b)`` is that run's ``Result`` (with
    histories). ``simulate`` itself is ``sample(0)`` of a batch of one.

    Histories (optional) have one row per control sample k = 0..K of the batch run (K: the last
    step any sample ran); a sample that stopped at step k keeps its pose, features and a zero twist
    (and zero joint commands and flags) after k (its single run's rows are 0..k).
    """

    scenario: Scenario
    status_codes: np.ndarray  # (B,) int, Status codes
    steps: np.ndarray  # (B,) int: the step at which each run stopped (N when it ran to the end;
    # with stop_converged, a converged run stops at the sample it converged at)
    initial_error_norms: np.ndarray  # (B,) m
    final_error_norms: np.ndarray  # (B,) m
    final_x_WC: np.ndarray  # (B, 7)
    desired_features: np.ndarray  # (nf,)
    wall_time: float  # s, simulation only
    times: np.ndarray | None = None  # (K+1,)
    x_WC: np.ndarray | None = None  # (K+1, B, 7)
    twists: np.ndarray | None = None  # (K+1, B, 6)
    features: np.ndarray | None = None  # (K+1, B, nf)
    # SCARA only: each sample's joint-limit hits (as Result.joint_limit_hits) and, with
    # histories, its joint positions (K+1, B, 4).
    joint_limit_hits: np.ndarray | None = None
    joint_positions: np.ndarray | None = None
    # outcome.classify's figures per sample (NaN for None): the sample it was classified at
    # (converged: the first sample at the tolerance), e_end / e_0, the contraction rate (1/s),
    # the time to tolerance (s).
    end_steps: np.ndarray | None = None
    stop_codes: np.ndarray | None = None  # (B,) the failure code each sample stopped on (0: none)
    final_error_ratios: np.ndarray | None = None
    contraction_rates: np.ndarray | None = None
    times_to_tolerance: np.ndarray | None = None
    seeds: np.ndarray | None = None  # (B,) the measurement seeds (with a measurement model)
    error_norms: np.ndarray | None = None  # (K+1, B) each sample's ||s_k - s*|| (m)
    X_WO: RigidTransform | None = None  # the target's pose in the world
    initial_errors: np.ndarray | None = None  # (B, 4, 4) X_b; None: the scenario's own start
    # With histories, as Result's per sample: the exact features (K+1, B, nf), why each sample
    # failed (B; None where it converged) and, SCARA only, the joint velocity commands
    # (K+1, B, 4) and limit flags (K+1, B, 2).
    true_features: np.ndarray | None = None
    failure_reasons: list | None = None
    joint_velocity_commands: np.ndarray | None = None
    limit_flags: np.ndarray | None = None

    @property
    def batch_size(self) -> int:
        return len(self.status_codes)

    @property
    def statuses(self) -> list[Status]:
        return [Status(int(code)) for code in self.status_codes]

    @property
    def trajectory_steps(self) -> int:
        """Control steps simulated, all samples together."""
        return int(self.steps.sum())

    def sample_scenario(self, b: int) -> Scenario:
        """Sample b's scenario: its initial error and measurement seed in the batch's scenario."""
        scenario = self.scenario
        if self.initial_errors is not None:
            scenario = scenario.with_initial_error(RigidTransform(self.initial_errors[b]))
        if self.seeds is not None and int(self.seeds[b]) != scenario.measurement.seed:
            measurement = dataclasses.replace(scenario.measurement, seed=int(self.seeds[b]))
            scenario = dataclasses.replace(scenario, measurement=measurement)
        return scenario

    def sample(self, b: int) -> Result:
        """Sample b's run: the ``Result`` that ``simulate(sample_scenario(b))`` returns (its rows
        0..steps[b]; ``wall_time`` is the batch's). A batch run with ``stop_converged`` ends a
        converged sample at the sample it converged at, where ``simulate`` runs on.

        Raises:
            ValueError: the batch kept no histories (``simulate_batch(..., histories=True)``).
        """
        if self.x_WC is None:
            raise ValueError(
                "BatchResult.sample needs the histories: simulate_batch(histories=True)"
            )
        k = int(self.steps[b])

        def history(rows):  # sample b's rows 0..k
            return None if rows is None else np.ascontiguousarray(rows[: k + 1, b])

        status = Status(int(self.status_codes[b]))
        scenario = self.sample_scenario(b)
        # The last quarter of the run, or from where it converged if that is later (a noisy run
        # settles under its floor before its true error has decayed to the noise's level).
        converged_at = int(self.end_steps[b]) if status is Status.CONVERGED else 0
        steady_state_start = max(converged_at, k - rate_window(horizon_steps(scenario)), 0)
        return Result(
            scenario=scenario,
            status=status,
            times=self.times[: k + 1],
            x_WC=history(self.x_WC),
            twists=history(self.twists),
            features=history(self.features),
            desired_features=self.desired_features,
            X_WO=self.X_WO,
            wall_time=self.wall_time,
            failure_reason=None if self.failure_reasons is None else self.failure_reasons[b],
            joint_positions=history(self.joint_positions),
            joint_velocity_commands=history(self.joint_velocity_commands),
            limit_flags=history(self.limit_flags),
            contraction_rate=_optional(self.contraction_rates[b]),
            time_to_tolerance=_optional(self.times_to_tolerance[b]),
            true_features=history(self.true_features),
            steady_state_start=steady_state_start,
        )


def _optional(value) -> float | None:
    """A per-sample figure as Result holds it (NaN: None)."""
    return None if np.isnan(value) else float(value)
