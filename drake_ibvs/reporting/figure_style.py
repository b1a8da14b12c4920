"""The one style of every figure of the package, and saving figures to files.

``STYLE`` (sizes for a 7-inch page, a colour cycle that stays distinct in grey and for
colour-blind readers, TrueType fonts in PDF) applies inside ``style()``; figure-making functions
take it through ``@styled`` (run, compare, reproduce, sweep, analyse, certify). ``save_figure``
writes png, svg or pdf, atomically and reproducibly (no dates in vector files). Also the pieces
that several figure families share: titles wrapped to the figure's width, the line styles that
keep coinciding runs apart, and the colour of each status in the status maps.

Figures are ``matplotlib.figure.Figure`` objects made without pyplot: importing this module never
selects a backend (a notebook keeps its own) and nothing global is left open.
"""

import functools
import textwrap
from pathlib import Path

import matplotlib
from cycler import cycler
from matplotlib.figure import Figure

from drake_ibvs.conventions import Status
from drake_ibvs.reporting.records import write_atomically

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


# ---- shared by the figure families ---------------------------------------------------------------


def wrapped(text: str, fig: Figure, size: float | None = None) -> str:
    """``text`` broken into lines that fit the figure's width (a title is never clipped): about
    0.55 of the font size per character."""
    size = size or matplotlib.rcParams["figure.titlesize"]
    if not isinstance(size, (int, float)):
        size = 10.5
    width = max(int(fig.get_figwidth() * 72.0 / (0.55 * float(size))), 20)
    return "\n".join(textwrap.wrap(text, width)) or text


# Line styles and markers that keep coinciding runs apart (one per run, in order).
COINCIDENT_DASHES = ("-", (0, (5, 2)), (0, (1, 1.5)), (0, (6, 2, 1, 2)), (0, (2, 3)))
COINCIDENT_MARKERS = ("o", "s", "^", "D", "v")

# One colour per status, in the status maps (sweeps, certificates).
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
