"""Linearisation of the closed loop, on the same Diagram that simulates: one entry point.

``linearize(scenario, at=None)`` returns the discrete-time linearisation ``dx[k+1] = A dx[k]`` of
the control-period step map, with its eigenvalues, spectral radius and the method used:

- ``Linearize`` (Drake): a single-rate loop with one discrete state group (the free camera, or the
  kinematic SCARA, with no latency) at an equilibrium. Ports are explicit: no input,
  no output.
- ``FirstOrderTaylorApproximation`` (Drake): the same loops away from an equilibrium.
- ``step_map_autodiff``: a single-rate loop with several discrete groups (a latency tau > 0, whose
  held command ``V_{k-1}`` or ``qdot_{k-1}`` is the plant's second group): the exact Jacobian of one
  ``EvalUniquePeriodicDiscreteUpdate`` with ``AutoDiffXd``.
- ``step_map_simulated``: a multi-rate loop (the dynamic SCARA: a 1 ms plant under the 50 ms
  controller), which ``Linearize`` refuses: the exact Jacobian of ``x(t_k) -> x(t_k + T)`` through
  ``Simulator_[AutoDiffXd]`` (or central finite differences, ``method="fd"``).
- ``step_map_finite_differences``: a loop that is not scalar-convertible (``mono_estimated``, whose
  pose estimator's iterative solver is float only): central differences of the float simulator's step.

State order is the Diagram's: each subsystem's discrete state groups in the order the builder added
them. The free camera's state is ``[q_WC; p_WC]`` (7; its quaternion's norm, renormalised every
step, is one eigenvalue 0), then with a latency the held twist (6); the kinematic SCARA's, q (4),
then with a latency the held joint command (4); the dynamic SCARA's, ``[q; v]`` of the plant, the
robot controller's held command and, with a latency, the servo's (``servo_command_latency``).
Near the goal, with an exact Jacobian, each pose (or joint) mode of a loop with latency tau has the
two poles ``z^2 - (1 - lambda (T - tau)) z + lambda tau = 0``.

Gain and calibration studies change the controller's numeric parameters in a context of one built
loop (``gain_sweep``, ``max_stable_gain``): the diagram is built once per structure.
"""

import dataclasses
import warnings

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator, Simulator_
from pydrake.systems.framework import InputPortSelection, OutputPortSelection
from pydrake.systems.primitives import FirstOrderTaylorApproximation, Linearize

from drake_ibvs.conventions import Vision
from drake_ibvs.loop import LoopSystems, build_loop
from drake_ibvs.results import Result
from drake_ibvs.scenarios import MeasurementConfig, Scenario, validate

# A state whose one-period step moves it by less than this (in the state's units) is taken as an
# equilibrium, and linearised with Drake's Linearize.
EQUILIBRIUM_TOLERANCE = 1e-9


class LinearizationError(ValueError):
    """The loop cannot be linearised as asked (rendered vision, an unreachable goal, ...)."""


