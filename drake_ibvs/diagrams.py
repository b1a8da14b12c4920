"""The closed loop as one Drake Diagram, built from a scenario, and ``simulate``.

Loop (free camera)::

    desired_features (constant) ──────────────┐
                                              v
    ┌────────────┐ X_WC ┌──────────┐ features ┌────────────┐ camera_twist ┌────────────┐
    │ FreeCamera │─────>│  Camera  │─────────>│ Controller │─────────────>│ FreeCamera │
    └────────────┘      └──────────┘ status…  └────────────┘              └────────────┘

Exported outputs: ``X_WC``, ``features``, ``camera_twist``, ``status``. Everything in the loop is
scalar-convertible, so ``diagram.ToAutoDiffXd()`` and ``Linearize`` work on the closed loop.

Timing: the plant and (with latency) the controller update every period T at t_k = k T; the
twist computed from the image at t_k acts over [t_k, t_k+1). Loggers record one row per t_k.
"""

import dataclasses
import time

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_ibvs import geometry
from drake_ibvs.camera import GeometricCamera_
from drake_ibvs.controller import IbvsController_
from drake_ibvs.plant import FreeCamera_
from drake_ibvs.scenarios import Scenario
from drake_ibvs.status import Status


@dataclasses.dataclass
class LoopSystems:
    """A built closed loop and handles to its parts."""

    diagram: Diagram
    plant: object
    camera: object
    controller: object
    desired_features: np.ndarray
    X_WO: RigidTransform
    loggers: dict  # name -> VectorLogSink, empty without loggers

    def logs(self, root_context) -> dict:
        """name -> VectorLog of each logger in this context."""
        return {name: sink.FindLog(root_context) for name, sink in self.loggers.items()}


def initial_pose_vector(scenario: Scenario, X_WO: RigidTransform) -> np.ndarray:
    """The camera's initial X_WC as a 7-vector."""
    return geometry.pose_vector(X_WO @ scenario.X_OC_initial)


def desired_features(scenario: Scenario, camera) -> np.ndarray:
    """The features at the goal, as ``camera`` sees them."""
    p_CP = scenario.X_CO_desired.multiply(scenario.p_OP.T).T
    return camera.project(p_CP)


def build_loop(
    scenario: Scenario, *, loggers: bool = True, X_WO: RigidTransform | None = None
) -> LoopSystems:
    """The closed loop of ``scenario`` as a named Diagram (free camera).

    Args:
        scenario: a validated scenario.
        loggers: add one ``VectorLogSink`` per exported output, sampled every period.
        X_WO: the object's pose in the world (default: W = O).
    """
    X_WO = RigidTransform() if X_WO is None else X_WO
    kind = scenario.jacobian_kind
    cam = scenario.camera
    ctl = scenario.controller
    p_WP = X_WO.multiply(scenario.p_OP.T).T

    builder = DiagramBuilder()
    plant = builder.AddNamedSystem(
        "free_camera", FreeCamera_[float](ctl.period, initial_pose_vector(scenario, X_WO))
    )
    camera = builder.AddNamedSystem(
        "stereo_camera" if kind.is_stereo else "mono_camera",
        GeometricCamera_[float](
            p_WP,
            cam.focal_length,
            cam.baseline if kind.is_stereo else None,
            scenario.image_sensor,
            cam.min_depth,
        ),
    )
    s_desired = desired_features(scenario, camera)
    p_CP_desired = scenario.X_CO_desired.multiply(scenario.p_OP.T).T
    s_initial = camera.project(geometry.points_in_camera(initial_pose_vector(scenario, X_WO), p_WP))
    initial_error_norm = float(np.linalg.norm(s_initial - s_desired))
    controller = builder.AddNamedSystem(
        "ibvs_controller",
        IbvsController_[float](
            kind,
            ctl.gain,
            ctl.period,
            cam.focal_length,
            cam.baseline if kind.is_stereo else None,
            len(p_WP),
            None if kind.is_stereo else p_CP_desired[:, 2],
            ctl.latency_periods,
            ctl.rank_tolerance,
            scenario.divergence_ratio * initial_error_norm,
        ),
    )
    source = builder.AddNamedSystem("desired_features", ConstantVectorSource(s_desired))

    builder.Connect(plant.GetOutputPort("X_WC"), camera.GetInputPort("X_WC"))
    builder.Connect(camera.GetOutputPort("features"), controller.GetInputPort("features"))
    builder.Connect(
        camera.GetOutputPort("feature_status"), controller.GetInputPort("feature_status")
    )
    builder.Connect(source.get_output_port(), controller.GetInputPort("desired_features"))
    if kind.needs_depths:
        builder.Connect(
            camera.GetOutputPort("point_depths"), controller.GetInputPort("point_depths")
        )
    builder.Connect(controller.GetOutputPort("camera_twist"), plant.GetInputPort("camera_twist"))

    exported = {
        "X_WC": plant.GetOutputPort("X_WC"),
        "features": camera.GetOutputPort("features"),
        "camera_twist": controller.GetOutputPort("camera_twist"),
        "status": controller.GetOutputPort("status"),
    }
    for name, port in exported.items():
        builder.ExportOutput(port, name)
    sinks = {}
    if loggers:
        # The status is read once at the end (see simulate): logging it would cost a Python call
        # per step.
        for name in ("X_WC", "features", "camera_twist"):
            port = exported[name]
            sinks[name] = LogVectorOutput(port, builder, publish_period=ctl.period)
            sinks[name].set_name(f"{name}_logger")
    diagram = builder.Build()
    diagram.set_name(f"ibvs_{kind.value}_{scenario.robot}")
    return LoopSystems(diagram, plant, camera, controller, s_desired, X_WO, sinks)


