"""Certified regions of attraction of the goal (issue 18): a proof for each scenario and Jacobian
choice, and how conservative it is against sampling.

For each pair, ``drake_ibvs.stability.certify.certify`` proves a level rho of a quadratic Lyapunov
function V of the 50 ms step map (every state with 0 < V <= rho keeps the loop defined and
decreases V), then the script samples: runs from the certified ellipsoid's boundary (all must
converge), the largest scale k of the ellipsoid from whose boundary every sampled run still
converges, and the level at which sampled rays first stop decreasing V (no certificate of this V
can pass it). Writes ``certificates.json`` and ``certify.md`` into ``--out`` and prints the table.

    python analysis/certify.py [SCENARIO ...] [--jacobians stereo mono_desired]
                               [--budget 600] [--workers 2] [--samples 200] [--out DIR] [--quick]

``--quick`` is a smoke run: paper-case2, a 5 s budget per certificate, 20 sampled runs, one
process. The default run (two certificates of 600 s and their sampled checks) takes about 25
minutes on 2 cores.
"""

import argparse
import json
import math
import os
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform

from drake_ibvs.conventions import Status
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate_batch
from drake_ibvs.stability.certify import LYAPUNOV_WEIGHTS, METHODS, certify
from drake_ibvs.stability.certify_model import chart_to_pose_vectors

# Multiples of the certified ellipsoid tried for the sampled comparison (to the chart's edge).
SCALES = (1.0, 1.25, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10, 12, 16, 20, 25, 32, 40, 50, 64, 80, 100)


def errors_of(states) -> list:
    """RigidTransforms X_err of chart states (B, 6)."""
    return [RigidTransform(Quaternion(v[:4]), v[4:]) for v in chart_to_pose_vectors(states)]


def converged_fraction(scenario, states) -> float:
    """The fraction of runs from chart states that converge (or are converging at the end)."""
    result = simulate_batch(scenario, errors_of(states))
    good = [s in (Status.CONVERGED, Status.CONVERGING) for s in result.statuses]
    return float(np.mean(good))


def largest_converging_scale(scenario, certificate, samples, seed=0) -> float:
    """The largest k of ``SCALES`` with every sampled run from the boundary of k times the
    certified ellipsoid converging (the sampled set of which the certificate is a part)."""
    unit = certificate.boundary(samples, seed=seed)
    best = 0.0
    for k in SCALES:
        states = k * unit
        if np.any(np.sum(states[:, 3:] ** 2, axis=1) >= 4.0):  # beyond the chart
            break
        if converged_fraction(scenario, states) < 1.0:
            break
        best = k
    return best


def study(scenario_name, jacobian, args) -> dict:
    scenario = load_scenario(scenario_name).with_jacobian(jacobian)
    c = certify(
        scenario,
        method=args.method,
        time_budget_s=args.budget,
        lyapunov=args.lyapunov,
        workers=args.workers,
    )
    data = c.to_dict()
    data["boundary_converged_fraction"] = converged_fraction(
        scenario, c.boundary(args.samples, seed=1)
    )
    data["largest_converging_scale"] = largest_converging_scale(scenario, c, args.samples)
    data["sampled_decrease_scale"] = math.sqrt(c.sampled_rho / c.rho) if c.rho > 0 else None
    return data


def table(rows) -> str:
    lines = [
        "| scenario | jacobian | rho | translation radius (m) | rotation radius (deg) | "
        "extents (m / deg) | boxes | wall (s) | sampled V scale | converging scale |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in rows:
        ext = d["extents"]
        lines.append(
            f"| {d['scenario']} | {d['jacobian']} | {d['rho']:.3g} | "
            f"{d['translation_radius_m']:.4f} | {d['rotation_radius_deg']:.2f} | "
            f"{max(ext['translation_m']):.4f} / {max(ext['rotation_deg']):.2f} | "
            f"{d['boxes_checked']} | {d['wall_time_s']:.0f} | "
            f"{d['sampled_decrease_scale']:.2f} | {d['largest_converging_scale']:g} |"
        )
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("scenarios", nargs="*", default=["paper-case2"], help="built-in or YAML")
    parser.add_argument("--jacobians", nargs="+", default=["stereo", "mono_desired"])
    parser.add_argument("--budget", type=float, default=600.0, help="s per certificate")
    parser.add_argument(
        "--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes checking boxes"
    )
    parser.add_argument("--lyapunov", choices=LYAPUNOV_WEIGHTS, default="blend")
    parser.add_argument("--method", choices=METHODS, default="taylor2")
    parser.add_argument("--samples", type=int, default=200, help="sampled runs per check")
    parser.add_argument("--out", default="out/certify", help="output folder")
    parser.add_argument("--quick", action="store_true", help="smoke run (see above)")
    args = parser.parse_args(argv)
    if args.quick:
        args.scenarios, args.budget, args.samples, args.workers = ["paper-case2"], 5.0, 20, 1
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