@dataclasses.dataclass
class Linearization:
    """A discrete-time linearisation ``dx[k+1] = A dx[k]`` of the closed loop (period T); its
    ``method``, one of the module's list (``step_map_finite_differences`` for ``mono_estimated``)."""

    A: np.ndarray
    period: float
    method: (
        str  # Linearize | FirstOrderTaylorApproximation | step_map_autodiff | step_map_simulated
    )

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of A, sorted (by real part, then imaginary part)."""
        return np.sort_complex(np.linalg.eigvals(self.A))

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))

    def to_dict(self) -> dict:
        """JSON-ready: ``eigenvalues`` as [re, im] pairs, ``spectral_radius``, ``method``,
        ``period``, ``A``."""
        return {
            "method": self.method,
            "period": self.period,
            "spectral_radius": self.spectral_radius,
            "eigenvalues": [[float(z.real), float(z.imag)] for z in self.eigenvalues],
            "A": self.A.tolist(),
        }


def linearize(scenario: Scenario, at=None, *, loop: LoopSystems | None = None) -> Linearization:
    """The scenario's closed loop linearised at its goal, or at another state.

    Args:
        scenario: a validated scenario with ``vision: geometric``.
        at: where: None (the goal, an equilibrium), ``"initial"`` (the scenario's initial state),
            a ``RigidTransform`` X_OC (the camera's pose in the target frame; a SCARA reaches it
            by inverse kinematics, at rest), or a state vector of the loop's Diagram.
        loop: the scenario's built loop, to reuse (default: built here, without loggers).

    A ``measurement`` model (noise, rounding, dropped frames) is a disturbance of the loop, not
    part of its dynamics: the loop is linearised without it.

    Raises:
        LinearizationError: rendered vision (not scalar-convertible), a pose the SCARA cannot
            hold, a state vector of the wrong size, a degenerate state (a division by zero, a
            singular matrix, a non-finite value), or any failure of Drake's linearisation.
        TypeError: ``scenario`` is not a ``Scenario``.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario (got {type(scenario).__name__})")
    try:
        return _linearize(scenario, at, loop)
    except LinearizationError:
        raise
    except (ZeroDivisionError, np.linalg.LinAlgError, FloatingPointError, OverflowError) as e:
        message = " ".join(str(e).split()) or type(e).__name__
        raise LinearizationError(
            f"at: the loop cannot be linearised at this state ({type(e).__name__}: {message})"
        ) from None


def _linearize(scenario: Scenario, at, loop) -> Linearization:
    if scenario.vision_kind is not Vision.GEOMETRIC:
        raise LinearizationError(
            "vision: rendered loops cannot be linearised (Drake's cameras are not "
            "scalar-convertible); linearise the same scenario with vision: geometric"
        )
    if scenario.measurement.is_active:
        scenario = dataclasses.replace(scenario, measurement=MeasurementConfig())
    loop = build_loop(scenario, loggers=False) if loop is None else loop
    return linearize_loop(loop, state_context(loop, at))


def __getattr__(name):
    # The first releases' name (the README documented it): still answered, with a warning.
    if name == "linearize_at_goal":
        warnings.warn(
            "linearize_at_goal is deprecated and will be removed in drake-ibvs 0.4; "
            "call linearize (the same function)",
            DeprecationWarning,
            stacklevel=2,
        )
        return linearize
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def state_context(loop: LoopSystems, at=None):
    """A float context of the loop at ``at`` (see ``linearize``), with no held command."""
    context = loop.diagram.CreateDefaultContext()
    loop.initialize(context)
    try:
        if at is None:
            loop.set_camera_pose(context, loop.X_WO @ loop.scenario.X_CO_desired.inverse())
        elif isinstance(at, RigidTransform):
            loop.set_camera_pose(context, loop.X_WO @ at)
        elif isinstance(at, str):
            if at != "initial":
                raise LinearizationError(
                    f"at: must be None, 'initial', X_OC or a state (got {at!r})"
                )
        else:
            x = np.asarray(at, dtype=float)
            size = len(discrete_state(context))
            if x.shape != (size,):
                raise LinearizationError(
                    f"at: a state of this loop has {size} entries (got {x.shape})"
                )
            set_discrete_state(context, x)
    except ValueError as e:  # the SCARA's inverse kinematics
        if isinstance(e, LinearizationError):
            raise
        raise LinearizationError(f"at: {e}") from None
    return context


def linearize_loop(loop: LoopSystems, context) -> Linearization:
    """The loop linearised at the context's state, by the method its structure allows."""
    period = loop.scenario.controller.period
    try:
        if loop.pose_estimator is not None:  # float only: no AutoDiffXd through it
            A = step_map_jacobian_by_simulation(loop, context, period, method="fd")
            return Linearization(A, period, "step_map_finite_differences")
        if not loop.is_single_rate:
            A = step_map_jacobian_by_simulation(loop, context, period)
            return Linearization(A, period, "step_map_simulated")
        if context.num_discrete_state_groups() > 1:
            return Linearization(step_map_jacobian(loop, context), period, "step_map_autodiff")
        x = discrete_state(context)
        at_equilibrium = np.max(np.abs(step_map(loop, context, x) - x)) < EQUILIBRIUM_TOLERANCE
        if at_equilibrium:
            linear = Linearize(
                loop.diagram,
                context,
                InputPortSelection.kNoInput,
                OutputPortSelection.kNoOutput,
                equilibrium_check_tolerance=EQUILIBRIUM_TOLERANCE,
            )
            return Linearization(linear.A(), linear.time_period(), "Linearize")
        affine = FirstOrderTaylorApproximation(
            loop.diagram, context, InputPortSelection.kNoInput, OutputPortSelection.kNoOutput
        )
        return Linearization(affine.A(), period, "FirstOrderTaylorApproximation")
    except RuntimeError as e:  # Drake's own refusals, with its message
        raise LinearizationError(" ".join(str(e).split())) from None


# ---- step maps --------------------------------------------------------------------------------


def discrete_state(context) -> np.ndarray:
    """All discrete state groups of a context, concatenated."""
    groups = [
        context.get_discrete_state(i).CopyToVector()
        for i in range(context.num_discrete_state_groups())
    ]
    return np.concatenate(groups) if groups else np.zeros(0)


def set_discrete_state(context, x) -> None:
    """Sets all discrete state groups from one vector (the inverse of ``discrete_state``)."""
    offset = 0
    for i in range(context.num_discrete_state_groups()):
        group = context.get_mutable_discrete_state(i)
        size = group.size()
        group.SetFromVector(x[offset : offset + size])
        offset += size


def step_map(loop: LoopSystems, context, x) -> np.ndarray:
    """The state after one period from state x (float), for a single-rate loop."""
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
        raise LinearizationError(f"step map Jacobian of shape {A.shape} for {len(x)} states")
    if not np.allclose(ExtractValue(x_next).ravel(), step_map(loop, context, x)):
        raise LinearizationError("the AutoDiffXd and float step maps disagree")
    return A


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
    """d x(t_k + T) / d x(t_k) at the context's state, through the simulator (any loop, multi-rate
    included).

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
    if method != "autodiff":
        raise ValueError(f"method must be 'autodiff' or 'fd' (got {method!r})")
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


# ---- along runs, and against the gain -----------------------------------------------------------


def spectral_radius_along(loop: LoopSystems, result: Result, stride: int = 1) -> tuple:
    """(times, spectral radii) of the linearisation at every ``stride``-th logged sample of a
    single-rate free-camera or kinematic-SCARA run (the state rebuilt from the logs)."""
    if not loop.is_single_rate or loop.scenario.latency > 0.0:
        raise LinearizationError("spectral_radius_along needs a single-rate loop without latency")
    context = loop.diagram.CreateDefaultContext()
    loop.initialize(context)
    times, radii = [], []
    for k in range(0, len(result.times), stride):
        x = result.x_WC[k] if result.joint_positions is None else result.joint_positions[k]
        set_discrete_state(context, x)
        context.SetTime(result.times[k])
        radii.append(linearize_loop(loop, context).spectral_radius)
        times.append(result.times[k])
    return np.array(times), np.array(radii)


def with_latency(scenario: Scenario, latency: float | None) -> Scenario:
    """The scenario with ``controller.latency = latency`` (s; ``latency_periods`` cleared), or
    itself for None; validated."""
    if latency is None or (latency == scenario.latency and not scenario.controller.latency_periods):
        return scenario
    controller = dataclasses.replace(scenario.controller, latency=float(latency), latency_periods=0)
    changed = dataclasses.replace(scenario, controller=controller)
    validate(changed)
    return changed


def max_stable_gain_closed_form(latency_ratio: float) -> float:
    """The largest stable lambda T of an exact-Jacobian loop near the goal with latency
    tau = ``latency_ratio`` T: each mode's poles are the roots of
    ``z^2 - (1 - lambda (T - tau)) z + lambda tau``, inside the unit circle (Jury) for
    ``lambda tau < 1`` and, when tau < T / 2, ``lambda (T - 2 tau) < 2``:
    ``lambda T < T / tau``, and also ``lambda T < 2 / (1 - 2 tau / T)`` when tau < T / 2 (the
    second bound is negative, and not a condition, beyond): 2 without latency, 1 at tau = T."""
    r = float(latency_ratio)
    limits = [1.0 / r] if r > 0.0 else []
    if r < 0.5:
        limits.append(2.0 / (1.0 - 2.0 * r))
    return min(limits)


class GainStudy:
    """The spectral radius at the goal as a function of lambda T, on one built loop: each gain is
    set in the controller's parameter (the diagram is not rebuilt).

    Args:
        scenario: a validated scenario.
        latency: tau (s), replacing the scenario's (None: keep it).
    """

    def __init__(self, scenario: Scenario, *, latency: float | None = None):
        if scenario.controller.adaptive_gain is not None:
            # The study sets the constant gain, which an adaptive law does not read: every gain
            # would give the same radius (that of lambda(0)).
            raise LinearizationError(
                "controller.adaptive_gain: a gain study varies controller.gain, which the "
                "adaptive law ignores; study the scenario without adaptive_gain (at the goal the "
                "adaptive loop is the constant one at lambda = at_zero)"
            )
        self.scenario = with_latency(scenario, latency)
        self.period = self.scenario.controller.period
        self.loop = build_loop(self.scenario, loggers=False)
        self.context = state_context(self.loop)

    def spectral_radius(self, gain_T: float) -> float:
        self.loop.set_gain(self.context, gain_T / self.period)
        return linearize_loop(self.loop, self.context).spectral_radius


def gain_sweep(scenario: Scenario, gains_T, *, latency: float | None = None) -> np.ndarray:
    """The spectral radius at the goal for each lambda T in ``gains_T`` (latency tau in s,
    None: the scenario's)."""
    study = GainStudy(scenario, latency=latency)
    return np.array([study.spectral_radius(g) for g in gains_T])


def max_stable_gain(
    scenario: Scenario,
    *,
    latency: float | None = None,
    upper_T: float = 4.0,
    tolerance=1e-4,
    coarse=None,
) -> float:
    """The largest lambda T with spectral radius below 1 at the goal (scan, then bisection;
    latency tau in s, None: the scenario's). ``upper_T`` when the whole scan is stable."""
    study = GainStudy(scenario, latency=latency)
    grid = np.linspace(0.02, upper_T, 50) if coarse is None else np.asarray(coarse)
    stable = [study.spectral_radius(g) < 1.0 for g in grid]
    if not stable[0]:
        return 0.0
    if all(stable):
        return float(grid[-1])
    i = stable.index(False)
    low, high = grid[i - 1], grid[i]
    while high - low > tolerance:
        mid = 0.5 * (low + high)
        if study.spectral_radius(mid) < 1.0:
            low = mid
        else:
            high = mid
    return float(0.5 * (low + high))
