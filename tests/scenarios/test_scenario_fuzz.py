"""Hostile scenario input (issue 11, items 1-3): one test per category with the issue's example,
one row per validated field, and a hypothesis fuzz test of ``parse_scenario`` and ``simulate``;
and the same for the command line's ``--set KEY=VALUE`` path (one key, one value, tagged YAML
where the schema takes it, ``null`` for an optional section).

Every input must end either in a valid run with only finite numbers in its output, or in a
``ScenarioError`` whose (short) message starts with a dotted field path; never another exception.
The fuzz counts are printed at the end of the module (``pytest -s``) and recorded as hypothesis
events (``--hypothesis-show-statistics``). ``HYPOTHESIS_PROFILE=thorough`` runs many more examples.
"""

import collections
import copy
import dataclasses
import functools
import json
import math
import os
import re

import numpy as np
import pytest
from conftest import VALID_SCENARIO_YAML
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from drake_ibvs.paths import SCENARIOS_DIR
from drake_ibvs.scenarios import (
    LIMITS,
    RANGES,
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
    validate,
)

THOROUGH = os.environ.get("HYPOTHESIS_PROFILE", "ci") == "thorough"
# A field path: a key, then .key or [i] (the keys as written, which may be anything a user typed).
FIELD = re.compile(r"^(scenario|overrides|[^.\[\]\n]+(\.[^.\[\]\n]+|\[\d+\])*)$")


class Raw(str):
    """YAML text written as is by ``emit`` (a tagged value)."""


