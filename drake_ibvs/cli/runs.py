"""The commands of single runs: ``simulate`` (one run and its files), ``compare`` (every Jacobian
choice on one scenario), ``linearize`` (the closed loop at its goal) and ``reproduce`` (the
paper's cases and experiment), and the progress bar over the control steps of a command's runs
(``_runs_bar``).

Each command imports the simulation stack when it runs, not when this module is imported.
"""

import contextlib
import dataclasses
import json
import sys
from pathlib import Path

from drake_ibvs.cli.inputs import _check_frames, _check_replay, _load, _path, _within_budget
from drake_ibvs.errors import ScenarioError


def cmd_simulate(args, console, session):
    from drake_ibvs.reporting.plotting import write_run_figures
    from drake_ibvs.reporting.records import write_run
    from drake_ibvs.simulation import simulate
    from drake_ibvs.stability.costs import estimate_run

    scenario = _load(args)
    if args.save_frames and scenario.camera.sensor is None:
        raise ScenarioError("camera.sensor", "--save-frames needs a finite sensor")
    _within_budget(estimate_run(scenario), args, console, "this run")
    out_path = _path(args.out, "--out") or Path(
        f"out/{scenario.name}-{scenario.controller.jacobian}"
    )
    html = _path(args.meshcat_html, "--meshcat-html")
    frames = _path(args.save_frames, "--save-frames")
    html_where = _check_replay(html, out_path) if html else None
    frames_where = _check_frames(frames, out_path) if frames else None
    out = session.claim(out_path, "--out", "simulate")
    frames_folder = None
    if frames is not None and frames_where is None:
        frames_folder = session.claim(frames, "--save-frames", "simulate --save-frames")
    with _runs_bar(
        console, scenario, 1, f"{scenario.name} [{scenario.controller.jacobian}]"
    ) as each:
        progress = None if each is None else each(scenario)
        result = simulate(scenario, max_steps=args.max_steps, progress=progress)
    figures = [path.name for path in write_run_figures(result, out.staging, args.format)]
    extra = []
    if html is not None and html_where == "direct":
        from drake_ibvs.reporting.meshcat_replay import record_html

        record_html(result, out.staging / html.name)
        extra.append(html.name)
    frame_paths = []
    if frames is not None:
        from drake_ibvs.reporting.frames import save_frames

        target = out.staging / frames.name if frames_where == "direct" else frames_folder.staging
        frame_paths = save_frames(result, target)
    write_run(result, out.staging, extra_files=figures + extra)
    out.commit()
    reason = f" ({result.failure_reason})" if result.failure_reason else ""
    console.result(
        f"{scenario.name} [{result.jacobian}, {scenario.robot}]: {result.status.label}{reason} "
        f"after {result.steps} steps ({result.times[-1]:g} s), error "
        f"{result.initial_error_norm:.4g} -> {result.final_error_norm:.4g} m; wrote "
        f"{out.path}/summary.json, trajectory.csv, scenario.yaml, {', '.join(figures + extra)}"
    )
    if html is not None:
        if html_where is None:
            from drake_ibvs.reporting.meshcat_replay import record_html

            record_html(result, html)
        console.result(f"wrote {html} (Meshcat recording)")
    if frames is not None:
        if frames_folder is not None:
            frames_folder.commit()
        console.result(f"wrote {len(frame_paths)} frames in {frames}")
    console.emit(json.loads((out.path / "summary.json").read_text()))


@contextlib.contextmanager
def _runs_bar(console, scenario, runs: int, desc: str):
    """One progress bar (tqdm, on stderr, when the console shows bars) over the control steps of
    ``runs`` runs of ``scenario``'s duration: yields a factory of ``simulate``'s ``progress``
    callback, one call per run (``run_all_jacobians`` takes it), or None without a bar."""
    if not console.bars:
        yield None
        return
    import tqdm

    period = scenario.controller.period
    steps = round(scenario.duration / period)
    with tqdm.tqdm(total=runs * steps, unit="step", desc=desc, file=sys.stderr, leave=False) as bar:
        started = []

        def each(run):
            done = len(started) * steps  # a run that stopped early still counts whole
            started.append(run)
            bar.update(done - bar.n)

            def advanced(t, horizon):
                bar.update(done + round(t / period) - bar.n)

            if runs > 1:
                bar.set_postfix_str(run.controller.jacobian)
            return advanced

        yield each


