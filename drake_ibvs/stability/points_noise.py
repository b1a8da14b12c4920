"""How many points against how much noise: the paper's open question, measured.

The paper's conclusion leaves open "the appropriate number of feature points to reduce noise or
quantization error". This study runs the paper's free-camera loop (case 1's geometry and gain) with
n = 3..12 points on a circle of radius 100 mm (n = 4: a 141 mm square), coplanar or alternately 5 cm in front of and behind
the plane, with Gaussian image noise (``measurement.noise_std``) or rounding to 10 um pixels, for
the stereo and the mono_desired laws, and measures:

- the steady state at the goal (a run that starts there): the camera's position and rotation error
  and the true image error, against the closed form of the linearised loop with white measurement
  noise n_k (sigma per coordinate). Near the goal, with an exact Jacobian J (both laws there),
  ``dx[k+1] = (1 - lambda T) dx[k] - lambda T J^+ n[k]``, so the stationary covariance of the pose
  error (camera-frame twist coordinates) is

      Sigma = lambda T / (2 - lambda T) sigma^2 (J^T J)^-1,

  the position and rotation RMS errors are sqrt(trace) of its blocks, and the true image error's
  RMS is sigma sqrt(6 lambda T / (2 - lambda T)), whatever n: more points shrink the pose error
  (about as 1 / sqrt(n)), not the image error.
- the basin: the fraction of random 6-D starts (``sweep_spec.RANDOM_BOX``) that converge, with its
  95 % Wilson interval, without noise and at the largest noise level (a noisy run converges when
  its error settles within ``outcome.NOISE_FLOOR_MULTIPLE`` times the noise's expected norm).
"""

import dataclasses
import math

import numpy as np

from drake_ibvs import geometry
from drake_ibvs.scenarios import MeasurementConfig, Scenario, SensorConfig
from drake_ibvs.simulation import simulate
from drake_ibvs.stability.basins import run_sweep
from drake_ibvs.stability.pool import study_executor
from drake_ibvs.stability.sweep_spec import SweepSpec

POINT_COUNTS = (3, 4, 6, 8, 12)
# m per image coordinate: 0.1, 0.5 and 2 pixels of 10 um.
NOISE_LEVELS = (1e-6, 5e-6, 2e-5)
PIXEL_SIZE = 10e-6  # the sensor of the rounding runs
JACOBIANS = ("stereo", "mono_desired")
# m. Not the paper's square's circumradius (141 mm): the goal camera of paper-case1 is 141 mm off
# the target's axis, so it would sit on the circle's cylinder, where three points' monocular
# interaction matrix is singular (the known singularity cylinder of three-point IBVS, Michel and
# Rives 1993; cond = 1.2e16 measured).
RADIUS = 0.1
RELIEF = 0.05  # m: the non-coplanar sets' points alternately this far in front and behind
STEADY_DURATION = 60.0  # s at the goal
STEADY_DURATION_QUICK = 20.0
BASIN_SAMPLES = 100  # random starts per (set, law, noise)
BASIN_SAMPLES_QUICK = 10


def point_set(n: int, coplanar: bool) -> list:
    """n points on a circle of radius ``RADIUS`` in O's x-y plane (a regular polygon starting at
    45 deg, so n = 4 is a square with the paper's orientation), or alternately ``RELIEF`` in front
    of and behind it.

    Raises:
        ValueError: three points are always coplanar.
    """
    if n == 3 and not coplanar:
        raise ValueError("three points always lie in one plane")
    angles = math.pi / 4 + 2 * math.pi * np.arange(n) / n
    z = np.zeros(n) if coplanar else RELIEF * (-1.0) ** np.arange(n)
    return np.column_stack([RADIUS * np.cos(angles), RADIUS * np.sin(angles), z]).tolist()


def point_sets(counts=POINT_COUNTS) -> list:
    """(n, coplanar) of the study: every count coplanar, and not coplanar from four points."""
    return [(n, coplanar) for n in counts for coplanar in (True, False) if coplanar or n > 3]


def study_scenario(
    base: Scenario,
    n: int,
    coplanar: bool,
    kind: str,
    noise_std: float = 0.0,
    quantize: bool = False,
    seed: int = 0,
) -> Scenario:
    """The base scenario with the study's point set, law and measurement model."""
    scenario = base.with_jacobian(kind)
    target = dataclasses.replace(scenario.target, points=point_set(n, coplanar))
    camera = scenario.camera
    if quantize:
        # A sensor large enough for any view of the basin box's feasible starts.
        camera = dataclasses.replace(
            camera, sensor=SensorConfig(width=7000, height=7000, pixel_size=PIXEL_SIZE)
        )
    measurement = MeasurementConfig(noise_std=noise_std, quantize=quantize, seed=seed)
    return dataclasses.replace(scenario, target=target, camera=camera, measurement=measurement)


def goal_jacobian(scenario: Scenario) -> np.ndarray:
    """The image Jacobian at the goal (the true one: both laws use it there)."""
    p_CP = scenario.X_CO_desired.multiply(scenario.p_OP.T).T
    cam = scenario.camera
    if scenario.jacobian_kind.is_stereo:
        s = geometry.stereo_project(p_CP, cam.focal_length, cam.baseline)
        return geometry.stereo_image_jacobian(s, cam.focal_length, cam.baseline)
    s = geometry.mono_project(p_CP, cam.focal_length)
    return geometry.mono_interaction_matrix(s, p_CP[:, 2], cam.focal_length)


