"""Figures of runs and sweeps, in one style: feature errors (the paper's Fig. 5 and 6), the error
norm, the twist, the camera pose, the Jacobian's condition number, the joints, the 3-D camera path,
image trajectories and basin maps.

Image coordinates are plotted in millimetres on the image plane (metric, as the paper's model);
for a stereo run, the left and right images are drawn separately. Every axis label carries its
unit; symbols are mathtext (``$\\lambda$`` shows as a lambda).

Figures are ``matplotlib.figure.Figure`` objects made without pyplot: importing this module never
selects a backend (a notebook keeps its own), nothing global is left open, and every function
returns its figure (a notebook shows it; ``save_figure`` writes it). The axis-level functions
(``plot_*(ax, result, ...)``) draw into axes the caller owns; the figure-level ones make their
figure inside ``style()``, the one style of every figure of the package (run, compare, reproduce,
sweep, analyse).
"""

import dataclasses
import functools
import math
import textwrap
from pathlib import Path

import matplotlib
import matplotlib.ticker
import numpy as np
from cycler import cycler
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.loop import error_floor
from drake_ibvs.reporting import derived
from drake_ibvs.reporting.records import write_atomically
from drake_ibvs.outcome import convergence_threshold
from drake_ibvs.simulation import Result
from drake_ibvs.stability.basins import ALL_SLICES, NOT_RUN, SweepResult

MM = 1e3

# ---- style and saving ---------------------------------------------------------------------------

FORMATS = ("png", "svg", "pdf")  # --format: raster for screens, vector for papers
PNG_DPI = 200

# One style for every figure: sizes for a 7-inch (two-column) page at 1:1, a colour cycle that
# stays distinct in grey and for colour-blind readers (Okabe-Ito, then tab10's extras), TrueType
# fonts in PDF (journals refuse Type 3), constrained layout so labels never overlap.
STYLE = {
    "font.size": 9.0,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9.0,
    "legend.fontsize": 7.5,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "figure.titlesize": 10.5,
    "lines.linewidth": 1.3,
    "lines.markersize": 5.0,
    "axes.linewidth": 0.8,
    "axes.grid": True,
    "axes.axisbelow": True,
    "grid.alpha": 0.35,
    "grid.linewidth": 0.6,
    "legend.framealpha": 0.85,
    "axes.prop_cycle": cycler(
        color=[
            "#0072B2",
            "#D55E00",
            "#009E73",
            "#CC79A7",
            "#E69F00",
            "#56B4E9",
            "#000000",
            "#F0E442",
            "#8c564b",
            "#7f7f7f",
        ]
    ),
    "figure.constrained_layout.use": True,
    "figure.dpi": 100,
    "savefig.dpi": PNG_DPI,
    "svg.hashsalt": "drake-ibvs",  # ids in SVG files fixed, not random: reproducible files
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "mathtext.fontset": "dejavusans",
}

# Dates left out of vector files: the same run writes the same bytes.
_METADATA = {"png": None, "svg": {"Date": None}, "pdf": {"CreationDate": None}}


def style():
    """A context in which figures take the package's style (``STYLE``): make and save inside it."""
    return matplotlib.rc_context(STYLE)


