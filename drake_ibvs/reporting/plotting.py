"""Figures of runs: feature errors against time (the paper's Fig. 5 and 6), image trajectories.

Image coordinates are plotted in millimetres on the image plane (metric, as the paper's model);
for a stereo run, the left and right images are drawn separately.

Figures are ``matplotlib.figure.Figure`` objects made without pyplot: importing this module never
selects a backend (a notebook keeps its own), nothing global is left open, and every function
returns its figure (a notebook shows it; ``fig.savefig`` writes it). The axis-level functions draw
into an ``ax`` the caller owns.
"""

from pathlib import Path

import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.simulation import Result
from drake_ibvs.stability.basins import ALL_SLICES, SweepResult

MM = 1e3


def image_coordinates(result: Result, image: str = "left"):
    """(x, y) arrays of shape (N+1, n) for one image: 'left' / 'right' (stereo) or 'mono'."""
    stereo = result.scenario.jacobian_kind.is_stereo
    c = {"left": 0, "right": 1, "mono": 0}[image]
    x, y = geometry.image_points(result.features, stereo)
    xd, yd = geometry.image_points(result.desired_features, stereo)
    return x[:, c], y[:, c], xd[c], yd[c]


def images_of(result: Result):
    return ("left", "right") if result.scenario.jacobian_kind.is_stereo else ("mono",)


def _label(result: Result) -> str:
    return f"{result.jacobian} ({result.status.label})"


def plot_feature_errors(ax, result: Result, image: str):
    """x and y feature errors (mm) of every point against time, on one axis."""
    x, y, xd, yd = image_coordinates(result, image)
    for i in range(x.shape[1]):
        ax.plot(result.times, (x[:, i] - xd[i]) * MM, color=f"C{i}", lw=1.2, label=f"x{i + 1}")
        ax.plot(
            result.times, (y[:, i] - yd[i]) * MM, color=f"C{i}", lw=1.2, ls="--", label=f"y{i + 1}"
        )
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("feature error (mm, image plane)")
    ax.set_title(f"{_label(result)}: {image} image")
    ax.grid(alpha=0.3)


def plot_image_trajectories(ax, result: Result, image: str):
    """Each point's path in one image (mm), start (o), end (x) and goal (+)."""
    x, y, xd, yd = image_coordinates(result, image)
    for i in range(x.shape[1]):
        ax.plot(x[:, i] * MM, y[:, i] * MM, color=f"C{i}", lw=1.2)
        ax.plot(x[0, i] * MM, y[0, i] * MM, "o", color=f"C{i}", ms=5)
        ax.plot(x[-1, i] * MM, y[-1, i] * MM, "x", color=f"C{i}", ms=7)
        ax.plot(xd[i] * MM, yd[i] * MM, "+", color="k", ms=10)
    sensor = result.scenario.image_sensor
    if sensor is not None:
        # The sensor's edges in metric coordinates.
        x0 = -sensor.cx * sensor.pixel_size * MM
        x1 = (sensor.width - sensor.cx) * sensor.pixel_size * MM
        y0 = -sensor.cy * sensor.pixel_size * MM
        y1 = (sensor.height - sensor.cy) * sensor.pixel_size * MM
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "k-", lw=0.8)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.invert_yaxis()  # +y is down in the image
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{_label(result)}: {image} image")
    ax.grid(alpha=0.3)


