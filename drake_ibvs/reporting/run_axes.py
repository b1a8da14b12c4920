"""The axis-level plots of one run, and the labels that tell runs apart.

``plot_*(ax, result, ...)`` draws one quantity of a run into axes the caller owns: the feature
errors (the paper's Fig. 5 and 6), the error norm, the twist, the camera pose, the Jacobian's
condition number, the joints, the 3-D camera path and the image trajectories. ``run_labels`` names
each run of a comparison by the settings that differ between them.

Image coordinates are plotted in millimetres on the image plane (metric, as the paper's model);
for a stereo run, the left and right images are drawn separately. Every axis label carries its
unit; symbols are mathtext (``$\\lambda$`` shows as a lambda).
"""

import dataclasses

import matplotlib.ticker
import numpy as np
from matplotlib.lines import Line2D

from drake_ibvs import geometry
from drake_ibvs.outcome import convergence_threshold, error_floor
from drake_ibvs.reporting import derived
from drake_ibvs.results import Result

MM = 1e3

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
