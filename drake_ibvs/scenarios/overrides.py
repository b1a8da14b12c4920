"""Overrides: one dotted field of a scenario set to a Python value or to YAML text, checked as
the loader checks a file (``Scenario.with_overrides``, ``drake-ibvs ... --set key=value``)."""

import dataclasses
import re
import typing

import yaml
from pydrake.common.schema import Rotation, Transform
from pydrake.common.yaml import yaml_load_typed

from drake_ibvs.errors import ScenarioError
from drake_ibvs.scenarios.messages import _child, _require, _short
from drake_ibvs.scenarios.precheck import _check_shape, _load_raw, _yaml_number
from drake_ibvs.scenarios.schema import _optional_inner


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
