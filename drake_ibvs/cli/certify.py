"""The ``certify`` command: a certified region of attraction of the goal (``stability.certify``),
its budget (``CERTIFY_TIME_BUDGET_S``, or a box count), its cost estimated before any work
(``_certify_estimate``), then the sampled checks and slice figures, all in ``certificate.json``
(``_certify_into``); a failure of the proof's own machinery is a status in that file and exit 1.
"""

import json
import os
import time
from pathlib import Path

from drake_ibvs.arguments import ArgumentError
from drake_ibvs.cli.exits import _CommandFailed
from drake_ibvs.cli.inputs import _check_arguments, _load, _path, _step_cap, _within_budget
from drake_ibvs.errors import ScenarioError

CERTIFY_TIME_BUDGET_S = 300.0  # certify's default search budget without --max-boxes
CERTIFY_SECONDS_PER_BOX = 0.005  # the slowest measured (stereo, a loaded 2-core machine)


def cmd_certify(args, console, session):
    from drake_ibvs.stability.certify import check_supported

    _check_arguments(args, "time_budget", "max_boxes", "check_samples", "workers", "grid")
    if args.time_budget is None:  # a box budget alone is not cut short by a loaded machine
        args.time_budget = CERTIFY_TIME_BUDGET_S if args.max_boxes is None else 86_400.0
    if args.degree not in (2, 4):
        raise ArgumentError(
            "--degree",
            f"2 (a quadratic V) or 4 (a quartic V over the quadratic core) only (got "
            f"{args.degree}): no other degree has a search and a validated check here",
        )
    scenario = _load(args)
    try:
        check_supported(scenario)
    except ValueError as e:
        field, _, message = str(e).partition(": ")
        raise ScenarioError(field, message) from None
    workers = args.workers or min(2, os.cpu_count() or 1)
    from drake_ibvs.stability.certify_checks import slices_for

    slices = args.slices or slices_for(scenario)
    _within_budget(_certify_estimate(scenario, args, workers, slices), args, console, "this proof")
    out = session.claim(
        _path(args.out, "--out")
        or Path(f"out/certify-{scenario.name}-{scenario.controller.jacobian}"),
        "--out",
        "certify",
    )
    with _step_cap(args.max_steps):
        _certify_into(out, scenario, args, console, workers, slices)


def _certify_estimate(scenario, args, workers, slices):
    """The search's time budget, and the sampled checks' runs as a sweep of as many samples
    (``costs.estimate_sweep``)."""
    from drake_ibvs.stability.costs import Estimate, estimate_sweep
    from drake_ibvs.stability.sweep_spec import SweepSpec

    runs = max(1, args.check_samples + 2 * args.grid**2 * len(slices))
    spec = SweepSpec(slice="random", samples=runs, jacobians=(scenario.controller.jacobian,),
                     sensors=(False,))  # fmt: skip
    checks = estimate_sweep(scenario, spec, workers=workers)
    search = args.time_budget
    if args.max_boxes is not None:  # measured: up to about 5 ms a box in one process
        search = min(search, args.max_boxes * CERTIFY_SECONDS_PER_BOX / workers)
    return Estimate(
        checks.memory_bytes,
        search + checks.seconds,
        f"a search of at most {search:.0f} s, then {runs} sampled runs",
    )


def _certify_into(out, scenario, args, console, workers, slices):
    import numpy as np

    from drake_ibvs.reporting.certificate_figures import certificate_slice_figure
    from drake_ibvs.reporting.figure_style import figure_path, save_figure
    from drake_ibvs.reporting.records import write_text_atomically
    from drake_ibvs.stability import certify_checks, certify_document
    from drake_ibvs.stability.certify import certify
    from drake_ibvs.stability.certify_lyapunov import CertificationError

    last = [0.0]

    def searching(rho, checked, pending):
        now = time.monotonic()
        if now - last[0] >= 5.0:
            last[0] = now
            console.progress(
                f"certify: searching below level {rho:.4g}: {checked} boxes checked, {pending} pending"
            )

    console.progress(
        f"certify: {scenario.name} [{scenario.controller.jacobian}], degree {args.degree}, "
        f"budget {args.time_budget:g} s"
    )
    try:
        certificate = certify(
            scenario,
            time_budget_s=args.time_budget,
            max_boxes=args.max_boxes,
            max_steps=args.max_steps,
            workers=workers,
            progress=searching,
            degree=args.degree,
        )
    except (CertificationError, np.linalg.LinAlgError, FloatingPointError) as error:
        # The proof's own machinery failed: a status in the file, then exit 1 in one line
        # (anything else, a dead worker or an interrupt, ends the command as it ends any other).
        data = certify_document.failed_document(scenario, error)
        write_text_atomically(out.staging / "certificate.json", json.dumps(data, indent=2) + "\n")
        out.commit()
        console.emit(data)
        raise _CommandFailed(
            f"{scenario.name} [{scenario.controller.jacobian}]: solver_failed "
            f"({data['solver']['status']}); wrote {out.path / 'certificate.json'}"
        ) from error
    checks = {}
    console.progress(f"certify: {args.check_samples} runs from inside the certified set")
    checks["inside"] = certify_checks.check_inside(
        certificate, scenario, args.check_samples, workers=workers
    )
    figures = []
    slice_checks = []
    for name in slices:
        console.progress(f"certify: the {name} slice ({2 * args.grid**2} runs)")
        check = certify_checks.slice_check(
            certificate, scenario, name, grid=args.grid, workers=workers
        )
        slice_checks.append(check.to_dict())
        path = figure_path(out.staging, f"certificate_{name}", args.format)
        save_figure(certificate_slice_figure(check, certificate), path)
        figures.append(path.name)
    checks["slices"] = slice_checks
    data = certify_document.document(certificate, checks)
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    write_text_atomically(out.staging / "certificate.json", text)
    out.commit()
    inside = checks["inside"]
    core = (
        f" (degree 4, over the quadratic core's rho {certificate.core_rho:.4g})"
        if args.degree == 4
        else ""
    )
    console.result(
        f"{scenario.name} [{scenario.controller.jacobian}, {scenario.robot}]: {data['status']}, "
        f"rho {certificate.rho:.4g}{core} ({certificate.limited_by}; "
        f"{certificate.boxes_checked} boxes, "
        f"{certificate.wall_time_s:.0f} s): translation {certificate.translation_radius_m:.4g} m, "
        f"rotation {certificate.rotation_radius_deg:.3g} deg; {inside['samples']} runs from "
        f"inside: {inside['failed']} failed, {inside['not_decreasing']} without V decreasing; "
        f"wrote {out.path / 'certificate.json'}, {', '.join(figures)}"
    )
    console.emit(data)
