"""Stability analysis on the simulation's own Diagrams: step maps, gain limits, the paper's eq. 18.

- ``step_map_jacobian_by_simulation``: the Jacobian of the control-period step map
  ``x(t_k) -> x(t_k + T)`` by running the Diagram's own Simulator, exactly with AutoDiffXd
  (``Simulator_[AutoDiffXd]``) or by central finite differences. It works for multi-rate loops
  (the dynamic SCARA: a 1 ms plant under a 50 ms controller), which ``Linearize`` refuses.
- ``linearize_at``: the first-order Taylor approximation at any state of a single-rate loop
  (``FirstOrderTaylorApproximation``), and ``spectral_radius_along`` a simulated trajectory.
- ``gain_sweep`` / ``max_stable_gain``: the spectral radius at the goal against lambda T, and the
  largest stable lambda T (closed forms for an exact Jacobian: 2 without latency, 1 with one sample).
- ``condition_eigenvalues``: the paper's eq. 18, the eigenvalues of the symmetric part of
  ``J_used^+ J_true`` at a pose; all positive means the image error decreases locally.
"""

import dataclasses

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, InitializeAutoDiff
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator, Simulator_
from pydrake.systems.framework import InputPortSelection, OutputPortSelection
from pydrake.systems.primitives import FirstOrderTaylorApproximation

from drake_ibvs import geometry
from drake_ibvs.diagrams import LoopSystems, Result, build_loop
from drake_ibvs.linearization import (
    Linearization,
    discrete_state,
    goal_context,
    linearize,
    set_discrete_state,
    step_map_jacobian,
)
from drake_ibvs.scenarios import Scenario


def is_single_rate(loop: LoopSystems) -> bool:
    return loop.scenario.robot != "scara_dynamic"


def _advance(simulator_class, diagram, context, period):
    simulator = simulator_class(diagram, context)
    simulator.Initialize()
    simulator.AdvanceTo(context.get_time() + period)
    return simulator.get_context()


def step_map_by_simulation(loop: LoopSystems, context, x, period) -> np.ndarray:
    """The state one control period after state x (float), by the Diagram's Simulator."""
    work = context.Clone()
    set_discrete_state(work, x)
    return discrete_state(_advance(Simulator, loop.diagram, work, period))


def step_map_jacobian_by_simulation(
    loop: LoopSystems, context, period, method="autodiff", step=1e-6
) -> np.ndarray:
    """d x(t_k + T) / d x(t_k) at the context's state, through the simulator.

    Args:
        method: "autodiff" (exact: ``ToAutoDiffXd`` and ``Simulator_[AutoDiffXd]``) or "fd"
            (central differences of the float simulator with ``step``).
    """
    x = discrete_state(context)
    if method == "fd":
        columns = []
        for i in range(len(x)):
            dx = np.zeros(len(x))
            dx[i] = step
            plus = step_map_by_simulation(loop, context, x + dx, period)
            minus = step_map_by_simulation(loop, context, x - dx, period)
            columns.append((plus - minus) / (2 * step))
        return np.column_stack(columns)
    diagram_ad = loop.diagram.ToAutoDiffXd()
    context_ad = diagram_ad.CreateDefaultContext()
    context_ad.SetTimeStateAndParametersFrom(context)
    set_discrete_state(context_ad, InitializeAutoDiff(x)[:, 0])
    end = _advance(Simulator_[AutoDiffXd], diagram_ad, context_ad, period)
    x_next = np.concatenate(
        [end.get_discrete_state(i).CopyToVector() for i in range(end.num_discrete_state_groups())]
    )
    A = np.zeros((len(x), len(x)))
    for row, value in enumerate(x_next):
        derivatives = value.derivatives()
        if derivatives.size:  # an entry that does not depend on x carries no derivatives
            A[row] = derivatives
    return A


def linearize_at(loop: LoopSystems, context, period) -> Linearization:
    """The first-order Taylor approximation at the context's state (any state, not only an
    equilibrium): ``FirstOrderTaylorApproximation`` for one discrete group, else the step map."""
    if not is_single_rate(loop):
        return Linearization(
            step_map_jacobian_by_simulation(loop, context, period), period, "step_map_simulated"
        )
    if context.num_discrete_state_groups() == 1:
        affine = FirstOrderTaylorApproximation(
            loop.diagram, context, InputPortSelection.kNoInput, OutputPortSelection.kNoOutput
        )
        return Linearization(affine.A(), period, "FirstOrderTaylorApproximation")
    return Linearization(step_map_jacobian(loop, context), period, "step_map_autodiff")


def linearize_loop_at_goal(loop: LoopSystems) -> Linearization:
    """The loop at its goal: ``Linearize`` where Drake can, else the simulated step map."""
    scenario = loop.scenario
    context = goal_context(loop, scenario)
    if is_single_rate(loop):
        return linearize(loop, context, scenario.controller.period)
    A = step_map_jacobian_by_simulation(loop, context, scenario.controller.period)
    return Linearization(A, scenario.controller.period, "step_map_simulated")


