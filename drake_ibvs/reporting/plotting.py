"""The figures of runs: one run's (its overview and one figure per quantity) and the comparison
of several (the paper's Fig. 5 analogue and the error norms of every run in one panel).

The figures are made in the package's style (``figure_style.style()``) from the axis-level plots
of ``run_axes``; every function returns its figure (a notebook shows it;
``figure_style.save_figure`` writes it), and ``write_run_figures`` / ``plot_comparison`` save
them. Figures are made without pyplot: importing this module never selects a backend (a notebook
keeps its own). Slice-sweep maps: ``sweep_figures``.
"""

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from drake_ibvs.outcome import convergence_threshold, error_floor
from drake_ibvs.reporting.figure_style import (
    COINCIDENT_DASHES,
    COINCIDENT_MARKERS,
    save_figure,
    save_figures,
    styled,
    wrapped,
)
from drake_ibvs.reporting.run_axes import (
    images_of,
    plot_camera_path,
    plot_error_norm,
    plot_feature_errors,
    plot_image_trajectories,
    plot_jacobian_condition,
    plot_joints,
    plot_pose,
    plot_twist,
    run_label,
    run_labels,
)
from drake_ibvs.results import Result

# ---- per-run figures ----------------------------------------------------------------------------


def _title(fig, result: Result, what: str):
    fig.suptitle(wrapped(f"{result.scenario.name}, {run_label(result)}: {what}", fig))


def _outer_labels(top_row):
    # Shared time axes (their tick labels hidden by sharex): the t label once, under the bottom.
    for ax in np.ravel(top_row):
        ax.set_xlabel("")


@styled
def feature_errors_figure(result: Result) -> Figure:
    """Feature errors per image coordinate: rows x and y, one column per image."""
    images = images_of(result)
    fig = Figure(figsize=(3.6 * len(images) + 0.4, 5.2), layout="constrained")
    axes = fig.subplots(2, len(images), squeeze=False, sharex=True)
    for column, image in enumerate(images):
        for row, coordinate in enumerate("xy"):
            plot_feature_errors(axes[row, column], result, image, coordinate)
    _outer_labels(axes[:1])
    _title(fig, result, "feature errors")
    return fig


@styled
def error_norm_figure(result: Result) -> Figure:
    fig = Figure(figsize=(5.0, 3.4), layout="constrained")
    ax = fig.subplots()
    plot_error_norm(ax, result, label=r"$\|s - s^*\|$")
    if not np.array_equal(result.true_error_norms, result.error_norms):  # a measurement model
        with np.errstate(divide="ignore"):
            ax.plot(result.times, np.log10(result.true_error_norms), ls="--",
                    label=r"$\|s_{true} - s^*\|$ (noise-free)")  # fmt: skip
    ax.legend()
    _title(fig, result, "error norm")
    return fig


@styled
def twist_figure(result: Result) -> Figure:
    fig = Figure(figsize=(5.0, 5.0), layout="constrained")
    ax_v, ax_w = fig.subplots(2, 1, sharex=True)
    plot_twist(ax_v, ax_w, result)
    _outer_labels([ax_v])
    _title(fig, result, "camera twist in C")
    return fig


@styled
def pose_figure(result: Result) -> Figure:
    fig = Figure(figsize=(5.0, 5.0), layout="constrained")
    ax_p, ax_r = fig.subplots(2, 1, sharex=True)
    plot_pose(ax_p, ax_r, result)
    _outer_labels([ax_p])
    _title(fig, result, "camera pose $X_{OC}$ (goal dotted)")
    return fig


@styled
def jacobian_condition_figure(result: Result) -> Figure:
    fig = Figure(figsize=(5.0, 3.4), layout="constrained")
    ax = fig.subplots()
    plot_jacobian_condition(ax, result)
    _title(fig, result, "image Jacobian condition")
    return fig


