"""The pre-check: the YAML as Drake's loader reads it, checked before the typed load.

Refuses, naming the dotted field: a document over ``LIMITS.max_bytes``, YAML aliases and merge
keys, duplicate keys, nesting over 16 levels, unknown keys and tags, and values of the wrong type
for the schema, so that Drake's ``yaml_load_typed`` then reads only what it reads as intended.
"""

import dataclasses
import re
import typing

import yaml
from pydrake.common.schema import Transform

from drake_ibvs.errors import ScenarioError
from drake_ibvs.scenarios.messages import _child, _require, _short
from drake_ibvs.scenarios.schema import _optional_inner
from drake_ibvs.scenarios.validation import LIMITS, _is_number

# A number as YAML 1.2 (core schema) writes it. PyYAML (YAML 1.1), under Drake's ``yaml_load_typed``
# too, reads some of them (``16e-3``, ``1e3``) as strings; Drake then converts a string to a float
# with Python's ``float``, so the pre-check accepts exactly these strings and reads them the same way.
_YAML12_NUMBER = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?")
_ROTATION_TAGS = {"!Rpy": ("deg",), "!AngleAxis": ("angle_deg", "axis"), "!Identity": ()}
_MAX_DEPTH = 16  # the nesting of a scenario is at most 5 (desired.rotation.deg[0])


class _PrecheckLoader(yaml.SafeLoader):
    """Drake's loader (PyYAML's SafeLoader, tags kept as ``_tag``) that refuses aliases and deep
    nesting while composing, before anything is expanded."""

    def __init__(self, stream, field="scenario"):
        super().__init__(stream)
        self._depth = 0
        self._field = field

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise ScenarioError(
                self._field,
                f"line {mark.line + 1}: YAML aliases (*name) are not supported; write the values out",
            )
        self._depth += 1
        try:
            _require(
                self._depth <= _MAX_DEPTH,
                self._field,
                f"nested more than {_MAX_DEPTH} levels deep",
            )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _tagged_mapping(loader, tag, node):
    """As Drake's loader: a tagged mapping is a dict with its tag under ``_tag``."""
    result = loader.construct_mapping(node)
    result.update({"_tag": tag})
    return result


_PrecheckLoader.add_multi_constructor("", _tagged_mapping)


def _check_keys(node, path):
    """Refuses duplicate keys and merge keys (``<<``) anywhere, naming the dotted path."""
    if isinstance(node, yaml.MappingNode):
        seen = set()
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else "?"
            child = _child(path, key)
            _require(
                key_node.tag != "tag:yaml.org,2002:merge",
                child,
                "merge keys (<<) are not supported; write the values out",
            )
            identity = (key_node.tag, key) if isinstance(key_node, yaml.ScalarNode) else None
            _require(
                identity is None or identity not in seen,
                child,
                f"duplicate key (line {key_node.start_mark.line + 1}; a key may appear once)",
            )
            seen.add(identity)
            _check_keys(value_node, child)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_keys(item, f"{path}[{i}]")


def _load_raw(text, field="scenario"):
    """The untyped YAML data of ``text``, as Drake's loader reads it; None for an empty document."""
    size = len(text.encode("utf-8", errors="surrogatepass"))
    _require(
        size <= LIMITS.max_bytes,
        field,
        f"the document is {size} bytes, above the cap of {LIMITS.max_bytes} bytes "
        "(drake_ibvs.scenarios.LIMITS.max_bytes)",
    )
    loader = None
    try:
        loader = _PrecheckLoader(text, field)  # refuses non-printable characters
        node = loader.get_single_node()
        if node is None:
            return None
        _check_keys(node, "" if field == "scenario" else field)
        return loader.construct_document(node)
    except ScenarioError:
        raise
    except Exception as e:  # the YAML parser's own errors, whatever their class
        message = _short(" ".join(str(e).split()), 200)
        raise ScenarioError(field, "not valid YAML: " + message) from None
    finally:
        if loader is not None:
            loader.dispose()


