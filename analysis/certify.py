"""Certified regions of attraction of the goal (issue 18): a proof for each scenario and Jacobian
choice, and how conservative it is against sampling.

For each pair, ``drake_ibvs.stability.certify.certify`` proves a level rho of a quadratic Lyapunov
function V of the 50 ms step map (every state with 0 < V <= rho keeps the loop defined and
decreases V), then the script samples (``drake_ibvs.stability.certify_checks``): runs from
starts inside the certified set (all must converge), the largest scale k of the ellipsoid from
whose boundary every sampled run still converges, and the level at which sampled rays first stop
decreasing V (no certificate of this V can pass it). The scenario ``paper-experiment-kinematic``
is paper-experiment's SCARA with the ideal servo and no latency, ``paper-experiment-latency`` the
same with the experiment's own 36 ms latency (8 states: the joints and the held command; its
radii and runs are of starts at rest). ``--degree 4`` searches a quartic V4 over each quadratic
certificate (``certify``'s ``degree``; the quadratic core gets a share of the budget) and its
table adds the core's rho. Writes ``certificates.json`` and ``certify.md`` into ``--out`` and
prints the table.

    python analysis/certify.py [SCENARIO ...] [--jacobians stereo mono_desired] [--degree 2]
                               [--budget 600] [--workers 2] [--samples 200] [--out DIR] [--quick]

``--quick`` is a smoke run: paper-case2, a budget of 2000 boxes per certificate, 200 runs from inside and
20 per boundary scale, one process. The default run (two certificates of 600 s and their sampled checks) takes about 25
minutes on 2 cores.
"""

import argparse
import json
import math
import os
from pathlib import Path

from drake_ibvs.scenarios import load_scenario
from drake_ibvs.stability import certify_checks
from drake_ibvs.stability.certify import METHODS, certify
from drake_ibvs.stability.certify_lyapunov import LYAPUNOV_WEIGHTS

# The kinematic SCARA's certificate: paper-experiment's arm with the ideal servo, no latency.
SCARA = {"robot": "scara_kinematic", "controller.latency": 0.0}


def scenario_of(name: str, jacobian: str):
    if name == "paper-experiment-kinematic":
        return load_scenario("paper-experiment").with_overrides(SCARA).with_jacobian(jacobian)
    if name == "paper-experiment-latency":  # the ideal servo with the experiment's latency
        overrides = {"robot": "scara_kinematic"}
        return load_scenario("paper-experiment").with_overrides(overrides).with_jacobian(jacobian)
    return load_scenario(name).with_jacobian(jacobian)


def study(scenario_name, jacobian, args) -> dict:
    scenario = scenario_of(scenario_name, jacobian)
    c = certify(
        scenario,
        method=args.method,
        time_budget_s=args.budget,
        max_boxes=args.max_boxes,
        lyapunov=args.lyapunov,
        workers=args.workers,
        degree=args.degree,
    )
    data = c.to_dict()
    data["scenario"] = scenario_name
    data["inside"] = certify_checks.check_inside(
        c, scenario, args.check_samples, workers=args.workers
    )
    data["largest_converging_scale"] = certify_checks.largest_converging_scale(
        c, scenario, args.samples, workers=args.workers
    )
    # The sampled level is of the quadratic V: a scale of the quartic's level it is not.
    quadratic = args.degree == 2 and c.rho > 0
    data["sampled_decrease_scale"] = math.sqrt(c.sampled_rho / c.rho) if quadratic else None
    return data


def table(rows) -> str:
    lines = [
        "| scenario | jacobian | degree | rho | core rho | translation radius (m) | "
        "rotation radius (deg) | boxes | wall (s) | runs inside: failed | sampled V scale | "
        "converging scale |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in rows:
        scale = d["sampled_decrease_scale"]
        core = d.get("core_rho")
        lines.append(
            f"| {d['scenario']} | {d['jacobian']} | {d.get('degree', 2)} | {d['rho']:.3g} | "
            f"{'-' if core is None else f'{core:.3g}'} | "
            f"{d['translation_radius_m']:.4f} | {d['rotation_radius_deg']:.2f} | "
            f"{d['boxes_checked']} | {d['wall_time_s']:.0f} | "
            f"{d['inside']['failed']} of {d['inside']['samples']} | "
            f"{'-' if scale is None else f'{scale:.2f}'} | {d['largest_converging_scale']:g} |"
        )
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "scenarios",
        nargs="*",
        default=["paper-case2"],
        help="built-in or YAML; paper-experiment-kinematic: the SCARA with the ideal servo "
        "(paper-experiment-latency: with its latency)",
    )
    parser.add_argument("--jacobians", nargs="+", default=["stereo", "mono_desired"])
    parser.add_argument(
        "--degree", type=int, choices=(2, 4), default=2, help="the Lyapunov function's degree"
    )
    parser.add_argument("--budget", type=float, default=600.0, help="s per certificate")
    parser.add_argument(
        "--max-boxes", type=int, default=None, help="boxes per certificate (as well as --budget)"
    )
    parser.add_argument(
        "--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes checking boxes"
    )
    parser.add_argument("--lyapunov", choices=LYAPUNOV_WEIGHTS, default="blend")
    parser.add_argument("--method", choices=METHODS, default="taylor2")
    parser.add_argument("--samples", type=int, default=200, help="boundary runs per scale")
    parser.add_argument(
        "--check-samples", type=int, default=10_000, help="runs from inside each certified set"
    )
    parser.add_argument("--out", default="out/certify", help="output folder")
    parser.add_argument("--quick", action="store_true", help="smoke run (see above)")
    args = parser.parse_args(argv)
    if args.quick:
        args.scenarios, args.samples, args.workers = ["paper-case2"], 20, 1
        args.budget, args.max_boxes = 900.0, 2000  # a box budget: the same on a loaded machine
        args.check_samples = 200
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [study(name, kind, args) for name in args.scenarios for kind in args.jacobians]
    (out / "certificates.json").write_text(json.dumps(rows, indent=2))
    text = table(rows)
    (out / "certify.md").write_text(
        "# Certified regions of attraction\n\n"
        "sampled V scale: sqrt(sampled_rho / rho), how far (in the ellipsoid's scale) sampled rays "
        "still decrease V; converging scale: the largest tried multiple of the ellipsoid from whose "
        "boundary every sampled run converges.\n\n" + text + "\n"
    )
    print(text)


if __name__ == "__main__":
    main()