@styled
def joints_figure(result: Result) -> Figure:
    fig = Figure(figsize=(7.0, 5.0), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    plot_joints(axes, result)
    _outer_labels(axes[:1])
    _title(fig, result, "joints and joint velocity commands")
    return fig


@styled
def camera_path_figure(result: Result) -> Figure:
    fig = Figure(figsize=(5.5, 5.0), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    plot_camera_path(ax, result)
    _title(fig, result, "camera path in O")
    return fig


@styled
def plot_run(result: Result, path: Path | None = None, fig: Figure | None = None) -> Figure:
    """One run's overview: feature errors, log error norm, image trajectories, camera position.

    Args:
        path: if given, the figure is saved there (``save_figure``: png, svg or pdf).
        fig: a figure to draw into (default: a new one, 9 x 7 in).
    """
    images = images_of(result)
    fig = Figure(figsize=(9, 7), layout="constrained") if fig is None else fig
    axes = fig.subplots(2, 2)
    plot_feature_errors(axes[0, 0], result, images[0])
    ax = axes[0, 1]
    plot_error_norm(ax, result, label=r"$\|s - s^*\|$")
    ax.legend()
    ax.set_title("error norm")
    plot_image_trajectories(axes[1, 0], result, images[0])
    ax = axes[1, 1]
    for i, axis in enumerate("xyz"):
        ax.plot(result.times, result.p_OC[:, i], label=f"$p_{{OC,{axis}}}$")
    ax.set_xlabel("$t$ (s)")
    ax.set_ylabel("position of C in O (m)")
    ax.set_title("camera position")
    ax.legend(ncol=3)
    fig.suptitle(f"{result.scenario.name}: {run_label(result)}")
    if path is not None:
        save_figure(fig, path)
    return fig


def run_figures(result: Result) -> dict:
    """{file stem: Figure} of one run: ``run`` (the overview), ``feature_errors``,
    ``error_norm``, ``twist``, ``pose``, ``jacobian_condition``, ``camera_path`` and, for a
    SCARA, ``joints``."""
    figures = {
        "run": plot_run(result),
        "feature_errors": feature_errors_figure(result),
        "error_norm": error_norm_figure(result),
        "twist": twist_figure(result),
        "pose": pose_figure(result),
        "jacobian_condition": jacobian_condition_figure(result),
        "camera_path": camera_path_figure(result),
    }
    if result.joint_positions is not None:
        figures["joints"] = joints_figure(result)
    return figures


def write_run_figures(result: Result, out_dir: Path, figure_format: str = "png") -> list:
    """Saves ``run_figures`` as ``out_dir/STEM.FORMAT``; returns the paths."""
    return save_figures(run_figures(result), out_dir, figure_format)


# ---- comparisons --------------------------------------------------------------------------------


@styled
def error_norm_comparison_figure(results: list, name: str) -> Figure:
    """The log error norms of every run in one panel (labels: ``run_labels``) and the convergence
    thresholds (the tolerance is relative to each run's initial error): one dotted black line per
    distinct threshold, its legend entry naming the runs it belongs to.

    Runs that coincide (equal Jacobians at rest, say) must all stay visible: each run has its own
    dash pattern and marker, drawn widest first so that the later, thinner lines show on top.
    """
    n = len(results)
    # Many runs (compare with an adaptive gain: 10): the legend goes below the axes, two columns,
    # and the figure grows with it, so the axes never collapse.
    below = n > LEGEND_INSIDE_RUNS
    rows = math.ceil((n + 2) / 2) if below else 0
    fig = Figure(figsize=(6.0, 3.8 + 0.2 * rows), layout="constrained")
    ax = fig.subplots()
    labels = run_labels(results)
    thresholds = {}
    for i, (result, label) in enumerate(zip(results, labels, strict=True)):
        plot_error_norm(ax, result, label=f"{label} ({result.status.label})", threshold=False)
        line = ax.get_lines()[-1]
        line.set_linestyle(COINCIDENT_DASHES[i % len(COINCIDENT_DASHES)])
        line.set_linewidth(1.0 + 1.6 * (n - 1 - i) / max(n - 1, 1))
        line.set_marker(COINCIDENT_MARKERS[i % len(COINCIDENT_MARKERS)])
        line.set_markevery((i / max(n, 1) / 10.0, 0.1))  # staggered: markers never stack
        line.set_markerfacecolor("none")
        line.set_zorder(2.0 + i)
        level = convergence_threshold(
            result.initial_error_norm,
            result.scenario.convergence_tolerance,
            error_floor(result.scenario),
        )
        key = float(np.format_float_positional(np.log10(level), precision=9))
        thresholds.setdefault(key, []).append(label)
    for key, owners in thresholds.items():
        which = "every run" if len(owners) == n else ", ".join(owners)
        label = "convergence threshold" + ("" if len(thresholds) == 1 else f" ({which})")
        ax.axhline(key, color="k", ls=":", lw=1.0, label=label, zorder=1.5)
    if below:
        handles, labels = ax.get_legend_handles_labels()
        try:  # "outside" (matplotlib >= 3.7): constrained layout keeps room for the legend
            fig.legend(handles, labels, loc="outside lower center", ncol=2, fontsize=7)
        except ValueError:
            fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=7)
    else:
        ax.legend(fontsize=7)
    ax.set_title(f"{name}: feature error norm, every run")
    return fig


LEGEND_INSIDE_RUNS = 6  # more runs than this: the comparison's legend goes below its axes


@styled
def comparison_figures(results: list, name: str) -> dict:
    """{"errors": Figure, "image_trajectories": Figure}: the paper's Fig. 5 analogue (feature
    errors, monocular beside stereo, a legend per point) and the image trajectories of every run
    given."""
    panels = [(r, image) for r in results for image in images_of(r)]
    figures = {}
    for kind, plot, title in (
        ("errors", plot_feature_errors, "feature error in x (solid) and y (dashed)"),
        ("image_trajectories", plot_image_trajectories, "image-plane trajectories"),
    ):
        columns = min(len(panels), 3)
        rows = int(np.ceil(len(panels) / columns))
        fig = Figure(figsize=(3.6 * columns, 3.0 * rows + 0.4), layout="constrained")
        axes = fig.subplots(rows, columns, squeeze=False)
        labels = dict(zip(map(id, results), run_labels(results), strict=True))
        for ax, (result, image) in zip(axes.ravel(), panels, strict=False):
            plot(ax, result, image)
            ax.set_title(f"{labels[id(result)]} ({result.status.label}): {image} image")
        for ax in axes.ravel()[len(panels) :]:
            ax.set_visible(False)
        fig.suptitle(f"{name}: {title}")
        figures[kind] = fig
    return figures


def plot_comparison(results: list, out_dir: Path, name: str, figure_format: str = "png") -> list:
    """Saves ``comparison_figures`` and ``error_norm_comparison_figure`` as
    ``NAME_errors.FORMAT``, ``NAME_image_trajectories.FORMAT`` and ``NAME_error_norms.FORMAT`` in
    out_dir. Returns the files written."""
    figures = comparison_figures(results, name)
    figures["error_norms"] = error_norm_comparison_figure(results, name)
    return save_figures(figures, out_dir, figure_format, prefix=f"{name}_")
