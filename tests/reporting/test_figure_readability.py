"""Figures read at a glance (issue 21): asserted on the figures' own objects after a draw: no text
outside the canvas, every run's line distinguishable when runs coincide, one legend entry per
thing drawn, labelled axes, ticks that do not overlap, legends that say what the colours mean."""

import dataclasses

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text
from test_reports import analysis_findings

from drake_ibvs.reporting import analysis_figures, plotting, run_axes, sweep_figures
from drake_ibvs.simulation import simulate
from drake_ibvs.stability.basins import run_sweep
from drake_ibvs.stability.sweep_spec import SweepSpec


def _draw(fig):
    FigureCanvasAgg(fig).draw()
    return fig.canvas.get_renderer()


def texts_outside(fig) -> list:
    """The visible, non-empty texts whose extent leaves the canvas (1 px tolerance). Tick labels
    count through the figure's tight box (an axis draws only the ticks inside its limits)."""
    renderer = _draw(fig)
    box = fig.bbox
    ticks = {id(t) for ax in fig.axes for t in ax.get_xticklabels() + ax.get_yticklabels()}
    out = []
    for t in fig.findobj(Text):
        if id(t) in ticks or not t.get_visible() or not t.get_text().strip():
            continue
        e = t.get_window_extent(renderer)
        if e.x0 < box.x0 - 1 or e.y0 < box.y0 - 1 or e.x1 > box.x1 + 1 or e.y1 > box.y1 + 1:
            out.append(t.get_text())
    tight = fig.get_tightbbox(renderer)  # inches
    width, height = fig.get_size_inches()
    if tight.x0 < -0.01 or tight.y0 < -0.01 or tight.x1 > width + 0.01 or tight.y1 > height + 0.01:
        out.append(f"the drawn extent {tight.bounds} leaves the {width} x {height} in canvas")
    return out


def legend_texts(legend) -> list:
    return [t.get_text() for t in legend.get_texts()]


@pytest.fixture(scope="module")
def run(case2):
    return simulate(case2.with_overrides({"duration": 2.0}))


def test_coinciding_runs_stay_distinguishable_and_thresholds_are_one_entry_each(run):
    twin = dataclasses.replace(run)  # the same numbers under another label: they coincide
    fig = plotting.error_norm_comparison_figure([run, twin], "case")
    (ax,) = fig.axes
    runs = [line for line in ax.get_lines() if len(line.get_xdata()) > 2]
    assert len(runs) == 2
    a, b = runs
    np.testing.assert_array_equal(a.get_ydata(), b.get_ydata())
    assert (a.get_linestyle(), a.get_marker()) != (b.get_linestyle(), b.get_marker())
    assert b.get_zorder() > a.get_zorder() and b.get_linewidth() < a.get_linewidth()
    thresholds = [line for line in ax.get_lines() if len(line.get_xdata()) == 2]
    assert len(thresholds) == 1  # equal levels: one line, one legend entry
    labels = legend_texts(ax.get_legend())
    assert len(labels) == 3 and labels[-1] == "convergence threshold"
    assert not texts_outside(fig)


def test_runs_with_different_thresholds_name_whose_threshold_each_is(run, case1):
    other = simulate(case1.with_overrides({"duration": 1.0}))
    fig = plotting.error_norm_comparison_figure([run, other], "case")
    (ax,) = fig.axes
    thresholds = [line for line in ax.get_lines() if len(line.get_xdata()) == 2]
    labels = legend_texts(ax.get_legend())
    assert len(thresholds) == 2 and len(labels) == 4
    assert all(t.startswith("convergence threshold (") for t in labels[2:])


