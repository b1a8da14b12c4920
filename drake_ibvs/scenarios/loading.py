"""Loading a scenario: from a built-in name, a file or YAML text (the pre-check, Drake's typed
load, then ``validate``)."""

import os
import re
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from drake_ibvs.errors import ScenarioError
from drake_ibvs.paths import SCENARIOS_DIR
from drake_ibvs.scenarios.messages import _require, _short
from drake_ibvs.scenarios.precheck import _check_shape, _load_raw
from drake_ibvs.scenarios.scenario import Scenario, validate
from drake_ibvs.scenarios.validation import LIMITS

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
    # A FIFO, a socket or a device is never opened (a FIFO would block). A folder is not
    # refused: one named like a built-in scenario (a run's output folder) leaves the name to it.
    if path.exists() and not path.is_file() and not path.is_dir():
        raise ScenarioError(
            "scenario",
            f"{_short(str(name_or_path))} is not a regular file (a scenario is a YAML file or a "
            f"built-in name: {', '.join(builtin_scenarios())})",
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