def styled(function):
    """Decorates a figure-making function so its figure is made in ``style()``."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with style():
            return function(*args, **kwargs)

    return wrapper


def figure_path(out_dir: Path, stem: str, figure_format: str = "png") -> Path:
    """``out_dir/STEM.FORMAT``, the format checked."""
    if figure_format not in FORMATS:
        raise ValueError(
            f"figure format must be one of {', '.join(FORMATS)} (got {figure_format!r})"
        )
    return Path(out_dir) / f"{stem}.{figure_format}"


def save_figure(fig: Figure, path: Path, dpi: float | None = None) -> Path:
    """Writes ``fig`` to ``path`` in the format its suffix names (png, svg or pdf; PNG at
    ``PNG_DPI`` unless ``dpi`` says otherwise), atomically (``records.write_atomically``);
    returns the path."""
    path = Path(path)
    figure_format = path.suffix.lstrip(".").lower()
    if figure_format not in FORMATS:
        raise ValueError(f"{path}: figure format must be one of {', '.join(FORMATS)}")
    with style():
        return write_atomically(
            path,
            lambda temporary: fig.savefig(
                temporary,
                format=figure_format,
                dpi=PNG_DPI if dpi is None else dpi,
                metadata=_METADATA[figure_format],
            ),
        )


def save_figures(
    figures: dict, out_dir: Path, figure_format: str = "png", prefix: str = ""
) -> list:
    """Saves ``{stem: Figure}`` as ``out_dir/PREFIXSTEM.FORMAT``; returns the paths."""
    return [
        save_figure(fig, figure_path(out_dir, f"{prefix}{stem}", figure_format))
        for stem, fig in figures.items()
    ]


# ---- labels -------------------------------------------------------------------------------------


def images_of(result: Result):
    return ("left", "right") if result.scenario.jacobian_kind.is_stereo else ("mono",)


def image_coordinates(result: Result, image: str = "left"):
    """(x, y) arrays of shape (N+1, n) for one image: 'left' / 'right' (stereo) or 'mono'."""
    stereo = result.scenario.jacobian_kind.is_stereo
    c = {"left": 0, "right": 1, "mono": 0}[image]
    x, y = geometry.image_points(result.features, stereo)
    xd, yd = geometry.image_points(result.desired_features, stereo)
    return x[:, c], y[:, c], xd[c], yd[c]


@dataclasses.dataclass(frozen=True)
class LabelSetting:
    """A scenario setting that tells runs apart in a legend: its dotted key and how it reads."""

    key: str
    text: object  # Scenario -> str


# Settings a comparison's labels name when they differ between its runs, in this order. Add a row
# for a new setting (an adaptive gain, say); a differing setting without a row still shows, as
# ``key=value``.
def _gain_text(scenario) -> str:
    adaptive = scenario.controller.adaptive_gain
    if adaptive is None:
        return rf"$\lambda$ = {scenario.controller.gain:g} 1/s"
    return rf"adaptive $\lambda$ {adaptive.at_zero:g} to {adaptive.at_infinity:g} 1/s"


def _measurement_text(m) -> str:
    parts = []
    if m.noise_std:
        parts.append(rf"$\sigma$ = {m.noise_std * 1e6:g} $\mu$m")
    if m.pixel_noise_std:
        parts.append(rf"$\sigma$ = {m.pixel_noise_std:g} px")
    if m.quantize:
        parts.append("rounded to pixels")
    if m.dropout_probability:
        parts.append(f"{100 * m.dropout_probability:g} % frames lost")
    return ", ".join(parts) or "exact features"


LABEL_SETTINGS = (
    LabelSetting("controller.adaptive_gain", _gain_text),
    LabelSetting("controller.gain", _gain_text),
    LabelSetting("controller.latency", lambda s: rf"$\tau$ = {s.latency * 1e3:g} ms"),
    LabelSetting("controller.latency_periods", lambda s: rf"$\tau$ = {s.latency * 1e3:g} ms"),
    LabelSetting("measurement", lambda s: _measurement_text(s.measurement)),
    LabelSetting("calibration.focal_length", lambda s: f"f = {s.assumed_focal_length * MM:.4g} mm"),
    LabelSetting("calibration.baseline", lambda s: f"d = {s.assumed_baseline * MM:.4g} mm"),
    LabelSetting("scara.law", lambda s: f"{s.scara.law} arm law"),
    LabelSetting("robot", lambda s: s.robot),
    LabelSetting("vision", lambda s: f"{s.vision} vision"),
)
_UNLABELLED = {"name", "description", "controller.jacobian"}


def _flat_settings(obj, prefix="") -> dict:
    """{dotted key: repr} of a scenario's leaves (dataclasses recursed)."""
    if not dataclasses.is_dataclass(obj):
        return {prefix: repr(obj)}
    out = {}
    for field in dataclasses.fields(obj):
        key = f"{prefix}.{field.name}" if prefix else field.name
        out.update(_flat_settings(getattr(obj, field.name), key))
    return out


def run_labels(results: list) -> list:
    """One legend label per run: its Jacobian choice, then each setting that differs between the
    runs (``LABEL_SETTINGS``; others as ``key=value``)."""
    flat = [_flat_settings(r.scenario) for r in results]
    differing = sorted(
        k for k in set().union(*flat) if k not in _UNLABELLED and len({f.get(k) for f in flat}) > 1
    )
    labels = []
    for result, settings in zip(results, flat, strict=True):
        parts = [result.jacobian]
        named = set()
        for row in LABEL_SETTINGS:
            if any(k == row.key or k.startswith(row.key + ".") for k in differing):
                text = row.text(result.scenario)
                if text not in parts:
                    parts.append(text)
                named |= {k for k in differing if k == row.key or k.startswith(row.key + ".")}
        parts += [f"{k}={settings.get(k)}" for k in differing if k not in named]
        labels.append(", ".join(parts))
    return labels