def plot_run(result: Result, path: Path | None = None, fig: Figure | None = None) -> Figure:
    """One run: feature errors, error norm, image trajectories and camera position.

    Args:
        path: if given, the figure is saved there.
        fig: a figure to draw into (default: a new one, 12 x 9 in).
    """
    images = images_of(result)
    fig = Figure(figsize=(12, 9)) if fig is None else fig
    axes = fig.subplots(2, 2)
    plot_feature_errors(axes[0, 0], result, images[0])
    axes[0, 0].legend(fontsize=7, ncol=2)
    ax = axes[0, 1]
    ax.semilogy(result.times, np.maximum(result.error_norms, 1e-300) * MM)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("||s - s*|| (mm)")
    ax.set_title("feature error norm")
    ax.grid(alpha=0.3, which="both")
    plot_image_trajectories(axes[1, 0], result, images[0])
    ax = axes[1, 1]
    p_OC = result.p_OC
    for i, axis in enumerate("xyz"):
        ax.plot(result.times, p_OC[:, i], label=f"p_OC {axis}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("camera position in O (m)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.suptitle(f"{result.scenario.name}: {_label(result)}")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def comparison_figures(results: list, name: str) -> dict:
    """{"errors": Figure, "image_trajectories": Figure}: the paper's Fig. 5 analogue (feature
    errors, monocular beside stereo) and the image trajectories of every run given."""
    panels = [(r, image) for r in results for image in images_of(r)]
    figures = {}
    for kind, plot, title in (
        ("errors", plot_feature_errors, "feature error in x (solid) and y (dashed)"),
        ("image_trajectories", plot_image_trajectories, "image-plane trajectories"),
    ):
        columns = min(len(panels), 3)
        rows = int(np.ceil(len(panels) / columns))
        fig = Figure(figsize=(5.2 * columns, 4.2 * rows))
        axes = fig.subplots(rows, columns, squeeze=False)
        for ax, (result, image) in zip(axes.ravel(), panels, strict=False):
            plot(ax, result, image)
        for ax in axes.ravel()[len(panels) :]:
            ax.set_visible(False)
        fig.suptitle(f"{name}: {title}")
        fig.tight_layout()
        figures[kind] = fig
    return figures


def plot_comparison(results: list, out_dir: Path, name: str) -> list:
    """Saves ``comparison_figures`` as ``NAME_errors.png`` and ``NAME_image_trajectories.png`` in
    out_dir. Returns the files written."""
    files = []
    for kind, fig in comparison_figures(results, name).items():
        path = Path(out_dir) / f"{name}_{kind}.png"
        fig.savefig(path, dpi=100)
        files.append(path)
    return files


# One colour per status, in the sweep maps.
STATUS_COLOURS = {
    Status.RUNNING: "#ffffff",
    Status.CONVERGED: "#2e7d32",
    Status.CONVERGING: "#9ccc65",
    Status.DIVERGED: "#c62828",
    Status.POINT_BEHIND_CAMERA: "#6a1b9a",
    Status.FEATURE_OUT_OF_VIEW: "#ef6c00",
    Status.SINGULAR_JACOBIAN: "#1565c0",
    Status.INVALID_DISPARITY: "#00838f",
    Status.JOINT_LIMIT: "#5d4037",
    Status.UNREACHABLE: "#9e9e9e",
    Status.ARM_SINGULARITY: "#000000",
    Status.FEATURE_LOST: "#f06292",
    Status.STALLED: "#fbc02d",
    Status.INFEASIBLE_START: "#e0e0e0",
    Status.POSE_ESTIMATION_FAILED: "#ffab91",
}


def plot_sweep(result: SweepResult, path: Path | None = None) -> Path | Figure:
    """Status maps of a slice sweep: one panel per Jacobian choice and sensor setting. Saved to
    ``path`` (returned) when given, else the figure is returned."""
    spec = result.spec
    if spec.is_random:
        raise ValueError("maps are for slice sweeps")
    (n0, u0, lo0, hi0), (n1, u1, lo1, hi1) = ALL_SLICES[spec.slice].axes
    codes = [s.value for s in Status]
    colours = [STATUS_COLOURS[s] for s in Status]
    cmap = ListedColormap(colours[: len(codes)])
    norm = BoundaryNorm(np.arange(len(codes) + 1) - 0.5, cmap.N)
    panels = [(k, s) for k in spec.jacobians for s in spec.sensors]
    fig = Figure(figsize=(4.2 * len(spec.jacobians), 3.8 * len(spec.sensors)))
    axes = fig.subplots(len(spec.sensors), len(spec.jacobians), squeeze=False)
    for (kind, sensor), ax in zip(panels, axes.T.ravel(), strict=True):
        grid = result.status_grid(kind, sensor)
        h0, h1 = (hi0 - lo0) / (2 * (spec.grid - 1)), (hi1 - lo1) / (2 * (spec.grid - 1))
        ax.imshow(
            grid,
            origin="lower",
            extent=[lo0 - h0, hi0 + h0, lo1 - h1, hi1 + h1],  # cells centred on the samples
            aspect="auto",
            cmap=cmap,
            norm=norm,
            interpolation="nearest",
        )
        fraction = result.fractions()[kind]["sensor" if sensor else "unbounded"]
        converged = (
            "no feasible start"
            if fraction["feasible"] == 0
            else (f"{fraction['converged']:.0%} of {fraction['feasible']} feasible converged")
        )
        ax.set_title(
            f"{kind}, {'finite sensor' if sensor else 'unbounded'}: {converged}", fontsize=9
        )
        ax.set_xlabel(f"{n0} ({u0})")
        ax.set_ylabel(f"{n1} ({u1})")
    present = sorted({c for k, s in panels for c in np.unique(result.status_grid(k, s))})
    handles = [Rectangle((0, 0), 1, 1, color=colours[c]) for c in present]
    fig.legend(
        handles,
        [Status(c).label for c in present],
        loc="lower center",
        ncol=len(present),
        fontsize=8,
    )
    fig.suptitle(
        f"{result.scenario}: outcome by initial error ({ALL_SLICES[spec.slice].description})",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    if path is None:
        return fig
    fig.savefig(path, dpi=100)
    return Path(path)
