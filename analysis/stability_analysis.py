"""The stability analysis of the IBVS loops: linearisations, gain and latency limits, the paper's
eq. 18 condition, basins of attraction and calibration margins, with the paper's claims judged.

Writes ``report.md``, ``analysis.json`` and the figures into ``--out``. The same function as
``drake-ibvs analyse`` (``drake_ibvs.studies.stability_study.analyse``).

    python analysis/stability_analysis.py [--out out/analysis] [--grid 13] [--samples 200]
                                          [--workers N] [--samples-6d N] [--quick]

``--quick`` is a smoke run: coarse gain sweeps, a grid of 2 (5 x 5 condition maps, 2 x 2 basin
slices), 6 random samples, 100 starts per group of the 6-D study, in this process (unless ``--grid``, ``--samples`` or ``--workers``
say otherwise); its fractions are not meaningful.
"""

import argparse
from pathlib import Path

from drake_ibvs.studies.stability_study import analyse

QUICK = {"grid": 2, "samples": 6, "workers": 1, "samples_6d": 100}
FULL = {"grid": 13, "samples": 200, "workers": None, "samples_6d": 100_000}


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="out/analysis", help="output folder")
    parser.add_argument("--grid", type=int, help=f"points per axis of the sweeps ({FULL['grid']})")
    parser.add_argument("--samples", type=int, help=f"random samples ({FULL['samples']})")
    parser.add_argument("--workers", type=int, help="processes (default: one per core)")
    parser.add_argument(
        "--samples-6d",
        type=int,
        help=f"feasible starts per Jacobian and image of the 6-D basin study ({FULL['samples_6d']})",
    )
    parser.add_argument("--quick", action="store_true", help="smoke run (see above)")
    args = parser.parse_args(argv)
    defaults = QUICK if args.quick else FULL
    options = {k: defaults[k] if getattr(args, k) is None else getattr(args, k) for k in defaults}
    out = Path(args.out)
    data = analyse(out, quick=args.quick, **options)
    for claim in data["claims"]:
        print(f"[{claim['verdict']}] {claim['claim']}")
    print(f"wrote {out}/report.md, {out}/analysis.json and the figures ({data['elapsed_s']:.0f} s)")
    return data


if __name__ == "__main__":
    main()
