"""Every scalar-convertible LeafSystem: its AutoDiffXd copy, evaluated on random inputs, equals the
float system (every output port and the discrete update), and keeps every construction parameter.

The rendered-vision systems (``FeatureExtractor``, ``HeadPoseSource``) are float only by design:
Drake's cameras are not scalar-convertible, so the rendered loops are simulated, never linearised.
"""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractValue
from pydrake.math import RigidTransform, RollPitchYaw

from drake_ibvs import geometry
from drake_ibvs.conventions import JacobianKind
from drake_ibvs.geometry import ImageSensor
from drake_ibvs.systems import scara
from drake_ibvs.systems.camera import GeometricCamera_
from drake_ibvs.systems.controller import DesiredFeatures_, IbvsController_, IbvsParameters
from drake_ibvs.systems.feature_extraction import GeometricFeatureExtractor_, MeasurementModel
from drake_ibvs.systems.free_camera import FreeCamera_
from drake_ibvs.systems.robot_controller import SCARA_TWIST_SELECTION, RobotController_
from drake_ibvs.systems.supervisor import LoopSupervisor_

F, D, T = 0.016, 0.13, 0.05
P_OP = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.02], [0.1, 0.1, 0.0], [-0.1, 0.1, -0.01]])


def random_pose(rng) -> np.ndarray:
    """A camera pose 0.4-0.8 m in front of the points, looking at them."""
    X = RigidTransform(RollPitchYaw(*rng.uniform(-0.3, 0.3, 3)), [*rng.uniform(-0.05, 0.05, 2), 0])
    X = X @ RigidTransform([0.0, 0.0, -rng.uniform(0.4, 0.8)])
    return geometry.pose_vector(X)


def features(rng, stereo: bool) -> np.ndarray:
    p_CP = geometry.points_in_camera(random_pose(rng), P_OP)
    return geometry.stereo_project(p_CP, F, D) if stereo else geometry.mono_project(p_CP, F)


def controller(kind, **changes):
    stereo = JacobianKind(kind).is_stereo
    parameters = dict(
        kind=kind,
        num_points=4,
        period=T,
        gain=1.3,
        focal_length=F * 1.05,
        baseline=D * 0.97 if stereo else None,
        desired_depths=None if stereo else [0.5, 0.52, 0.5, 0.49],
        max_error_norm=0.5,
    )
    parameters.update(changes)
    return IbvsController_[float](IbvsParameters(**parameters))


def controller_inputs(kind, rng):
    stereo = JacobianKind(kind).is_stereo
    inputs = {
        "features": features(rng, stereo),
        "desired_features": features(rng, stereo),
        "feature_status": [0.0],
    }
    if JacobianKind(kind).needs_depths:
        inputs["point_depths"] = rng.uniform(0.4, 0.8, 4)
    return inputs


def camera_pose_input(rng):
    return {"X_WC": random_pose(rng)}