def run_label(result: Result) -> str:
    """The run's Jacobian choice and status, for a title."""
    return f"{result.jacobian} ({result.status.label})"


LEGEND_MAX_POINTS = 20  # more points than this: no per-point legend (it would hide the plot)


def _point_legend(ax, n: int, extra=()):
    if n <= LEGEND_MAX_POINTS:
        handles, labels = ax.get_legend_handles_labels()
        ax.legend(
            [*handles, *extra],
            [*labels, *(h.get_label() for h in extra)],
            ncol=2 if n + len(extra) > 6 else 1,
            loc="best",
        )


# ---- per-run axes -------------------------------------------------------------------------------


def plot_feature_errors(ax, result: Result, image: str, coordinate: str | None = None):
    """Feature errors s - s* (mm) of every point against time, one colour per point (legend
    P1..Pn): x solid and y dashed, or only ``coordinate`` ('x' or 'y')."""
    x, y, xd, yd = image_coordinates(result, image)
    drawn = ("x", "y") if coordinate is None else (coordinate,)
    n = x.shape[1]
    for i in range(n):
        for c in drawn:
            values, desired = (x[:, i], xd[i]) if c == "x" else (y[:, i], yd[i])
            ax.plot(
                result.times,
                (values - desired) * MM,
                color=f"C{i % 10}",
                ls="-" if c == drawn[0] else "--",
                label=f"P{i + 1}" if c == drawn[0] else "_nolegend_",
            )
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("$t$ (s)")
    name = {"left": "L", "right": "R", "mono": ""}[image]
    if coordinate is None:
        ax.set_ylabel("$s - s^*$ (mm, image plane)")
        ax.set_title(f"{run_label(result)}: {image} image")
        key = [
            Line2D([], [], color="0.3", ls="-", label="x"),
            Line2D([], [], color="0.3", ls="--", label="y"),
        ]
        _point_legend(ax, n, key)
    else:
        symbol = f"{{}}^{name}{coordinate}" if name else coordinate  # Lx, Rx (paper eq. 1), x
        ax.set_ylabel(f"${symbol} - {symbol}^*$ (mm)")
        ax.set_title(f"{image} image, {coordinate}")
        _point_legend(ax, n)


def plot_error_norm(ax, result: Result, label: str | None = None, threshold: bool = True):
    """log10 ||s - s*|| against time, and (``threshold``) the convergence threshold: the
    tolerance times the initial error, or the floor."""
    with np.errstate(divide="ignore"):
        ax.plot(result.times, np.log10(result.error_norms), label=label or run_label(result))
    if threshold:
        scenario = result.scenario
        level = convergence_threshold(
            result.initial_error_norm, scenario.convergence_tolerance, error_floor(scenario)
        )
        ax.axhline(np.log10(level), color="k", ls=":", lw=1.0, label="convergence threshold")
    ax.set_xlabel("$t$ (s)")
    ax.set_ylabel(r"$\log_{10}(\|s - s^*\| \,/\, \mathrm{m})$")


def plot_twist(ax_v, ax_w, result: Result):
    """The commanded twist (v, omega) in C against time, held over each period (as applied)."""
    for i, axis in enumerate("xyz"):
        ax_v.plot(result.times, result.twists[:, i], drawstyle="steps-post", label=f"$v_{axis}$")
        ax_w.plot(
            result.times, result.twists[:, 3 + i], drawstyle="steps-post", label=rf"$\omega_{axis}$"
        )
    ax_v.set_ylabel("$v$ (m/s)")
    ax_w.set_ylabel(r"$\omega$ (rad/s)")
    for ax in (ax_v, ax_w):
        ax.set_xlabel("$t$ (s)")
        ax.legend(ncol=3)


def orientation_deg(result: Result) -> np.ndarray:
    """(N+1, 3) roll, pitch, yaw of R_OC (deg), unwrapped in time (no 360 deg jumps)."""
    return np.degrees(np.unwrap(result.rpy_OC, axis=0))


