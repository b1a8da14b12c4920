"""Rendered vision: pixel conventions, centroid accuracy, tracking and lost features, the loop."""

import dataclasses

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from drake_ibvs import geometry
from drake_ibvs.conventions import Status
from drake_ibvs.geometry import ImageSensor
from drake_ibvs.paths import make_parser
from drake_ibvs.reporting.frames import save_frames
from drake_ibvs.scenarios import SensorConfig, load_scenario
from drake_ibvs.simulation import simulate
from drake_ibvs.systems import rendered_head as rendering
from drake_ibvs.systems import targets
from drake_ibvs.systems.feature_extraction import (
    ExtractionParameters,
    FeatureExtractor,
    detect_blobs,
    image_array,
    match,
)

F, D = 0.016, 0.130


def render(sensor: ImageSensor, p_OP, X_WC, baseline=D, radius=0.02):
    """Rendered images of discs at p_OP (W = O) seen from the head at X_WC."""
    builder = DiagramBuilder()
    from pydrake.math import RigidTransform

    head = rendering.add_rendered_head(builder, sensor, F, baseline, p_OP, radius, RigidTransform())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    head.head_pose.GetInputPort("X_WC").FixValue(
        head.head_pose.GetMyContextFromRoot(context), geometry.pose_vector(X_WC)
    )
    return [
        image_array(s.color_image_output_port().Eval(s.GetMyContextFromRoot(context)))
        for s in head.sensors
    ]


def test_builtin_target_files_are_what_the_generator_writes(tmp_path):
    for name, (points, radius) in targets.builtin_targets().items():
        committed = (targets.TARGETS_DIR / f"{name}.sdf").read_text()
        assert committed == targets.target_sdf(points, radius, name)
        assert "package://drake_ibvs/meshes/disc.obj" in committed
        plant = MultibodyPlant(0.0)
        make_parser(plant).AddModels(str(targets.TARGETS_DIR / f"{name}.sdf"))
        plant.Finalize()
    assert targets.DISC_MESH.read_text() == targets.disc_mesh_obj()


@pytest.mark.parametrize("principal_point", [None, (300.25, 250.75)])
def test_rendered_centroids_agree_with_the_pinhole_to_a_tenth_of_a_pixel(principal_point):
    from pydrake.math import RigidTransform

    sensor = ImageSensor(640, 480, 20e-6, principal_point)
    rng = np.random.default_rng(7)
    # Six discs on a 50 mm grid, jittered by up to 5 mm: apart, and inside both images.
    grid = np.array([[x, y, 0.0] for x in (-0.05, 0.0, 0.05) for y in (-0.03, 0.03)])
    p_OP = grid + np.column_stack([rng.uniform(-0.005, 0.005, (6, 2)), np.zeros(6)])
    X_WC = RigidTransform([0.013, -0.007, -0.5])  # fronto-parallel, 500 mm from the discs
    images = render(sensor, p_OP, X_WC)
    p_CP = X_WC.inverse().multiply(p_OP.T).T
    s = geometry.stereo_project(p_CP, F, D)
    expected = sensor.pixels_of_features(s, stereo=True)  # (2, n, 2) pixel indices
    for c, image in enumerate(images):
        blobs = detect_blobs(image, 0.5, 20)
        positions, reason = match(expected[c], blobs, 10.0)
        assert reason is None
        # The convention pinned: index + 0.5 is the pinhole coordinate.
        assert np.abs(positions - expected[c]).max() < 0.1


def test_triangulated_rendered_points_within_half_a_millimetre_at_500_mm():
    from pydrake.math import RigidTransform

    sensor = ImageSensor(640, 480, 20e-6)
    p_OP = np.array(
        [[0.0, 0.05, 0.0], [-0.0435, -0.025, 0.0], [0.0435, -0.025, 0.0], [0.0, -0.005, 0.0]]
    )
    X_WC = RigidTransform([0.004, 0.002, -0.5])
    images = render(sensor, p_OP, X_WC)
    p_CP = X_WC.inverse().multiply(p_OP.T).T
    expected = sensor.pixels_of_features(geometry.stereo_project(p_CP, F, D), True)
    extractor = FeatureExtractor(sensor, len(p_OP), True, expected, 0.05)
    pixels, status, _ = extractor.measure(images, expected)
    assert status is Status.RUNNING
    recovered = geometry.stereo_triangulate(extractor.to_features(pixels), F, D)
    assert np.abs(recovered - p_CP).max() < 0.5e-3


def synthetic(centres, radius=12.0, shape=(120, 160)):
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]]
    image = np.zeros(shape + (3,), dtype=np.uint8)
    for cu, cv in centres:
        image[(u - cu) ** 2 + (v - cv) ** 2 <= radius**2] = 255
    return image