@dataclasses.dataclass
class Result:
    """One simulated run, one row per control sample k = 0..N (``times[k] = k T``)."""

    scenario: Scenario
    status: Status
    times: np.ndarray  # (N+1,)
    x_WC: np.ndarray  # (N+1, 7) camera pose [q; p]
    twists: np.ndarray  # (N+1, 6) the twist commanded at t_k
    features: np.ndarray  # (N+1, nf)
    desired_features: np.ndarray  # (nf,)
    X_WO: RigidTransform
    wall_time: float  # s, simulation only

    @property
    def jacobian(self) -> str:
        return self.scenario.controller.jacobian

    @property
    def steps(self) -> int:
        return len(self.times) - 1

    @property
    def error_norms(self) -> np.ndarray:
        return np.linalg.norm(self.features - self.desired_features, axis=1)

    @property
    def initial_error_norm(self) -> float:
        return float(self.error_norms[0])

    @property
    def final_error_norm(self) -> float:
        return float(self.error_norms[-1])

    @property
    def converged(self) -> bool:
        return self.status is Status.CONVERGED

    def X_OC(self, k: int) -> RigidTransform:
        return self.X_WO.inverse() @ geometry.transform_from_pose_vector(self.x_WC[k])

    @property
    def p_OC(self) -> np.ndarray:
        """(N+1, 3) camera position in the object frame (m)."""
        return np.array([self.X_OC(k).translation() for k in range(len(self.times))])

    @property
    def rpy_OC(self) -> np.ndarray:
        """(N+1, 3) roll, pitch, yaw of R_OC (rad), Drake's RollPitchYaw."""
        return np.array(
            [RollPitchYaw(self.X_OC(k).rotation()).vector() for k in range(len(self.times))]
        )

    def summary(self) -> dict:
        return {
            "scenario": self.scenario.name,
            "jacobian": self.jacobian,
            "robot": self.scenario.robot,
            "status": self.status.label,
            "converged": self.converged,
            "steps": self.steps,
            "period": self.scenario.controller.period,
            "final_time": float(self.times[-1]),
            "initial_error_norm": self.initial_error_norm,
            "final_error_norm": self.final_error_norm,
            "convergence_tolerance": self.scenario.convergence_tolerance,
            "final_p_OC": self.p_OC[-1].tolist(),
            "final_rpy_OC": self.rpy_OC[-1].tolist(),
            "desired_features": self.desired_features.tolist(),
            "wall_time": self.wall_time,
        }


def classify(failure: Status, error_norms: np.ndarray, tolerance: float) -> Status:
    """The run's status: a failure the loop stopped on, else judged by the final error norm.

    ``converged`` when the final error is at most ``tolerance`` times the initial one; ``diverged``
    when it ended above the initial one; ``max_time`` otherwise (still on its way).
    """
    if failure is not Status.RUNNING:
        return failure
    initial, final = error_norms[0], error_norms[-1]
    if final <= tolerance * initial:
        return Status.CONVERGED
    if final > initial:
        return Status.DIVERGED
    return Status.MAX_TIME


def simulate(scenario: Scenario, loop: LoopSystems | None = None) -> Result:
    """Runs the scenario's closed loop for its duration, or until a failure status stops it."""
    loop = build_loop(scenario) if loop is None else loop
    period = scenario.controller.period
    num_steps = int(round(scenario.duration / period))
    simulator = Simulator(loop.diagram)
    root = simulator.get_mutable_context()
    controller_context = loop.controller.GetMyContextFromRoot(root)
    evaluate_command = loop.controller.evaluate_command

    def monitor(context):
        # The controller's cached command: no extra computation beyond what the plant used.
        if evaluate_command(controller_context)[6] != 0.0:
            return EventStatus.ReachedTermination(loop.diagram, "loop status")
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    start = time.perf_counter()
    simulator.Initialize()
    # The monitor runs after each step, not at initialisation: check the initial sample here.
    if evaluate_command(controller_context)[6] == 0.0:
        simulator.AdvanceTo(num_steps * period)
    wall_time = time.perf_counter() - start

    logs = loop.logs(root)
    times = logs["X_WC"].sample_times()
    data = {name: log.data().T for name, log in logs.items()}
    failure = Status.from_code(evaluate_command(controller_context)[6])
    error_norms = np.linalg.norm(data["features"] - loop.desired_features, axis=1)
    return Result(
        scenario=scenario,
        status=classify(failure, error_norms, scenario.convergence_tolerance),
        times=times,
        x_WC=data["X_WC"],
        twists=data["camera_twist"],
        features=data["features"],
        desired_features=loop.desired_features,
        X_WO=loop.X_WO,
        wall_time=wall_time,
    )