def emit(value) -> str:
    """``value`` as one line of flow YAML (floats in the form Drake's loader reads)."""
    if isinstance(value, Raw):
        return str(value)
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {emit(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(emit(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return ".nan"
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        return repr(value)
    if value is None:
        return "null"
    if isinstance(value, str):
        return json.dumps(value)  # a double-quoted YAML string
    return str(value)


def emit_document(doc: dict) -> str:
    return "".join(f"{k}: {emit(v)}\n" for k, v in doc.items())


FREE = {
    "camera": {"focal_length": 0.016, "baseline": 0.130},
    "target": {"points": [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]},
    "desired": {"translation": [0.1, 0.1, 0.5], "rotation": Raw("!Rpy {deg: [0, 0, 0]}")},
    "initial_error": {
        "translation": [-0.15, -0.15, -0.45],
        "rotation": Raw("!Rpy {deg: [20, 20, 20]}"),
    },
    "controller": {"jacobian": "stereo", "gain": 1.0, "period": 0.05, "latency_periods": 0},
    "robot": "free_camera",
    "duration": 2.0,
}
SCARA = {
    "camera": {"focal_length": 0.016, "baseline": 0.130},
    "target": {
        "points": [[0.0, 0.050229, 0.0], [-0.0435, -0.0251147, 0.0], [0.0435, -0.0251147, 0.0]],
        "X_WO": {"translation": [0.40, 0.0, -0.40], "rotation": Raw("!Rpy {deg: [180, 0, 0]}")},
    },
    "desired": {"translation": [0.0, 0.0, 0.5], "rotation": Raw("!Rpy {deg: [0, 0, 0]}")},
    "initial_error": {"translation": [0.05, 0.05, 0.05], "rotation": Raw("!Rpy {deg: [0, 0, 0]}")},
    "controller": {"jacobian": "stereo", "gain": 1.0, "period": 0.05},
    "robot": "scara_dynamic",
    "scara": {"law": "consistent", "elbow": 1, "plant_time_step": 0.001, "velocity_gain": 100.0},
    "duration": 1.0,
}
RENDERED = copy.deepcopy(SCARA)
RENDERED["camera"]["sensor"] = {"width": 640, "height": 480, "pixel_size": 20.0e-6}
RENDERED["vision"] = "rendered"
RENDERED["extraction"] = {"threshold": 0.5, "min_blob_area": 20, "search_radius": 40.0}
RENDERED["convergence_tolerance"] = 1.0e-3
BASES = {"free": FREE, "scara": SCARA, "rendered": RENDERED}


def with_value(doc: dict, path: str, value) -> dict:
    doc = copy.deepcopy(doc)
    keys = path.split(".")
    node = doc
    for key in keys[:-1]:
        if not isinstance(node.get(key), dict):
            node[key] = {}
        node = node[key]
    node[keys[-1]] = value
    return doc


def test_the_emitted_bases_are_valid():
    for base in BASES.values():
        parse_scenario(emit_document(base))


TOP_LEVEL = {f.name for f in dataclasses.fields(Scenario)} | {"scenario", "overrides", "--set"}


def assert_clean_error(error: ScenarioError, data=None):
    """A one-line, short message that starts with the dotted path of a field: a known section,
    or a key the input itself wrote (an unknown one is named as written)."""
    message = str(error)
    assert message.startswith(f"{error.field}: "), message
    assert FIELD.match(error.field) or data is not None, error.field
    assert error.field.isprintable(), error.field
    head = re.split(r"[.\[]", error.field, maxsplit=1)[0]
    # a key that is not plain text is named by its repr (quoted, null, a number)
    shown = head.startswith(("'", '"')) or head in ("null", "True", "False")
    shown = shown or re.fullmatch(r"[-+]?[\d.eE+-]+|[-+]?\.?(inf|nan)", head) is not None
    if head not in TOP_LEVEL and not shown:
        text = data.decode("utf-8", "replace") if isinstance(data, bytes) else data or ""
        assert head in text or head.rstrip(".") in text, error.field
    assert len(message) < 700 and "\n" not in message, message


def refused(text, field, *contains, **kwargs):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, **kwargs)
    assert_clean_error(info.value)
    assert info.value.field == field, str(info.value)
    for part in contains:
        assert part in str(info.value), str(info.value)
    return str(info.value)


# ---- one test per category, with the examples ------------------------------------------


@pytest.mark.parametrize(
    "path, value, field",
    [
        ("desired.translation", [math.nan, 0.1, 0.5], "desired.translation"),
        ("initial_error.translation", [0.0, math.inf, 0.0], "initial_error.translation"),
        ("desired.rotation", Raw("!Rpy {deg: [.nan, 0, 0]}"), "desired.rotation.deg"),
        (
            "initial_error.rotation",
            Raw("!AngleAxis {angle_deg: .inf, axis: [0, 0, 1]}"),
            "initial_error.rotation.angle_deg",
        ),
        (
            "initial_error.rotation",
            Raw("!AngleAxis {angle_deg: 10, axis: [.nan, 0, 1]}"),
            "initial_error.rotation.axis",
        ),
        ("target.X_WO", {"translation": [math.nan, 0.0, 0.0]}, "target.X_WO.translation"),
        (
            "calibration.head_mounting_error",
            {"rotation": Raw("!Rpy {deg: [0, -.inf, 0]}")},
            "calibration.head_mounting_error.rotation.deg",
        ),
        ("controller.gain", 1.0e160, "controller.gain"),
        ("camera.focal_length", 1.0e300, "camera.focal_length"),
    ],
)
def test_non_finite_and_absurd_numbers_are_refused(path, value, field):
    refused(emit_document(with_value(FREE, path, value)), field)


def test_a_zero_angle_axis_is_refused():
    text = emit_document(
        with_value(
            FREE, "initial_error.rotation", Raw("!AngleAxis {angle_deg: 10, axis: [0, 0, 0]}")
        )
    )
    refused(text, "initial_error.rotation.axis", "zero axis")


def test_the_scara_head_mounting_error_must_be_finite():
    text = emit_document(
        with_value(SCARA, "calibration.head_mounting_error.translation", [0.0, 0.0, math.nan])
    )
    refused(text, "calibration.head_mounting_error.translation")


def test_gain_times_period_is_bounded():
    refused(emit_document(with_value(FREE, "controller.gain", 300.0)), "controller.gain", "(0, 10]")
    parse_scenario(emit_document(with_value(FREE, "controller.gain", 100.0)))  # 5: it may diverge


def test_work_without_a_bound_is_refused_with_the_cap_and_how_to_lift_it():
    message = refused(emit_document(with_value(FREE, "duration", 1.0e9)), "duration", "--max-steps")
    assert str(LIMITS.max_steps) in message
    refused(emit_document(with_value(FREE, "controller.period", 1.0e-7)), "controller.period")
    tiny = with_value(with_value(FREE, "controller.period", 1e-5), "duration", 20.0)
    refused(emit_document(tiny), "duration", "2000000 control steps", "max_steps=")
    assert parse_scenario(emit_document(tiny), max_steps=2_000_000).duration == 20.0
    dynamic = with_value(SCARA, "scara", {"plant_time_step": 1.0e-6, "velocity_gain": 1.0})
    dynamic = with_value(dynamic, "duration", 20.0)
    message = refused(emit_document(dynamic), "duration", "plant steps", "--max-steps")
    assert str(LIMITS.max_steps * LIMITS.plant_steps_per_step) in message
    parse_scenario(emit_document(dynamic), max_steps=2_000_000)


def test_huge_sensors_are_refused():
    sensor = {"width": 100000, "height": 100000}
    refused(emit_document(with_value(RENDERED, "camera.sensor", sensor)), "camera.sensor.width")
    sensor = {"width": 20000, "height": 20000}
    message = refused(emit_document(with_value(RENDERED, "camera.sensor", sensor)), "camera.sensor")
    assert str(LIMITS.max_pixels) in message


def test_a_yaml_alias_bomb_is_refused_before_it_expands():
    import time

    bomb = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join([f'*{chr(97 + i)}'] * 9)}]\n" for i in range(8)
    )
    start = time.perf_counter()
    message = refused(bomb, "scenario", "aliases")
    assert time.perf_counter() - start < 1.0 and len(message) < 200


def test_the_document_size_is_capped(tmp_path):
    text = VALID_SCENARIO_YAML + "description: " + "x" * LIMITS.max_bytes + "\n"
    refused(text, "scenario", "cap")
    path = tmp_path / "big.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=r"^scenario: .*cap"):
        load_scenario(str(path))


def test_deep_nesting_is_refused():
    refused("camera: " + "[" * 10000 + "]" * 10000 + "\n", "scenario", "nested")


@pytest.mark.parametrize(
    "data",
    [
        "name: café\n".encode("latin-1"),
        VALID_SCENARIO_YAML.encode("utf-16"),
        bytes(range(256)),
    ],
    ids=["latin-1", "utf-16", "binary"],
)
def test_non_utf8_files_are_refused(tmp_path, data):
    path = tmp_path / "bad.yaml"
    path.write_bytes(data)
    with pytest.raises(ScenarioError, match=r"^scenario: not UTF-8 text$"):
        load_scenario(str(path))
    refused(data, "scenario", "not UTF-8 text")


