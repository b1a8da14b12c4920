"""Benchmark of the batched pose refinement: microseconds per sample per tracking refinement.

The images of a ``mono_current`` run (the path ``analysis/benchmark.py``'s ``time_pose_estimate``
uses), with Gaussian noise of each ``--noise`` standard deviation per image coordinate (m on the
image plane; 0: the exact images), each refined from the previous sample's estimate as the
``mono_estimated`` loop's estimator does: one at a time with ``refine_pose`` (which also gives the
seeds), then B at once with ``refine_pose_batch`` (the path's steps in batches of B, tiled when B
is longer). Prints, per scenario, noise and B, the median and best microseconds per sample, the
mean and largest residual evaluations per refinement, and the largest difference between a
batch's samples and the same samples refined alone (0: the batch does not change a sample's
arithmetic). Not a test: nothing is asserted.

    python3 analysis/benchmark_pose_batch.py [--scenario paper-case1 paper-experiment]
                                             [--noise 0 1e-5] [--sizes 1 10 100 1000 5000]
                                             [--repeats 5] [--quick]

``--quick`` is a smoke run: B up to 100, one repeat.
"""

import argparse
import statistics
import time

import numpy as np

from drake_ibvs.conventions import JacobianKind
from drake_ibvs.geometry import pose_refinement, reprojection
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate


def tracking_path(scenario, steps=200):
    """(R_CO (K, 3, 3), p_CO (K, 3), images (K, 2n)) along a ``mono_current`` run."""
    run = simulate(scenario.with_jacobian(JacobianKind.MONO_CURRENT))
    poses = [run.X_OC(k).inverse() for k in range(min(run.steps + 1, steps + 1))]
    R = np.array([X.rotation().matrix() for X in poses])
    p = np.array([X.translation() for X in poses])
    images = reprojection.project_batch(scenario.p_OP, R, p, scenario.assumed_focal_length)
    return R, p, images


def noisy_path(path, sigma, seed=0):
    """The path with its images plus Gaussian noise of standard deviation sigma (m)."""
    R, p, images = path
    rng = np.random.default_rng(seed)
    return R, p, images + sigma * rng.standard_normal(images.shape)


def time_single(scenario, path, repeats):
    """(seconds per ``refine_pose`` from the previous sample's estimate, the estimates' poses
    (R (K, 3, 3), p (K, 3); the first is the path's), evaluations per refinement (K - 1,))."""
    R, p, images = path
    f = scenario.assumed_focal_length
    figures = []
    for _ in range(repeats):
        R_estimates, p_estimates, evaluations = [R[0]], [p[0]], []
        start = time.perf_counter()
        for k in range(1, len(R)):
            estimate = pose_refinement.refine_pose(
                scenario.p_OP, images[k], f, R_estimates[-1], p_estimates[-1]
            )
            R_estimates.append(estimate.R_CO)
            p_estimates.append(estimate.p_CO)
            evaluations.append(estimate.evaluations)
        figures.append((time.perf_counter() - start) / (len(R) - 1))
    return figures, (np.array(R_estimates), np.array(p_estimates)), np.array(evaluations)


def time_batch(scenario, path, seeds, B, repeats):
    """(seconds per sample of ``refine_pose_batch`` of B samples at once, evaluations per
    refinement, the largest difference of a sample from ``refine_pose`` of it alone). The samples
    cover the path (in batches of B; for B above its length, it is tiled), each seeded with the
    previous sample's estimate (``seeds``)."""
    _, _, images = path
    R_seeds, p_seeds = seeds
    f = scenario.assumed_focal_length
    k = 1 + np.arange(max(B, len(images) - 1)) % (len(images) - 1)
    batches = [k[i : i + B] for i in range(0, len(k) - B + 1, B)]
    samples = sum(len(batch) for batch in batches)

    def refine(batch):
        return pose_refinement.refine_pose_batch(
            scenario.p_OP, images[batch], f, R_seeds[batch - 1], p_seeds[batch - 1]
        )

    figures = []
    for _ in range(max(repeats, 2000 // samples)):
        start = time.perf_counter()
        for batch in batches:
            estimates = refine(batch)
        figures.append((time.perf_counter() - start) / samples)
    evaluations = np.concatenate([refine(batch).evaluations for batch in batches])
    difference = 0.0
    last = batches[-1]
    for b in range(min(len(last), 50)):
        j = last[b]
        single = pose_refinement.refine_pose(
            scenario.p_OP, images[j], f, R_seeds[j - 1], p_seeds[j - 1]
        )
        difference = max(
            difference,
            np.abs(single.R_CO - estimates.R_CO[b]).max(),
            np.abs(single.p_CO - estimates.p_CO[b]).max(),
        )
    return figures, evaluations, difference


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenario", nargs="+", default=["paper-case1", "paper-experiment"])
    parser.add_argument(
        "--noise",
        nargs="+",
        type=float,
        default=[0.0, 1e-5],
        help="image noise standard deviations (m on the image plane)",
    )
    parser.add_argument("--sizes", nargs="+", type=int, default=[1, 10, 100, 1000, 5000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="smoke run (see above)")
    args = parser.parse_args(argv)
    if args.quick:
        args.sizes, args.repeats = [size for size in args.sizes if size <= 100], 1
    header = f"{'scenario':<20}{'points':>7}{'noise':>8}{'B':>7}{'us/sample med':>15}{'best':>9}"
    header += f"{'evals':>7}{'max':>5}{'max |batch - single|':>22}"
    print(header)
    print("-" * len(header))
    for name in args.scenario:
        scenario = load_scenario(name)
        exact = tracking_path(scenario)
        n = len(scenario.p_OP)
        for sigma in args.noise:
            path = noisy_path(exact, sigma)
            figures, seeds, evaluations = time_single(scenario, path, args.repeats)
            print(
                f"{name:<20}{n:>7}{sigma:>8.0e}{'single':>7}"
                f"{statistics.median(figures) * 1e6:>15.2f}{min(figures) * 1e6:>9.2f}"
                f"{evaluations.mean():>7.2f}{evaluations.max():>5}{'':>22}"
            )
            for B in args.sizes:
                figures, evaluations, difference = time_batch(
                    scenario, path, seeds, B, args.repeats
                )
                print(
                    f"{name:<20}{n:>7}{sigma:>8.0e}{B:>7}"
                    f"{statistics.median(figures) * 1e6:>15.2f}{min(figures) * 1e6:>9.2f}"
                    f"{evaluations.mean():>7.2f}{evaluations.max():>5}{difference:>22.1e}"
                )
    print(
        "us/sample: wall time of one tracking refinement per sample (single: refine_pose, one"
        " image at a time; B: refine_pose_batch of B images at once); evals: mean and largest"
        " residual evaluations per refinement; noise: per image coordinate (m)."
    )


if __name__ == "__main__":
    main()
