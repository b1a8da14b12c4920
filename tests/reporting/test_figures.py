"""Figures draw the run's own numbers: each line read back equals the logged arrays (or a quantity
worked out here independently), labels carry units, files are valid in every format, and the
Meshcat replay animates the logged camera poses."""

import base64
import re
import subprocess
import sys
import types
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from matplotlib.figure import Figure
from pydrake.math import RigidTransform

from drake_ibvs import geometry
from drake_ibvs.reporting import derived, figure_style, plotting, run_axes
from drake_ibvs.reporting.meshcat_replay import CAMERA, framed_view, record_html, scene_points
from drake_ibvs.simulation import simulate


@pytest.fixture(scope="module")
def stereo_run(case2):
    return simulate(case2.with_overrides({"duration": 2.0}))


@pytest.fixture(scope="module")
def converged_run(case1):
    return simulate(case1)


@pytest.fixture(scope="module")
def mono_current_run(case2):
    # A wrong assumed f: the Jacobian drawn must be the law's (assumed f), not the camera's.
    return simulate(
        case2.with_overrides({
            "duration": 1.0,
            "controller.jacobian": "mono_current",
            "calibration.focal_length": 0.018,
        })
    )  # fmt: skip


@pytest.fixture(scope="module")
def scara_run(experiment):
    return simulate(experiment.with_overrides({"robot": "scara_kinematic", "duration": 1.0}))


def _lines(ax):
    """The data lines of an axis (axhline / axvline references left out)."""
    return [line for line in ax.get_lines() if len(line.get_xdata()) > 2]


def _legend_texts(ax):
    legend = ax.get_legend()
    return [] if legend is None else [t.get_text() for t in legend.get_texts()]


def test_twist_panels_draw_the_logged_twist(stereo_run):
    fig = plotting.twist_figure(stereo_run)
    ax_v, ax_w = fig.axes
    for i, line in enumerate(_lines(ax_v) + _lines(ax_w)):
        np.testing.assert_array_equal(line.get_xdata(), stereo_run.times)
        np.testing.assert_array_equal(line.get_ydata(), stereo_run.twists[:, i])
    assert len(_lines(ax_v)) == len(_lines(ax_w)) == 3
    assert "(m/s)" in ax_v.get_ylabel() and "(rad/s)" in ax_w.get_ylabel()
    assert r"\omega" in ax_w.get_ylabel()  # mathtext omega, not "w"


def test_error_norm_is_log10_of_the_norm_and_the_threshold_meets_the_convergence_time(
    converged_run,
):
    r = converged_run
    ax = plotting.error_norm_figure(r).axes[0]
    (line,) = _lines(ax)
    norms = np.linalg.norm(r.features - r.desired_features, axis=1)
    np.testing.assert_allclose(line.get_ydata(), np.log10(norms), rtol=0, atol=1e-12)
    (threshold,) = [h for h in ax.get_lines() if h.get_label() == "convergence threshold"]
    level = threshold.get_ydata()[0]
    np.testing.assert_allclose(level, np.log10(r.scenario.convergence_tolerance * norms[0]))
    # The first sample drawn at or under the threshold is when the run was judged converged.
    first = int(np.argmax(line.get_ydata() <= level))
    assert r.converged and r.times[first] == pytest.approx(r.time_to_tolerance)
    assert "\\mathrm{m}" in ax.get_ylabel() and "log_{10}" in ax.get_ylabel()


@pytest.mark.parametrize("kind", ["stereo", "mono"])
def test_feature_errors_per_coordinate_with_one_legend_entry_per_point(
    kind, stereo_run, mono_current_run
):
    r = stereo_run if kind == "stereo" else mono_current_run
    n = len(r.scenario.p_OP)
    fig = plotting.feature_errors_figure(r)
    e = (r.features - r.desired_features) * 1e3  # mm
    # Paper eq. 2 order: (Lx, Rx, Ly, Ry) per point for stereo, (x, y) per point for mono.
    if kind == "stereo":
        columns = {(0, 0): 0, (0, 1): 1, (1, 0): 2, (1, 1): 3}  # (row x|y, image L|R) -> offset
        stride, images = 4, 2
    else:
        columns, stride, images = {(0, 0): 0, (1, 0): 1}, 2, 1
    axes = np.array(fig.axes).reshape(2, images)
    for (row, image), offset in columns.items():
        ax = axes[row, image]
        lines = _lines(ax)
        assert len(lines) == n
        for i, line in enumerate(lines):
            np.testing.assert_allclose(line.get_ydata(), e[:, stride * i + offset], atol=1e-12)
        assert _legend_texts(ax) == [f"P{i + 1}" for i in range(n)]
        assert "(mm)" in ax.get_ylabel()
    assert [ax.get_title() for ax in axes[0]] == (
        ["left image, x", "right image, x"] if kind == "stereo" else ["mono image, x"]
    )


