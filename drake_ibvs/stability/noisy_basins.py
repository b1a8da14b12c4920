"""The 6-D basin study with image noise: where stereo earns its second camera.

The noise-free 6-D study (``basins_6d.basin_study_6d``) compares the laws on exact images. Here the
same kind of starts (X_err uniform in ``sweep_spec.STUDY_BOX``, feasible for every law compared: the
points in front of the camera) run twice per Jacobian choice: without noise and with Gaussian
noise of ``noise_std`` on every image coordinate (the paper's 10 um by default), each sample
drawing its own noise (``sweep_spec.sample_seed``). The laws are the paper's stereo law, the
conventional monocular one (``mono_desired``: the goal's depths) and the realistic monocular
baseline (``mono_estimated``: the depths of a pose estimate from the one image); every sample of
every law runs in the batched loop.

For each law and measurement: the fraction converged (a noisy run converges when its error falls
to, and stays within, the noise floor to the end of the run: ``outcome.classify_history``) with
its 95 % Wilson interval, the status counts, and the at-rest error of the converged runs: the
distribution (median, 90th and 99th percentiles, maximum) of the camera's final position and
rotation error from the goal, beside the linearised loop's prediction of its RMS at the goal,
``Sigma = lambda T / (2 - lambda T) sigma^2 (J^T J)^-1`` (``points_noise.predicted_steady_state``).
"""

import dataclasses

import numpy as np

from drake_ibvs.conventions import Status
from drake_ibvs.scenarios import MeasurementConfig, Scenario
from drake_ibvs.stability.basins import run_sweep, start_statuses
from drake_ibvs.stability.points_noise import predicted_steady_state
from drake_ibvs.stability.pool import default_workers, study_executor
from drake_ibvs.stability.sweep_result import wilson_interval
from drake_ibvs.stability.sweep_spec import DEFAULT_BATCH, STUDY_BOX, SweepSpec, error_from_point

NOISE_STD = 1e-5  # m per image coordinate: the paper's 10 um pixel
JACOBIANS = ("stereo", "mono_desired", "mono_estimated")
SAMPLES = 10_000  # feasible starts per law (10^5 available)
QUANTILES = {"median": 50.0, "p90": 90.0, "p99": 99.0, "max": 100.0}


def _distribution(values: np.ndarray) -> dict | None:
    if not len(values):
        return None
    return {name: float(np.percentile(values, q)) for name, q in QUANTILES.items()}


def feasible_starts(base: Scenario, samples: int, jacobians, seed: int) -> np.ndarray:
    """The first ``samples`` points of one seeded stream of X_err uniform in ``STUDY_BOX`` that
    every law can start from (its camera sees every point in front of it), (samples, 6)."""
    rng = np.random.default_rng(seed)
    box = np.array(list(STUDY_BOX.values()))
    chosen = np.zeros((0, 6))
    while len(chosen) < samples:
        block = rng.uniform(-box, box, (max(samples, 1000), 6))
        errors = np.array([error_from_point(p).GetAsMatrix4() for p in block])
        ok = np.ones(len(block), dtype=bool)
        for kind in jacobians:
            ok &= start_statuses(base.with_jacobian(kind), errors) == 0
        chosen = np.concatenate([chosen, block[ok]])
    return chosen[:samples]


def _group_summary(arrays: dict, prediction: dict | None, at_rest: bool) -> dict:
    codes = arrays["status"]
    ran = codes != int(Status.INFEASIBLE_START)
    converged = codes == int(Status.CONVERGED)
    n, x = int(np.count_nonzero(ran)), int(np.count_nonzero(converged))
    counts = {}
    for code in np.unique(codes):
        counts[Status(int(code)).label] = int(np.count_nonzero(codes == code))
    return {
        "fraction": {
            "converged": x / n if n else None,
            "interval_95": wilson_interval(x, n),
            "feasible": n,
        },
        "counts": counts,
        # Exact runs stop at the tolerance: their final error is the tolerance's, not a rest.
        "at_rest": None
        if not at_rest
        else {
            "position_error_m": _distribution(arrays["final_position_error"][converged]),
            "rotation_error_rad": _distribution(arrays["final_rotation_error"][converged]),
            "predicted_rms": prediction,
        },
    }


def noisy_basin_study_6d(
    base: Scenario,
    samples: int = SAMPLES,
    noise_std: float = NOISE_STD,
    jacobians: tuple = JACOBIANS,
    seed: int = 0,
    workers: int | None = None,
    executor=None,
    batch: int = DEFAULT_BATCH,
    progress=None,
) -> dict:
    """The study of the module docstring, as plain data: ``samples``, ``noise_std``, ``seed``,
    ``box``; per law, ``exact`` and ``noisy`` (each ``fraction``, ``counts``, ``at_rest``) and
    ``trajectory_steps``, ``elapsed_s``; ``stereo_vs_mono``: per monocular law and measurement,
    how many starts converge with stereo only and with the monocular law only."""
    workers = default_workers() if workers is None else workers
    with study_executor(workers, executor) as runner:
        return _study(base, samples, noise_std, jacobians, seed, workers, runner, batch, progress)


def _study(base, samples, noise_std, jacobians, seed, workers, executor, batch, progress):
    points = feasible_starts(base, samples, jacobians, seed)
    noisy_base = dataclasses.replace(
        base, measurement=MeasurementConfig(noise_std=noise_std, seed=seed)
    )
    out = {
        "base": base.name,
        "samples": samples,
        "noise_std": noise_std,
        "seed": seed,
        "box": dict(STUDY_BOX),
        "gain_T": base.controller.gain * base.controller.period,
        "laws": {},
        "stereo_vs_mono": {},
    }
    statuses = {}
    for kind in jacobians:
        entry = {"trajectory_steps": 0, "elapsed_s": 0.0}
        for label, scenario in (("exact", base), ("noisy", noisy_base)):
            if progress:
                progress(f"noisy 6-D basin study: {kind}, {label} ({samples} starts)")
            spec = SweepSpec(slice="random", samples=samples, jacobians=(kind,), sensors=(False,))
            result = run_sweep(
                scenario, spec, workers=workers, executor=executor, batch=batch, points=points
            )
            arrays = result.groups[(kind, False)]
            statuses[(kind, label)] = arrays["status"]
            sigma = noise_std if label == "noisy" else 0.0
            prediction = (
                predicted_steady_state(scenario.with_jacobian(kind), sigma) if sigma > 0 else None
            )
            entry[label] = _group_summary(arrays, prediction, at_rest=sigma > 0)
            entry["trajectory_steps"] += result.trajectory_steps
            entry["elapsed_s"] += result.elapsed
        out["laws"][kind] = entry
    converged = int(Status.CONVERGED)
    for kind in jacobians:
        if kind == "stereo" or "stereo" not in jacobians:
            continue
        out["stereo_vs_mono"][kind] = {}
        for label in ("exact", "noisy"):
            stereo, mono = statuses[("stereo", label)], statuses[(kind, label)]
            out["stereo_vs_mono"][kind][label] = {
                "stereo_only": int(np.count_nonzero((stereo == converged) & (mono != converged))),
                "mono_only": int(np.count_nonzero((mono == converged) & (stereo != converged))),
            }
    return out