def spectral_radius_along(loop: LoopSystems, result: Result, stride: int = 1) -> tuple:
    """(times, spectral radii) of the Taylor approximation at every ``stride``-th logged sample
    of a single-rate free-camera or kinematic-SCARA run (the state rebuilt from the logs)."""
    if not is_single_rate(loop) or loop.scenario.controller.latency_periods:
        raise ValueError("spectral_radius_along needs a single-rate loop without latency")
    context = loop.diagram.CreateDefaultContext()
    loop.initialize(context)
    times, radii = [], []
    for k in range(0, len(result.times), stride):
        x = result.x_WC[k] if result.joint_positions is None else result.joint_positions[k]
        set_discrete_state(context, x)
        context.SetTime(result.times[k])
        radii.append(linearize_at(loop, context, result.scenario.controller.period).spectral_radius)
        times.append(result.times[k])
    return np.array(times), np.array(radii)


def _with_gain(scenario: Scenario, gain: float, latency: int | None = None) -> Scenario:
    controller = dataclasses.replace(scenario.controller, gain=gain)
    if latency is not None:
        controller = dataclasses.replace(controller, latency_periods=latency)
    return dataclasses.replace(scenario, controller=controller)


def spectral_radius_at_goal(scenario: Scenario) -> float:
    return linearize_loop_at_goal(build_loop(scenario, loggers=False)).spectral_radius


def gain_sweep(scenario: Scenario, gains_T, latency: int) -> np.ndarray:
    """The spectral radius at the goal for each lambda T in ``gains_T``."""
    T = scenario.controller.period
    return np.array(
        [spectral_radius_at_goal(_with_gain(scenario, g / T, latency)) for g in gains_T]
    )


def max_stable_gain(
    scenario: Scenario, latency: int, upper_T: float = 4.0, tolerance=1e-4, coarse=None
) -> float:
    """The largest lambda T with spectral radius below 1 at the goal (scan, then bisection)."""
    T = scenario.controller.period
    grid = np.linspace(0.02, upper_T, 50) if coarse is None else np.asarray(coarse)
    stable = [spectral_radius_at_goal(_with_gain(scenario, g / T, latency)) < 1.0 for g in grid]
    if not stable[0]:
        return 0.0
    if all(stable):
        return float(grid[-1])
    i = stable.index(False)
    low, high = grid[i - 1], grid[i]
    while high - low > tolerance:
        mid = 0.5 * (low + high)
        if spectral_radius_at_goal(_with_gain(scenario, mid / T, latency)) < 1.0:
            low = mid
        else:
            high = mid
    return float(0.5 * (low + high))


# --------------------------------------------------------------------------------------------------
# The paper's stability condition (eq. 18)
# --------------------------------------------------------------------------------------------------


class ConditionModel:
    """The image Jacobian a controller uses and the true one, at any camera pose of a scenario.

    Built from the scenario's own ``IbvsController`` (its Jacobian choice and assumed calibration)
    and camera (the true calibration), so the condition is evaluated on exactly what the loop uses.
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.loop = build_loop(scenario, loggers=False)
        self.kind = scenario.jacobian_kind
        self.selection = self.loop.controller.twist_selection
        self.p_OP = scenario.p_OP

    def jacobians(self, X_CO: RigidTransform):
        """(J_used, J_true) at the camera pose X_CO, or None when a point is not in front."""
        p_CP = X_CO.multiply(self.p_OP.T).T
        if np.any(p_CP[:, 2] < self.scenario.camera.min_depth):
            return None
        cam = self.scenario.camera
        s = self.loop.camera.project(p_CP)
        if self.kind.is_stereo:
            J_true = geometry.stereo_image_jacobian(s, cam.focal_length, cam.baseline)
        else:
            J_true = geometry.mono_interaction_matrix(s, p_CP[:, 2], cam.focal_length)
        J_used = self.loop.controller.jacobian(s, self.loop.desired_features, p_CP[:, 2])
        if self.selection is not None:
            columns = list(self.selection)
            J_used, J_true = J_used[:, columns], J_true[:, columns]
        return J_used, J_true

    def eigenvalues(self, X_CO: RigidTransform):
        """Eigenvalues of the symmetric part of ``J_used^+ J_true`` (ascending), or None."""
        pair = self.jacobians(X_CO)
        if pair is None:
            return None
        J_used, J_true = pair
        M = np.linalg.pinv(J_used) @ J_true
        return np.linalg.eigvalsh(0.5 * (M + M.T))


def condition_eigenvalues(scenario: Scenario, X_CO: RigidTransform):
    """The eq. 18 eigenvalues for the scenario's controller at the camera pose X_CO."""
    return ConditionModel(scenario).eigenvalues(X_CO)


def condition_map(scenario: Scenario, axis_values, make_error) -> np.ndarray:
    """The smallest eq. 18 eigenvalue over a 2-D grid of initial errors (NaN: a point behind).

    Args:
        axis_values: (values_0, values_1).
        make_error: (v0, v1) -> X_err, the camera's displacement from the goal in the goal frame.
    """
    model = ConditionModel(scenario)
    X_OC_goal = scenario.X_CO_desired.inverse()
    values_0, values_1 = axis_values
    out = np.full((len(values_1), len(values_0)), np.nan)
    for j, v1 in enumerate(values_1):
        for i, v0 in enumerate(values_0):
            X_CO = (X_OC_goal @ make_error(v0, v1)).inverse()
            eig = model.eigenvalues(X_CO)
            if eig is not None:
                out[j, i] = eig[0]
    return out