def test_pose_panels_draw_position_and_a_continuous_orientation(case2):
    # R_OC's yaw is -178 deg at the goal, +172 deg at the start: it crosses 180 on the way.
    scenario = case2.with_overrides({
        "desired": "{translation: [0.0, 0.0, 0.5], rotation: !Rpy {deg: [0, 0, 178]}}",
        "initial_error": "{translation: [0.0, 0.0, 0.0], rotation: !Rpy {deg: [0, 0, -10]}}",
        "duration": 3.0,
    })  # fmt: skip
    r = simulate(scenario)
    ax_p, ax_r = plotting.pose_figure(r).axes
    for i, line in enumerate(_lines(ax_p)):
        np.testing.assert_array_equal(line.get_ydata(), r.p_OC[:, i])
    raw = np.degrees(r.rpy_OC)
    assert np.abs(np.diff(raw[:, 2])).max() > 300  # the logged yaw wraps ...
    for i, line in enumerate(_lines(ax_r)):
        drawn = line.get_ydata()
        assert np.abs(np.diff(drawn)).max() < 10  # ... the drawn one does not
        # The same angle: equal modulo 360 deg.
        np.testing.assert_allclose(np.cos(np.radians(drawn - raw[:, i])), 1.0, atol=1e-12)
    assert "(m)" in ax_p.get_ylabel() and "(deg)" in ax_r.get_ylabel()
    assert _legend_texts(ax_r) == ["roll", "pitch", "yaw"]


def _mono_rows(x, y, Z, f):
    """The monocular interaction matrix of one point (2 x 6) of docs/conventions.md, written out."""
    return np.array([
        [-f / Z, 0.0, x / Z, x * y / f, -(f**2 + x**2) / f, y],
        [0.0, -f / Z, y / Z, (f**2 + y**2) / f, -x * y / f, -x],
    ])  # fmt: skip


def test_condition_number_is_that_of_the_laws_jacobian(stereo_run, mono_current_run, scara_run):
    k = 7
    # Stereo: the exact stereo Jacobian at the logged features, assumed f and d.
    r = stereo_run
    (line,) = _lines(plotting.jacobian_condition_figure(r).axes[0])
    J = geometry.stereo_image_jacobian(r.features[k], 0.016, 0.130)
    assert line.get_ydata()[k] == pytest.approx(np.linalg.cond(J), rel=1e-9)
    # mono_current: the true depths from the logged pose, the assumed f (0.018, not 0.016).
    r = mono_current_run
    X_CO = RigidTransform(r.X_OC(k)).inverse()
    p_CP = X_CO.multiply(r.scenario.p_OP.T).T
    s = r.features[k]
    J = np.vstack([_mono_rows(s[2 * i], s[2 * i + 1], p[2], 0.018) for i, p in enumerate(p_CP)])
    J_true_f = np.vstack([
        _mono_rows(s[2 * i], s[2 * i + 1], p[2], 0.016) for i, p in enumerate(p_CP)
    ])  # fmt: skip
    (line,) = _lines(plotting.jacobian_condition_figure(r).axes[0])
    assert line.get_ydata()[k] == pytest.approx(np.linalg.cond(J), rel=1e-9)
    assert abs(np.linalg.cond(J_true_f) / np.linalg.cond(J) - 1) > 1e-3  # the check can tell
    # The SCARA's consistent law: (vx, vy, vz, wz) only, as the law inverts it.
    r = scara_run
    ax = plotting.jacobian_condition_figure(r).axes[0]
    J = geometry.stereo_image_jacobian(r.features[k], 0.016, 0.130)
    assert _lines(ax)[0].get_ydata()[k] == pytest.approx(
        np.linalg.cond(J[:, [0, 1, 2, 5]]), rel=1e-9
    )
    assert "J S" in ax.get_ylabel()