def _yaml_number(value, field):
    """Checks a raw YAML value for a float field; returns it as Drake's loader reads it."""
    if isinstance(value, str) and _YAML12_NUMBER.fullmatch(value):
        return float(value)  # as Drake's loader: float(str)
    _require(_is_number(value), field, f"must be a number (got {_short(value)})")
    try:
        return float(value)
    except OverflowError:
        raise ScenarioError(field, f"must be a finite number (got {_short(value)})") from None


def _check_shape(value, schema, field):
    """Checks a raw YAML value against the schema's types, so errors name the field."""
    schema, optional = _optional_inner(schema)
    if optional and value is None:
        return
    origin = typing.get_origin(schema)
    name = field or "scenario"
    if dataclasses.is_dataclass(schema):
        if field == "":
            _require(isinstance(value, dict), "scenario", "must be a mapping of sections")
        _require(isinstance(value, dict), field, f"must be a mapping (got {_short(value)})")
        _require("_tag" not in value, name, f"unexpected tag {_short(value.get('_tag'))}")
        known = {f.name: f.type for f in dataclasses.fields(schema)}
        for key, item in value.items():
            child = _child(field, key)
            _require(
                isinstance(key, str), child, f"keys must be strings (known: {', '.join(known)})"
            )
            _require(key in known, child, f"unknown key (known: {', '.join(known)})")
            _check_shape(item, known[key], child)
    elif schema is Transform:
        _require(
            isinstance(value, dict) and "_tag" not in value,
            field,
            "must be a mapping with translation and rotation",
        )
        for key in value:
            _require(
                key in ("translation", "rotation"),
                _child(field, key),
                "unknown key (known: translation, rotation)",
            )
        translation = value.get("translation", [0.0, 0.0, 0.0])
        _require(
            isinstance(translation, list) and len(translation) == 3,
            f"{field}.translation",
            f"must be [x, y, z] in metres (got {_short(translation)})",
        )
        for i, x in enumerate(translation):
            _yaml_number(x, f"{field}.translation[{i}]")
        rotation = value.get("rotation", {})
        _require(
            isinstance(rotation, dict),
            f"{field}.rotation",
            "must be !Rpy {deg: [r, p, y]} or !AngleAxis {angle_deg: a, axis: [x, y, z]}",
        )
        tag = rotation.get("_tag", "!Identity")
        _require(
            tag in _ROTATION_TAGS,
            f"{field}.rotation",
            f"unknown tag {_short(tag)} (known: !Rpy, !AngleAxis; a random rotation is refused)",
        )
        known = _ROTATION_TAGS[tag]
        for key in rotation:
            if key != "_tag":
                _require(
                    key in known,
                    _child(f"{field}.rotation", key),
                    f"unknown key in {tag} (known: {', '.join(known) or 'none'})",
                )
        for key in ("deg", "axis"):
            if key in rotation:
                angles = rotation[key]
                _require(
                    isinstance(angles, list) and len(angles) == 3,
                    f"{field}.rotation.{key}",
                    f"must be three numbers (got {_short(angles)})",
                )
                for i, x in enumerate(angles):
                    _yaml_number(x, f"{field}.rotation.{key}[{i}]")
        if "angle_deg" in rotation:
            _yaml_number(rotation["angle_deg"], f"{field}.rotation.angle_deg")
    elif origin is list:
        _require(isinstance(value, list), field, f"must be a list (got {_short(value)})")
        (item_schema,) = typing.get_args(schema)
        for i, item in enumerate(value):
            _check_shape(item, item_schema, f"{field}[{i}]")
    elif schema is bool:
        _require(isinstance(value, bool), field, f"must be true or false (got {_short(value)})")
    elif schema is float:
        _yaml_number(value, field)
    elif schema is int:
        _require(
            isinstance(value, int) and not isinstance(value, bool),
            field,
            f"must be an integer (got {_short(value)})",
        )
    elif schema is str:
        _require(isinstance(value, str), field, f"must be a string (got {_short(value)})")