def plot_pose(ax_p, ax_r, result: Result):
    """The camera's pose X_OC: position of C in O (m) and orientation, RollPitchYaw (deg)."""
    p_OC = result.p_OC
    rpy = orientation_deg(result)
    for i, axis in enumerate("xyz"):
        ax_p.plot(result.times, p_OC[:, i], label=f"$p_{{OC,{axis}}}$")
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax_r.plot(result.times, rpy[:, i], label=name)
    goal = result.scenario.X_CO_desired.inverse()
    for i, value in enumerate(goal.translation()):
        ax_p.axhline(value, color=f"C{i}", ls=":", lw=0.8)
    ax_p.set_ylabel("position of C in O (m)")
    ax_r.set_ylabel("orientation of C in O (deg)")
    for ax in (ax_p, ax_r):
        ax.set_xlabel("$t$ (s)")
        ax.legend(ncol=3)


def plot_jacobian_condition(ax, result: Result, label: str | None = None):
    """The condition number of the image Jacobian the law inverted at each sample
    (``derived.jacobian_condition_numbers``), log scale."""
    kappa = derived.jacobian_condition_numbers(result)
    ax.semilogy(result.times, kappa, label=label)
    _sparse_log_ticks(ax, kappa)
    columns = derived.twist_columns(result)
    which = "J" if len(columns) == 6 else "J S"
    ax.set_xlabel("$t$ (s)")
    ax.set_ylabel(rf"$\kappa({which}) = \sigma_{{max}} / \sigma_{{min}}$")


def _sparse_log_ticks(ax, values):
    """Log-axis ticks that never crowd: over less than two decades matplotlib labels the minor
    ticks (2, 3, ..., 9 x 10^k) and they overlap; label 1, 2 and 5 x 10^k only, the rest
    unlabelled."""
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite) & (finite > 0)]
    if finite.size and finite.max() / finite.min() < 100.0:
        ax.yaxis.set_major_locator(matplotlib.ticker.LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(matplotlib.ticker.LogFormatterSciNotation(labelOnlyBase=False))
        ax.yaxis.set_minor_locator(matplotlib.ticker.LogLocator(base=10.0, subs="auto"))
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())


JOINT_NAMES = ("shoulder", "elbow", "quill", "wrist")  # models/scara.urdf, q order
PRISMATIC = (2,)  # the quill (m, m/s); the others rad, rad/s


def plot_joints(axes, result: Result):
    """SCARA joints: ``axes`` 2 x 2, rows q and the joint velocity command, columns the revolute
    joints (rad, rad/s) and the quill (m, m/s)."""
    if result.joint_positions is None:
        raise ValueError("joint figures are for SCARA runs")
    revolute = [i for i in range(4) if i not in PRISMATIC]
    for row, (values, symbol) in enumerate(
        ((result.joint_positions, "q"), (result.joint_velocity_commands, r"\dot q_{cmd}"))
    ):
        for column, (indices, unit) in enumerate(((revolute, "rad"), (list(PRISMATIC), "m"))):
            ax = axes[row][column]
            for i in indices:
                ax.plot(
                    result.times,
                    values[:, i],
                    color=f"C{i}",
                    drawstyle="steps-post" if row else "default",
                    label=JOINT_NAMES[i],
                )
            ax.set_xlabel("$t$ (s)")
            ax.set_ylabel(f"${symbol}$ ({unit}{'/s' if row else ''})")
            ax.legend()


# The camera frames' axes, colour-blind safe (Okabe-Ito) and named as the legend names them.
TRIAD_COLOURS = (("x", "#D55E00", "vermillion"), ("y", "#009E73", "bluish green"),
                 ("z", "#0072B2", "blue"))  # fmt: skip


def _triad(ax, X, length, label=None):
    origin = X.translation()
    for i, (_, colour, _) in enumerate(TRIAD_COLOURS):
        tip = origin + length * X.rotation().matrix()[:, i]
        ax.plot(*np.column_stack([origin, tip]), color=colour, lw=1.6)
    if label:
        ax.text(*origin, f" {label}", fontsize=7)