@pytest.mark.parametrize("name", ["a\x00b", "../../../x", "a/b", "a\\b", ".hidden", "", "x" * 101])
def test_unsafe_names_are_refused(name):
    refused(VALID_SCENARIO_YAML + f"name: {json.dumps(name)}\n", "name", "output folder")


def test_a_default_name_from_a_file_name_is_made_safe(tmp_path):
    path = tmp_path / "my case (v2).yaml"
    path.write_text(VALID_SCENARIO_YAML)
    assert load_scenario(str(path)).name == "my_case__v2_"


@pytest.mark.parametrize(
    "text, field",
    [
        (VALID_SCENARIO_YAML + "duration: 3.0\n", "duration"),
        (VALID_SCENARIO_YAML.replace("gain: 1.0,", "gain: 1.0, gain: 2.0,"), "controller.gain"),
        (
            VALID_SCENARIO_YAML.replace("deg: [0, 0, 0] }", "deg: [0, 0, 0], deg: [1, 1, 1] }"),
            "desired.rotation.deg",
        ),
        (VALID_SCENARIO_YAML + "camera: {focal_length: 0.02}\n", "camera"),
    ],
)
def test_duplicate_keys_are_refused(text, field):
    refused(text, field, "duplicate key")


@pytest.mark.parametrize(
    "written, value",
    [("16e-3", 0.016), ("1.6e-2", 0.016), ("0.016", 0.016), ("16E-3", 0.016), ("+16e-3", 0.016)],
)
def test_numbers_are_read_as_drakes_loader_reads_them(written, value):
    from pydrake.common.yaml import yaml_load_typed

    text = VALID_SCENARIO_YAML.replace("focal_length: 0.016", f"focal_length: {written}")
    assert parse_scenario(text).camera.focal_length == value
    assert yaml_load_typed(schema=Scenario, data=text).camera.focal_length == value
    text = VALID_SCENARIO_YAML.replace("[0.1, 0.1, 0.5]", f"[{written}, 0.1, 0.5]")
    assert parse_scenario(text).X_CO_desired.translation()[0] == value


def test_a_duration_must_be_a_whole_number_of_periods():
    message = refused(VALID_SCENARIO_YAML.replace("duration: 2.0", "duration: 2.01"), "duration")
    assert "whole number of controller.period" in message
    assert parse_scenario(VALID_SCENARIO_YAML.replace("duration: 2.0", "duration: 2.05"))


@pytest.mark.parametrize(
    "text, field, part",
    [
        (
            VALID_SCENARIO_YAML.replace("!Rpy { deg: [0, 0, 0] }", "!Rpy { rad: [0, 0, 0] }"),
            "desired.rotation.rad",
            "unknown key",
        ),
        ("", "scenario", "the file is empty"),
        ("# only a comment\n", "scenario", "the file is empty"),
        ("- camera\n- target\n", "scenario", "must be a mapping of sections"),
        (VALID_SCENARIO_YAML + "1: 2\n", "1", "keys must be strings"),
        (
            VALID_SCENARIO_YAML.replace("baseline: 0.130}", "baseline: 0.130, 7: 1}"),
            "camera.7",
            "keys must be strings",
        ),
        (
            VALID_SCENARIO_YAML.replace("{translation: [0.1", "{translatoin: [0.1"),
            "desired.translatoin",
            "unknown key",
        ),
        (
            VALID_SCENARIO_YAML.replace("!Rpy { deg: [20", "!Uniform { deg: [20"),
            "initial_error.rotation",
            "random",
        ),
        (VALID_SCENARIO_YAML.replace("camera: {", "camera: !Foo {"), "camera", "tag"),
        (VALID_SCENARIO_YAML + "scara: {<<: {law: naive}}\n", "scara.<<", "merge keys"),
    ],
)
def test_input_the_loader_rejected_or_mangled_names_the_field(text, field, part):
    refused(text, field, part)


def test_error_messages_are_short():
    long_value = "[" + ", ".join(["1.0"] * 5000) + "]"
    message = refused(
        VALID_SCENARIO_YAML.replace("[0.1, 0.1, 0.5]", long_value), "desired.translation"
    )
    assert len(message) < 200


# ---- one row per validated field ---------------------------------------------------------------

