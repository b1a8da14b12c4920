"""What a command will cost, before any work: ``estimate_run`` (single runs: ``simulate``,
``compare``) and ``estimate_sweep`` (a basin sweep), each an ``Estimate`` of peak memory and wall
time from constants measured on the reference machine (the command line's budget,
``--accept-cost``).

A stability module, not a top-level one: ``estimate_sweep`` models ``run_sweep``'s execution (its
chunks, pool workers and streamed arrays: ``basins``' constants, ``SweepSpec``).
"""

import dataclasses
import math
import os

from drake_ibvs.loop import batches
from drake_ibvs.scenarios import Scenario
from drake_ibvs.stability import disk_arrays
from drake_ibvs.stability.basins import EXECUTOR_CHUNKS, SAMPLES_PER_WORKER, STREAM_THRESHOLD
from drake_ibvs.stability.sweep_spec import DEFAULT_BATCH, SweepSpec

# Measured on this project's reference machine (2 cores, Drake 1.51; analysis notes in the README):
# a drake-ibvs process with Drake loaded and its figures drawn; a single run's memory per control
# step and per target point and step (its logged trajectory and figures), per rendered pixel (the
# images, depth, labels of both cameras and the extraction's arrays), and its CPU time likewise; a
# batched sweep's CPU time per sample and control step (4 points), with a per-chunk overhead; a
# pool worker's memory per sample of its chunk, and what each chunk leaves behind.
PROCESS_BYTES = 260e6
RUN_BYTES_PER_STEP = 9e3
RUN_BYTES_PER_POINT_STEP = 1.2e3
RENDERED_BYTES_PER_PIXEL = 90.0
RUN_SECONDS = 4.0  # start-up, figures
RUN_SECONDS_PER_STEP = 150e-6
RUN_SECONDS_PER_POINT_STEP = 25e-6
RENDERED_SECONDS_PER_PIXEL_STEP = 100e-9
RENDERED_PROCESS_BYTES = 100e6  # Drake's renderer loaded
RENDERED_SECONDS = 1.0
BATCH_SECONDS_PER_SAMPLE_STEP = 1.2e-6
BATCH_SECONDS_PER_CHUNK_STEP = 0.5e-3  # per control step of a chunk, whatever its size
WORKER_BYTES_PER_BATCH_SAMPLE = 40e3
WORKER_BYTES_LEFT_PER_SAMPLE = 17e3  # pydrake 1.51 (the floor) keeps every loop built
SWEEP_BYTES_PER_SAMPLE = 8 * 8  # the 8 per-sample fields kept for each group
STREAMED_BYTES_PER_SAMPLE = 20  # a streamed sweep's temporaries over one group (masks, indices)
SWEEP_SPAWN_SECONDS = 5.0  # a pool's start


@dataclasses.dataclass(frozen=True)
class Estimate:
    """What a command is estimated to need before it starts: peak memory (bytes, over every
    process it starts) and wall time (s), and how they were counted (``basis``, one line)."""

    memory_bytes: float
    seconds: float
    basis: str

    def text(self) -> str:
        return f"about {_bytes_text(self.memory_bytes)} and {_seconds_text(self.seconds)}"


def _bytes_text(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 1e3:.3g} kB"


def _seconds_text(s: float) -> str:
    if s >= 2 * 86400:
        return f"{s / 86400:.3g} days"
    if s >= 2 * 3600:
        return f"{s / 3600:.3g} h"
    if s >= 120:
        return f"{s / 60:.3g} min"
    return f"{s:.2g} s"


def _steps(scenario: Scenario, duration: float | None = None) -> int:
    return max(1, round((duration or scenario.duration) / scenario.controller.period))


def _pixels(scenario: Scenario) -> int:
    sensor = scenario.camera.sensor
    if scenario.vision_kind.value != "rendered" or sensor is None:
        return 0
    return int(sensor.width) * int(sensor.height)