def cmd_compare(args, console, session):
    from drake_ibvs.conventions import JacobianKind as _Kinds
    from drake_ibvs.reporting.plotting import plot_comparison
    from drake_ibvs.reporting.records import write_run
    from drake_ibvs.stability.costs import estimate_run
    from drake_ibvs.studies.reproduction import run_all_jacobians

    scenario = _load(args)
    runs = len(_Kinds) * (2 if scenario.controller.adaptive_gain is not None else 1)
    _within_budget(estimate_run(scenario, runs), args, console, "this comparison")
    out = session.claim(
        _path(args.out, "--out") or Path(f"out/compare-{scenario.name}"), "--out", "compare"
    )
    with _runs_bar(console, scenario, runs, f"compare {scenario.name}") as each:
        results = run_all_jacobians(scenario, max_steps=args.max_steps, progress=each)
        if scenario.controller.adaptive_gain is not None:
            # Side by side: each Jacobian with the constant gain, then with the adaptive one.
            constant = dataclasses.replace(
                scenario, controller=dataclasses.replace(scenario.controller, adaptive_gain=None)
            )
            constant_results = run_all_jacobians(constant, max_steps=args.max_steps, progress=each)
            results = [run for pair in zip(constant_results, results, strict=True) for run in pair]
    for result in results:
        write_run(result, out.staging / result.folder_name)
    figures = [
        Path(f).name for f in plot_comparison(results, out.staging, scenario.name, args.format)
    ]
    out.commit()
    for result in results:
        converge = (
            ""
            if result.time_to_tolerance is None
            else f"  tolerance at {result.time_to_tolerance:.4g} s"
        )
        console.result(
            f"{result.folder_name:<28} {result.status.label:<20} steps {result.steps:>4}  "
            f"error {result.initial_error_norm:.4g} -> {result.final_error_norm:.4g} m{converge}"
        )
    written = ", ".join(str(out.path / name) for name in figures)
    console.result(f"wrote {written} and one folder per Jacobian in {out.path}")


def cmd_linearize(args, console, session):
    from drake_ibvs.reporting.records import write_text_atomically
    from drake_ibvs.stability.linearization import LinearizationError, linearize

    scenario = _load(args)
    out = session.claim(
        _path(args.out, "--out")
        or Path(f"out/linearize-{scenario.name}-{scenario.controller.jacobian}"),
        "--out",
        "linearize",
    )
    if console.bars:  # asked for (--progress) or on a terminal: a line, it takes seconds
        console.progress(f"linearize: {scenario.name} [{scenario.controller.jacobian}] at the goal")
    try:
        linear = linearize(scenario)
    except LinearizationError as e:
        raise ScenarioError("scenario", str(e)) from None
    data = {
        "scenario": scenario.name,
        "jacobian": scenario.controller.jacobian,
        "robot": scenario.robot,
        "at": "goal",
        **linear.to_dict(),
    }
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    write_text_atomically(out.staging / "linearization.json", text)
    out.commit()
    eigenvalues = ", ".join(
        f"{z.real:.6g}" + (f"{z.imag:+.6g}j" if abs(z.imag) > 1e-12 else "")
        for z in linear.eigenvalues
    )
    console.result(
        f"{scenario.name} [{scenario.controller.jacobian}, {scenario.robot}] at the goal, "
        f"{linear.method}, T = {linear.period:g} s: spectral radius "
        f"{linear.spectral_radius:.6g}; eigenvalues {eigenvalues}; wrote "
        f"{out.path / 'linearization.json'}"
    )
    console.emit(data)


def cmd_reproduce(args, console, session):
    from drake_ibvs.studies.reproduction import reproduce

    out = session.claim(_path(args.out, "--out") or Path("out/reproduce"), "--out", "reproduce")
    data = reproduce(out.staging, progress=console.progress, figure_format=args.format)
    out.commit()
    verdict = data["verdict"]
    console.result(f"claim: {verdict['claim']}")
    console.result(
        f"reproduced: {verdict['reproduced']} (stereo converges: {verdict['stereo_converges']}, "
        f"mono_desired diverges: {verdict['mono_desired_diverges']})"
    )
    experiment = data["experiment_verdict"]
    console.result(f"claim: {experiment['claim']}")
    console.result(
        f"confirmed: {experiment['confirmed']} (miscalibrated stereo run "
        f"{experiment['miscalibrated_status']}, final position error "
        f"{experiment['final_position_error'] * 1e3:.3g} mm)"
    )
    console.result(f"wrote {out.path}/report.md, {out.path}/reproduce.json and the figures")
