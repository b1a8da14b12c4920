"""One entry: ``simulate`` is the batch of one sample, and ``BatchResult.sample(b)`` of any batch
is sample b's ``Result``, equal field by field to ``simulate`` of that sample (every array to
1e-12 of its scale, the fitted figures to 1e-10, the status, the failure reason and the scenario exactly).

The starts cover every way a run ends: converging at the horizon, an infeasible start (a point
behind the camera, a feature out of a finite sensor's view), a point driven behind the camera or
out of the image on the way, divergence with a large gain (the law's explanations), the arm's
singularity (the robot controller's) and its joint limits (the error history's).
"""

import dataclasses

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs.conventions import JacobianKind, Status
from drake_ibvs.results import Result
from drake_ibvs.scenarios import SensorConfig, load_scenario
from drake_ibvs.simulation import simulate, simulate_batch

# Of each array's scale (its largest magnitude, at least 1): a batch's vectorised kernels round
# differently from one sample's, and a 160 deg turn or a diverging run (twists of 10 m/s) carries
# that round-off to 3e-12 absolute.
TOLERANCE = 1e-12
# The fitted figures (contraction rate, time to tolerance), relative: a least-squares slope of
# log ||e|| over errors down to 1e-6 of the start magnifies the histories' round-off.
FIT_TOLERANCE = 1e-10
# mono_estimated's batched pose estimator costs seconds per case: the slow tier runs it.
KINDS = [
    pytest.param(k, marks=pytest.mark.slow) if k is JacobianKind.MONO_ESTIMATED else k
    for k in JacobianKind
]
SENSOR = SensorConfig(width=2400, height=2000, pixel_size=1e-5)  # the goal image in view
WORST = {}  # the largest difference per case (printed with -s)


def error(translation, rpy_deg=(0.0, 0.0, 0.0)):
    return RigidTransform(RollPitchYaw(np.radians(rpy_deg)), translation)


def random_errors(seed, count, translation=0.1, rotation_deg=20.0):
    rng = np.random.default_rng(seed)
    return [
        error(rng.normal(0.0, translation, 3), rng.normal(0.0, rotation_deg, 3))
        for _ in range(count)
    ]


def assert_samples_equal_single_runs(scenario, X_errs, label):
    batch = simulate_batch(scenario, X_errs, histories=True, stop_converged=False)
    worst = worst_fit = 0.0
    for b, X_err in enumerate(X_errs):
        sample, single = batch.sample(b), simulate(scenario.with_initial_error(X_err))
        for field in dataclasses.fields(Result):
            got, expected = getattr(sample, field.name), getattr(single, field.name)
            where = (label, b, field.name)
            if field.name == "wall_time":
                continue
            if field.name == "scenario":
                assert yaml_dump_typed(got) == yaml_dump_typed(expected), where
            elif field.name == "X_WO":
                np.testing.assert_array_equal(got.GetAsMatrix4(), expected.GetAsMatrix4())
            elif isinstance(expected, np.ndarray):
                assert got.shape == expected.shape, where
                difference = float(np.max(np.abs(got - expected), initial=0.0))
                scale = float(np.max(np.abs(expected), initial=1.0))
                assert difference <= TOLERANCE * scale, (*where, difference)
                worst = max(worst, difference)
            elif isinstance(expected, float):
                relative = abs(got - expected) / max(1.0, abs(expected))
                assert relative <= FIT_TOLERANCE, (*where, relative)
                worst_fit = max(worst_fit, relative)
            else:  # the status, the failure reason, steady_state_start, None
                assert got == expected, (*where, got, expected)
    WORST[label] = (worst, worst_fit)
    print(f"{label}: worst differences {worst:.2e} (arrays), {worst_fit:.2e} (fits, relative)")
    return batch


def free_camera(kind):
    """paper-case2 (4 s) with a finite sensor, where its start is in view."""
    scenario = dataclasses.replace(load_scenario("paper-case2").with_jacobian(kind), duration=4.0)
    scenario.camera = dataclasses.replace(scenario.camera, sensor=SENSOR)
    return scenario


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.value)
def test_free_camera_samples_equal_single_runs(kind):
    scenario = free_camera(kind)
    X_errs = [
        scenario.initial_error.GetDeterministicValue(),
        error([0.0, 0.0, 0.6]),  # the camera past the target: a point behind it at the start
        error([0.6, 0.0, 0.0]),  # out of the sensor's view at the start
        error([0.0, 0.0, -0.2], [0, 0, 120]),  # mono_desired leaves the sensor on the way
        error([0.0, 0.0, -0.2], [0, 0, 160]),  # and drives a point behind the camera without it
        *random_errors(1, 3),
    ]
    batch = assert_samples_equal_single_runs(scenario, X_errs, f"free-{kind.value}")
    assert batch.statuses[1] is Status.INFEASIBLE_START


def test_free_camera_samples_that_diverge_equal_single_runs():
    # lambda T = 2.25: the loop diverges from small errors (the law says why it stopped).
    scenario = load_scenario("paper-case1")
    scenario = dataclasses.replace(
        scenario, duration=4.0, controller=dataclasses.replace(scenario.controller, gain=45.0)
    )
    X_errs = random_errors(2, 3, translation=0.002, rotation_deg=0.2)
    batch = assert_samples_equal_single_runs(scenario, X_errs, "free-diverging")
    assert Status.DIVERGED in batch.statuses


@pytest.mark.parametrize("kind", [JacobianKind.STEREO, JacobianKind.MONO_DESIRED], ids=str)
def test_kinematic_scara_samples_equal_single_runs(kind):
    base = load_scenario("paper-experiment").with_jacobian(kind)
    scenario = dataclasses.replace(
        base,
        robot="scara_kinematic",
        duration=5.0,
        controller=dataclasses.replace(base.controller, gain=3.0, latency=0.0),
    )
    X_errs = [
        scenario.initial_error.GetDeterministicValue(),
        error([0.15, 0.0, 0.0]),  # the arm stretched: its Jacobian singular at the start
        error([0.0, 0.0, -0.12], [0, 0, 160]),  # the quill at its limit on the way
        error([0.03, -0.02, 0.04], [0, 0, 20]),
    ]
    batch = assert_samples_equal_single_runs(scenario, X_errs, f"scara-{kind.value}")
    assert batch.statuses[1] is Status.ARM_SINGULARITY
    if kind is JacobianKind.MONO_DESIRED:
        assert batch.statuses[2] is Status.JOINT_LIMIT


def test_sample_needs_the_histories(case1):
    batch = simulate_batch(case1, [RigidTransform()])
    with pytest.raises(ValueError, match="histories"):
        batch.sample(0)