def predicted_steady_state(scenario: Scenario, sigma: float) -> dict:
    """The closed form of the module docstring: RMS position (m), rotation (rad) and true image
    error (m) of the loop at rest at the goal under white noise sigma per coordinate."""
    lam_T = scenario.controller.gain * scenario.controller.period
    J = goal_jacobian(scenario)
    if np.linalg.cond(J) > 1e8:  # singular at the goal: no stationary covariance
        return None
    Sigma = lam_T / (2.0 - lam_T) * sigma**2 * np.linalg.inv(J.T @ J)
    return {
        "position_rms": float(np.sqrt(np.trace(Sigma[:3, :3]))),
        "rotation_rms": float(np.sqrt(np.trace(Sigma[3:, 3:]))),
        "true_image_rms": float(sigma * np.sqrt(6.0 * lam_T / (2.0 - lam_T))),
        "condition_number": float(np.linalg.cond(J)),
    }


def measured_steady_state(scenario: Scenario) -> dict:
    """A run that starts at the goal: the RMS errors after its first 3 / (lambda T) samples (the
    settling of the noise's response; the rest is stationary)."""
    start = dataclasses.replace(scenario, initial_error=type(scenario.initial_error)())
    result = simulate(start)
    lam_T = scenario.controller.gain * scenario.controller.period
    k0 = min(int(math.ceil(3.0 / lam_T)), result.steps // 2)
    steady = result.steady_state(start=k0)
    return {
        "status": result.status.label,
        "samples": steady["samples"],
        "position_rms": steady["position_error"]["rms"],
        "rotation_rms": steady["rotation_error"]["rms"],
        "true_image_rms": steady["true_error_norm"]["rms"],
        "measured_image_rms": steady["error_norm"]["rms"],
    }


def steady_state_study(base: Scenario, counts, noises, jacobians, duration, progress) -> list:
    """One row per (point set, law, measurement): measured and predicted steady-state errors."""
    rows = []
    for n, coplanar in point_sets(counts):
        for kind in jacobians:
            models = [(sigma, False) for sigma in noises] + [(0.0, True)]
            for sigma, quantize in models:
                scenario = study_scenario(base, n, coplanar, kind, sigma, quantize)
                scenario = dataclasses.replace(scenario, duration=duration)
                row = {
                    "points": n,
                    "coplanar": coplanar,
                    "jacobian": kind,
                    "noise_std": sigma,
                    "quantize": quantize,
                    "measured": measured_steady_state(scenario),
                }
                # Rounding is deterministic, not white noise: no closed form.
                row["predicted"] = None if quantize else predicted_steady_state(scenario, sigma)
                rows.append(row)
            progress(f"steady state: {n} points ({'coplanar' if coplanar else '3-D'}), {kind}")
    return rows


def basin_study(base: Scenario, counts, noises, jacobians, samples, workers, progress) -> list:
    """One row per (point set, noise): the converged fraction of random 6-D starts per law (one
    process pool for every sweep; stopped at once on an interrupt)."""
    with study_executor(workers) as pool:
        return _basin_rows(base, counts, noises, jacobians, samples, pool, progress)


def _basin_rows(base, counts, noises, jacobians, samples, pool, progress) -> list:
    rows = []
    for n, coplanar in point_sets(counts):
        for sigma in noises:
            scenario = study_scenario(base, n, coplanar, jacobians[0], sigma)
            spec = SweepSpec(
                slice="random",
                samples=samples,
                seed=1,
                jacobians=tuple(jacobians),
                sensors=(False,),
            )
            # Noisy runs batch too: each sample draws from its own seed (sweep_spec.sample_seed).
            sweep = run_sweep(scenario, spec, workers=1, executor=pool)
            fractions = sweep.fractions()
            rows.append({
                "points": n,
                "coplanar": coplanar,
                "noise_std": sigma,
                "fractions": {kind: fractions[kind]["unbounded"] for kind in jacobians},
                "counts": {kind: sweep.counts()[kind]["unbounded"] for kind in jacobians},
            })  # fmt: skip
            progress(f"basin: {n} points ({'coplanar' if coplanar else '3-D'}), noise {sigma:g} m")
    return rows


def points_noise_study(
    base: Scenario, quick: bool = False, workers=None, progress=lambda text: None
) -> dict:
    """The whole study (``analyse``'s ``points_noise`` section)."""
    counts = (3, 4, 8) if quick else POINT_COUNTS
    noises = NOISE_LEVELS[1:] if quick else NOISE_LEVELS
    duration = STEADY_DURATION_QUICK if quick else STEADY_DURATION
    samples = BASIN_SAMPLES_QUICK if quick else BASIN_SAMPLES
    return {
        "base": base.name,
        "gain_T": base.controller.gain * base.controller.period,
        "radius": RADIUS,
        "relief": RELIEF,
        "pixel_size": PIXEL_SIZE,
        "steady_state_duration": duration,
        "steady_state": steady_state_study(base, counts, noises, JACOBIANS, duration, progress),
        "basin_samples": samples,
        "basins": basin_study(
            base, counts, (0.0, noises[-1]), JACOBIANS, samples, workers, progress
        ),
    }