FIELD_ROWS = [
    ("free", "name", "../escape", "name"),
    ("free", "description", 5, "description"),
    ("free", "camera.focal_length", math.nan, "camera.focal_length"),
    ("free", "camera.baseline", 20.0, "camera.baseline"),
    ("free", "camera.min_depth", -1.0, "camera.min_depth"),
    ("free", "camera.sensor", [640, 480], "camera.sensor"),
    ("free", "camera.sensor.width", 20001, "camera.sensor.width"),
    ("free", "camera.sensor.height", 0, "camera.sensor.height"),
    ("free", "camera.sensor.pixel_size", math.inf, "camera.sensor.pixel_size"),
    ("free", "camera.sensor.principal_point", [math.nan, 240.0], "camera.sensor.principal_point"),
    ("free", "target.points", [[0.0, 0.0, 0.0]], "target.points"),
    ("free", "target.points", [[0, 0, 0], [1e3, 0, 0], [0, 1, 0]], "target.points[1]"),
    ("free", "target.points", [[0, 0, 0], [1, 0, 0], [0, 1, math.inf]], "target.points[2]"),
    ("free", "target.X_WO.translation", [200.0, 0.0, 0.0], "target.X_WO.translation"),
    ("free", "target.X_WO.rotation", Raw("!Rpy {deg: [1e4, 0, 0]}"), "target.X_WO.rotation.deg"),
    ("free", "target.X_WO.base_frame", "world", "target.X_WO.base_frame"),
    ("free", "target.disc_radius", 0.0, "target.disc_radius"),
    ("free", "desired.translation", [0.0, 0.0, math.nan], "desired.translation"),
    ("free", "desired.rotation", Raw("!Rpy {deg: [0, 0, .inf]}"), "desired.rotation.deg"),
    ("free", "initial_error.translation", [1e3, 0.0, 0.0], "initial_error.translation"),
    (
        "free",
        "initial_error.rotation",
        Raw("!AngleAxis {angle_deg: 1e9, axis: [0, 0, 1]}"),
        "initial_error.rotation.angle_deg",
    ),
    (
        "free",
        "initial_error.rotation",
        Raw("!AngleAxis {angle_deg: 10, axis: [0, 0, 1e-9]}"),
        "initial_error.rotation.axis",
    ),
    ("free", "controller.jacobian", "trinocular", "controller.jacobian"),
    ("free", "controller.gain", -1.0, "controller.gain"),
    ("free", "controller.period", 20.0, "controller.period"),
    ("free", "controller.latency_periods", 2, "controller.latency_periods"),
    ("free", "controller.latency", 0.06, "controller.latency"),
    ("free", "controller.rank_tolerance", 1.0, "controller.rank_tolerance"),
    ("free", "controller.adaptive_gain.at_zero", 0.0, "controller.adaptive_gain.at_zero"),
    ("free", "controller.adaptive_gain.at_zero", 1e3, "controller.adaptive_gain.at_zero"),
    ("free", "controller.adaptive_gain.at_infinity", 9.0, "controller.adaptive_gain.at_infinity"),
    (
        "free",
        "controller.adaptive_gain.slope_at_zero",
        math.nan,
        "controller.adaptive_gain.slope_at_zero",
    ),
    ("free", "controller.adaptive_gain.argument", "error", "controller.adaptive_gain.argument"),
    ("free", "measurement.noise_std", math.inf, "measurement.noise_std"),
    ("free", "measurement.pixel_noise_std", 1.0, "measurement.pixel_noise_std"),  # no sensor
    ("free", "measurement.quantize", 1, "measurement.quantize"),
    ("free", "measurement.dropout_probability", 1.0, "measurement.dropout_probability"),
    ("free", "measurement.seed", 2**40, "measurement.seed"),
    ("rendered", "measurement.noise_std", 1e-6, "measurement"),
    ("free", "calibration.focal_length", math.inf, "calibration.focal_length"),
    ("free", "calibration.baseline", 0.0, "calibration.baseline"),
    (
        "free",
        "calibration.head_mounting_error.translation",
        [0.0, 0.0, 0.1],
        "calibration.head_mounting_error",  # SCARA robots only
    ),
    (
        "free",
        "calibration.head_mounting_error.translation",
        [math.inf, 0.0, 0.0],
        "calibration.head_mounting_error.translation",
    ),
    ("free", "robot", "ur5", "robot"),
    ("scara", "scara.law", "clever", "scara.law"),
    ("scara", "scara.elbow", 0, "scara.elbow"),
    ("scara", "scara.plant_time_step", math.nan, "scara.plant_time_step"),
    ("scara", "scara.plant_time_step", 0.003, "scara.plant_time_step"),  # not dividing 0.05
    ("scara", "scara.velocity_gain", math.inf, "scara.velocity_gain"),
    ("scara", "scara.velocity_gain", 2000.0, "scara.velocity_gain"),  # Kv dt >= 1
    ("scara", "initial_error.translation", [0.0, 0.0, 5.0], "initial_error"),  # out of reach
    ("free", "vision", "stereo", "vision"),
    ("rendered", "extraction.threshold", 1.0, "extraction.threshold"),
    ("rendered", "extraction.min_blob_area", 0, "extraction.min_blob_area"),
    ("rendered", "extraction.search_radius", math.inf, "extraction.search_radius"),
    ("rendered", "extraction.epipolar_tolerance", math.nan, "extraction.epipolar_tolerance"),
    ("free", "duration", math.nan, "duration"),
    ("free", "duration", 0.01, "duration"),
    ("free", "duration", 2.03, "duration"),
    ("free", "convergence_tolerance", 0.0, "convergence_tolerance"),
    ("free", "divergence_ratio", math.inf, "divergence_ratio"),
    ("free", "divergence_ratio", 1.0, "divergence_ratio"),
]


@pytest.mark.parametrize("base, path, value, field", FIELD_ROWS)
def test_every_validated_field_is_named(base, path, value, field):
    refused(emit_document(with_value(BASES[base], path, value)), field)


