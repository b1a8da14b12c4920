"""The ``analyse`` command: the stability analysis (``studies.stability_study.analyse``), refused before
any work if its 6-D studies are estimated above the budget (``_analyse_estimate``); interrupted,
it keeps the files known to be whole (``_complete``) and marks ``analysis.json`` incomplete.
"""

import json
from pathlib import Path

from drake_ibvs import interrupts
from drake_ibvs.cli.exits import _is_interrupt, _Stopped
from drake_ibvs.cli.inputs import _check_arguments, _path, _within_budget

_FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def _parses(path: Path) -> bool:
    try:
        json.loads(path.read_bytes())
    except (OSError, ValueError):
        return False
    return True


def _complete(path: Path) -> bool:
    """Whether a staged file of an interrupted analysis is known to be whole: a figure (written
    atomically), a JSON file that parses, a sweep's CSV or NPZ whose JSON (written last) parses,
    an example scenario whose study's JSON parses. Anything else (report.md) is dropped."""
    if path.suffix in _FIGURE_SUFFIXES:
        return True
    if path.suffix == ".json":
        return _parses(path)
    if path.suffix in (".csv", ".npz"):
        return _parses(path.with_suffix(".json"))
    if path.name.endswith(".scenario.yaml"):
        return _parses(path.parent.parent / f"{path.parent.name.removesuffix('_examples')}.json")
    return False


def _analyse_estimate(args):
    """The cost of analyse's two 6-D studies, its largest stages (``costs.estimate_sweep``):
    the starts of each Jacobian choice and image, and of each law with and without noise."""
    from drake_ibvs.scenarios import load_scenario
    from drake_ibvs.stability import noisy_basins
    from drake_ibvs.stability.costs import Estimate, estimate_sweep
    from drake_ibvs.stability.pool import default_workers
    from drake_ibvs.stability.sweep_spec import SweepSpec
    from drake_ibvs.studies import stability_study
    from drake_ibvs.studies.basins_6d import STUDY_JACOBIANS

    quick = args.quick
    clean = args.samples_6d or (
        stability_study.SAMPLES_6D_QUICK if quick else stability_study.SAMPLES_6D
    )
    noisy = args.samples_6d_noisy or (
        stability_study.SAMPLES_6D_NOISY_QUICK if quick else stability_study.SAMPLES_6D_NOISY
    )
    case2 = load_scenario("paper-case2")
    workers = args.workers or default_workers()
    parts = [
        estimate_sweep(
            case2, SweepSpec(slice="random", samples=n, jacobians=kinds), workers=workers
        )
        for n, kinds in ((clean, STUDY_JACOBIANS), (noisy, noisy_basins.JACOBIANS))
    ]
    return Estimate(
        max(p.memory_bytes for p in parts),  # one study after the other
        sum(p.seconds for p in parts),
        f"the 6-D studies: {clean} starts x {len(STUDY_JACOBIANS)} Jacobian choices x 2 images, "
        f"{noisy} starts x {len(noisy_basins.JACOBIANS)} laws x 2 noise levels",
    )


def cmd_analyse(args, console, session):
    from drake_ibvs.reporting.records import write_text_atomically
    from drake_ibvs.stability.basins import SweepInterrupted
    from drake_ibvs.stability.pool import terminate_as_exception
    from drake_ibvs.stability.sweep_result import save_sweep
    from drake_ibvs.studies.stability_study import analyse

    _check_arguments(
        args, "grid", "samples", "workers", "samples_6d", "samples_6d_noisy", "time_budget"
    )
    _within_budget(_analyse_estimate(args), args, console, "this analysis")
    out = session.claim(_path(args.out, "--out") or Path("out/analysis"), "--out", "analyse")

    def stopped(signum, sweep=None):
        """Saves what finished (complete: false) and returns the command's end."""
        signum = interrupts.received() or signum
        saved = []
        if sweep is not None:
            saved = [p.name for p in save_sweep(sweep, out.staging, "interrupted_sweep")]
        marker = {"complete": False, "interrupted_by": signum, "files": saved}
        write_text_atomically(out.staging / "analysis.json", json.dumps(marker, indent=2) + "\n")
        out.commit(keep=_complete)
        what = (
            f"the finished runs of the current sweep in {out.path / saved[-1]}, " if saved else ""
        )
        return _Stopped(signum, f"saved {what}{out.path / 'analysis.json'} (complete: false)")

    try:
        with terminate_as_exception():
            data = analyse(
                out.staging,
                grid=args.grid,
                samples=args.samples,
                workers=args.workers,
                quick=args.quick,
                progress=console.progress,
                samples_6d=args.samples_6d,
                figure_format=args.format,
                samples_6d_noisy=args.samples_6d_noisy,
                certify_budget_s=args.time_budget,
            )
    except SweepInterrupted as e:
        raise stopped(e.signum, e.result) from None
    except BaseException as e:
        if not _is_interrupt(e):
            raise
        raise stopped(interrupts.signal_of(e)) from None
    out.commit()
    for claim in data["claims"]:
        console.result(f"[{claim['verdict']}] {claim['claim']}")
    console.result(
        f"wrote {out.path}/report.md, {out.path}/analysis.json and the figures "
        f"({data['elapsed_s']:.0f} s)"
    )