def test_point_depths_are_the_points_z_in_the_camera_frame(stereo_run):
    r = stereo_run
    depths = derived.point_depths(r)
    for k in (0, r.steps):
        X_CO = r.X_OC(k).inverse()
        np.testing.assert_allclose(depths[k], X_CO.multiply(r.scenario.p_OP.T).T[:, 2], atol=1e-12)
    # Stereo features carry the depth too: Z = f d / (Lx - Rx) (paper eq. 8).
    np.testing.assert_allclose(depths, 0.016 * 0.130 / geometry.disparities(r.features), rtol=1e-9)


def test_joint_panels_draw_q_and_the_command_with_their_units(scara_run):
    r = scara_run
    axes = np.array(plotting.joints_figure(r).axes).reshape(2, 2)
    for row, values in enumerate((r.joint_positions, r.joint_velocity_commands)):
        revolute, quill = _lines(axes[row, 0]), _lines(axes[row, 1])
        for line, i in zip(revolute, (0, 1, 3), strict=True):
            np.testing.assert_array_equal(line.get_ydata(), values[:, i])
        np.testing.assert_array_equal(quill[0].get_ydata(), values[:, 2])
        assert _legend_texts(axes[row, 0]) == ["shoulder", "elbow", "wrist"]
    assert [ax.get_ylabel().split("(")[1] for ax in axes.ravel()] == [
        "rad)",
        "m)",
        "rad/s)",
        "m/s)",
    ]


def test_camera_path_in_3d_is_the_logged_path_with_the_target(stereo_run):
    r = stereo_run
    ax = plotting.camera_path_figure(r).axes[0]
    assert ax.name == "3d"
    (path,) = [line for line in ax.get_lines() if line.get_label() == "camera path"]
    np.testing.assert_array_equal(np.array(path.get_data_3d()), r.p_OC.T)
    texts = [t.get_text().strip() for t in ax.texts]
    assert {"P1", "P2", "P3", "P4", "start", "goal"} <= set(texts)
    assert [ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()] == [
        "$x_O$ (m)",
        "$y_O$ (m)",
        "$z_O$ (m)",
    ]


UNIT = re.compile(r"\((mm|m|s|m/s|rad|rad/s|deg)[,)]|\\mathrm\{m\}\)")


def test_every_run_figure_labels_its_axes_with_units(scara_run):
    figures = plotting.run_figures(scara_run)
    assert set(figures) == {
        "run",
        "feature_errors",
        "error_norm",
        "twist",
        "pose",
        "jacobian_condition",
        "camera_path",
        "joints",
    }
    for name, fig in figures.items():
        for ax in fig.axes:
            if ax.name == "3d" or name == "jacobian_condition":
                continue  # 3d: checked above; a condition number has no unit
            assert UNIT.search(ax.get_ylabel()), (name, ax.get_ylabel())
            if ax.get_xlabel():  # inner axes of a shared time axis have none
                assert UNIT.search(ax.get_xlabel()), (name, ax.get_xlabel())
        bottom = [ax for ax in fig.axes if ax.name != "3d"][-1:]
        assert all(ax.get_xlabel() for ax in bottom), name


def _fake(jacobian, scenario):
    return types.SimpleNamespace(jacobian=jacobian, scenario=scenario)


def test_run_labels_name_the_jacobian_and_what_differs(case2):
    same = [_fake(k, case2.with_jacobian(k)) for k in ("stereo", "mono_desired")]
    assert run_axes.run_labels(same) == ["stereo", "mono_desired"]
    gains = [_fake("stereo", case2.with_overrides({"controller.gain": g})) for g in (1.0, 2.5)]
    assert run_axes.run_labels(gains) == [
        r"stereo, $\lambda$ = 1 1/s",
        r"stereo, $\lambda$ = 2.5 1/s",
    ]
    adaptive = case2.with_overrides({"controller.adaptive_gain": "{at_zero: 4, at_infinity: 0.4}"})
    pair = [_fake("stereo", case2), _fake("stereo", adaptive)]
    assert run_axes.run_labels(pair) == [
        r"stereo, $\lambda$ = 1 1/s",
        r"stereo, adaptive $\lambda$ 4 to 0.4 1/s",
    ]
    # A setting without a LABEL_SETTINGS row still tells the runs apart.
    other = [
        _fake("stereo", case2.with_overrides({"controller.rank_tolerance": t}))
        for t in (1e-6, 1e-3)
    ]
    labels = run_axes.run_labels(other)
    assert labels[0] != labels[1] and all("controller.rank_tolerance=" in x for x in labels)


