"""Linearisation of the closed loop, on the same Diagram that simulates.

Two routes, which agree where both apply (tested):

- ``Linearize`` (Drake): the loop must have exactly one discrete state group (the free camera, or
  the kinematic SCARA, with no controller latency). Ports are explicit: no input, no output.
- the Jacobian of the period-T step map, exact with AutoDiffXd: ``diagram.ToAutoDiffXd()``, the
  state seeded with identity derivatives, one ``EvalUniquePeriodicDiscreteUpdate``. It handles any
  number of discrete groups with one common period (e.g. ``latency_periods = 1``, whose held
  command is a second group).

State order is the Diagram's: each subsystem's discrete group in the order the builder added them
(free camera ``[q_WC; p_WC]`` first, then the controller's held twist, if any).
"""

import dataclasses

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.systems.framework import InputPortSelection, OutputPortSelection
from pydrake.systems.primitives import Linearize

from drake_ibvs import geometry, scara
from drake_ibvs.diagrams import LoopSystems, build_loop
from drake_ibvs.scenarios import Scenario


@dataclasses.dataclass
class Linearization:
    """A discrete-time linearisation ``dx[k+1] = A dx[k]`` of the closed loop."""

    A: np.ndarray
    period: float
    method: str  # "Linearize" or "step_map_autodiff"

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))


def discrete_state(context) -> np.ndarray:
    """All discrete state groups of a context, concatenated."""
    return np.concatenate(
        [
            context.get_discrete_state(i).CopyToVector()
            for i in range(context.num_discrete_state_groups())
        ]
    )


def set_discrete_state(context, x) -> None:
    """Sets all discrete state groups from one vector (the inverse of ``discrete_state``)."""
    offset = 0
    for i in range(context.num_discrete_state_groups()):
        group = context.get_mutable_discrete_state(i)
        size = group.size()
        group.SetFromVector(x[offset : offset + size])
        offset += size


def goal_context(loop: LoopSystems, scenario: Scenario):
    """A float context of the loop at its equilibrium: the camera at the goal, no held command.

    For a SCARA, the joints that put the head at the goal (inverse kinematics, same elbow sign as
    the start); the arm at rest.
    """
    context = loop.diagram.CreateDefaultContext()
    plant_context = loop.plant.GetMyContextFromRoot(context)
    X_WC_goal = loop.X_WO @ scenario.X_CO_desired.inverse()
    if loop.q_initial is None:
        plant_context.get_mutable_discrete_state_vector().SetFromVector(
            geometry.pose_vector(X_WC_goal)
        )
    else:
        X_WHn = X_WC_goal @ scenario.head_mounting_error.inverse()
        q_goal = scara.inverse_kinematics(
            X_WHn, scenario.scara.elbow, scara.joint_limits(), scara.TILT_TOLERANCE
        )
        if q_goal is None:
            raise ValueError("the SCARA cannot reach the goal: no equilibrium to linearise at")
        if scenario.robot == "scara_kinematic":
            plant_context.get_mutable_discrete_state(0).SetFromVector(q_goal)
        else:
            loop.plant.SetPositionsAndVelocities(
                plant_context, np.concatenate([q_goal, np.zeros(4)])
            )
    controller_context = loop.controller.GetMyContextFromRoot(context)
    if controller_context.num_discrete_state_groups():
        controller_context.get_mutable_discrete_state_vector().SetFromVector(np.zeros(6))
    return context


def step_map(loop: LoopSystems, context, x) -> np.ndarray:
    """The state after one period from state x (float), with the context's time and parameters."""
    work = context.Clone()
    set_discrete_state(work, x)
    values = loop.diagram.EvalUniquePeriodicDiscreteUpdate(work)
    return np.concatenate([values.get_vector(i).CopyToVector() for i in range(values.num_groups())])


def step_map_jacobian(loop: LoopSystems, context) -> np.ndarray:
    """d x[k+1] / d x[k] at the context's state: exact, by AutoDiffXd through the update."""
    diagram_ad = loop.diagram.ToAutoDiffXd()
    context_ad = diagram_ad.CreateDefaultContext()
    context_ad.SetTimeStateAndParametersFrom(context)
    x = discrete_state(context)
    set_discrete_state(context_ad, InitializeAutoDiff(x)[:, 0])
    values = diagram_ad.EvalUniquePeriodicDiscreteUpdate(context_ad)
    x_next = np.concatenate(
        [values.get_vector(i).CopyToVector() for i in range(values.num_groups())]
    )
    A = ExtractGradient(x_next)
    if A.shape != (len(x), len(x)):
        raise RuntimeError(f"step map Jacobian of shape {A.shape} for {len(x)} states")
    assert np.allclose(ExtractValue(x_next).ravel(), step_map(loop, context, x))
    return A


def linearize(loop: LoopSystems, context, period: float, tolerance=1e-9) -> Linearization:
    """The loop's linearisation at the context's state (an equilibrium for Drake's ``Linearize``).

    Uses Drake's ``Linearize`` (no input and no output ports selected) when the loop has one discrete
    state group, the AutoDiffXd step-map Jacobian otherwise.
    """
    if context.num_discrete_state_groups() == 1:
        linear = Linearize(
            loop.diagram,
            context,
            InputPortSelection.kNoInput,
            OutputPortSelection.kNoOutput,
            equilibrium_check_tolerance=tolerance,
        )
        return Linearization(linear.A(), linear.time_period(), "Linearize")
    return Linearization(step_map_jacobian(loop, context), period, "step_map_autodiff")


def linearize_at_goal(scenario: Scenario) -> Linearization:
    """The scenario's closed loop linearised at its goal."""
    loop = build_loop(scenario, loggers=False)
    return linearize(loop, goal_context(loop, scenario), scenario.controller.period)
