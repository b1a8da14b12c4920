"""The certified set's boundary over the sampled basin, in a slice of the sweeps (issue 18).

One figure per slice (``certify_checks.SliceCheck``): on the left the whole slice, on the right a
window around the goal a few times the certified set's size. Cells are the sampled runs' outcomes
(the sweep maps' colours); the black line is the certified boundary V = rho (inside it the loop
provably converges); a sampled failure inside it would be drawn as a white cross (there is none
when the certificate is right).
"""

import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from drake_ibvs.conventions import Status
from drake_ibvs.reporting.figure_style import STATUS_COLOURS, styled
from drake_ibvs.stability.certify_checks import GOOD
from drake_ibvs.stability.sweep_spec import ALL_SLICES


def _panel(ax, window, ratio, status, grid, cmap, norm, title):
    (a0, b0), (a1, b1) = window.low, window.high
    h0, h1 = (a1 - a0) / (2 * (grid - 1)), (b1 - b0) / (2 * (grid - 1))
    ax.imshow(
        status, origin="lower", extent=[a0 - h0, a1 + h0, b0 - h1, b1 + h1], aspect="auto",
        cmap=cmap, norm=norm, interpolation="nearest",
    )  # fmt: skip
    ax.grid(False)
    fine = ratio.shape[0]
    A, B = np.meshgrid(np.linspace(a0, a1, fine), np.linspace(b0, b1, fine))
    finite = np.where(np.isfinite(ratio), ratio, 1e9)
    if np.any(finite <= 1.0):
        ax.contour(A, B, finite, levels=[1.0], colors="black", linewidths=1.6)
    ax.plot([0.0], [0.0], marker="+", color="black", markersize=9, linestyle="none")
    _, _, points = window.grid(grid)
    # The sampled cells inside the boundary: nearest fine-grid value at each sample.
    ia = np.clip(np.round((points[:, 0] - a0) / (a1 - a0) * (fine - 1)).astype(int), 0, fine - 1)
    ib = np.clip(np.round((points[:, 1] - b0) / (b1 - b0) * (fine - 1)).astype(int), 0, fine - 1)
    inside = finite[ib, ia] <= 1.0
    bad = inside & ~np.isin(status.ravel(), GOOD)
    if np.any(bad):
        ax.plot(points[bad, 0], points[bad, 1], "x", color="white", markersize=6, mew=1.5)
    ax.set_title(title, fontsize=8.5)


@styled
def certificate_slice_figure(check, certificate) -> Figure:
    """The figure of one ``SliceCheck`` (module description)."""
    (n0, u0, _, _), (n1, u1, _, _) = check.axes
    codes = [s.value for s in Status]
    colours = [STATUS_COLOURS[s] for s in Status]
    cmap = ListedColormap(colours[: len(codes)])
    norm = BoundaryNorm(np.arange(len(codes) + 1) - 0.5, cmap.N)
    fig = Figure(figsize=(7.0, 3.6), layout="constrained")
    axes = fig.subplots(1, 2)
    ratio = (
        ""
        if check.area_ratio is None
        else f"\ncertified area {check.area_ratio:.2g} x sampled basin's"
    )
    _panel(axes[0], check.full, check.ratio_full, check.status_full, check.grid, cmap, norm,
           f"the whole slice ({check.grid} x {check.grid} runs)")  # fmt: skip
    _panel(axes[1], check.zoom, check.ratio_zoom, check.status_zoom, check.grid, cmap, norm,
           f"around the goal (dashed){ratio}")  # fmt: skip
    (a0, b0), (a1, b1) = check.zoom.low, check.zoom.high
    axes[0].add_patch(
        Rectangle((a0, b0), a1 - a0, b1 - b0, fill=False, linestyle="--", edgecolor="black")
    )
    for ax in axes:
        ax.set_xlabel(f"{n0} ({u0})")
        ax.set_ylabel(f"{n1} ({u1})")
    present = sorted(set(np.unique(check.status_full)) | set(np.unique(check.status_zoom)))
    handles = [Rectangle((0, 0), 1, 1, color=colours[int(c)]) for c in present]
    labels = [Status(int(c)).label for c in present]
    handles.append(Line2D([], [], color="black", linewidth=1.6))
    labels.append("certified boundary (V = rho)")
    if check.failures_inside:
        handles.append(Line2D([], [], color="white", marker="x", linestyle="none", mec="black"))
        labels.append("sampled failure inside")
    try:  # "outside" (matplotlib >= 3.7): constrained layout keeps room for the legend
        fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 4))
    except ValueError:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4))
    fig.suptitle(
        f"{certificate.scenario} [{certificate.jacobian}]: the certified set in the "
        f"{check.slice} slice\n{ALL_SLICES[check.slice].description}",
        fontsize=9.0,
    )
    return fig
