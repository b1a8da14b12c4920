"""Basins of attraction: full nonlinear runs over grids or random samples of initial errors.

Each sample is the base scenario with another initial error (and Jacobian choice, sensor,
calibration), classified by ``outcome.classify`` (run-length-free: ``converged``,
``converging``, ``stalled``, ``diverged``, the failures). A start the loop cannot begin from (a
target point behind the camera, a feature out of a finite sensor's view, a head pose the SCARA
cannot reach) is ``infeasible_start``: never run, and left out of the basin fractions, which are
over each Jacobian choice's feasible starts, with a 95 % Wilson interval and the count.

Execution: the samples of one (Jacobian choice, sensor) pair are cut into chunks of at most
``batch`` samples; each chunk travels as plain data (the sample scenario's YAML text,
``yaml_dump_typed``, and an array of initial errors as 4 x 4 matrices) to ``run_chunk``, which runs
it as one batch (``simulation.simulate_batch``; samples of the scenarios that do not batch, the
dynamic SCARA or rendered vision, run as batches of one; each sample draws its measurement noise
from its own seed, ``sample_seed``). Chunks run on any
``concurrent.futures.Executor``: by default a local process pool (spawn), or a Dask cluster's
(``dask.distributed.Client(address).get_executor()``); the chunking does not depend on the
executor, so every executor gives the same sweep. Only per-sample outcomes are kept. On SIGINT or
SIGTERM the workers are stopped and ``SweepInterrupted`` carries what finished
(``complete: false``). Chunks are made and submitted as earlier ones finish (a bounded number in
flight). A local worker that dies (SIGKILL, out of memory) has its chunk re-run once on a fresh
pool; a chunk that kills its worker twice, a chunk that fails on its executor, or ``run_sweep``'s
``watch`` (the command line's Dask monitor) ends the sweep with ``SweepFailed``, which carries what
finished. With a ``scratch`` folder a large sweep keeps its per-sample arrays on disk (unnamed
temporary files, ``np.memmap``), released from memory as it goes.

The modules of a sweep: ``sweep_spec`` (what to sweep: the slices, ``SweepSpec``, the samples'
scenarios and seeds), this one (running it: ``run_chunk``, ``run_sweep``), ``sweep_result``
(``SweepResult``, ``save_sweep``, the files), ``pool`` (the local process pool and its signals),
``disk_arrays`` (a streamed sweep's arrays on disk) and ``costs`` (``estimate_run`` and
``estimate_sweep``: a command's memory and time before any work, the command line's budget). The
6-D basin study is ``drake_ibvs.studies.basins_6d``.
"""

import concurrent.futures
import concurrent.futures.process
import signal
import sys
import time

import numpy as np
import tqdm
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.loop import batches
from drake_ibvs.scenarios import Scenario, ScenarioError, parse_scenario, validate
from drake_ibvs.simulation import simulate_batch
from drake_ibvs.stability import disk_arrays
from drake_ibvs.stability.disk_arrays import _disk_array, _release
from drake_ibvs.stability.pool import (
    Terminated,
    _dead_workers_chunks,
    _starting_workers,
    _stop_pool,
    _tracked_chunk,
    default_workers,
    local_pool,
    terminate_as_exception,
)
from drake_ibvs.stability.sweep_result import (
    INFEASIBLE_REASONS,
    NOT_RUN,
    REASON_CODES,
    SweepResult,
    _row_values,
)
from drake_ibvs.stability.sweep_spec import (
    DEFAULT_BATCH,
    SweepSpec,
    _check_count,
    group_scenario,
    sample_scenario,
    sample_seed,
)
from drake_ibvs.systems import scara


def arm_reaches(scenario: Scenario, X_err: RigidTransform) -> bool:
    """Whether the SCARA can place its head at the start ``X_err`` (the scenario validation's
    check)."""
    X_WC = scenario.X_WO @ scenario.X_CO_desired.inverse() @ X_err
    return (
        scara.head_inverse_kinematics(X_WC, scenario.scara.elbow, scenario.head_mounting_error)
        is not None
    )