CASES = {
    "stereo_camera": (lambda: GeometricCamera_[float](P_OP, F, D), camera_pose_input),
    "mono_camera_with_sensor": (
        lambda: GeometricCamera_[float](P_OP, F, None, ImageSensor(640, 480, 2e-5)),
        camera_pose_input,
    ),
    "stereo_feature_extraction": (
        lambda: GeometricFeatureExtractor_[float](4, True),
        lambda rng: {"image_points": rng.normal(0, 0.005, 16), "image_status": [0.0]},
    ),
    "mono_feature_extraction": (
        lambda: GeometricFeatureExtractor_[float](4, False),
        lambda rng: {"image_points": rng.normal(0, 0.005, 8), "image_status": [4.0]},
    ),
    "stereo_feature_extraction_measured": (
        lambda: GeometricFeatureExtractor_[float](
            4,
            True,
            MeasurementModel(
                noise_std=1e-5,
                sensor=ImageSensor(640, 480, 1e-5),
                quantize=True,
                dropout_probability=0.5,
                seed=3,
                period=T,
            ),
        ),
        lambda rng: {"image_points": rng.normal(0, 0.002, 16), "image_status": [0.0]},
    ),
    "controller_mono_desired_holding_dropped_frames": (
        lambda: controller("mono_desired", hold_on_dropped_frames=True),
        lambda rng: {**controller_inputs("mono_desired", rng), "frame_dropped": [1.0]},
    ),
    **{
        f"controller_{kind.value}": (
            lambda kind=kind: controller(kind.value),
            lambda rng, kind=kind: controller_inputs(kind.value, rng),
        )
        for kind in JacobianKind
    },
    "controller_stereo_scara_selection": (
        lambda: controller("stereo", twist_selection=SCARA_TWIST_SELECTION),
        lambda rng: controller_inputs("stereo", rng),
    ),
    "desired_features": (lambda: DesiredFeatures_[float](np.arange(16.0) * 1e-3), lambda rng: {}),
    "free_camera": (
        lambda: FreeCamera_[float](T, random_pose(np.random.default_rng(3))),
        lambda rng: {"camera_twist": rng.normal(0, 0.2, 6)},
    ),
    "free_camera_latency": (
        lambda: FreeCamera_[float](T, random_pose(np.random.default_rng(4)), 0.3 * T),
        lambda rng: {"camera_twist": rng.normal(0, 0.2, 6)},
    ),
    "latent_joint_integrator": (
        lambda: scara.JointIntegrator_[float](T, 0.72 * T),
        lambda rng: {"joint_velocity_command": rng.normal(0, 0.3, 4)},
    ),
    "supervisor": (
        lambda: LoopSupervisor_[float](T, 2),
        lambda rng: {"status_0": [0.0], "status_1": [5.0]},
    ),
    "head_kinematics": (
        lambda: scara.HeadKinematics_[float](
            RigidTransform(RollPitchYaw(0, 0, 0.05), [0.004, 0, 0])
        ),
        lambda rng: {"joint_positions": [0.3, 1.2, 0.1, -0.4]},
    ),
    "robot_controller_consistent": (
        lambda: RobotController_[float]("consistent", T),
        lambda rng: {
            "camera_twist": rng.normal(0, 0.05, 6),
            "joint_positions": [0.3, 1.2, 0.1, -0.4],
        },
    ),
    "robot_controller_naive_held": (
        lambda: RobotController_[float]("naive", T, hold=True),
        lambda rng: {
            "camera_twist": rng.normal(0, 0.05, 6),
            "joint_positions": [0.2, -1.0, 0.05, 0.3],
        },
    ),
}


def _fix_inputs(system, context, inputs, autodiff):
    for name, value in inputs.items():
        value = np.asarray(value, dtype=float)
        if autodiff:
            value = np.array([AutoDiffXd(v) for v in value])
        system.GetInputPort(name).FixValue(context, value)


def _values(vector) -> np.ndarray:
    vector = np.asarray(vector)
    return ExtractValue(vector).ravel() if vector.dtype == object else vector


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_autodiff_copy_equals_the_float_system(name, seed):
    make, make_inputs = CASES[name]
    system = make()
    inputs = make_inputs(np.random.default_rng(seed))
    system_ad = system.ToAutoDiffXd()
    context, context_ad = system.CreateDefaultContext(), system_ad.CreateDefaultContext()
    context_ad.SetTimeStateAndParametersFrom(context)
    _fix_inputs(system, context, inputs, autodiff=False)
    _fix_inputs(system_ad, context_ad, inputs, autodiff=True)
    assert system_ad.num_output_ports() == system.num_output_ports()
    for i in range(system.num_output_ports()):
        expected = system.get_output_port(i).Eval(context)
        actual = _values(system_ad.get_output_port(i).Eval(context_ad))
        # Normal equations (AutoDiffXd) against one SVD (float): round-off times cond(J)^2.
        np.testing.assert_allclose(
            actual, expected, rtol=1e-9, atol=1e-12, err_msg=system.get_output_port(i).get_name()
        )
    if context.num_discrete_state_groups():
        expected = system.EvalUniquePeriodicDiscreteUpdate(context)
        actual = system_ad.EvalUniquePeriodicDiscreteUpdate(context_ad)
        for g in range(expected.num_groups()):
            np.testing.assert_allclose(
                _values(actual.get_vector(g).CopyToVector()),
                expected.get_vector(g).CopyToVector(),
                rtol=1e-9,
                atol=1e-12,
            )


def test_the_controller_copy_keeps_every_parameter():
    original = controller("mono_mean", twist_selection=SCARA_TWIST_SELECTION)
    assert original.ToAutoDiffXd().parameters == original.parameters