def test_condition_figure_keeps_a_long_title_inside_and_its_ticks_apart(run):
    long = dataclasses.replace(
        run, scenario=run.scenario.with_overrides({"name": "a-rather-long-scenario-name-" * 3})
    )
    fig = plotting.jacobian_condition_figure(long)
    assert not texts_outside(fig)
    renderer = _draw(fig)
    (ax,) = fig.axes
    labels = [t for t in ax.get_yticklabels() if t.get_visible() and t.get_text()]
    inside = [t for t in labels if ax.get_ylim()[0] <= t.get_position()[1] <= ax.get_ylim()[1]]
    assert 1 <= len(inside) <= 8
    boxes = sorted((t.get_window_extent(renderer) for t in inside), key=lambda e: e.y0)
    for lower, upper in zip(boxes, boxes[1:], strict=False):
        assert lower.y1 <= upper.y0 + 0.5  # no two tick labels overlap


def test_camera_path_legend_names_each_axis_colour(run):
    fig = plotting.camera_path_figure(run)
    (ax,) = fig.axes
    legend = ax.get_legend()
    entries = dict(zip(legend_texts(legend), legend.legend_handles, strict=True))
    drawn = {line.get_color() for line in ax.get_lines()}
    for axis, colour, name in run_axes.TRIAD_COLOURS:
        handle = entries[f"camera {axis} axis ({name})"]
        assert handle.get_color() == colour and colour in drawn


def test_poles_figure_labels_its_axes_in_mathtext_and_keeps_poles_clear(tmp_path, monkeypatch):
    findings = analysis_findings()
    captured = []
    save = analysis_figures.save_figure
    monkeypatch.setattr(
        analysis_figures,
        "save_figure",
        lambda fig, path: (captured.append(fig), save(fig, path))[1],
    )
    (path,) = analysis_figures.plot_poles_and_gains(findings, tmp_path)
    assert path.exists()
    (fig,) = captured
    poles, gains = fig.axes
    assert poles.get_xlabel() == "Re $z$" and poles.get_ylabel() == "Im $z$"
    assert gains.get_xlabel() == "$\\lambda T$"
    texts = legend_texts(poles.get_legend()) + legend_texts(gains.get_legend())
    assert not any("lambda T =" in t and "$\\lambda T$" not in t for t in texts)
    renderer = _draw(fig)
    for ax in (poles, gains):  # the legends beside the axes: no pole under them
        assert ax.get_legend().get_window_extent(renderer).x0 >= ax.bbox.x1
    colours = [line.get_color() for line in poles.get_lines()[1:]]
    assert len(set(colours)) == len(findings.loops)  # one colour per loop
    assert not texts_outside(fig)


def test_a_random_sweep_has_a_figure_of_fraction_against_error_size(case2):
    spec = SweepSpec(slice="random", samples=40, seed=1, jacobians=("stereo",), sensors=(False,))
    result = run_sweep(case2.with_overrides({"duration": 6.0}), spec, workers=1, progress=False)
    fig = sweep_figures.plot_sweep(result)
    translation, rotation = fig.axes
    assert "translation" in translation.get_xlabel() and "(m)" in translation.get_xlabel()
    assert "rotation" in rotation.get_xlabel() and "(deg)" in rotation.get_xlabel()
    (line,) = translation.get_lines()
    fractions = line.get_ydata()
    finite = np.asarray(fractions, dtype=float)
    finite = finite[np.isfinite(finite)]
    assert finite.size and np.all((finite >= 0) & (finite <= 1))
    assert len(translation.collections) == 1  # the interval band
    assert legend_texts(translation.get_legend()) == ["stereo, unbounded"]
    assert not texts_outside(fig)


def test_ten_runs_keep_their_axes_and_a_legend_below(run):
    import warnings

    runs = [dataclasses.replace(run) for _ in range(10)]  # compare with an adaptive gain: 10
    fig = plotting.error_norm_comparison_figure(runs, "case")
    (ax,) = fig.axes
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "constrained_layout not applied": collapsed axes
        assert not texts_outside(fig)
    (legend,) = fig.legends
    assert len(legend_texts(legend)) == 11 and ax.get_legend() is None
    assert legend.get_window_extent(_draw(fig)).y1 <= ax.bbox.y0  # below the axes
    assert ax.bbox.height > 0.4 * fig.bbox.height
