"""How a ``ScenarioError`` names its field and quotes a value: dotted paths (a key that is not
plain text quoted), values shown in at most a few items, never a whole large value."""

import re

import numpy as np

from drake_ibvs.errors import ScenarioError


def _require(condition, field, message):
    if not condition:
        raise ScenarioError(field, message)


def _short(value, limit=80):
    """``repr(value)`` (or a str as is), at most ``limit`` characters, built from at most a few
    items of a collection (never the repr of a whole large value)."""
    text = value[: limit + 1] if isinstance(value, str) and limit > 80 else _brief(value, limit)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _brief(value, limit, depth=0):
    if isinstance(value, np.ndarray):
        value = value.reshape(-1)[:9].tolist() if value.size > 8 else value.tolist()
    if isinstance(value, (list, tuple)):
        if depth > 2:
            return "[...]"
        items = [_brief(v, limit, depth + 1) for v in value[:8]]
        return "[" + ", ".join(items + (["..."] if len(value) > 8 else [])) + "]"
    if isinstance(value, dict):
        return "{...}" if value else "{}"
    if isinstance(value, str):
        return repr(value[: limit + 1])
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**30:
        return f"{str(value)[:limit]}..."
    return repr(value)


def _short_field(field):
    return field if len(field) <= 100 else field[:97] + "..."


_PLAIN_KEY = re.compile(r"[A-Za-z0-9_<>+-][A-Za-z0-9_<>+-]{0,59}")


def _child(field, key):
    """The dotted path of ``key`` in ``field``; a key that is not plain text is quoted."""
    if key is None:
        text = "null"
    elif isinstance(key, (int, float)) and not isinstance(key, bool):
        text = str(key)
    else:
        text = key if isinstance(key, str) and _PLAIN_KEY.fullmatch(key) else _short(key, 40)
    return _short_field(f"{field}.{text}" if field else text)