def test_every_field_of_every_section_has_a_row():
    def leaves(schema, prefix=""):
        for f in dataclasses.fields(schema):
            name = f"{prefix}{f.name}"
            inner = [a for a in getattr(f.type, "__args__", ()) if a is not type(None)]
            sub = f.type if dataclasses.is_dataclass(f.type) else (inner[0] if inner else None)
            if dataclasses.is_dataclass(sub):
                yield from leaves(sub, name + ".")
            else:
                yield name

    fields = set(leaves(Scenario))
    covered = {row[1].split(".rotation")[0].split(".translation")[0] for row in FIELD_ROWS}
    covered |= {row[1] for row in FIELD_ROWS}
    assert fields - covered == set()


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"camera": {"focal_length": "abc"}}, "camera.focal_length"),
        ({"camera": {"focal_length": math.nan}}, "camera.focal_length"),
        ({"controller": {"gain": np.inf}}, "controller.gain"),
        ({"controller": {"period": -0.05}}, "controller.period"),
        ({"controller": {"jacobian": 3}}, "controller.jacobian"),
        ({"robot": "ur5"}, "robot"),
        ({"robot": None}, "robot"),
        ({"vision": "x"}, "vision"),
        ({"camera": None}, "camera"),
        ({"duration": -1.0}, "duration"),
        ({"duration": 1e300}, "duration"),
        ({"name": "a/b"}, "name"),
        ({"target": {"points": [[0, 0, 0], [1, 0, 0], [0, "x", 0]]}}, "target.points[2][1]"),
    ],
)
def test_validate_alone_catches_a_hand_built_scenario(case2, changes, field):
    scenario = copy.deepcopy(case2)
    for key, value in changes.items():
        if isinstance(value, dict):
            section = dataclasses.replace(getattr(scenario, key), **value)
            setattr(scenario, key, section)
        else:
            setattr(scenario, key, value)
    with pytest.raises(ScenarioError) as info:
        validate(scenario)
    assert_clean_error(info.value)
    assert info.value.field == field, str(info.value)


def test_validate_refuses_non_finite_transforms_built_in_python(case2):
    from pydrake.common.schema import Rotation, Transform

    for transform, field in [
        (Transform(translation=[np.nan, 0, 0]), "initial_error.translation"),
        (
            Transform(rotation=Rotation(value=Rotation.Rpy(deg=[0, np.inf, 0]))),
            "initial_error.rotation.deg",
        ),
        (
            Transform(rotation=Rotation(value=Rotation.AngleAxis(angle_deg=10, axis=[0, 0, 0]))),
            "initial_error.rotation.axis",
        ),
    ]:
        with pytest.raises(ScenarioError) as info:
            validate(dataclasses.replace(case2, initial_error=transform))
        assert info.value.field == field, str(info.value)


def test_with_overrides_goes_through_the_same_checks(case2):
    for overrides, field in [
        ({"camera.focal_length": ".nan"}, "camera.focal_length"),
        ({"desired.translation": "[.inf, 0, 0.5]"}, "desired.translation"),
        ({"desired.rotation": "!Rpy {rad: [0, 0, 0]}"}, "desired.rotation.rad"),
        ({"initial_error": "{translation: &a [0, 0, 0], rotation: *a}"}, "initial_error"),
        ({"camera.sensor": "{width: 1, width: 2}"}, "camera.sensor.width"),
        ({"duration": 1.0e9}, "duration"),
        ({"name": "../x"}, "name"),
    ]:
        with pytest.raises(ScenarioError) as info:
            case2.with_overrides(overrides)
        assert_clean_error(info.value)
        assert info.value.field == field, str(info.value)
    assert case2.with_overrides({"camera.focal_length": "16e-3"}).camera.focal_length == 0.016
    assert case2.with_overrides({"duration": 1.0e5}, max_steps=2_000_000).duration == 1.0e5


def test_every_range_is_stated_in_its_error():
    for field, (low, high, _unit) in RANGES.items():
        assert low < high and math.isfinite(low) and math.isfinite(high), field


# ---- the fuzz test -----------------------------------------------------------------------------

SOURCES = {
    **{p.name: p.read_text() for p in sorted(SCENARIOS_DIR.glob("*.scenario.yaml"))},
    "conftest": VALID_SCENARIO_YAML,
}
COUNTS = collections.Counter()
NUMBER = re.compile(r"(?<![\w.])[-+]?\d+(\.\d*)?([eE][-+]?\d+)?(?![\w.])")
SPECIAL = [
    ".nan", ".inf", "-.inf", ".NaN", "nan", "inf", "1e308", "1.0e+308", "-1.0e+300", "1e-320",
    "0", "-0.0", "16e-3", "1_000", "0x10", "017", "1:20", "9" * 30, "abc", "true", "~", '""',
    "[]", "[1, 2]", "{}", "{a: 1}", "!Rpy {deg: [1, 2, 3]}", "*x", "&x 1", "!!binary aGk=",
    "2001-12-14", "'0.5'", "!!float 1", "-1", "1e9", "0.051", "1.0e-7",
]  # fmt: skip
KEYS = ["name", "camera", "focal_length", "sensor", "width", "X_WO", "deg", "rad", "axis",
        "duration", "gain", "period", "plant_time_step", "vision", "bogus", "_private", "<<", "1"]  # fmt: skip