def start_statuses(scenario: Scenario, X_errs) -> np.ndarray:
    """Each start's status before any step (B codes): ``POINT_BEHIND_CAMERA``,
    ``FEATURE_OUT_OF_VIEW`` (the loop's own camera rule, ``laws.view``), ``UNREACHABLE`` (a SCARA
    that cannot place its head there), or 0 (feasible)."""
    from drake_ibvs.laws.view import ViewRule
    from drake_ibvs.loop import initial_pose_vectors

    X_errs = np.asarray(X_errs, dtype=float).reshape(-1, 4, 4)
    x_WC = initial_pose_vectors(scenario, X_errs)
    p_WP = scenario.X_WO.multiply(scenario.p_OP.T).T
    codes = ViewRule.of(scenario).status(geometry.points_in_camera_batch(x_WC, p_WP)).astype(int)
    if scenario.is_scara:
        for b, X in enumerate(X_errs):
            if codes[b] == 0 and not arm_reaches(scenario, RigidTransform(X)):
                codes[b] = int(Status.UNREACHABLE)
    return codes


def run_chunk(scenario_yaml: str, X_errs, seeds=None) -> dict:
    """Runs one chunk of a sweep: the samples of one scenario at the initial errors ``X_errs``
    ((k, 4, 4) homogeneous matrices), with their measurement ``seeds`` (k; None: the scenario's),
    as one batch where the loop batches (``loop.batches``), else as batches of one sample.

    Everything in and out is plain data (it may run in another process or on a Dask worker).

    Returns:
        arrays of k: ``status`` (Status codes), ``steps`` (the sample at which the run was
        classified: the first sample at the tolerance when converged), ``final_error_ratio``,
        ``contraction_rate`` (1/s), ``time_to_tolerance`` (s; NaN for None), ``infeasible_reason``
        (``REASON_CODES``, 0: feasible); and ``trajectory_steps``, the control steps simulated.
    """
    scenario = parse_scenario(scenario_yaml)
    X_errs = np.asarray(X_errs, dtype=float).reshape(-1, 4, 4)
    k = len(X_errs)
    out = {
        "status": np.full(k, int(Status.INFEASIBLE_START)),
        "steps": np.zeros(k, dtype=int),
        "final_error_ratio": np.ones(k),
        "contraction_rate": np.full(k, np.nan),
        "time_to_tolerance": np.full(k, np.nan),
        "infeasible_reason": np.zeros(k, dtype=int),
        "final_position_error": np.full(k, np.nan),
        "final_rotation_error": np.full(k, np.nan),
        "trajectory_steps": 0,
    }
    transforms = [RigidTransform(X) for X in X_errs]
    seeds = None if seeds is None else np.asarray(seeds, dtype=np.int64).reshape(k)
    feasible = np.ones(k, dtype=bool)
    if scenario.is_scara:
        feasible = np.array([arm_reaches(scenario, X) for X in transforms], dtype=bool)
        out["infeasible_reason"][~feasible] = REASON_CODES["unreachable_by_the_arm"]
    index = np.flatnonzero(feasible)
    stop_codes = np.zeros(k, dtype=int)
    for rows, result in _runs(scenario, transforms, seeds, index):
        out["status"][rows] = result.status_codes
        out["steps"][rows] = result.end_steps
        out["final_error_ratio"][rows] = result.final_error_ratios
        out["contraction_rate"][rows] = result.contraction_rates
        out["time_to_tolerance"][rows] = result.times_to_tolerance
        out["trajectory_steps"] += int(result.trajectory_steps)
        errors = pose_errors(scenario, result.final_x_WC)
        out["final_position_error"][rows], out["final_rotation_error"][rows] = errors
        stop_codes[rows] = result.stop_codes
    for i in index[out["status"][index] == int(Status.INFEASIBLE_START)]:
        reason = INFEASIBLE_REASONS.get(Status(int(stop_codes[i])))
        out["infeasible_reason"][i] = REASON_CODES.get(reason, 0)
    return out


