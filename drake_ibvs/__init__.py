"""drake_ibvs: stereo and monocular image-based visual servoing as Drake systems.

The paper: "Image-Based Visual Servoing Control of a SCARA Robot" (stereo IBVS with an exact image
Jacobian from the disparity). The public API, for scripts and notebooks::

    import drake_ibvs as ibvs

    scenario = ibvs.load_scenario("paper-case2").with_overrides({"controller.gain": 2.0})
    result = ibvs.simulate(scenario)             # a Result: status, times, poses, twists, ...
    linear = ibvs.linearize(scenario)            # eigenvalues, spectral radius, method

Layers (imports point one way): ``conventions`` and ``geometry`` <- ``laws`` (every block's rule)
<- ``systems`` (the LeafSystems) <- ``scenarios`` <- ``loop`` (``build_loop``) <- ``simulation``
and ``results`` <- ``stability`` <- ``reporting`` <- ``studies`` (the experiments) <- ``cli``. The names below are imported on first use, so ``import drake_ibvs`` stays cheap.
"""

import importlib

from drake_ibvs.version import __version__

_EXPORTS = {
    "ArmLaw": "drake_ibvs.conventions",
    "JacobianKind": "drake_ibvs.conventions",
    "Robot": "drake_ibvs.conventions",
    "Status": "drake_ibvs.conventions",
    "Vision": "drake_ibvs.conventions",
    "Scenario": "drake_ibvs.scenarios",
    "ScenarioError": "drake_ibvs.scenarios",
    "builtin_scenarios": "drake_ibvs.scenarios",
    "load_scenario": "drake_ibvs.scenarios",
    "parse_scenario": "drake_ibvs.scenarios",
    "LoopSystems": "drake_ibvs.loop",
    "build_loop": "drake_ibvs.loop",
    "Result": "drake_ibvs.results",
    "simulate": "drake_ibvs.simulation",
    "Linearization": "drake_ibvs.stability.linearization",
    "LinearizationError": "drake_ibvs.stability.linearization",
    "linearize": "drake_ibvs.stability.linearization",
    "SweepSpec": "drake_ibvs.stability.sweep_spec",
    "run_sweep": "drake_ibvs.stability.basins",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name):
    if name == "linearize_at_goal":  # deprecated: the module's own lookup warns
        return importlib.import_module("drake_ibvs.stability.linearization").linearize_at_goal
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'drake_ibvs' has no attribute {name!r}")


def __dir__():
    return __all__
