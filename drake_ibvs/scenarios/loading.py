"""Loading a scenario: from a built-in name, a file or YAML text (the pre-check, Drake's typed
load, then ``validate``), and changing one by dotted field (``Scenario.with_overrides``)."""

import dataclasses
import os
import re
import typing
from pathlib import Path

import yaml
from pydrake.common.schema import Rotation, Transform
from pydrake.common.yaml import yaml_load_typed

from drake_ibvs.errors import ScenarioError
from drake_ibvs.paths import SCENARIOS_DIR
from drake_ibvs.scenarios.messages import _child, _require, _short
from drake_ibvs.scenarios.precheck import _check_shape, _load_raw, _yaml_number
from drake_ibvs.scenarios.schema import Scenario, _optional_inner
from drake_ibvs.scenarios.validation import LIMITS, validate

# ---- overrides: one dotted field set to a Python value or to YAML text ---------------------------


def _override(obj, keys, value, path, prefix):
    """``obj`` (a dataclass or a Transform) with the field ``keys`` set to ``value``."""
    key, rest = keys[0], keys[1:]
    field = _child(prefix, key)  # a key that is not plain text is quoted (printable)
    if isinstance(obj, Transform):
        known = {"translation": list[float], "rotation": Rotation}
        _require(key in known and not rest, field, "unknown key (known: translation, rotation)")
        translation, rotation = obj.translation, obj.rotation
        if key == "translation":
            translation = _decoded(value, list[float], field)
            _require(
                len(translation) == 3, field, f"must be [x, y, z] in metres (got {_short(value)})"
            )
        else:
            rotation = _decoded(value, Rotation, field)
        return Transform(translation=translation, rotation=rotation)
    _require(dataclasses.is_dataclass(obj), prefix, "has no fields to set")
    types_ = {f.name: f.type for f in dataclasses.fields(obj)}
    _require(key in types_, field, f"unknown key (known: {', '.join(types_)})")
    schema = types_[key]
    if not rest:
        return dataclasses.replace(obj, **{key: _decoded(value, schema, field)})
    current = getattr(obj, key)
    if current is None:  # an absent optional section: start from its defaults
        current = _optional_inner(schema)[0]()
    return dataclasses.replace(obj, **{key: _override(current, rest, value, path, field)})


# A line break of any kind YAML (or Python) knows: a scalar's text is one line.
_LINE_BREAK = re.compile("[\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]")


def _decoded(value, schema, field):
    """A value for a field of type ``schema``: checked, and parsed when given as YAML text.

    The text is one YAML document holding one value (never ``key: value``, so no second key can
    ride along): a scalar's text must be one line; a section's (a mapping, a pose, a rotation)
    may be a block. ``null`` removes an optional section (``camera.sensor``); a rotation takes
    the tagged form of the files (``!Rpy {deg: [10, 10, 15]}``, ``!AngleAxis {...}``).
    """
    inner, optional = _optional_inner(schema)
    structured = dataclasses.is_dataclass(inner) or inner in (Transform, Rotation)
    if dataclasses.is_dataclass(inner):
        if isinstance(value, inner):
            return value
        if isinstance(value, dict):  # a section as a Python dict: checked as its YAML text
            value = yaml.safe_dump(value, default_flow_style=True).strip()
    if isinstance(value, str) and inner is not str:
        if not structured:
            _require(
                _LINE_BREAK.search(value) is None,
                field,
                f"must be one value on one line (got {_short(value)})",
            )
        raw = _load_raw(value, field)
        if raw is None and structured:
            _require(
                optional,
                field,
                "cannot be removed (it is not an optional section; set its keys instead)",
            )
            return None
        if not structured:
            value = raw
        elif inner is Rotation:
            _check_shape({"rotation": raw}, Transform, field.rpartition(".")[0] or field)
            return _typed(Transform, "rotation:\n" + _indented(value), field).rotation
        else:
            _check_shape(raw, inner, field)
            return _typed(inner, value, field)
    if structured:
        if value is None:
            _require(
                optional,
                field,
                "cannot be removed (it is not an optional section; set its keys instead)",
            )
            return None
        _require(isinstance(value, inner), field, f"must be YAML text or a {inner.__name__}")
        return value
    _check_shape(value, schema, field)
    return _as_floats(value, schema, field)


def _indented(text: str) -> str:
    """``text`` indented by two spaces, each line (a value nested under a key)."""
    return "".join("  " + line for line in text.splitlines(keepends=True))


def _typed(schema, text, field):
    """``yaml_load_typed(schema, text)``, its errors (which the pre-check should have caught
    already) as one line naming the field."""
    try:
        return yaml_load_typed(schema=schema, data=text)
    except Exception as e:  # noqa: BLE001 (Drake's loader raises RuntimeError and others)
        raise ScenarioError(field, _short(" ".join(str(e).split()), 200)) from None


