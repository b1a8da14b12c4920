"""The stability analysis's figures, drawn from computed numbers: poles and gain sweeps, the gain
limit against latency, the eq. 18 condition maps, the spectral radius along a run, points and noise."""

import numpy as np
from matplotlib.figure import Figure  # figures without pyplot: no backend is selected
from matplotlib.lines import Line2D

from drake_ibvs.reporting.analysis_findings import (
    MONO_DESIRED,
    PAPER_LATENCY_RATIO,
    AnalysisFindings,
    _gain_T_text,
)
from drake_ibvs.reporting.figure_style import figure_path, save_figure, styled
from drake_ibvs.stability import linearization


@styled
def plot_poles_and_gains(findings: AnalysisFindings, out_dir, figure_format="png") -> list:
    """Left: each loop's closed-loop poles at the goal in the unit circle (one colour and marker
    per loop, the legend beside the axes so no pole hides under it); right: the spectral radius
    against lambda T, one colour per loop, one dash per latency tau / T."""
    fig = Figure(figsize=(10, 4.8), layout="constrained")
    axes = fig.subplots(1, 2)
    ax = axes[0]
    theta = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(theta), np.sin(theta), "k-", lw=0.8, label="unit circle")
    markers = ["o", "s", "^", "D", "v", "P"]
    colours = {key: f"C{i % 10}" for i, key in enumerate(findings.loops)}
    for (key, entry), marker in zip(findings.loops.items(), markers, strict=False):
        eig = np.array(entry["eigenvalues_at_goal"])
        ax.plot(
            eig[:, 0], eig[:, 1], marker, ms=8, mfc="none", color=colours[key],
            label=f"{key} ($\\lambda T$ = {entry['gain_T']:g})",
        )  # fmt: skip
    ax.set_aspect("equal")
    ax.set_xlim(-1.1, 1.1)
    ax.set_ylim(-1.1, 1.1)
    ax.set_xlabel("Re $z$")
    ax.set_ylabel("Im $z$")
    ax.grid(alpha=0.3)
    ax.set_title(f"closed-loop poles at the goal ({_gain_T_text(findings)})")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    ax = axes[1]
    gains_T = findings.gain_sweep["gains_T"]
    styles = ["-", "--", ":", "-."]
    for key in findings.loops:
        for (ratio, radii), style in zip(findings.gain_sweep[key].items(), styles, strict=False):
            ax.plot(gains_T, radii, style, color=colours[key], label=f"{key}, $\\tau/T$ = {ratio}")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("$\\lambda T$")
    ax.set_ylabel("spectral radius at the goal")
    ax.set_ylim(0, 2)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    ax.set_title("gain and latency")
    return [save_figure(fig, figure_path(out_dir, "poles_and_gains", figure_format))]


@styled
def plot_points_noise(study: dict) -> Figure:
    """Left: the RMS camera position error at rest against the number of points (measured:
    markers, the closed form: lines), per law and noise level; right: the converged fraction of
    random starts against the number of points, without noise and at the largest noise."""
    fig = Figure(figsize=(12, 5))
    ax, bx = fig.subplots(1, 2)
    rows = [r for r in study["steady_state"] if not r["quantize"]]
    noises = sorted({r["noise_std"] for r in rows})
    colours = dict(zip(noises, ["C0", "C1", "C2", "C3", "C4"], strict=False))
    handles, labels = [], []
    for kind, style in (("stereo", "-"), (MONO_DESIRED, "--")):
        for coplanar, marker in ((True, "o"), (False, "s")):
            for sigma in noises:
                chosen = [
                    r
                    for r in rows
                    if r["jacobian"] == kind
                    and r["coplanar"] == coplanar
                    and r["noise_std"] == sigma
                ]
                if not chosen:
                    continue
                n = [r["points"] for r in chosen]
                ax.plot(
                    n,
                    [r["measured"]["position_rms"] * 1e3 for r in chosen],
                    marker,
                    color=colours[sigma],
                    mfc="none" if kind == MONO_DESIRED else colours[sigma],
                )
                predicted = [r for r in chosen if r["predicted"] is not None]
                ax.plot(
                    [r["points"] for r in predicted],
                    [r["predicted"]["position_rms"] * 1e3 for r in predicted],
                    style,
                    color=colours[sigma],
                    lw=0.8,
                )
                # One legend entry per set: its marker (o coplanar, s 3-D; hollow for
                # mono_desired) on its line, so coplanar and 3-D sets read apart.
                handles.append(
                    Line2D(
                        [], [], color=colours[sigma], ls=style, lw=0.8, marker=marker,
                        mfc="none" if kind == MONO_DESIRED else colours[sigma],
                    )
                )  # fmt: skip
                labels.append(
                    f"{kind}, {'coplanar' if coplanar else '3-D'}, "
                    f"$\\sigma$ = {sigma * 1e6:g} $\\mu$m"
                )
    ax.set_xscale("log")
    ax.set_yscale("log")
    counts = sorted({r["points"] for r in rows})
    ax.set_xticks(counts, [str(n) for n in counts])
    ax.minorticks_off()
    ax.set_xlabel("number of points n")
    ax.set_ylabel("RMS camera position error at rest (mm)")
    ax.set_title("steady state: measured (markers), closed form (lines)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(handles, labels, fontsize=6, ncol=2)
    for row_noise, style in ((0.0, "-"), (max(r["noise_std"] for r in study["basins"]), "--")):
        for kind, colour in (("stereo", "C0"), (MONO_DESIRED, "C3")):
            for coplanar, marker in ((True, "o"), (False, "s")):
                chosen = [
                    r
                    for r in study["basins"]
                    if r["noise_std"] == row_noise and r["coplanar"] == coplanar
                ]
                if not chosen:
                    continue
                fractions = [r["fractions"][kind]["converged"] or 0.0 for r in chosen]
                bx.plot(
                    [r["points"] for r in chosen],
                    fractions,
                    style + marker,
                    color=colour,
                    label=f"{kind}, {'coplanar' if coplanar else '3-D'}, "
                    f"$\\sigma$ = {row_noise * 1e6:g} $\\mu$m",
                )
    bx.set_xlabel("number of points n")
    bx.set_ylabel("fraction of feasible random starts converged")
    bx.set_ylim(0, 1.05)
    bx.set_title(f"basins ({study['basin_samples']} random 6-D starts each)")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=6)
    return fig


