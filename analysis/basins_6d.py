"""The 6-D basin study: for each Jacobian choice, with an unbounded image and the finite sensor,
the first N feasible random starts (X_err uniform in ``drake_ibvs.stability.sweep_spec.STUDY_BOX``)
of paper-case2, run to their outcome; fractions converged with 95 % Wilson intervals, the outcome
against the size of the initial error, and where stereo and mono_desired disagree, with example
scenario files to re-run (``drake-ibvs simulate FILE``).

Writes ``basins_6d.json`` and ``basins_6d_examples/`` into ``--out``; the same computation as the
6-D section of ``drake-ibvs analyse`` (``basins_6d.basin_study_6d``, ``save_basin_study``).

    python analysis/basins_6d.py [--out out/basins_6d] [--samples 100000] [--batch 500]
                                 [--workers N] [--scheduler tcp://HOST:8786] [--quick]
"""

import argparse
from pathlib import Path

from drake_ibvs.scenarios import load_scenario
from drake_ibvs.stability.sweep_spec import DEFAULT_BATCH
from drake_ibvs.studies.basins_6d import basin_study_6d, save_basin_study


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="out/basins_6d", help="output folder")
    parser.add_argument("--samples", type=int, default=100_000, help="feasible starts per group")
    parser.add_argument("--batch", type=int, default=DEFAULT_BATCH, help="samples per chunk")
    parser.add_argument("--workers", type=int, help="processes (default: one per core)")
    parser.add_argument("--scheduler", help="a running Dask scheduler (tcp://HOST:PORT)")
    parser.add_argument("--quick", action="store_true", help="200 starts per group")
    args = parser.parse_args(argv)
    samples = 200 if args.quick else args.samples
    client = executor = None
    if args.scheduler:
        from dask.distributed import Client

        client = Client(args.scheduler)
        executor = client.get_executor()
    try:
        study = basin_study_6d(
            load_scenario("paper-case2"),
            samples,
            workers=args.workers,
            executor=executor,
            batch=args.batch,
            progress=print,
        )
    finally:
        if client is not None:
            client.close()
    paths = save_basin_study(study, Path(args.out))
    for kind, by_image in study["groups"].items():
        for image, group in by_image.items():
            fraction = group["fraction"]
            lo, hi = fraction["interval_95"]
            print(
                f"{kind:<13} {image:<9} converged {fraction['converged']:.3f} [{lo:.3f}, {hi:.3f}]"
                f" of {fraction['feasible']} feasible ({group['feasible_fraction']:.1%} of the box)"
            )
    print(f"wrote {paths[0]} and {len(paths) - 1} example scenarios")
    return study


if __name__ == "__main__":
    main()