def _as_floats(value, schema, field):
    """A checked raw value with its float leaves read as Drake's loader reads them."""
    schema, optional = _optional_inner(schema)
    if optional and value is None:
        return None
    if schema is float:
        return _yaml_number(value, field)
    if typing.get_origin(schema) is list:
        (item,) = typing.get_args(schema)
        return [_as_floats(x, item, f"{field}[{i}]") for i, x in enumerate(value)]
    return value


# ---- built-in names, files and text --------------------------------------------------------------


def builtin_scenarios() -> list[str]:
    """The names of the scenarios shipped in ``models/scenarios`` (``drake_ibvs/models`` installed)."""
    return sorted(
        p.name.removesuffix(".scenario.yaml") for p in SCENARIOS_DIR.glob("*.scenario.yaml")
    )


def load_scenario(name_or_path: str, *, max_steps: int | None = None) -> Scenario:
    """A validated scenario from a built-in name (``paper-case1``) or a YAML file path.

    The file is read as bytes and decoded as strict UTF-8; ``max_steps`` lifts the step caps
    (see ``Limits``).

    Raises:
        ScenarioError: unknown name, unreadable file (a name the file system refuses: too long, a
            NUL), a key the schema does not know, a value of the wrong type or out of range; the
            message starts with the offending field.
        TypeError: ``name_or_path`` is not a ``str`` or ``os.PathLike`` (``name_or_path`` named).
    """
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise TypeError(f"name_or_path must be a str or a path (got {type(name_or_path).__name__})")
    try:
        return _load_scenario(Path(name_or_path), name_or_path, max_steps)
    except OSError as e:
        reason = e.strerror or " ".join(str(e).split()) or type(e).__name__
        raise ScenarioError(
            "scenario", f"cannot read {_short(str(name_or_path))}: {reason}"
        ) from None
    except ValueError as e:
        if isinstance(e, ScenarioError):
            raise
        raise ScenarioError("scenario", f"cannot read {_short(str(name_or_path))}: {e}") from None


def _load_scenario(path: Path, name_or_path, max_steps) -> Scenario:
    if not path.is_file() and not SCENARIOS_DIR.is_dir():
        raise ScenarioError(
            "scenario",
            f"the built-in scenarios are not at {SCENARIOS_DIR}: this drake-ibvs install lacks "
            "its package data (drake_ibvs/models); reinstall it (`pip install drake-ibvs` or a "
            "wheel, or `pip install -e .` in a clone)",
        )
    if not path.is_file():
        builtin = SCENARIOS_DIR / f"{name_or_path}.scenario.yaml"
        if not builtin.is_file():
            raise ScenarioError(
                "scenario",
                f"no file or built-in scenario named {_short(name_or_path)} "
                f"(built-in: {', '.join(builtin_scenarios())})",
            )
        path = builtin
    size = path.stat().st_size
    _require(
        size <= LIMITS.max_bytes,
        "scenario",
        f"the file is {size} bytes, above the cap of {LIMITS.max_bytes} bytes "
        "(drake_ibvs.scenarios.LIMITS.max_bytes)",
    )
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ScenarioError("scenario", f"cannot read {path}: {e.strerror or e}") from None
    default_name = path.name.removesuffix(".scenario.yaml").removesuffix(".yaml")
    return parse_scenario(data, default_name=default_name, max_steps=max_steps)


def _decode_text(data) -> str:
    if isinstance(data, (bytes, bytearray, memoryview)):
        try:
            return bytes(data).decode("utf-8", errors="strict")
        except UnicodeDecodeError:
            raise ScenarioError("scenario", "not UTF-8 text") from None
    _require(isinstance(data, str), "scenario", f"must be text (got {type(data).__name__})")
    return data


def parse_scenario(
    text: str | bytes, default_name: str = "custom", *, max_steps: int | None = None
) -> Scenario:
    """A validated scenario from YAML text, or bytes in UTF-8 (see ``load_scenario``).

    The text is checked before Drake's loader reads it: at most ``LIMITS.max_bytes``, no YAML
    aliases, no duplicate keys, every key known and every value of its field's type; then the
    scenario is validated (``validate``). ``default_name`` (made safe) names a scenario that has
    no ``name``.
    """
    text = _decode_text(text)
    raw = _load_raw(text)
    _require(raw is not None, "scenario", "the file is empty")
    _check_shape(raw, Scenario, "")
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text)
    except Exception as e:  # the pre-check should have named the field already
        raise ScenarioError("scenario", _short(" ".join(str(e).split()), 200)) from None
    if "name" not in raw:
        scenario.name = _safe_name(default_name)
    validate(scenario, max_steps=max_steps)
    return scenario


def _safe_name(name):
    """``name`` reduced to the characters a ``name`` may have (for a default from a file name)."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", str(name)).lstrip(".")[:100]
    return safe or "custom"
