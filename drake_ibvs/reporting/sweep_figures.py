"""The figures of a sweep (``stability.basins.run_sweep``): the status map of a slice sweep, one
panel per Jacobian choice and sensor setting, and the fraction converged against the size of the
initial error for a random sweep, in the package's style (``figure_style``).
"""

from pathlib import Path

import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from drake_ibvs.conventions import Status
from drake_ibvs.reporting.figure_style import (
    COINCIDENT_DASHES,
    COINCIDENT_MARKERS,
    STATUS_COLOURS,
    save_figure,
    styled,
    wrapped,
)
from drake_ibvs.stability.sweep_result import NOT_RUN, SweepResult
from drake_ibvs.stability.sweep_spec import ALL_SLICES


@styled
def plot_sweep(result: SweepResult, path: Path | None = None) -> Path | Figure:
    """Status maps of a slice sweep: one panel per Jacobian choice and sensor setting (a random
    sweep: ``random_sweep_figure``). Saved to ``path`` (returned; png, svg or pdf by its suffix)
    when given, else the figure is returned."""
    spec = result.spec
    if spec.is_random:
        fig = random_sweep_figure(result)
        return fig if path is None else save_figure(fig, path)
    (n0, u0, lo0, hi0), (n1, u1, lo1, hi1) = ALL_SLICES[spec.slice].axes
    codes = [s.value for s in Status]
    colours = [STATUS_COLOURS[s] for s in Status]
    cmap = ListedColormap(colours[: len(codes)])
    norm = BoundaryNorm(np.arange(len(codes) + 1) - 0.5, cmap.N)
    panels = [(k, s) for k in spec.jacobians for s in spec.sensors]
    fig = Figure(
        figsize=(3.4 * len(spec.jacobians), 3.1 * len(spec.sensors) + 0.7), layout="constrained"
    )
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
        ax.grid(False)
        fraction = result.fractions()[kind]["sensor" if sensor else "unbounded"]
        converged = (
            "no feasible start"
            if fraction["feasible"] == 0
            else (f"{fraction['converged']:.0%} of {fraction['feasible']} feasible converged")
        )
        ax.set_title(
            f"{kind}, {'finite sensor' if sensor else 'unbounded'}:\n{converged}", fontsize=8.5
        )
        ax.set_xlabel(f"{n0} ({u0})")
        ax.set_ylabel(f"{n1} ({u1})")
    present = sorted({c for k, s in panels for c in np.unique(result.status_grid(k, s))})
    handles = [Rectangle((0, 0), 1, 1, color=colours[c]) for c in present]
    labels = [Status(c).label for c in present]
    try:  # "outside" (matplotlib >= 3.7): constrained layout keeps room for the legend
        fig.legend(handles, labels, loc="outside lower center", ncol=min(len(present), 5))
    except ValueError:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(present), 5))
    fig.suptitle(
        f"{result.scenario}: outcome by initial error ({ALL_SLICES[spec.slice].description})"
    )
    if path is None:
        return fig
    return save_figure(fig, path)


RANDOM_SWEEP_BINS = 8  # bins of the initial error's size in a random sweep's figure


@styled
def random_sweep_figure(result: SweepResult) -> Figure:
    """A random sweep: the fraction of feasible starts that converged against the size of the
    initial error, its translation |t| (m) and its rotation angle (deg), in equal-width bins,
    one line per Jacobian choice and sensor setting, with 95 % Wilson intervals (bands)."""
    from drake_ibvs.stability.sweep_result import wilson_interval

    spec = result.spec
    points = np.asarray(result.points, dtype=float)  # (tx, ty, tz, roll, pitch, yaw), m and deg
    r, p, y = np.radians(points[:, 3:6]).T
    # The angle of R = Rz(yaw) Ry(pitch) Rx(roll) (Drake's RollPitchYaw): cos = (trace - 1) / 2,
    # vectorised (10^7 samples: no per-sample RigidTransform).
    trace = (np.cos(y) * np.cos(p) + np.sin(y) * np.sin(p) * np.sin(r) + np.cos(y) * np.cos(r)
             + np.cos(p) * np.cos(r))  # fmt: skip
    sizes = {
        "translation |t| (m)": np.linalg.norm(points[:, :3], axis=1),
        "rotation angle (deg)": np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))),
    }
    fig = Figure(figsize=(7.0, 3.6), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    feasible_code, converged_code = int(Status.INFEASIBLE_START), int(Status.CONVERGED)
    for ax, (name, values) in zip(axes, sizes.items(), strict=True):
        edges = np.linspace(0.0, float(values.max()) or 1.0, RANDOM_SWEEP_BINS + 1)
        centres = 0.5 * (edges[:-1] + edges[1:])
        which = np.clip(np.digitize(values, edges[1:-1]), 0, RANDOM_SWEEP_BINS - 1)
        for i, (kind, sensor) in enumerate((k, s) for k in spec.jacobians for s in spec.sensors):
            group = result.groups[(kind, sensor)]
            status = np.asarray(group["status"])
            done = status != NOT_RUN
            feasible = done & (status != feasible_code)
            fraction, low, high = [], [], []
            for b in range(RANDOM_SWEEP_BINS):
                n = int(np.count_nonzero(feasible & (which == b)))
                x = int(np.count_nonzero(feasible & (which == b) & (status == converged_code)))
                lo, hi = wilson_interval(x, n) if n else (np.nan, np.nan)
                fraction.append(x / n if n else np.nan)
                low.append(lo)
                high.append(hi)
            label = f"{kind}, {'finite sensor' if sensor else 'unbounded'}"
            (line,) = ax.plot(centres, fraction, marker=COINCIDENT_MARKERS[i % 5],
                              ls=COINCIDENT_DASHES[i % 5], mfc="none", label=label)  # fmt: skip
            ax.fill_between(centres, low, high, color=line.get_color(), alpha=0.15, lw=0)
        ax.set_xlabel(f"initial error: {name}")
        ax.set_ylim(-0.02, 1.02)
    axes[0].set_ylabel("fraction of feasible starts converged")
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(
        wrapped(
            f"{result.scenario}: {spec.slice} sweep, {spec.samples} starts "
            "(bands: 95 % Wilson intervals)",
            fig,
        )
    )
    return fig