def test_compare_overlays_every_runs_log_error_norm(stereo_run, mono_current_run):
    runs = [stereo_run, mono_current_run]
    fig = plotting.error_norm_comparison_figure(runs, "case")
    (ax,) = fig.axes
    for line, r in zip(_lines(ax), runs, strict=True):
        np.testing.assert_allclose(line.get_ydata(), np.log10(r.error_norms), atol=1e-12)
    labels = _legend_texts(ax)
    # Different initial errors: two thresholds, each a legend entry naming its run.
    assert len(labels) == 4 and all(t.startswith("convergence threshold (") for t in labels[2:])
    thresholds = [line for line in ax.get_lines() if len(line.get_xdata()) == 2]
    for line, r in zip(thresholds, runs, strict=True):  # each at its tolerance x initial error
        level = np.log10(r.scenario.convergence_tolerance * r.initial_error_norm)
        np.testing.assert_allclose(line.get_ydata(), level, atol=1e-9)
    assert labels[0].startswith("stereo") and labels[1].startswith("mono_current")
    figures = plotting.comparison_figures(runs, "case")
    n = len(stereo_run.scenario.p_OP)
    for ax in figures["errors"].axes:
        assert _legend_texts(ax)[:n] == [f"P{i + 1}" for i in range(n)]


def _figure():
    with figure_style.style():
        fig = Figure(figsize=(3.0, 2.0))
        ax = fig.subplots()
        ax.plot([0, 1], [0, 1], label=r"$\lambda$")
        ax.set_xlabel("$t$ (s)")
        ax.legend()
    return fig


@pytest.mark.parametrize("figure_format", figure_style.FORMATS)
def test_save_figure_writes_a_valid_file_in_each_format(tmp_path, figure_format):
    path = figure_style.figure_path(tmp_path, "f", figure_format)
    assert figure_style.save_figure(_figure(), path) == path
    data = path.read_bytes()
    if figure_format == "png":
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        assert (width, height) == (3 * figure_style.PNG_DPI, 2 * figure_style.PNG_DPI)
    elif figure_format == "svg":
        assert ET.fromstring(data).tag == "{http://www.w3.org/2000/svg}svg"
    else:
        assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")
        assert b"/Type /Font" in data and b"/Subtype /Type3" not in data  # TrueType (Type 42)
    if figure_format != "png":  # no dates: the same figure writes the same bytes
        again = figure_style.save_figure(_figure(), tmp_path / f"g.{figure_format}")
        assert again.read_bytes() == data
    assert sorted(p.name for p in tmp_path.iterdir() if ".partial" in p.name) == []


def test_save_figure_refuses_an_unknown_format(tmp_path):
    with pytest.raises(ValueError, match="png, svg, pdf"):
        figure_style.save_figure(_figure(), tmp_path / "f.bmp")
    with pytest.raises(ValueError, match="png, svg, pdf"):
        figure_style.figure_path(tmp_path, "f", "jpeg")