def estimate_run(scenario: Scenario, runs: int = 1) -> Estimate:
    """The cost of ``runs`` single runs of ``scenario`` one after the other, each kept
    (``simulate``, ``compare``): points x steps, and the rendered pixels x steps."""
    steps, points, pixels = _steps(scenario), len(scenario.p_OP), _pixels(scenario)
    memory = (  # every run's trajectory is kept (compare draws them together)
        PROCESS_BYTES
        + runs * steps * (RUN_BYTES_PER_STEP + RUN_BYTES_PER_POINT_STEP * points)
        + (RENDERED_PROCESS_BYTES + RENDERED_BYTES_PER_PIXEL * pixels if pixels else 0.0)
    )
    per_step = (
        RUN_SECONDS_PER_STEP
        + RUN_SECONDS_PER_POINT_STEP * points
        + RENDERED_SECONDS_PER_PIXEL_STEP * pixels
    )
    seconds = RUN_SECONDS + (RENDERED_SECONDS if pixels else 0.0) + runs * steps * per_step
    basis = f"{runs} run(s) of {steps} steps, {points} points" + (
        f", {pixels} pixels" if pixels else ""
    )
    return Estimate(memory, seconds, basis)


def estimate_sweep(
    base: Scenario,
    spec: SweepSpec,
    workers: int | None = 1,
    batch: int = DEFAULT_BATCH,
    samples: int | None = None,
    streamed: bool = False,
) -> Estimate:
    """The cost of ``run_sweep(base, spec, workers=..., batch=...)`` (``samples``: the number of
    points, default the spec's): samples x groups x steps x points, at most ``batch`` samples a
    chunk, on ``workers`` processes (1: this one); the memory of the parent's per-sample results
    and of each worker."""
    if samples is None:
        samples = spec.samples if spec.is_random else spec.grid**2
    groups = len(spec.jacobians) * len(spec.sensors)
    runs = samples * groups
    steps = _steps(base, spec.duration)
    points = len(base.p_OP)
    width = 6 if spec.is_random else 2
    chunk = min(batch, samples)
    cores = max(1, min(workers or 1, os.cpu_count() or 1))
    if streamed and runs >= STREAM_THRESHOLD:  # on disk: a block's and a group's temporaries
        parent = PROCESS_BYTES + samples * STREAMED_BYTES_PER_SAMPLE + disk_arrays._BLOCK * 200
    else:
        parent = PROCESS_BYTES + samples * (width * 8 + groups * SWEEP_BYTES_PER_SAMPLE)
    if batches(base):
        point_factor = 0.5 + points / 8.0
        cpu = runs * steps * point_factor * BATCH_SECONDS_PER_SAMPLE_STEP
        cpu += math.ceil(samples / chunk) * groups * steps * BATCH_SECONDS_PER_CHUNK_STEP
        per_worker = samples * groups / max(1, workers or 1)
        left = min(per_worker, SAMPLES_PER_WORKER) * WORKER_BYTES_LEFT_PER_SAMPLE
        worker = PROCESS_BYTES + chunk * WORKER_BYTES_PER_BATCH_SAMPLE * point_factor + left
    else:
        single = estimate_run(base)
        cpu = runs * (single.seconds - RUN_SECONDS)
        worker = single.memory_bytes
    in_flight = (EXECUTOR_CHUNKS if (workers or 2) > 1 else 1) * chunk * 200
    if workers is None:  # another executor's (a Dask cluster's): this process holds the results
        memory = parent + EXECUTOR_CHUNKS * chunk * 200
        seconds = 0.0
    elif workers == 1:  # in this process: what each chunk leaves behind is never given back
        memory = parent + worker - PROCESS_BYTES + in_flight
        if batches(base):
            memory += runs * WORKER_BYTES_LEFT_PER_SAMPLE - left
        seconds = cpu
    else:
        memory = parent + workers * worker + min(in_flight, 2 * workers * chunk * 200)
        seconds = cpu / cores + SWEEP_SPAWN_SECONDS
    where = f"{workers} worker(s)" if workers else "a Dask cluster (its time not estimated)"
    basis = f"{samples} samples x {groups} groups x {steps} steps x {points} points on {where}"
    return Estimate(memory, seconds, basis)
