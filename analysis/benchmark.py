"""Benchmark of the closed loops: microseconds per control step, steps per second, real-time factor.

Runs each variant (stereo and the monocular Jacobians, on a built-in scenario) for a fixed number of
control steps, several times, and prints the median and the best figure per variant in one table,
with the cost of the controller update alone beside it, then the cost of one pose estimate (the
``mono_estimated`` loop's estimator, tracking and at the first sample); with ``--out DIR`` also
writes the tables as ``DIR/benchmark.json``. Not a test: nothing is asserted.

    python3 analysis/benchmark.py [--scenario paper-case1] [--steps 400] [--repeats 5]
                                  [--calls 20000] [--vision] [--out DIR] [--quick]

``--quick`` is a smoke run: 20 steps, one repeat, 200 controller calls.
"""

import argparse
import dataclasses
import json
import statistics
import time
from pathlib import Path

from drake_ibvs.conventions import JacobianKind, Status
from drake_ibvs.geometry import pose_estimation, pose_refinement, reprojection
from drake_ibvs.loop import build_loop
from drake_ibvs.scenarios import load_scenario
from drake_ibvs.simulation import simulate
from drake_ibvs.systems.feature_extraction import image_array


def time_loop(scenario, steps, repeats):
    """Seconds per control step of the whole closed loop, one figure per repeat."""
    scenario = dataclasses.replace(scenario, duration=steps * scenario.controller.period)
    figures = []
    for _ in range(repeats):
        loop = build_loop(scenario)
        result = simulate(scenario, loop)
        if result.steps != steps:
            raise RuntimeError(f"{scenario.name}: stopped early ({result.status.label})")
        figures.append(result.wall_time / result.steps)
    return figures


def time_controller_update(scenario, repeats, calls=20000):
    """Seconds per controller update alone (``compute_twist`` at the initial features, as the
    feature extraction hands them to the controller)."""
    loop = build_loop(scenario, loggers=False)
    context = loop.diagram.CreateDefaultContext()
    loop.initialize(context)
    extraction_context = loop.feature_extraction.GetMyContextFromRoot(context)
    features = loop.feature_extraction.GetOutputPort("features").Eval(extraction_context)
    camera_context = loop.camera.GetMyContextFromRoot(context)
    depths = loop.camera.GetOutputPort("point_depths").Eval(camera_context)
    if not scenario.jacobian_kind.needs_depths:
        depths = None
    gain = scenario.controller.gain
    figures = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            loop.controller.compute_twist(
                features, loop.desired_features, Status.RUNNING, depths, gain
            )
        figures.append((time.perf_counter() - start) / calls)
    return figures


def time_pose_estimate(scenario, repeats, calls=200):
    """(seconds per tracking estimate, mean solver evaluations, seconds per first-sample estimate)
    of the ``mono_estimated`` loop's estimator, on the images of a ``mono_current`` run (the same
    path): each sample refined from the previous sample's pose; the first from the prior X_CO*
    and the closed form."""
    run = simulate(scenario.with_jacobian(JacobianKind.MONO_CURRENT))
    f = scenario.assumed_focal_length
    poses = [run.X_OC(k).inverse() for k in range(min(run.steps + 1, calls + 1))]
    pairs = [(pose.rotation().matrix(), pose.translation()) for pose in poses]
    images = [reprojection.project(scenario.p_OP, R, p, f) for R, p in pairs]
    tracking, evaluations = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        for k in range(1, len(pairs)):
            estimate = pose_refinement.refine_pose(scenario.p_OP, images[k], f, *pairs[k - 1])
            evaluations.append(estimate.evaluations)
        tracking.append((time.perf_counter() - start) / (len(pairs) - 1))
    prior = (scenario.X_CO_desired.rotation().matrix(), scenario.X_CO_desired.translation())
    first = []
    for _ in range(repeats):
        start = time.perf_counter()
        for image in images[:20]:
            pose_estimation.estimate_pose(scenario.p_OP, image, f, [prior], linear=True)
        first.append((time.perf_counter() - start) / len(images[:20]))
    return statistics.median(tracking), statistics.mean(evaluations), statistics.median(first)