def test_the_3d_figure_and_the_replay_select_no_backend():
    code = (
        "import sys, matplotlib; matplotlib.use('svg')\n"
        "from drake_ibvs import load_scenario, simulate\n"
        "from drake_ibvs.reporting import plotting, meshcat_replay, derived\n"
        "r = simulate(load_scenario('paper-case1').with_overrides({'duration': 0.2}))\n"
        "figures = plotting.run_figures(r)\n"
        "print(matplotlib.get_backend(), 'matplotlib.pyplot' in sys.modules, len(figures))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["svg", "False", "7"]


def _messages(html: str) -> list:
    import msgpack

    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [msgpack.unpackb(base64.b64decode(b)) for b in blobs]


def test_free_camera_replay_animates_the_logged_camera_with_path_target_and_view(
    tmp_path, stereo_run
):
    r = stereo_run
    html = record_html(r, tmp_path / "replay.html").read_text()
    messages = _messages(html)
    paths = {m.get("path") for m in messages}
    assert {"/ibvs/camera/x", "/ibvs/camera_path", "/ibvs/goal/z", "/ibvs/target/disc_3"} <= paths
    (animation,) = [m for m in messages if m["type"] == "set_animation"]
    (track,) = [a for a in animation["animations"] if a["path"] == CAMERA]
    (positions,) = [t for t in track["clip"]["tracks"] if t["name"] == ".position"]
    assert len(positions["keys"]) == len(r.times)
    np.testing.assert_allclose([k["value"] for k in positions["keys"]], r.x_WC[:, 4:], atol=1e-12)
    assert any(m["type"] == "set_target" for m in messages)  # the framed view
    (line,) = [m for m in messages if m.get("path") == "/ibvs/camera_path"]
    assert line["type"] == "set_object"


def test_the_framed_view_sees_the_whole_scene(stereo_run, scara_run):
    for r in (stereo_run, scara_run):
        camera, target = framed_view(r)
        points = scene_points(r)
        expected = 1 + len(r.times) + len(r.scenario.p_OP)  # goal, path, target points
        assert len(points) >= expected + (8 if r.joint_positions is not None else 0)
        axis = (target - camera) / np.linalg.norm(target - camera)
        rays = points - camera
        cosines = rays @ axis / np.linalg.norm(rays, axis=1)
        # Inside a 75 deg field of view (Meshcat's default), with a margin.
        assert cosines.min() > np.cos(np.radians(0.8 * 75.0 / 2))
        # The discs face the viewer (they lie in O's xy plane, seen from -z_O): not edge-on.
        facing = -r.X_WO.rotation().matrix()[:, 2]
        assert np.dot(-axis, facing) > np.cos(np.radians(60.0))


def test_the_scara_view_holds_the_column_top_and_the_quill(scara_run):
    points = scene_points(scara_run)
    # The column's top and the quill's top: the highest geometry (the quill, 0.45 m long, rides
    # above the elbow) is in the set the view holds.
    assert points[:, 2].max() > 0.6
    assert np.min(np.linalg.norm(points[:, :2], axis=1)) < 0.11  # the column at the base


def test_the_replay_hides_meshcats_world_axes(tmp_path, stereo_run):
    messages = _messages(record_html(stereo_run, tmp_path / "replay.html").read_text())
    hidden = [
        m for m in messages
        if m.get("type") == "set_property" and m.get("path") == "/Axes"
        and m.get("property") == "visible"
    ]  # fmt: skip
    assert hidden and hidden[-1]["value"] is False


def test_scara_replay_keeps_the_arm_and_adds_the_path(tmp_path, scara_run):
    html = record_html(scara_run, tmp_path / "scara.html").read_text()
    paths = {m.get("path") for m in _messages(html)}
    assert "/ibvs/camera_path" in paths and any(str(p).startswith("/drake/") for p in paths)


def _chromium():
    import shutil

    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        if shutil.which(name):
            return shutil.which(name)
    return None


@pytest.mark.skipif(_chromium() is None, reason="no Chromium on this machine (headless check)")
def test_the_replay_renders_the_target_in_headless_chromium(tmp_path, stereo_run):
    from matplotlib.image import imread

    html = record_html(stereo_run, tmp_path / "replay.html")
    shot = tmp_path / "shot.png"
    subprocess.run(
        [_chromium(), "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--window-size=800,600", "--virtual-time-budget=8000",
         f"--screenshot={shot}", html.as_uri()],
        capture_output=True, timeout=120, check=True,
    )  # fmt: skip
    image = imread(shot)[..., :3]
    # The view is framed on the target: its dark board fills part of the picture (Meshcat's
    # background is light), and the picture is not one uniform colour (a blank or failed render).
    assert image.std() > 0.02
    assert np.count_nonzero(image.max(axis=-1) < 0.25) > 0.01 * image.shape[0] * image.shape[1]
