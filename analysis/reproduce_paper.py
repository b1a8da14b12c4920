"""Reproduces the paper's simulation (section 3, Fig. 5) and its experiment (Fig. 6).

Runs the two simulation cases with every Jacobian choice, the sweeps of case 2's initial error,
the other reading of its sign, the linearisation at the goal and the SCARA experiment (geometric,
rendered, miscalibrated), then writes ``report.md``, ``reproduce.json``, the figures and one
folder per run into ``--out``. The same function as ``drake-ibvs reproduce``
(``drake_ibvs.studies.reproduction.reproduce``).

    python analysis/reproduce_paper.py [--out out/reproduce] [--quick]

``--quick`` is a smoke run: every run lasts 1 s (20 control samples), so the report's outcomes are
not the paper's (it says so).
"""

import argparse
from pathlib import Path

from drake_ibvs.studies.reproduction import reproduce

QUICK_DURATION = 1.0  # s


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="out/reproduce", help="output folder")
    parser.add_argument(
        "--quick", action="store_true", help=f"smoke run: every run {QUICK_DURATION:g} s"
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    data = reproduce(out, duration=QUICK_DURATION if args.quick else None)
    verdict, experiment = data["verdict"], data["experiment_verdict"]
    print(f"[{'reproduced' if verdict['reproduced'] else 'not reproduced'}] {verdict['claim']}")
    print(f"[{'confirmed' if experiment['confirmed'] else 'not confirmed'}] {experiment['claim']}")
    print(f"wrote {out}/report.md, {out}/reproduce.json and the figures")
    return data


if __name__ == "__main__":
    main()