TAGS = ["!Rpy", "!AngleAxis", "!Uniform", "!Identity", "!Foo", "", "!!map", "!!str"]


@st.composite
def mutated_text(draw):
    name = draw(st.sampled_from(sorted(SOURCES)))
    text = SOURCES[name]
    kind = draw(
        st.sampled_from(
            [
                "number",
                "number",
                "number",
                "key",
                "duplicate",
                "tag",
                "truncate",
                "bytes",
                "encoding",
                "structure",
                "structure",
                "line",
            ]  # fmt: skip
        )
    )
    event(f"mutation: {kind}")
    if kind == "number":
        spots = list(NUMBER.finditer(text))
        for _ in range(draw(st.integers(1, 3))):
            m = spots[draw(st.integers(0, len(spots) - 1))]
            new = draw(
                st.one_of(
                    st.sampled_from(SPECIAL),
                    st.floats(allow_nan=True, allow_infinity=True).map(emit),
                    st.integers(-(10**12), 10**12).map(str),
                    st.floats(-2.0, 2.0).map(repr),
                )
            )
            text = text[: m.start()] + new + text[m.end() :]
            spots = list(NUMBER.finditer(text))
        return text
    if kind == "key":
        key = draw(st.sampled_from(KEYS) | st.text(min_size=1, max_size=8))
        value = draw(st.sampled_from(SPECIAL))
        if draw(st.booleans()):
            return text + f"{json.dumps(key)}: {value}\n"
        return text.replace("{", f"{{{json.dumps(key)}: {value}, ", 1)
    if kind == "duplicate":
        lines = [line for line in text.splitlines() if line and not line.startswith((" ", "#"))]
        return text + draw(st.sampled_from(lines)) + "\n"
    if kind == "tag":
        tag = draw(st.sampled_from(TAGS))
        return text.replace("!Rpy", tag, draw(st.integers(1, 3)))
    if kind == "truncate":
        return text[: draw(st.integers(0, len(text)))]
    if kind == "bytes":
        data = text.encode()
        at = draw(st.integers(0, len(data)))
        return data[:at] + draw(st.binary(min_size=1, max_size=8)) + data[at:]
    if kind == "encoding":
        return text.encode(draw(st.sampled_from(["utf-16", "utf-32", "latin-1", "utf-8-sig"])))
    if kind == "line":
        lines = text.splitlines(keepends=True)
        i = draw(st.integers(0, len(lines) - 1))
        return "".join(lines[:i] + [draw(st.text(max_size=30)) + "\n"] + lines[i + 1 :])
    # structure: a field of an emitted base set to a value of another type or size
    base = BASES[draw(st.sampled_from(sorted(BASES)))]
    path = draw(st.sampled_from(sorted({row[1] for row in FIELD_ROWS})))
    value = draw(
        st.one_of(
            st.floats(allow_nan=True, allow_infinity=True),
            st.integers(-(10**25), 10**25),
            st.text(max_size=12),
            st.booleans(),
            st.none(),
            st.lists(st.floats(-1e3, 1e3) | st.integers(-5, 5), max_size=4),
            st.sampled_from([Raw(s) for s in SPECIAL]),
            st.dictionaries(st.sampled_from(KEYS), st.integers(-3, 3), max_size=2),
        )
    )
    return emit_document(with_value(base, path, value))


def short_run(scenario):
    """The scenario for a short run: at most 1 s of simulated time (0.25 s for a SCARA, 2 steps
    rendered, at most 2000 plant steps), so that the fuzz test stays fast."""
    period = scenario.controller.period
    steps = round(scenario.duration / period)
    cap = max(1, int(1.0 / period))
    if scenario.vision == "rendered":
        cap = 2
    if scenario.is_scara:  # the SCARA's steps are slower: 0.25 s of simulated time
        cap = min(cap, max(1, int(0.25 / period)))
    if scenario.robot == "scara_dynamic":
        cap = min(cap, max(1, int(2000 * scenario.scara.plant_time_step / period)))
    return scenario.with_overrides({"duration": period * min(steps, cap)})


def all_finite(value):
    if isinstance(value, dict):
        return all(all_finite(v) for v in value.values())
    if isinstance(value, (list, tuple)):
        return all(all_finite(v) for v in value)
    if isinstance(value, float):
        return math.isfinite(value)
    return True


def check_outcome(data):
    from drake_ibvs.simulation import simulate

    COUNTS["examples"] += 1
    try:
        scenario = parse_scenario(data)
    except ScenarioError as e:
        assert_clean_error(e, data)
        COUNTS["clean errors"] += 1
        event("clean error")
        return
    if scenario.vision == "rendered" and COUNTS["rendered runs"] >= (100 if THOROUGH else 3):
        scenario = dataclasses.replace(scenario, vision="geometric")  # rendering is slow
    COUNTS["rendered runs"] += scenario.vision == "rendered"
    result = simulate(short_run(scenario))
    summary = result.summary()
    assert all_finite(summary), summary
    json.dumps(summary, allow_nan=False)
    for array in (result.x_WC, result.twists, result.features):
        assert np.all(np.isfinite(array))
    COUNTS["valid runs"] += 1
    event(f"valid run: {result.status.label}")


