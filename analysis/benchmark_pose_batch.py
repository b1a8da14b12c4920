"""Benchmark of the batched pose refinement: microseconds per sample per tracking refinement.

The images of a ``mono_current`` run (the path ``analysis/benchmark.py``'s ``time_pose_estimate``
uses), each refined from the previous sample's pose: one at a time with ``refine_pose``, then B at
once with ``refine_pose_batch`` (the path's steps in batches of B, tiled when B is longer). Prints, per scenario and B, the median and best
microseconds per sample, the mean residual evaluations, and the largest difference between a
batch's samples and the same samples refined alone (0: the batch does not change a sample's
arithmetic). Not a test: nothing is asserted.

    python3 analysis/benchmark_pose_batch.py [--scenario paper-case1 paper-experiment]
                                             [--sizes 1 10 100 1000 5000] [--repeats 5] [--quick]

``--quick`` is a smoke run: B up to 100, one repeat.
"""

import argparse
import statistics
import time

import numpy as np

from drake_ibvs.conventions import JacobianKind
from drake_ibvs.geometry import pose_estimation
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate


def tracking_path(scenario, steps=200):
    """(R_CO (K, 3, 3), p_CO (K, 3), images (K, 2n)) along a ``mono_current`` run."""
    run = simulate(scenario.with_jacobian(JacobianKind.MONO_CURRENT))
    poses = [run.X_OC(k).inverse() for k in range(min(run.steps + 1, steps + 1))]
    R = np.array([X.rotation().matrix() for X in poses])
    p = np.array([X.translation() for X in poses])
    images = pose_estimation.project_batch(scenario.p_OP, R, p, scenario.assumed_focal_length)
    return R, p, images


def time_single(scenario, path, repeats):
    """(seconds per ``refine_pose`` from the previous sample's pose, mean evaluations)."""
    R, p, images = path
    f = scenario.assumed_focal_length
    figures, evaluations = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        for k in range(1, len(R)):
            estimate = pose_estimation.refine_pose(scenario.p_OP, images[k], f, R[k - 1], p[k - 1])
            evaluations.append(estimate.evaluations)
        figures.append((time.perf_counter() - start) / (len(R) - 1))
    return figures, statistics.mean(evaluations)


def time_batch(scenario, path, B, repeats):
    """(seconds per sample of ``refine_pose_batch`` of B samples at once, mean evaluations, the
    largest difference of a sample from ``refine_pose`` of it alone). The samples cover the path
    (in batches of B; for B above its length, it is tiled)."""
    R, p, images = path
    f = scenario.assumed_focal_length
    k = 1 + np.arange(max(B, len(R) - 1)) % (len(R) - 1)
    batches = [k[i : i + B] for i in range(0, len(k) - B + 1, B)]
    samples = sum(len(batch) for batch in batches)
    figures = []
    for _ in range(max(repeats, 2000 // samples)):
        start = time.perf_counter()
        for batch in batches:
            estimates = pose_estimation.refine_pose_batch(
                scenario.p_OP, images[batch], f, R[batch - 1], p[batch - 1]
            )
        figures.append((time.perf_counter() - start) / samples)
    evaluations = np.mean(
        [
            pose_estimation.refine_pose_batch(
                scenario.p_OP, images[batch], f, R[batch - 1], p[batch - 1]
            ).evaluations
            for batch in batches
        ]
    )
    difference = 0.0
    last = batches[-1]
    for b in range(min(len(last), 50)):
        j = last[b]
        single = pose_estimation.refine_pose(scenario.p_OP, images[j], f, R[j - 1], p[j - 1])
        difference = max(
            difference,
            np.abs(single.R_CO - estimates.R_CO[b]).max(),
            np.abs(single.p_CO - estimates.p_CO[b]).max(),
        )
    return figures, float(evaluations), difference


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenario", nargs="+", default=["paper-case1", "paper-experiment"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[1, 10, 100, 1000, 5000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="smoke run (see above)")
    args = parser.parse_args(argv)
    if args.quick:
        args.sizes, args.repeats = [size for size in args.sizes if size <= 100], 1
    header = f"{'scenario':<20}{'points':>7}{'B':>7}{'us/sample med':>15}{'best':>9}{'evals':>7}"
    header += f"{'max |batch - single|':>22}"
    print(header)
    print("-" * len(header))
    for name in args.scenario:
        scenario = load_scenario(name)
        path = tracking_path(scenario)
        n = len(scenario.p_OP)
        figures, evaluations = time_single(scenario, path, args.repeats)
        print(
            f"{name:<20}{n:>7}{'single':>7}{statistics.median(figures) * 1e6:>15.2f}"
            f"{min(figures) * 1e6:>9.2f}{evaluations:>7.2f}{'':>22}"
        )
        for B in args.sizes:
            figures, evaluations, difference = time_batch(scenario, path, B, args.repeats)
            print(
                f"{name:<20}{n:>7}{B:>7}{statistics.median(figures) * 1e6:>15.2f}"
                f"{min(figures) * 1e6:>9.2f}{evaluations:>7.2f}{difference:>22.1e}"
            )
    print(
        "us/sample: wall time of one tracking refinement per sample (single: refine_pose, one"
        " image at a time; B: refine_pose_batch of B images at once); evals: mean residual"
        " evaluations per sample."
    )


if __name__ == "__main__":
    main()
