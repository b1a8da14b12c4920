"""Scenarios: typed dataclasses loaded from YAML with Drake's ``yaml_load_typed``.

A scenario file (``models/scenarios/*.scenario.yaml``), SI units throughout (metres, seconds;
degrees only inside ``!Rpy { deg: [...] }``)::

    camera: {focal_length: 0.016, baseline: 0.130}
    target: {points: [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]}
    desired: {translation: [0.1, 0.1, 0.5], rotation: !Rpy { deg: [0, 0, 0] }}   # X_CO at the goal
    initial_error: {translation: [-0.15, -0.15, -0.45], rotation: !Rpy { deg: [20, 20, 20] }}
    controller: {jacobian: stereo, gain: 1.0, period: 0.05}
    robot: free_camera
    duration: 20.0

``initial_error`` is ``X_err`` in ``X_OC_initial = X_OC_desired * X_err``: the camera's initial pose
is the desired one moved by the error, expressed in the desired camera frame; the rotation is
Drake's RollPitchYaw (extrinsic x-y-z).

Loading refuses, with a ``ScenarioError`` whose message starts with the dotted field (or
``scenario`` for the document), before anything is built: a file that is not UTF-8 or is over
1 MiB, YAML aliases and merge keys, duplicate keys, nesting over 16 levels, unknown keys and tags,
values of the wrong type, and (``validate``) any number that is not finite or is outside its
documented range (``RANGES``, in each field's comment), a ``duration`` that is not a whole number
of periods, and more work than ``LIMITS`` allows (``max_steps=`` lifts the step caps). Numbers are
read as Drake's loader reads them (``16e-3`` is 0.016).

The package, in the order its modules import each other:

- ``messages``: how an error names its field and quotes a value.
- ``schema``: the typed sections (the ``*Config`` dataclasses), each field's unit and range in its
  comment.
- ``validation``: the checks of every value, the ranges (``RANGES``) and the caps (``LIMITS``).
- ``precheck``: the YAML as Drake's loader reads it, checked before the typed load.
- ``overrides``: one dotted field set to a Python value or YAML text (``--set``).
- ``scenario``: ``Scenario`` (the sections together, what the loop derives from them,
  ``with_overrides``) and ``validate``.
- ``loading``: ``load_scenario``, ``parse_scenario``, ``builtin_scenarios``.

The names below are the package's API (import them from ``drake_ibvs.scenarios``).
"""

from drake_ibvs.errors import ScenarioError as ScenarioError  # re-exported
from drake_ibvs.scenarios.loading import builtin_scenarios, load_scenario, parse_scenario
from drake_ibvs.scenarios.scenario import Scenario, validate
from drake_ibvs.scenarios.schema import (
    ARM_LAWS,
    GAIN_ARGUMENTS,
    ROBOTS,
    VISIONS,
    AdaptiveGainConfig,
    CalibrationConfig,
    CameraConfig,
    ControllerConfig,
    ExtractionConfig,
    MeasurementConfig,
    ScaraConfig,
    SensorConfig,
    TargetConfig,
)
from drake_ibvs.scenarios.validation import (
    LIMITS,
    MAX_GAIN_TIMES_PERIOD,
    MAX_POINTS,
    RANGES,
    Limits,
)

# The names this package defines, in the order of the documentation (the order of the source
# before the split). ``ScenarioError`` is importable from here too; it is documented where it is
# defined (``drake_ibvs.errors``), so that a docstring's ``Raises: ScenarioError`` has one target.
__all__ = [
    "SensorConfig",
    "CameraConfig",
    "TargetConfig",
    "ExtractionConfig",
    "MeasurementConfig",
    "CalibrationConfig",
    "ScaraConfig",
    "AdaptiveGainConfig",
    "ControllerConfig",
    "Scenario",
    "builtin_scenarios",
    "load_scenario",
    "parse_scenario",
    "Limits",
    "validate",
    "LIMITS",
    "RANGES",
    "MAX_GAIN_TIMES_PERIOD",
    "MAX_POINTS",
    "ROBOTS",
    "ARM_LAWS",
    "GAIN_ARGUMENTS",
    "VISIONS",
]