@pytest.fixture(scope="module", autouse=True)
def report_counts():
    yield
    if COUNTS["examples"]:
        other = COUNTS["examples"] - COUNTS["clean errors"] - COUNTS["valid runs"]
        print(
            f"\nscenario fuzz: {COUNTS['examples']} examples, {COUNTS['valid runs']} valid runs "
            f"({COUNTS['rendered runs']} rendered), {COUNTS['clean errors']} clean errors, "
            f"{other} anything else"
        )
    if COUNTS["set examples"]:
        other = COUNTS["set examples"] - COUNTS["set clean errors"] - COUNTS["set valid"]
        print(
            f"--set fuzz: {COUNTS['set examples']} examples, {COUNTS['set valid']} valid (one "
            f"key changed; {COUNTS['set runs']} run), {COUNTS['set clean errors']} clean errors, "
            f"{other} anything else"
        )


FUZZ_FACTOR = 20  # the fuzz test's examples per profile's max_examples (2000 in ci)


@pytest.mark.slow
@settings(
    max_examples=settings().max_examples * FUZZ_FACTOR,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(mutated_text())
def test_fuzz_mutated_scenarios_end_in_a_clean_run_or_a_clean_error(data):
    check_outcome(data)


def _leaf_paths(schema, prefix=""):
    for f in dataclasses.fields(schema):
        inner = [a for a in getattr(f.type, "__args__", ()) if a is not type(None)]
        sub = f.type if dataclasses.is_dataclass(f.type) else (inner[0] if inner else None)
        yield prefix + f.name
        if dataclasses.is_dataclass(sub):
            yield from _leaf_paths(sub, prefix + f.name + ".")


@functools.cache
def _builtin(name):
    return load_scenario(name)


PYTHON_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**400), 10**400),
    st.text(max_size=8),
    st.none(),
    st.booleans(),
    st.lists(st.floats(allow_nan=True, allow_infinity=True) | st.integers(), max_size=4),
    st.builds(np.float64, st.floats(allow_nan=True, allow_infinity=True)),
)


@pytest.mark.slow
@settings(max_examples=settings().max_examples * 3, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(["paper-case2", "paper-experiment"]),
    st.sampled_from(sorted(_leaf_paths(Scenario))),
    PYTHON_VALUES,
)
def test_fuzz_validate_alone_refuses_a_bad_hand_built_scenario(name, path, value):
    """A hand-built ``Scenario`` with any Python value in any field: validate passes (and then
    simulate runs with finite output) or raises a clean ``ScenarioError``; nothing else."""
    from drake_ibvs.simulation import simulate

    scenario = copy.deepcopy(_builtin(name))
    *parents, key = path.split(".")
    node = scenario
    for parent in parents:
        if getattr(node, parent) is None:
            break
        node = getattr(node, parent)
    else:
        setattr(node, key, value)
    try:
        validate(scenario)
    except ScenarioError as e:
        assert_clean_error(e)
        event("clean error")
        return
    event("valid")
    summary = simulate(short_run(scenario)).summary()
    assert all_finite(summary)
    json.dumps(summary, allow_nan=False)


# ---- the --set path: drake-ibvs COMMAND SCENARIO --set KEY=VALUE ---------------------------------


def _cli_load(name, *settings):
    """The scenario ``drake-ibvs simulate NAME --set ...`` would run (the CLI's own parsing)."""
    from drake_ibvs.cli import make_parser
    from drake_ibvs.cli.inputs import _load

    return _load(make_parser().parse_args(["simulate", name, *(f"--set={s}" for s in settings)]))


@pytest.mark.parametrize(
    "setting, check",
    [
        ("initial_error.rotation=!Rpy { deg: [10, 10, 15] }", lambda s: list(s.initial_error.rotation.value.deg) == [10, 10, 15]),
        ("initial_error.rotation=!AngleAxis {angle_deg: 30, axis: [0, 0, 1]}", lambda s: s.initial_error.rotation.value.angle_deg == 30),
        ("desired={translation: [0.1, 0.1, 0.6], rotation: !Rpy {deg: [0, 0, 5]}}", lambda s: s.desired.translation[2] == 0.6),
        ("camera.sensor=null", lambda s: s.camera.sensor is None),
        ("controller.adaptive_gain={at_zero: 4, at_infinity: 0.4, slope_at_zero: 30}", lambda s: s.controller.adaptive_gain.at_zero == 4),
        ("controller.adaptive_gain=null", lambda s: s.controller.adaptive_gain is None),
        ("calibration.focal_length=null", lambda s: s.calibration.focal_length is None),
        ("controller.gain=!!float 2", lambda s: s.controller.gain == 2.0),
        ("duration=2.0 # a comment", lambda s: s.duration == 2.0),
    ],
)  # fmt: skip
def test_set_takes_the_tagged_yaml_and_null_the_files_take(setting, check):
    base = "paper-experiment" if setting.startswith("camera.sensor") else "paper-case1"
    assert check(_cli_load(base, setting)), setting


