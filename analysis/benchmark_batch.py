"""Benchmark of the batch loop: microseconds per trajectory-step against the batch size.

One trajectory-step is one control step of one sample. The stereo loop with 4 points (the paper's
case 2, 400 steps) is run from B random initial errors around the paper's (B = 1, 10, 100, 1000,
10^4) as one ``simulate_batch``, in this process, beside the single-run loop (``simulate`` of the
same scenario, its microseconds per step); then a 10^4 batch is split over a 2-process
``ProcessPoolExecutor`` (spawn; the scenario travels as YAML text, the initial errors as arrays)
and timed from submission to the last result, with the workers already started; last, the
kinematic SCARA (the paper's experiment, 3 points) batched beside its single run; last, whole
sweeps (``run_sweep`` of random 6-D starts, stereo, unbounded image: chunking, transport,
classification included) on the default executor (a 2-process spawn pool) and on a 2-worker Dask
``LocalCluster`` (loopback only), and the peak memory of a 10^5-sample sweep (this process and its
workers: a sweep keeps only per-sample outcomes). The figures are
wall-clock simulation times (``simulate_batch``'s ``wall_time``: Initialize and AdvanceTo; not the
diagram's construction, reported apart), with the process's CPU time beside them (on a shared
machine the wall time also counts what other processes took). Not a test: nothing is asserted.

    python3 analysis/benchmark_batch.py [--quick] [--no-allocator-tuning] [--sweeps-only]
"""

import argparse
import concurrent.futures
import dataclasses
import multiprocessing
import os
import resource
import time

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.batch import tune_allocator
from drake_ibvs.scenarios import Scenario, load_scenario, parse_scenario
from drake_ibvs.simulation import simulate, simulate_batch

SCENARIO = "paper-case2"


def initial_errors(scenario: Scenario, count: int, seed: int = 0) -> np.ndarray:
    """(count, 4, 4) initial errors: the scenario's, perturbed by 5 cm and 5 deg (1 sigma)."""
    rng = np.random.default_rng(seed)
    X = scenario.initial_error.GetDeterministicValue()
    rpy = RollPitchYaw(X.rotation()).vector()
    return np.array(
        [
            RigidTransform(
                RollPitchYaw(rpy + np.radians(rng.normal(0.0, 5.0, 3))),
                X.translation() + rng.normal(0.0, 0.05, 3),
            ).GetAsMatrix4()
            for _ in range(count)
        ]
    )


def scara_errors(count: int, seed: int = 0) -> np.ndarray:
    """(count, 4, 4) reachable starts of the experiment: x, y, z within 5 cm, yaw within 30 deg."""
    rng = np.random.default_rng(seed)
    return np.array(
        [
            RigidTransform(
                RollPitchYaw(0.0, 0.0, rng.uniform(-0.5, 0.5)), rng.uniform(-0.05, 0.05, 3)
            ).GetAsMatrix4()
            for _ in range(count)
        ]
    )