def _runs(scenario: Scenario, transforms, seeds, index):
    """``(rows, BatchResult)`` of a chunk's samples ``index``: one batch where the loop batches,
    else one sample at a time (a batch of one), run as ``simulate`` runs it, as these samples
    always ran: from the sample scenario's own start (``with_initial_error``, whose angles set the
    start's last bits) to the horizon (the final pose is the horizon's)."""
    if not len(index):
        return
    if batches(scenario):
        X_errs = [transforms[i] for i in index]
        yield index, simulate_batch(scenario, X_errs, seeds=None if seeds is None else seeds[index])
        return
    for i in index:
        yield (
            [i],
            simulate_batch(
                scenario.with_initial_error(transforms[i]),
                None,
                stop_converged=False,
                seeds=None if seeds is None else seeds[[i]],
            ),
        )


def pose_errors(scenario: Scenario, x_WC) -> tuple:
    """``(position (B,) m, rotation angle (B,) rad)`` of the camera poses x_WC (B, 7) from the
    goal: the translation and angle of X_err = X_CO* X_OC, the camera in the goal camera frame."""
    X_CO_goal = scenario.X_CO_desired @ scenario.X_WO.inverse()
    position, rotation = [], []
    for x in np.asarray(x_WC, dtype=float).reshape(-1, 7):
        X_err = X_CO_goal @ geometry.transform_from_pose_vector(x)
        position.append(np.linalg.norm(X_err.translation()))
        rotation.append(abs(X_err.rotation().ToAngleAxis().angle()))
    return np.array(position), np.array(rotation)


def run_sample(
    base: Scenario, spec: SweepSpec, point, kind: str, sensor: bool, index: int | None = None
) -> dict:
    """One sample run by itself (``simulate``; ``index``: the sample's place in its sweep, which
    sets its measurement seed): what ``run_chunk`` gives it.

    A start the robot cannot take (a SCARA asked to tilt its head) is not run: it is recorded as
    ``infeasible_start`` with no step.
    """
    scenario = sample_scenario(base, spec, point, kind, sensor, index)
    try:
        validate(scenario)
    except ScenarioError as e:
        if e.field != "initial_error":
            raise
        return {
            "status": Status.INFEASIBLE_START.label,
            "steps": 0,
            "final_error_ratio": 1.0,
            "contraction_rate": None,
            "time_to_tolerance": None,
            "final_position_error": None,
            "final_rotation_error": None,
            "infeasible_reason": "unreachable_by_the_arm",
        }
    chunk = run_chunk(
        yaml_dump_typed(group_scenario(base, spec, kind, sensor)),
        [spec.error(point).GetAsMatrix4()],
        None if not scenario.measurement.is_active else [scenario.measurement.seed],
    )
    return _row_values(chunk, 0)


class SweepInterrupted(Exception):
    """A sweep stopped by SIGINT or SIGTERM: ``result`` holds what finished (``complete`` False),
    ``signum`` the signal."""

    def __init__(self, result: SweepResult, signum: int):
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.result = result
        self.signum = signum