def test_extractor_reports_lost_merged_split_and_leaving_blobs():
    sensor = ImageSensor(160, 120, 1e-5)
    expected = np.array([[[40.0, 40.0], [110.0, 70.0]]])
    extractor = FeatureExtractor(
        sensor, 2, False, expected, 0.05, ExtractionParameters(search_radius=20.0)
    )
    ok, status, _ = extractor.measure([synthetic([(42, 41), (108, 71)])], expected)
    assert status is Status.RUNNING
    np.testing.assert_allclose(ok[0], [[42, 41], [108, 71]], atol=0.05)
    cases = {
        "occluded (one disc gone)": synthetic([(42, 41)]),
        "merged": synthetic([(75, 55)], radius=45),
        "split (two blobs near one feature)": synthetic([(36, 36), (47, 47), (108, 71)], radius=5),
        "leaving the image": synthetic([(42, 41), (155, 71)]),
    }
    for name, image in cases.items():
        pixels, status, reason = extractor.measure([image], expected)
        assert status is Status.FEATURE_LOST, name
        assert reason, name
        np.testing.assert_array_equal(pixels, expected)  # the last good positions, no NaN


def test_stereo_pairs_must_share_the_epipolar_line_and_have_disparity():
    sensor = ImageSensor(160, 120, 1e-5)
    expected = np.array([[[80.0, 60.0]], [[50.0, 60.0]]])
    extractor = FeatureExtractor(
        sensor, 1, True, expected, 0.05, ExtractionParameters(min_blob_area=5, search_radius=15.0)
    )
    assert (
        extractor.measure([synthetic([(80, 60)]), synthetic([(50, 60)])], expected)[1]
        is Status.RUNNING
    )
    assert (
        extractor.measure([synthetic([(80, 60)]), synthetic([(50, 66)])], expected)[1]
        is Status.FEATURE_LOST
    )


@pytest.fixture(scope="module")
def rendered_experiment():
    base = load_scenario("paper-experiment-rendered")
    return dataclasses.replace(base, robot="scara_kinematic")


@pytest.mark.slow
def test_rendered_loop_keeps_identities_and_agrees_with_the_geometric_loop(rendered_experiment):
    scenario = dataclasses.replace(rendered_experiment, duration=8.0)
    rendered = simulate(scenario)
    geometric = simulate(dataclasses.replace(scenario, vision="geometric"))
    # Identities: at every sample, each extracted feature is the projection of its own disc
    # (to a fraction of a pixel: a swap would be tens of pixels off).
    px = scenario.camera.sensor.pixel_size
    for k in range(0, rendered.steps + 1, 10):
        p_CP = geometry.points_in_camera(
            rendered.x_WC[k], rendered.X_WO.multiply(scenario.p_OP.T).T
        )
        s = geometry.stereo_project(p_CP, 0.016, 0.13)
        assert np.abs(rendered.features[k] - s).max() < 0.3 * px
    # The end poses agree within what the centroids' sub-pixel bias allows: 0.1 px of disparity
    # is Z^2 0.1 px / (f d) = 0.24 mm in depth at 0.5 m, 0.1 px of image is 0.06 mm laterally.
    difference = rendered.p_OC[-1] - geometric.p_OC[-1]
    assert abs(difference[2]) < 0.24e-3 and np.abs(difference[:2]).max() < 0.06e-3
    assert rendered.final_error_norm < 1e-3 * rendered.initial_error_norm


@pytest.mark.slow
def test_converges_on_images_with_the_dynamic_scara():
    result = simulate(load_scenario("paper-experiment-rendered"))
    assert result.status is Status.CONVERGED
    np.testing.assert_allclose(result.p_OC[-1], [0.0, 0.0, -0.5], atol=0.3e-3)


def test_target_out_of_the_image_is_feature_lost(rendered_experiment):
    from pydrake.common.schema import Transform

    # 120 mm to the side: a disc is cut by the right image's border at the start.
    scenario = dataclasses.replace(
        rendered_experiment, initial_error=Transform(translation=[0.12, 0.0, 0.0])
    )
    result = simulate(scenario)
    assert result.status is Status.FEATURE_LOST
    assert result.steps == 0 and np.all(np.isfinite(result.features))


def test_rendered_vision_needs_a_sensor():
    from drake_ibvs.scenarios import ScenarioError, parse_scenario

    with pytest.raises(ScenarioError, match="camera.sensor"):
        parse_scenario("vision: rendered\n")
    assert isinstance(SensorConfig(), SensorConfig)


def test_save_frames_writes_pngs(tmp_path, rendered_experiment):
    result = simulate(dataclasses.replace(rendered_experiment, duration=0.5))
    paths = save_frames(result, tmp_path, count=2)
    assert len(paths) == 4 and all(p.stat().st_size > 5000 for p in paths)


def test_a_rendered_start_at_the_goal_converges_to_its_pixel_floor(rendered_experiment):
    """The rasterised features carry a sub-pixel offset from the geometric goal: judged against
    the rendered floor (a tenth of a pixel per coordinate), a start at the goal is converged, not
    diverged after 0 steps."""
    from pydrake.common.schema import Transform

    from drake_ibvs.outcome import error_floor

    scenario = dataclasses.replace(rendered_experiment, initial_error=Transform(), duration=0.5)
    result = simulate(scenario)
    assert result.steps == 10 and result.status is Status.CONVERGED
    assert 0.0 < result.initial_error_norm <= error_floor(scenario)