def peak_memory_mb() -> float:
    """This process's peak resident memory (MB; Linux reports kilobytes)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_single(scenario: Scenario, repeats: int) -> float:
    """Best microseconds per step of the single-run loop (``simulate``)."""
    figures = []
    for _ in range(repeats):
        result = simulate(scenario)
        figures.append(result.wall_time / result.steps)
    return 1e6 * min(figures)


def run_chunk(scenario_yaml: str, X_errs: np.ndarray, stop_converged: bool = True) -> tuple:
    """One batch: ``(simulation wall time, trajectory_steps, build time, CPU time)`` (s; the CPU
    time of this process for the whole call, build included: beside the wall time it shows how
    much of a core the process had)."""
    scenario = parse_scenario(scenario_yaml)
    start, cpu_start = time.perf_counter(), time.process_time()
    result = simulate_batch(scenario, X_errs, stop_converged=stop_converged)
    total, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    return (
        result.wall_time,
        result.trajectory_steps,
        total - result.wall_time,
        cpu,
        peak_memory_mb(),
    )


def _initialize_worker(allocator_tuning: bool) -> None:
    if allocator_tuning:
        tune_allocator()


def time_two_processes(scenario: Scenario, X_errs: np.ndarray, allocator_tuning: bool) -> dict:
    """The batch split over 2 spawned processes, timed from submission to the last result."""
    text = yaml_dump_typed(scenario)
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(
        2, mp_context=context, initializer=_initialize_worker, initargs=(allocator_tuning,)
    ) as pool:
        # Warm the workers (imports, Drake) before timing.
        list(pool.map(run_chunk, [text] * 2, [X_errs[:2]] * 2))
        start = time.perf_counter()
        results = list(pool.map(run_chunk, [text] * 2, np.array_split(X_errs, 2)))
        elapsed = time.perf_counter() - start
    steps = sum(r[1] for r in results)
    return {
        "elapsed_s": elapsed,
        "trajectory_steps": steps,
        "us_per_trajectory_step": 1e6 * elapsed / steps,
        "worker_simulation_s": [r[0] for r in results],
        "worker_build_s": [r[2] for r in results],
        "worker_cpu_s": [r[3] for r in results],
        "worker_peak_mb": [r[4] for r in results],
    }


def time_sweep(
    scenario: Scenario, samples: int, batch: int, executor=None, kind: str = "stereo"
) -> dict:
    """A whole random sweep (one Jacobian choice, unbounded image) on the default executor or
    ``executor``."""
    from drake_ibvs.stability.basins import run_sweep
    from drake_ibvs.stability.sweep_spec import SweepSpec

    spec = SweepSpec(slice="random", samples=samples, jacobians=(kind,), sensors=(False,))
    cpu_start = _cpu_seconds()
    result = run_sweep(scenario, spec, workers=2, executor=executor, batch=batch)
    return {
        "elapsed_s": result.elapsed,
        "runs": result.num_runs,
        "trajectory_steps": result.trajectory_steps,
        "runs_per_second": result.throughput,
        "us_per_trajectory_step": 1e6 * result.elapsed / max(result.trajectory_steps, 1),
        "cpu_s": _cpu_seconds() - cpu_start,
        "fractions": result.fractions()[kind]["unbounded"],
    }


def _cpu_seconds() -> float:
    """CPU time of this process and of its finished children (s)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


# The batched loop's variants: (label, scenario overrides, stop converged samples).
VARIANTS = [
    ("stereo", {}, True),
    ("stereo, converged samples run on", {}, False),
    ("stereo, noise 10 um", {"measurement.noise_std": 1e-5}, True),
    (
        "mono_desired, noise 10 um",
        {"controller.jacobian": "mono_desired", "measurement.noise_std": 1e-5},
        True,
    ),
    ("mono_estimated", {"controller.jacobian": "mono_estimated"}, True),
    ("mono_estimated, converged samples run on", {"controller.jacobian": "mono_estimated"}, False),
    (
        "mono_estimated, noise 10 um",
        {"controller.jacobian": "mono_estimated", "measurement.noise_std": 1e-5},
        True,
    ),
    (
        "stereo, dropped frames 10 %, noise 10 um",
        {"measurement.dropout_probability": 0.1, "measurement.noise_std": 1e-5},
        True,
    ),
    (
        "stereo, adaptive gain (4, 0.4, 30)",
        {"controller.adaptive_gain": {"at_zero": 4.0, "at_infinity": 0.4, "slope_at_zero": 30.0}},
        True,
    ),
    ("stereo, latency 36 ms", {"controller.latency": 0.036}, True),
]


# The whole sweeps' loops: (label, Jacobian choice, scenario overrides).
SWEEP_VARIANTS = [
    ("stereo", "stereo", {}),
    ("stereo, noise 10 um", "stereo", {"measurement.noise_std": 1e-5}),
    ("mono_estimated", "mono_estimated", {}),
    ("mono_estimated, noise 10 um", "mono_estimated", {"measurement.noise_std": 1e-5}),
]