@styled
def plot_max_stable_gain_vs_latency(findings: AnalysisFindings) -> Figure:
    """The largest stable lambda T at the goal against tau / T, per loop, over the closed form."""
    closed = findings.closed_forms["max_stable_gain_T"]
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    fine = np.linspace(0.0, 1.0, 401)
    ax.plot(
        fine,
        [linearization.max_stable_gain_closed_form(r) for r in fine],
        "k-",
        lw=1.0,
        label="closed form: T/tau, and 2/(1 - 2 tau/T) if smaller (tau < T/2)",
    )
    ax.plot([float(k) for k in closed], list(closed.values()), "k.", ms=4)
    markers = ["o", "s", "^", "x"]
    for (key, entry), marker in zip(findings.loops.items(), markers, strict=False):
        limits = entry["max_stable_gain_T"]
        ax.plot(
            [float(k) for k in limits], list(limits.values()), marker, mfc="none", ms=7, label=key
        )
    ax.axvline(PAPER_LATENCY_RATIO, color="0.5", lw=0.8, ls="--", label="the paper's 36 ms / 50 ms")
    ax.set_xlabel("latency tau / T")
    ax.set_ylabel("largest stable lambda T at the goal")
    ax.set_ylim(0, None)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("gain limit against latency")
    return fig


@styled
def plot_condition_maps(name: str, spec, values, lows: dict) -> Figure:
    """The eq. 18 condition over one slice of initial errors (``spec``, a ``sweep_spec.SLICES``
    entry, sampled at ``values``): per Jacobian of ``lows`` ({kind: smallest eigenvalue on the
    grid, NaN where a point is behind}) a map, its zero contour in black."""
    (n0, u0, lo0, hi0), (n1, u1, lo1, hi1) = spec.axes
    fig = Figure(figsize=(5.0 * len(lows), 4.2), layout="constrained")
    axes = fig.subplots(1, len(lows), squeeze=False)[0]
    for ax, (kind, low) in zip(axes, lows.items(), strict=True):
        image = ax.imshow(
            low,
            origin="lower",
            extent=[lo0, hi0, lo1, hi1],
            aspect="auto",
            cmap="RdBu",
            vmin=-1,
            vmax=1,
        )
        ax.contour(values[0], values[1], low, levels=[0.0], colors="k", linewidths=1.2)
        ax.grid(False)  # a map: no grid over the cells
        ax.set_title(f"{kind}: min eig sym(J_used+ J_true)", fontsize=9)
        ax.set_xlabel(f"{n0} ({u0})")
        ax.set_ylabel(f"{n1} ({u1})")
    fig.colorbar(image, ax=axes, shrink=0.8)
    fig.suptitle(f"{name}, eq. 18 condition over {spec.description} (black: 0)", fontsize=10)
    return fig


@styled
def plot_spectral_radius_along(name: str, curves: dict) -> Figure:
    """The spectral radius of the Taylor approximation along a run, per Jacobian
    ({kind: (times, radii)}), against the line at 1."""
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    for kind, (times, radii) in curves.items():
        ax.plot(times, radii, label=kind)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("spectral radius of the Taylor approximation")
    ax.set_title(f"{name}: local contraction along the run")
    ax.grid(alpha=0.3)
    ax.legend()
    return fig