@pytest.mark.parametrize(
    "settings, field, part",
    [
        (["controller.gain=2.0\nduration: 5"], "--set", "one line"),
        (["controller.gain=2.0\rduration: 5"], "--set", "one line"),
        (["name=x\u2028duration: 5"], "--set", "one line"),
        (["duration=5", "duration=6"], "--set", "set twice"),
        (["camera=null"], "camera", "cannot be removed"),
        (
            ["initial_error.rotation=!Rpy {rad: [0, 0, 0]}"],
            "initial_error.rotation.rad",
            "unknown key",
        ),
        (["initial_error.rotation=!Uniform {}"], "initial_error.rotation", "unknown tag"),
        (["controller.gain=[1, 2]"], "controller.gain", "must be a number"),
        (["=1"], "--set", "KEY=VALUE"),
    ],
)
def test_set_refuses_a_second_key_and_names_the_field(settings, field, part):
    with pytest.raises(ScenarioError) as info:
        _cli_load("paper-case1", *settings)
    assert_clean_error(info.value, "\n".join(settings))
    assert info.value.field == field and part in str(info.value), str(info.value)


def _raw(scenario) -> dict:
    from pydrake.common.yaml import yaml_dump_typed

    from drake_ibvs.scenarios.precheck import _load_raw

    return _load_raw(yaml_dump_typed(scenario))


def _leaves(value, prefix=""):
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _leaves(item, f"{prefix}.{key}" if prefix else str(key))
    else:
        yield prefix, value


def _changed_under(raw, key) -> str:
    """The part of the scenario that setting ``key`` may change: the key, or the optional
    section it creates from its defaults (``camera.sensor`` for ``camera.sensor.width``)."""
    node, parts = raw, key.split(".")
    for i, part in enumerate(parts[:-1]):
        if not isinstance(node, dict) or node.get(part) is None:
            return ".".join(parts[: i + 1])
        node = node[part]
    return key


SET_KEYS = sorted(
    {*_leaf_paths(Scenario), "initial_error.rotation", "desired.translation", "target.X_WO",
     "camera.sensor.width", "camera.bogus", "bogus", "controller..gain", ".gain", "a.b.c.d",
     "initial_error.rotation.deg", "scara.law", "measurement.seed"}
)  # fmt: skip
SET_TEXTS = [
    "null", "~", "", "{}", "!Rpy {deg: [10, 10, 15]}", "!AngleAxis {angle_deg: 30, axis: [0, 0, 1]}",
    "!Identity {}", "!Rpy {rad: [0, 0, 0]}", "!Uniform {min: 0, max: 1}",
    "{translation: [0, 0, 0.1]}", "{width: 1920, height: 1440}", "[0.1, 0, 0.5]",
    "{at_zero: 4, at_infinity: 0.4, slope_at_zero: 30}", "stereo", "mono_estimated",
    "scara_kinematic", "rendered", "1.0\nduration: 5", "2\r\ngain: 3", "0.5 # c", "--- 2", "- 1",
    "a: b", "%YAML 1.1", "{translation: [0, 0, 0.1]}\nduration: 9", "x\u2028gain: 9",
]  # fmt: skip


@st.composite
def set_cases(draw):
    """(scenario name, key, value text): hostile keys and texts, and plausible ones (the
    built-in's own value at a leaf, a number of it scaled), so that many are valid."""
    name = draw(st.sampled_from(["paper-case1", "paper-experiment"]))
    leaves = {
        path: value
        for path, value in _leaves(_raw(_builtin(name)))
        if not path.endswith("_tag") and "[" not in path
    }
    key = draw(st.sampled_from(SET_KEYS) | st.sampled_from(sorted(leaves)) | st.text(max_size=12))
    hostile = st.one_of(
        st.sampled_from(SPECIAL + SET_TEXTS),
        st.floats(allow_nan=True, allow_infinity=True).map(emit),
        st.integers(-(10**6), 10**6).map(str),
        st.text(max_size=16),
    )
    current = leaves.get(key)
    if isinstance(current, float) and draw(st.booleans()):
        return name, key, repr(current * draw(st.floats(0.5, 1.5)))
    if current is not None and draw(st.booleans()):
        return name, key, emit(current)
    return name, key, draw(hostile)


@pytest.mark.slow
@settings(max_examples=settings().max_examples * 3, suppress_health_check=[HealthCheck.too_slow])
@given(set_cases())
def test_fuzz_set_ends_in_one_changed_key_or_a_clean_error(case):
    """``--set KEY=VALUE`` with any key and any text: a clean one-line error naming ``--set`` or
    a field, or a valid scenario in which nothing but that key (or the optional section it
    creates) changed, which runs with finite output; a line break in the value is always
    refused."""
    name, key, text = case
    setting = f"{key}={text}"
    COUNTS["set examples"] += 1
    try:
        scenario = _cli_load(name, setting)
    except ScenarioError as e:
        assert_clean_error(e, setting)
        COUNTS["set clean errors"] += 1
        event("set: clean error")
        return
    assert re.search("[\n\r\x0b\x0c\x1c-\x1e\x85\u2028\u2029]", setting) is None, setting
    base, changed = _raw(_builtin(name)), _raw(scenario)
    allowed = _changed_under(base, key.strip())
    before = dict(_leaves(base))
    for path, value in _leaves(changed):
        if path != allowed and not path.startswith(allowed + "."):
            assert before.get(path, value) == value, (setting, path)
    COUNTS["set valid"] += 1
    event("set: valid")
    if name == "paper-case1" and COUNTS["set runs"] < (200 if THOROUGH else 5):
        from drake_ibvs.simulation import simulate

        COUNTS["set runs"] += 1
        assert all_finite(simulate(short_run(scenario)).summary())