def variants(scenario: Scenario, size: int) -> None:
    """Microseconds per trajectory-step of the batched loop's variants at batch size ``size``, in
    this process. A run with a measurement model converges when its error stays at the noise
    floor to the end of the run, so its samples run to the horizon (compare with "converged
    samples run on")."""
    print()
    print(f"batched variants ({SCENARIO}, B = {size}, this process):")
    print("| variant | us per trajectory-step | trajectory-steps | build s |")
    print("|---|---:|---:|---:|")
    X_errs = initial_errors(scenario, size, seed=1)
    for label, overrides, stop_converged in VARIANTS:
        variant = scenario.with_overrides(overrides)
        wall_time, trajectory_steps, build, _, _ = run_chunk(
            yaml_dump_typed(variant), X_errs, stop_converged
        )
        print(
            f"| {label} | {1e6 * wall_time / trajectory_steps:.2f} | {trajectory_steps}"
            f" | {build:.2f} |"
        )


def sweeps(scenario: Scenario, quick: bool) -> None:
    """Whole-sweep throughput on the default executor and on a 2-worker Dask LocalCluster, and
    the peak memory of a 10^5-sample sweep."""
    samples = 2000 if quick else 10_000
    from drake_ibvs.stability.sweep_spec import DEFAULT_BATCH

    batch = DEFAULT_BATCH
    print()
    print(f"whole sweeps: {samples} random starts (6-D box), unbounded, batch {batch}")
    print(
        "| executor | loop | elapsed s | runs/s | trajectory-steps | us per trajectory-step"
        " | CPU s |"
    )
    print("|---|---|---:|---:|---:|---:|---:|")
    # Noisy runs converge when their error stays at the noise floor to the end: they run to the
    # horizon, where noise-free ones stop at the tolerance (more trajectory-steps per run).
    for label, kind, overrides in SWEEP_VARIANTS:
        figures = time_sweep(scenario.with_overrides(overrides), samples, batch, kind=kind)
        print(
            f"| process pool, 2 workers (spawn; start included) | {label}"
            f" | {figures['elapsed_s']:.1f} | {figures['runs_per_second']:.0f}"
            f" | {figures['trajectory_steps']} | {figures['us_per_trajectory_step']:.2f}"
            f" | {figures['cpu_s']:.1f} |"
        )
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        print("| Dask LocalCluster | not installed (pip install -e '.[distributed]') | | | | | |")
    else:
        with (
            LocalCluster(
                n_workers=2,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address="127.0.0.1:0",
            ) as cluster,
            Client(cluster) as client,
        ):
            executor = client.get_executor()
            client.run(tune_allocator)
            time_sweep(scenario, 20, batch, executor)  # warm the workers (imports, Drake)
            cpu_before = sum(client.run(time.process_time).values())
            figures = time_sweep(scenario, samples, batch, executor)
            cpu = sum(client.run(time.process_time).values()) - cpu_before
            print(
                f"| Dask LocalCluster, 2 workers (warm) | stereo | {figures['elapsed_s']:.1f}"
                f" | {figures['runs_per_second']:.0f} | {figures['trajectory_steps']}"
                f" | {figures['us_per_trajectory_step']:.2f} | {cpu:.1f} (workers) |"
            )
    big = 20_000 if quick else 100_000
    figures = time_sweep(scenario, big, batch)
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    print(
        f"{big} samples (default executor): {figures['elapsed_s']:.1f} s,"
        f" {figures['runs_per_second']:.0f} runs/s, {figures['us_per_trajectory_step']:.2f} us per"
        f" trajectory-step, CPU {figures['cpu_s']:.1f} s; peak memory: this process"
        f" {peak_memory_mb():.0f} MB, largest worker {children:.0f} MB;"
        f" converged {figures['fractions']['converged']:.3f} of {figures['fractions']['feasible']}"
    )


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="batches up to 1000, 2000 on 2 cores")
    parser.add_argument(
        "--no-allocator-tuning",
        action="store_true",
        help="leave glibc's allocator at its defaults (see drake_ibvs.batch.tune_allocator)",
    )
    parser.add_argument("--sweeps-only", action="store_true", help="only the whole-sweep figures")
    parser.add_argument(
        "--variants-only", action="store_true", help="only the batched variants' figures"
    )
    args = parser.parse_args(argv)
    tuning = not args.no_allocator_tuning
    if tuning:
        tune_allocator()
    scenario = load_scenario(SCENARIO)
    if args.variants_only:
        variants(scenario, 200 if args.quick else 2000)
        return
    if args.sweeps_only:
        print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        sweeps(scenario, args.quick)
        print(f"load average at the end: {os.getloadavg()[0]:.1f}")
        return
    sizes = [1, 10, 100, 1000] if args.quick else [1, 10, 100, 1000, 10_000]
    two_process_size = 2000 if args.quick else 10_000
    steps = int(round(scenario.duration / scenario.controller.period))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"{SCENARIO}: stereo, 4 points, {steps} steps; allocator tuning {'on' if tuning else 'off'}"
    )
    print(f"load average at start: {load:.1f} on {os.cpu_count()} cores")
    single = time_single(scenario, 1 if args.quick else 3)
    print(f"single-run loop (simulate): {single:8.1f} us/step")
    print()
    print(
        "| batch B | simulation s | build s | us per trajectory-step | CPU us per"
        " trajectory-step (build included) | trajectory-steps |"
    )
    print("|---:|---:|---:|---:|---:|---:|")
    all_errors = initial_errors(scenario, max(max(sizes), two_process_size))
    for size in sizes:
        wall_time, trajectory_steps, build, cpu, _ = run_chunk(
            yaml_dump_typed(scenario), all_errors[:size]
        )
        print(
            f"| {size} | {wall_time:.3f} | {build:.3f} | {1e6 * wall_time / trajectory_steps:.2f}"
            f" | {1e6 * cpu / trajectory_steps:.2f} | {trajectory_steps} |"
        )
    two = time_two_processes(scenario, all_errors[:two_process_size], tuning)
    print()
    print(
        f"2 processes, B = {two_process_size}: {two['elapsed_s']:.2f} s for"
        f" {two['trajectory_steps']} trajectory-steps ="
        f" {two['us_per_trajectory_step']:.2f} us per trajectory-step"
        f" (workers: simulation {', '.join(f'{t:.2f}' for t in two['worker_simulation_s'])} s,"
        f" build {', '.join(f'{t:.2f}' for t in two['worker_build_s'])} s,"
        f" CPU {', '.join(f'{t:.2f}' for t in two['worker_cpu_s'])} s,"
        f" peak memory {', '.join(f'{m:.0f}' for m in two['worker_peak_mb'])} MB)"
    )
    print(f"peak memory of this process: {peak_memory_mb():.0f} MB")
    scara = dataclasses.replace(load_scenario("paper-experiment"), robot="scara_kinematic")
    print()
    print(
        f"kinematic SCARA (paper-experiment, 3 points): single run {time_single(scara, 1):.1f} us/step"
    )
    for size in [10, 100] if args.quick else [10, 100, 1000]:
        wall_time, trajectory_steps, build, cpu, _ = run_chunk(
            yaml_dump_typed(scara), scara_errors(size)
        )
        print(
            f"  batch {size}: {1e6 * wall_time / trajectory_steps:.2f} us per trajectory-step"
            f" (CPU {1e6 * cpu / trajectory_steps:.2f}, build {build:.2f} s)"
        )
    variants(scenario, 200 if args.quick else 2000)
    sweeps(scenario, args.quick)
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
