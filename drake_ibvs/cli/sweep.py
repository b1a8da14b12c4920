"""The ``sweep`` command: one basin-of-attraction sweep, every group's scenario checked before
any work (a refusal names the option that made it), in this machine's processes or on a Dask
cluster (``cluster``), what finished saved (``complete: false``) when it is interrupted or cannot
finish.
"""

import json
from pathlib import Path

from drake_ibvs import interrupts
from drake_ibvs.cli.cluster import _close_client, _dask_executor, _DaskWatch, _scheduler_address
from drake_ibvs.cli.exits import _CommandFailed, _Stopped
from drake_ibvs.cli.inputs import _check_arguments, _load, _path, _step_cap, _within_budget
from drake_ibvs.errors import ScenarioError

# What a sweep's options change in each group's scenario: a refusal names the option.
_SWEEP_FIELDS = {
    "calibration.focal_length": "--focal-factor",
    "calibration.baseline": "--baseline-factor",
    "camera.sensor": "--sensor",
}


def _check_sweep(scenario, spec, max_steps) -> None:
    """Validates every (Jacobian, sensor) group's scenario of the sweep before any work: what
    ``--focal-factor``, ``--baseline-factor`` and ``--sensor`` make of the base is refused
    naming the option."""
    from drake_ibvs.scenarios import validate
    from drake_ibvs.stability.sweep_spec import group_scenario

    for kind in spec.jacobians:
        for sensor in spec.sensors:
            try:
                validate(group_scenario(scenario, spec, kind, sensor), max_steps=max_steps)
            except ScenarioError as e:
                option = next(
                    (o for f, o in _SWEEP_FIELDS.items() if e.field.split("[")[0].startswith(f)),
                    None,
                )
                if option is None:
                    raise
                raise ScenarioError(option, f"makes {e}") from None


def cmd_sweep(args, console, session):
    from drake_ibvs.reporting.records import write_scenario_yaml
    from drake_ibvs.reporting.sweep_figures import plot_sweep
    from drake_ibvs.scenarios import LIMITS
    from drake_ibvs.stability.basins import SweepFailed, SweepInterrupted, run_sweep
    from drake_ibvs.stability.costs import estimate_sweep
    from drake_ibvs.stability.pool import default_workers, terminate_as_exception
    from drake_ibvs.stability.sweep_result import save_sweep
    from drake_ibvs.stability.sweep_spec import SENSOR_CHOICES, SweepSpec

    _check_arguments(
        args,
        "grid",
        "samples",
        "seed",
        "workers",
        "batch",
        "focal_factor",
        "baseline_factor",
        "scheduler_timeout",
    )
    if args.scheduler:
        _scheduler_address(args.scheduler)
        if args.max_steps is not None and args.max_steps > LIMITS.max_steps:
            raise ScenarioError(
                "--max-steps",
                f"cannot lift the step cap of a Dask cluster's workers (they validate with "
                f"{LIMITS.max_steps}); run without --scheduler",
            )
    scenario = _load(args)
    spec = SweepSpec(
        slice=args.slice,
        grid=args.grid,
        samples=args.samples,
        seed=args.seed,
        jacobians=tuple(args.jacobians),
        sensors=SENSOR_CHOICES[args.sensor],
        focal_factor=args.focal_factor,
        baseline_factor=args.baseline_factor,
    )
    _check_sweep(scenario, spec, args.max_steps)
    workers = args.workers or default_workers()
    _within_budget(
        estimate_sweep(
            scenario,
            spec,
            workers=None if args.scheduler else workers,
            batch=args.batch,
            streamed=True,
        ),
        args,
        console,
        "this sweep",
    )
    out_path = _path(args.out, "--out") or Path(f"out/sweep-{scenario.name}-{args.slice}")
    client = executor = watch = None
    timeout = args.scheduler_timeout
    try:
        with _step_cap(args.max_steps), terminate_as_exception():
            if args.scheduler:  # before the output folder: a bad address leaves nothing behind
                client, executor = _dask_executor(args.scheduler, timeout, args.debug)
                watch = _DaskWatch(client, args.scheduler, timeout)
            out = session.claim(out_path, "--out", "sweep")
            try:
                result = run_sweep(
                    scenario,
                    spec,
                    workers=args.workers,
                    progress=console.bars,
                    executor=executor,
                    batch=args.batch,
                    watch=watch,
                    notify=lambda text: console.progress(f"sweep: {text}"),
                    scratch=out.staging,  # a large sweep's arrays: unnamed files, on disk
                )
            except SweepFailed as e:
                if executor is not None:
                    executor.shutdown(wait=False)  # cancels this sweep's queued chunks
                reason = watch.explain(e.reason) if watch is not None else e.reason
                save_sweep(e.result, out.staging)
                out.commit()
                total = len(e.result.points) * len(e.result.groups)
                raise _CommandFailed(
                    f"{reason}: saved the {e.result.num_runs} of {total} runs that finished in "
                    f"{out.path / 'sweep.json'} (complete: false)"
                ) from e.__cause__
            except SweepInterrupted as e:
                if executor is not None:
                    executor.shutdown(wait=False)  # cancels this sweep's queued chunks
                save_sweep(e.result, out.staging)
                out.commit()
                total = len(e.result.points) * len(e.result.groups)
                raise _Stopped(
                    interrupts.received() or e.signum,
                    f"saved the {e.result.num_runs} of {total} runs that finished in "
                    f"{out.path / 'sweep.json'} (complete: false)",
                ) from None
            names = [p.name for p in save_sweep(result, out.staging)]
            # The base scenario, every default filled in: `drake-ibvs sweep DIR/scenario.yaml`.
            names.append(write_scenario_yaml(scenario, out.staging / "scenario.yaml").name)
            names.append(plot_sweep(result, out.staging / f"sweep.{args.format}").name)
            out.commit()
    finally:
        if client is not None:
            _close_client(client)
    for kind, by_sensor in result.fractions().items():
        text = ", ".join(
            f"{k} {v['converged']:.1%} [{v['interval_95'][0]:.1%}, {v['interval_95'][1]:.1%}] "
            f"of {v['feasible']} feasible"
            if v["feasible"]
            else f"{k} no feasible start"
            for k, v in by_sensor.items()
        )
        console.result(f"{kind:<13} converged: {text}")
    console.result(
        f"{result.num_runs} runs ({result.trajectory_steps} trajectory steps) in "
        f"{result.elapsed:.1f} s ({result.throughput:.1f} runs/s, {result.executor}); wrote "
        f"{', '.join(str(out.path / name) for name in names)}"
    )
    console.emit(json.loads((out.path / "sweep.json").read_text()))