def plot_camera_path(ax, result: Result):
    """The camera's path in the object frame O (3-D axes), the target points, and the camera
    frames at the start and at the goal (``TRIAD_COLOURS``: x vermillion, y bluish green, z
    blue; the legend says so)."""
    p_OC = result.p_OC
    p_OP = result.scenario.p_OP
    X_start, X_goal = result.X_OC(0), result.scenario.X_CO_desired.inverse()
    ax.plot(*p_OC.T, color="0.2", label="camera path")
    polygon = np.vstack([p_OP, p_OP[:1]])
    ax.plot(*polygon.T, color="0.6", lw=0.8)
    ax.scatter(*p_OP.T, color="k", s=12, depthshade=False, label="target points")
    for i, p in enumerate(p_OP[:LEGEND_MAX_POINTS]):
        ax.text(*p, f" P{i + 1}", fontsize=7)
    everything = np.vstack([p_OC, p_OP, X_goal.translation()])
    low, high = everything.min(axis=0), everything.max(axis=0)
    size = float(np.max(high - low)) or 1.0
    _triad(ax, X_start, 0.15 * size, "start")
    _triad(ax, X_goal, 0.15 * size, "goal")
    centre = (low + high) / 2
    for set_lim, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
        set_lim(c - 0.6 * size, c + 0.6 * size)
    ax.set_box_aspect((1, 1, 1))  # equal scales: the path's shape is true
    ax.set_xlabel("$x_O$ (m)")
    ax.set_ylabel("$y_O$ (m)")
    ax.set_zlabel("$z_O$ (m)")
    handles, labels = ax.get_legend_handles_labels()
    for axis, colour, name in TRIAD_COLOURS:
        handles.append(Line2D([], [], color=colour, lw=1.6))
        labels.append(f"camera {axis} axis ({name})")
    ax.legend(handles, labels, loc="upper left", fontsize=7)


def plot_image_trajectories(ax, result: Result, image: str):
    """Each point's path in one image (mm), start (o), end (x) and goal (+)."""
    x, y, xd, yd = image_coordinates(result, image)
    n = x.shape[1]
    for i in range(n):
        ax.plot(x[:, i] * MM, y[:, i] * MM, color=f"C{i % 10}", label=f"P{i + 1}")
        ax.plot(x[0, i] * MM, y[0, i] * MM, "o", color=f"C{i % 10}")
        ax.plot(x[-1, i] * MM, y[-1, i] * MM, "x", color=f"C{i % 10}", ms=7)
        ax.plot(xd[i] * MM, yd[i] * MM, "+", color="k", ms=10)
    sensor = result.scenario.image_sensor
    if sensor is not None:
        # The sensor's edges in metric coordinates.
        x0 = -sensor.cx * sensor.pixel_size * MM
        x1 = (sensor.width - sensor.cx) * sensor.pixel_size * MM
        y0 = -sensor.cy * sensor.pixel_size * MM
        y1 = (sensor.height - sensor.cy) * sensor.pixel_size * MM
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "k-", lw=0.8)
    ax.set_xlabel("$x$ (mm)")
    ax.set_ylabel("$y$ (mm)")
    ax.invert_yaxis()  # +y is down in the image
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{run_label(result)}: {image} image")
    key = [
        Line2D([], [], color="0.3", marker="o", ls="", label="start"),
        Line2D([], [], color="0.3", marker="x", ls="", label="end"),
        Line2D([], [], color="k", marker="+", ls="", ms=10, label="goal"),
    ]
    _point_legend(ax, n, key)


# ---- per-run figures ----------------------------------------------------------------------------


def _title(fig, result: Result, what: str):
    fig.suptitle(wrapped(f"{result.scenario.name}, {run_label(result)}: {what}", fig))


def wrapped(text: str, fig: Figure, size: float | None = None) -> str:
    """``text`` broken into lines that fit the figure's width (a title is never clipped): about
    0.55 of the font size per character."""
    size = size or matplotlib.rcParams["figure.titlesize"]
    if not isinstance(size, (int, float)):
        size = 10.5
    width = max(int(fig.get_figwidth() * 72.0 / (0.55 * float(size))), 20)
    return "\n".join(textwrap.wrap(text, width)) or text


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
# Line styles and markers that keep coinciding runs apart (one per run, in order).
COINCIDENT_DASHES = ("-", (0, (5, 2)), (0, (1, 1.5)), (0, (6, 2, 1, 2)), (0, (2, 3)))
COINCIDENT_MARKERS = ("o", "s", "^", "D", "v")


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


# ---- sweeps -------------------------------------------------------------------------------------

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
    from drake_ibvs.stability.basins import wilson_interval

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