def chunk_bounds(samples: int, batch: int) -> list:
    """``(start, stop)`` of each chunk of a group of ``samples``: the fewest chunks of at most
    ``batch`` samples, their sizes within one of each other (no small last chunk). The split
    depends on ``batch`` alone, never on the workers, so that a sweep's numbers are the same on
    any machine (a batch rounds its arithmetic, at 1e-15, by its size)."""
    chunks = -(-samples // batch)
    edges = [samples * i // chunks for i in range(chunks + 1)] if chunks else [0]
    return list(zip(edges[:-1], edges[1:], strict=True))


def iter_chunks(base: Scenario, spec: SweepSpec, batch: int = DEFAULT_BATCH, points=None):
    """``sweep_chunks``, one chunk at a time: each chunk's initial errors and seeds are made when
    it is taken, so that a sweep of any size holds only the chunks in flight."""
    points = spec.points() if points is None else points
    seeded = base.measurement.is_active
    bounds = chunk_bounds(len(points), batch)
    for kind in spec.jacobians:
        for sensor in spec.sensors:
            text = yaml_dump_typed(group_scenario(base, spec, kind, sensor))
            for start, stop in bounds:
                indices = np.arange(start, stop)
                errors = np.array([spec.error(points[i]).GetAsMatrix4() for i in indices]).reshape(
                    -1, 4, 4
                )
                chunk_seeds = None
                if seeded:
                    chunk_seeds = np.array([sample_seed(base.measurement.seed, i) for i in indices])
                yield ((kind, sensor), indices, text, errors, chunk_seeds)


def sweep_chunks(base: Scenario, spec: SweepSpec, batch: int = DEFAULT_BATCH, points=None) -> list:
    """The sweep's work as plain data: ``(key, indices, scenario_yaml, X_errs, seeds)`` per chunk,
    with ``key`` = (jacobian, sensor), at most ``batch`` samples each (``chunk_bounds``), and
    each sample's measurement seed (``sample_seed``; None without a model). A sample's draws do
    not depend on its chunk."""
    return list(iter_chunks(base, spec, batch, points))


def chunk_text(number: int, chunk) -> str:
    """How a message names a chunk: ``chunk 3 (stereo, unbounded, samples 80..119)``."""
    (kind, sensor), indices = chunk[0], chunk[1]
    image = "sensor" if sensor else "unbounded"
    return f"chunk {number} ({kind}, {image}, samples {indices[0]}..{indices[-1]})"


class SweepFailed(Exception):
    """A sweep that could not finish: a chunk whose local worker died twice (killed, out of
    memory), a chunk that failed on its executor (a Dask worker lost, a cancelled task), or what
    ``run_sweep``'s ``watch`` reported (a Dask cluster without workers or scheduler). ``result``
    holds what finished (``complete`` False), ``reason`` says why in one line."""

    def __init__(self, result: "SweepResult", reason: str):
        super().__init__(reason)
        self.result = result
        self.reason = reason


# The chunks a local pool holds at once (queued or running) per worker, and an executor's: a sweep
# of any size submits its chunks as earlier ones finish, so that memory stays bounded.
CHUNKS_PER_WORKER = 2
EXECUTOR_CHUNKS = 256
WATCH_INTERVAL_S = 1.0  # how often run_sweep calls its ``watch``
# A local pool worker is replaced after running about this many samples: with pydrake 1.51 each
# batch loop built leaves about 17 kB per sample behind in its process (pydrake there never frees
# a Diagram holding a Python system; later releases do, and ours let them: systems.cache).
SAMPLES_PER_WORKER = 40_000
# Runs (samples x groups) from which a sweep given a ``scratch`` folder keeps its arrays on disk.
STREAM_THRESHOLD = 1_000_000
# What a pool worker runs (``_tracked_chunk``); a fault test replaces it with a chunk that kills
# its worker (tests/faultlib.py).
_CHUNK_FUNCTION = run_chunk


def run_sweep(
    base: Scenario,
    spec: SweepSpec,
    workers: int | None = None,
    progress: bool = False,
    executor: concurrent.futures.Executor | None = None,
    batch: int = DEFAULT_BATCH,
    points: np.ndarray | None = None,
    *,
    watch=None,
    notify=None,
    scratch=None,
) -> SweepResult:
    """Runs every sample of the sweep, chunk by chunk (``iter_chunks``, ``run_chunk``).

    Args:
        workers: processes of the local pool (1: in this process); ignored with ``executor``.
        progress: show a progress bar (``tqdm``, on stderr).
        executor: any ``concurrent.futures.Executor`` to run the chunks on (e.g. a Dask
            ``Client(address).get_executor()``); it is not shut down here.
        batch: the most samples in one chunk (one batch loop).
        points: the sample points to run instead of ``spec.points()`` (the random slices'
            (N, 6) coordinates, m and deg).
        watch: called about once a second while chunks run in parallel; a text it returns (not
            None) stops the sweep with ``SweepFailed`` (the command line's Dask monitor: no
            worker, or no scheduler, for too long).
        notify: called with a one-line text when a dead local worker's chunk is re-run.
        scratch: a folder for unnamed temporary files: a sweep of at least ``STREAM_THRESHOLD``
            runs (samples x groups) then keeps its points and per-sample results there, on disk
            (``np.memmap``, released from memory as chunks finish), so that its memory stays
            bounded whatever the number of samples (None: in memory).

    A local pool worker that dies (SIGKILL, out of memory) breaks the pool: the chunk it ran is
    re-run once on a fresh pool, with every other unfinished chunk; a chunk that kills its
    worker twice ends the sweep (``SweepFailed``, naming it).

    Raises:
        SweepInterrupted: on SIGINT or SIGTERM (in the main thread), after stopping the local
            workers (or cancelling the executor's queued chunks), with what finished.
        SweepFailed: a chunk that could not run (see above), or ``watch``'s verdict, with what
            finished.
        ScenarioError: ``base`` is not a valid scenario.
        TypeError, ValueError: ``workers`` or ``batch`` not a positive integer, ``points`` not
            (N, 2) or (N, 6) finite numbers.
    """
    if not isinstance(base, Scenario):
        raise TypeError(f"base must be a Scenario (got {type(base).__name__})")
    if not isinstance(spec, SweepSpec):
        raise TypeError(f"spec must be a SweepSpec (got {type(spec).__name__})")
    validate(base)
    batch = _check_count("batch", batch, 1)
    workers = _check_count("workers", workers, 1, allow_none=True)
    workers = default_workers() if workers is None else workers
    size = (spec.samples if spec.is_random else spec.grid**2) if points is None else len(points)
    groups_count = len(spec.jacobians) * len(spec.sensors)
    streamed = scratch is not None and size * groups_count >= STREAM_THRESHOLD

    def array(shape, dtype, fill):
        if streamed:
            return _disk_array(scratch, shape, dtype, fill)
        return np.full(shape, fill, dtype=dtype)

    if points is None:
        if streamed and spec.is_random:
            points = spec.points(out=array((size, 6), float, 0.0))
        else:
            points = spec.points()
    else:
        points = np.asarray(points, dtype=float)
        width = 6 if spec.is_random else 2
        if points.ndim != 2 or points.shape[1] != width or not np.all(np.isfinite(points)):
            raise ValueError(
                f"points must be (N, {width}) finite numbers for slice {spec.slice!r} "
                f"(got shape {points.shape})"
            )
    chunks = iter_chunks(base, spec, batch, points)
    n = len(points)
    groups = {
        (kind, sensor): {
            "status": array(n, int, NOT_RUN),
            "steps": array(n, int, 0),
            "final_error_ratio": array(n, float, np.nan),
            "contraction_rate": array(n, float, np.nan),
            "time_to_tolerance": array(n, float, np.nan),
            "final_position_error": array(n, float, np.nan),
            "final_rotation_error": array(n, float, np.nan),
            "infeasible_reason": array(n, int, 0),
        }
        for kind in spec.jacobians
        for sensor in spec.sensors
    }
    trajectory_steps = 0
    stored = 0
    total = len(points) * len(groups)
    bar = tqdm.tqdm(total=total, unit="run", desc=spec.slice, disable=not progress, file=sys.stderr)
    if executor is not None:
        description = type(executor).__name__
    elif workers == 1:
        description = "this process"
    else:
        description = f"process pool (spawn, {workers} workers)"

    def store(chunk, outcome):
        nonlocal trajectory_steps, stored
        key, indices = chunk[0], chunk[1]
        for field, values in groups[key].items():
            values[indices] = outcome[field]
        trajectory_steps += int(outcome["trajectory_steps"])
        bar.update(len(indices))
        stored += len(indices)
        if streamed and stored >= disk_arrays._BLOCK:
            stored = 0
            _release(points)
            for arrays in groups.values():
                for values in arrays.values():
                    _release(values)

    start = time.perf_counter()
    signum = None
    failure = None
    with bar, terminate_as_exception():
        try:
            if executor is None and workers == 1:
                for chunk in chunks:
                    store(chunk, run_chunk(chunk[2], chunk[3], chunk[4]))
            else:
                failure = _run_in_parallel(chunks, store, executor, workers, batch, watch, notify)
        except KeyboardInterrupt:
            signum = signal.SIGINT
        except Terminated:
            signum = signal.SIGTERM
    result = SweepResult(
        spec,
        base.name,
        points,
        groups,
        time.perf_counter() - start,
        1 if executor is None and workers == 1 else workers,
        complete=signum is None and failure is None,
        trajectory_steps=trajectory_steps,
        executor=description,
        batch=batch,
    )
    if signum is not None:
        raise SweepInterrupted(result, signum)
    if failure is not None:
        reason, cause = failure
        raise SweepFailed(result, reason) from cause
    return result


def _run_in_parallel(chunks, store, executor, workers, batch, watch, notify):
    """Runs ``chunks`` on ``executor``, or on a local pool of ``workers`` (re-made when a worker
    dies, its chunk re-run once), a bounded number at a time; returns None when every chunk
    finished, else ``(reason, cause)``. Interrupts propagate, after the local workers are
    stopped (or the executor's chunks cancelled)."""
    numbered = enumerate(chunks)
    again = []  # (number, chunk) to run again on a fresh pool, in order
    attempts = {}  # chunk number -> times its worker died on it
    limit = EXECUTOR_CHUNKS if executor is not None else CHUNKS_PER_WORKER * workers
    tasks = max(1, SAMPLES_PER_WORKER // batch)
    running = {}  # future -> (number, chunk)
    pool = None
    clean = False
    breaks = 0
    last_watch = time.monotonic()
    try:
        if executor is None:
            pool = local_pool(workers, track=True, tasks_per_worker=tasks)
        while True:
            with _starting_workers():  # the pool starts its workers on these submits
                while len(running) < limit:
                    item = again.pop(0) if again else next(numbered, None)
                    if item is None:
                        break
                    number, chunk = item
                    if pool is not None:
                        future = pool.submit(
                            _tracked_chunk, number, _CHUNK_FUNCTION, chunk[2], chunk[3], chunk[4]
                        )
                    else:
                        future = executor.submit(run_chunk, chunk[2], chunk[3], chunk[4])
                    running[future] = item
            if not running:
                clean = True
                return None
            # Wake up now and then: a signal handler runs between waits.
            done, _ = concurrent.futures.wait(
                running, timeout=0.5, return_when=concurrent.futures.FIRST_COMPLETED
            )
            broken = False
            for future in done:
                number, chunk = running.pop(future)
                try:
                    outcome = future.result()
                except concurrent.futures.process.BrokenProcessPool:
                    broken = True
                    again.append((number, chunk))
                    continue
                except concurrent.futures.CancelledError as error:  # a lost Dask scheduler
                    return (f"{chunk_text(number, chunk)} was cancelled by its executor", error)
                except Exception as error:  # noqa: BLE001 - the chunk's failure, reported
                    what = " ".join(str(error).split()) or "no message"
                    where = "its executor" if pool is None else "a pool worker"
                    return (
                        f"{chunk_text(number, chunk)} failed on {where}: "
                        f"{type(error).__name__}: {what}",
                        error,
                    )
                store(chunk, outcome)
            if broken:
                # Every unfinished chunk of the broken pool runs again on a fresh one; the one a
                # dead worker was running counts an attempt.
                dead = _dead_workers_chunks(pool)
                for future, item in running.items():
                    future.cancel()
                    again.append(item)
                running.clear()
                again.sort(key=lambda item: item[0])
                _stop_pool(pool)
                pool = None
                breaks += 1
                by_number = dict(again)
                for number in sorted(dead):
                    attempts[number] = attempts.get(number, 0) + 1
                    if attempts[number] > 1:
                        return (
                            f"{chunk_text(number, by_number[number])} killed its worker twice "
                            "(killed, or out of memory)",
                            None,
                        )
                if not dead and breaks > 2:
                    return ("the pool's workers died three times (killed, or out of memory)", None)
                if notify is not None:
                    which = ", ".join(chunk_text(n, by_number[n]) for n in sorted(dead))
                    notify(
                        f"a worker process died (killed, or out of memory) running "
                        f"{which or 'a chunk'}: re-running it on a fresh worker"
                    )
                pool = local_pool(workers, track=True, tasks_per_worker=tasks)
            if watch is not None and time.monotonic() - last_watch >= WATCH_INTERVAL_S:
                last_watch = time.monotonic()
                verdict = watch()
                if verdict is not None:
                    return (verdict, None)
    finally:
        for future in running:
            future.cancel()
        if pool is not None:
            if clean:
                pool.shutdown(wait=True)
            else:
                _stop_pool(pool)