def variants(args):
    """(label, scenario) pairs: the free camera with every Jacobian, then the SCARA loops."""
    free = load_scenario(args.scenario)
    for kind in JacobianKind:
        yield f"free/{kind.value}", free.with_jacobian(kind)
    # What the measurement models, the adaptive gain and a fractional latency cost (stereo).
    for label, overrides in (
        ("noise", {"measurement.noise_std": 1e-5}),
        ("noise+dropout", {"measurement.noise_std": 1e-5, "measurement.dropout_probability": 0.1}),
        ("adaptive_gain", {"controller.adaptive_gain": {}}),
        ("latency_36ms", {"controller.latency": 0.036}),
    ):
        yield f"free/stereo+{label}", free.with_jacobian("stereo").with_overrides(overrides)
    experiment = load_scenario("paper-experiment")
    for robot, kinds in (
        ("scara_kinematic", ("stereo", "mono_desired", "mono_current", "mono_estimated")),
        ("scara_dynamic", ("stereo",)),
    ):
        for kind in kinds:
            label = f"{robot.removeprefix('scara_')}/{kind}"
            yield label, dataclasses.replace(experiment, robot=robot).with_jacobian(kind)


def rendered_variants():
    """The rendered experiment at 640 x 480 (20 um pixels) and 320 x 240 (40 um: the same field)."""
    base = load_scenario("paper-experiment-rendered")
    for width, height, pixel in ((640, 480, 20e-6), (320, 240, 40e-6)):
        sensor = dataclasses.replace(
            base.camera.sensor, width=width, height=height, pixel_size=pixel
        )
        camera = dataclasses.replace(base.camera, sensor=sensor)
        # Blob areas scale with the pixel count.
        extraction = dataclasses.replace(base.extraction, min_blob_area=max(5, 20 * width // 640))
        for robot in ("scara_kinematic", "scara_dynamic"):
            label = f"rendered {width}x{height} {robot.removeprefix('scara_')}"
            yield (
                label,
                dataclasses.replace(base, camera=camera, robot=robot, extraction=extraction),
            )


def time_render_and_extraction(scenario, repeats=20):
    """(seconds per stereo render, seconds per extraction of the pair) at the start pose."""
    loop = build_loop(scenario, loggers=False)
    context = loop.diagram.CreateDefaultContext()
    loop.initialize(context)
    sensors = [loop.diagram.GetSubsystemByName(n) for n in ("left_camera", "right_camera")]
    extractor = loop.feature_extraction
    head = loop.diagram.GetSubsystemByName("head_pose_source")
    head_context = head.GetMyContextFromRoot(context)
    x = head.GetInputPort("X_WC").Eval(head_context).copy()
    render_times, extract_times, setup = [], [], None
    for i in range(repeats + 1):
        # A fresh pose each time, so nothing is cached.
        head.GetInputPort("X_WC").FixValue(head_context, x + [0, 0, 0, 0, 1e-7 * i, 0, 0])
        start = time.perf_counter()
        images = [
            image_array(s.color_image_output_port().Eval(s.GetMyContextFromRoot(context)))
            for s in sensors
        ]
        middle = time.perf_counter()
        extractor_context = extractor.GetMyContextFromRoot(context)
        tracked = extractor_context.get_discrete_state(0).CopyToVector().reshape(2, -1, 2)
        extractor.measure(images, tracked)
        end = time.perf_counter()
        if i:  # the first render sets up VTK
            render_times.append(middle - start)
            extract_times.append(end - middle)
        else:
            setup = middle - start
    return statistics.median(render_times), statistics.median(extract_times), setup


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenario", default="paper-case1", help="free-camera scenario")
    parser.add_argument("--steps", type=int, default=400, help="control steps per run (20 s)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--calls", type=int, default=20000, help="controller calls per repeat")
    parser.add_argument("--vision", action="store_true", help="also the rendered loops")
    parser.add_argument(
        "--vision-steps", type=int, default=200, help="control steps per rendered run"
    )
    parser.add_argument("--out", help="folder for benchmark.json (default: print only)")
    parser.add_argument("--quick", action="store_true", help="smoke run (see above)")
    args = parser.parse_args(argv)
    if args.quick:
        args.steps, args.repeats, args.calls, args.vision_steps = 20, 1, 200, 10

    experiment = load_scenario("paper-experiment")
    plant_steps = round(experiment.controller.period / experiment.scara.plant_time_step)
    table = {
        "steps": args.steps,
        "repeats": args.repeats,
        "loops": {},
        "pose_estimates": {},
        "rendered": {},
    }
    print(
        f"free camera: {args.scenario}; SCARA: paper-experiment "
        f"({len(experiment.p_OP)} points); T = {experiment.controller.period * 1e3:g} ms; "
        f"{args.steps} control steps x {args.repeats} runs per variant (median and best)"
    )
    header = (
        f"{'variant':<26}{'us/step med':>12}{'us/step best':>13}{'steps/s':>10}"
        f"{'x real time':>12}{'ctrl us':>9}"
    )
    print(header)
    print("-" * len(header))
    for label, scenario in variants(args):
        period = scenario.controller.period
        loop_figures = time_loop(scenario, args.steps, args.repeats)
        ctrl_figures = time_controller_update(scenario, args.repeats, args.calls)
        med = statistics.median(loop_figures)
        table["loops"][label] = {
            "seconds_per_step_median": med,
            "seconds_per_step_best": min(loop_figures),
            "real_time_factor": period / med,
            "controller_update_s": statistics.median(ctrl_figures),
        }
        print(
            f"{label:<26}{med * 1e6:>12.1f}{min(loop_figures) * 1e6:>13.1f}"
            f"{1.0 / med:>10.0f}{period / med:>12.1f}{statistics.median(ctrl_figures) * 1e6:>9.1f}"
        )
    print(
        "us/step: wall time per control step of the whole closed loop (for scara_dynamic,"
        f" {plant_steps} plant steps of {experiment.scara.plant_time_step * 1e3:g} ms each);"
        " ctrl us: the IBVS law's compute_twist alone."
    )
    print()
    header = f"{'pose estimate':<22}{'points':>7}{'track us':>10}{'evals':>7}{'first us':>10}"
    print(header)
    print("-" * len(header))
    for name in (args.scenario, "paper-experiment"):
        scenario = load_scenario(name)
        track, evaluations, first = time_pose_estimate(
            scenario, args.repeats, calls=20 if args.quick else 200
        )
        table["pose_estimates"][name] = {
            "points": len(scenario.p_OP),
            "tracking_s": track,
            "tracking_evaluations": evaluations,
            "first_sample_s": first,
        }
        print(
            f"{name:<22}{len(scenario.p_OP):>7}{track * 1e6:>10.1f}{evaluations:>7.1f}"
            f"{first * 1e6:>10.1f}"
        )
    print(
        "track us: one estimate refined from the previous sample's pose (Levenberg-Marquardt,"
        " the batched solver at B = 1; evals: residual evaluations); first us: from the prior"
        " X_CO* and the closed-form pose where the points allow one."
    )
    if args.vision:
        print()
        header = (
            f"{'rendered loop':<32}{'ms/step med':>12}{'x real time':>12}{'render ms':>11}"
            f"{'extract ms':>11}{'setup s':>9}"
        )
        print(header)
        print("-" * len(header))
        for label, scenario in rendered_variants():
            figures = time_loop(scenario, args.vision_steps, max(1, args.repeats // 2))
            render, extract, setup = time_render_and_extraction(
                scenario, repeats=3 if args.quick else 20
            )
            med = statistics.median(figures)
            table["rendered"][label] = {
                "seconds_per_step_median": med,
                "real_time_factor": scenario.controller.period / med,
                "render_s": render,
                "extract_s": extract,
                "setup_s": setup,
            }
            print(
                f"{label:<32}{med * 1e3:>12.1f}{scenario.controller.period / med:>12.2f}"
                f"{render * 1e3:>11.1f}{extract * 1e3:>11.2f}{setup:>9.2f}"
            )
        print(
            "ms/step includes the renderer's one-time setup (setup s, amortised over the run);"
            " render ms: one stereo pair (two RgbdSensor colour images); extract ms: blobs,"
            " centroids and matching for the pair."
        )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "benchmark.json").write_text(json.dumps(table, indent=2) + "\n")
        print(f"wrote {out / 'benchmark.json'}")
    return table


if __name__ == "__main__":
    main()
