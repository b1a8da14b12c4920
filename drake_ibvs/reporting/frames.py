"""Rendered frames of a run: each camera's image at a few samples, with the detected centroids and
the desired positions drawn (``drake-ibvs simulate --save-frames DIR``)."""

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from pydrake.systems.framework import DiagramBuilder

from drake_ibvs.systems.feature_extraction import ExtractionParameters, detect_blobs, image_array
from drake_ibvs.systems.rendered_head import add_rendered_head


def render_images(result, samples) -> dict:
    """{k: [image per camera]} rendered at the logged poses of samples k of a run."""
    scenario = result.scenario
    stereo = scenario.jacobian_kind.is_stereo
    builder = DiagramBuilder()
    head = add_rendered_head(
        builder,
        scenario.image_sensor,
        scenario.camera.focal_length,
        scenario.camera.baseline if stereo else None,
        scenario.p_OP,
        scenario.target.disc_radius,
        result.X_WO,
    )
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    head_context = head.head_pose.GetMyContextFromRoot(context)
    images = {}
    for k in samples:
        head.head_pose.GetInputPort("X_WC").FixValue(head_context, result.x_WC[k])
        images[k] = [
            image_array(s.color_image_output_port().Eval(s.GetMyContextFromRoot(context))).copy()
            for s in head.sensors
        ]
    return images


def save_frames(result, out_dir, count: int = 4) -> list:
    """PNGs of ``count`` samples of a run (first to last), each camera's image with the detected
    centroids (+, with their index) and the desired positions (o). Needs ``camera.sensor``."""
    scenario = result.scenario
    if scenario.image_sensor is None:
        raise ValueError("frames need a finite sensor (camera.sensor)")
    stereo = scenario.jacobian_kind.is_stereo
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    samples = sorted({int(round(i)) for i in np.linspace(0, result.steps, count)})
    desired = scenario.image_sensor.pixels_of_features(result.desired_features, stereo)
    params = ExtractionParameters(scenario.extraction.threshold, scenario.extraction.min_blob_area)
    names = ["left", "right"] if stereo else ["mono"]
    paths = []
    for k, images in render_images(result, samples).items():
        logged = scenario.image_sensor.pixels_of_features(result.features[k], stereo)
        for c, (name, image) in enumerate(zip(names, images, strict=True)):
            blobs = detect_blobs(image, params.threshold, params.min_blob_area)
            fig = Figure(figsize=(image.shape[1] / 100, image.shape[0] / 100), dpi=100)
            ax = fig.subplots()
            ax.imshow(image, interpolation="nearest")
            ax.plot(
                desired[c, :, 0],
                desired[c, :, 1],
                "o",
                mfc="none",
                mec="lime",
                ms=10,
                label="desired",
            )
            ax.plot(
                blobs.centroids[:, 0],
                blobs.centroids[:, 1],
                "+",
                color="red",
                ms=12,
                label="detected",
            )
            for i, (u, v) in enumerate(logged[c]):
                ax.annotate(
                    str(i + 1), (u, v), color="yellow", xytext=(6, -6), textcoords="offset points"
                )
            ax.set_title(f"{name} image, t = {result.times[k]:.2f} s", fontsize=9)
            ax.axis("off")
            ax.legend(loc="lower right", fontsize=7)
            path = out_dir / f"frame_{k:04d}_{name}.png"
            fig.savefig(path, dpi=100, bbox_inches="tight")
            paths.append(path)
    return paths
