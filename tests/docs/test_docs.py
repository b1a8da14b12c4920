"""The documentation's generated references cannot drift from the code: the scenario reference
lists every field of the schema with the range the validator enforces, the status table every
status, and the whole site builds with warnings as errors (``docs/``, ``bash scripts/docs.sh``)."""

import dataclasses
import importlib.util
import re
import subprocess
import sys
import typing
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"

pytest.importorskip(
    "sphinx",
    reason="the docs extra is not installed (pip install -e '.[docs]', or bash scripts/docs.sh)",
)
pytest.importorskip("myst_parser", reason="the docs extra is not installed (myst-parser)")


def _generator():
    """``docs/_ext/ibvs_reference.py``, the extension that writes the generated pages."""
    spec = importlib.util.spec_from_file_location(
        "ibvs_reference", DOCS / "_ext" / "ibvs_reference.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _schema_fields(cls, prefix=""):
    """Every dotted field of a schema dataclass, sections included, walked here independently of
    the generator."""
    out = []
    for field in dataclasses.fields(cls):
        path = prefix + field.name
        out.append(path)
        args = [a for a in typing.get_args(field.type) if a is not type(None)]
        inner = args[0] if args and type(None) in typing.get_args(field.type) else field.type
        if dataclasses.is_dataclass(inner):
            out += _schema_fields(inner, path + ".")
    return out


def _rows(table: str) -> dict:
    """{dotted field: its table row} of the generated Markdown table."""
    rows = {}
    for line in table.splitlines():
        found = re.match(r"\| \**`([^`]+)`\** \|", line)
        if found:
            rows[found.group(1)] = line
    return rows


def _numbers(x) -> set:
    """The ways the reference may write a range's end: 1e-06 or 0.000001, 20000, ..."""
    return {str(x), f"{x:g}"}


def test_the_scenario_reference_lists_every_field_with_its_range():
    from drake_ibvs.conventions import ArmLaw, GainArgument, JacobianKind, Robot, Vision
    from drake_ibvs.scenarios import RANGES, Scenario

    rows = _rows(_generator().scenario_reference())
    fields = _schema_fields(Scenario)
    assert [path for path in fields if path not in rows] == []
    assert [path for path in rows if path not in fields] == []
    for path, (low, high, unit) in RANGES.items():
        if path not in rows:  # the ranges every pose shares: their own table
            continue
        cells = [cell.strip() for cell in re.split(r"(?<!\\)\|", rows[path])]
        low_ok = any(text in cells[5] for text in _numbers(low))
        high_ok = any(text in cells[5] for text in _numbers(high))
        assert low_ok and high_ok, (path, cells[5], (low, high))
        assert cells[4] == unit, (path, cells[4], unit)
    choices = {
        "controller.jacobian": JacobianKind,
        "robot": Robot,
        "vision": Vision,
        "scara.law": ArmLaw,
        "controller.adaptive_gain.argument": GainArgument,
    }
    for path, enum in choices.items():
        for member in enum:
            assert f"{member.value} \\|" in rows[path] or f"\\| {member.value}" in rows[path], (
                path,
                member,
            )


def test_the_open_ends_are_the_validators():
    """``(0, 1)`` where the validator refuses both ends, ``[0, 1)`` where it accepts 0 only."""
    rows = _rows(_generator().scenario_reference())
    assert "| (0, 1) |" in rows["convergence_tolerance"]
    assert "| (0, 1) |" in rows["extraction.threshold"]
    assert "| [0, 1) |" in rows["measurement.dropout_probability"]
    assert "| (1, 1e+06] |" in rows["divergence_ratio"]
    assert "| [0.0001, 1] |" in rows["camera.focal_length"]


def test_the_pose_ranges_and_the_caps_are_listed():
    from drake_ibvs.scenarios import LIMITS, RANGES

    text = _generator().scenario_limits()
    for key in RANGES:
        if key.split(".")[0] in ("translation", "rotation"):
            assert f"`{key}`" in text, key
    for field in dataclasses.fields(LIMITS):
        assert f"`LIMITS.{field.name}` | {getattr(LIMITS, field.name)} |" in text, field.name


def test_every_status_has_a_meaning():
    from drake_ibvs.conventions import Status

    table, problems = _generator().statuses()
    assert problems == []
    for status in Status:
        assert f"| {int(status)} | `{status.label}` |" in table


def test_every_module_is_on_an_api_page():
    modules = [name for names in _generator().api_modules().values() for name in names]
    assert len(modules) == len(set(modules))
    files = {
        ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        for p in (ROOT / "drake_ibvs").rglob("*.py")
    }
    # The package itself heads the first page (its docstring; its names are the modules' own).
    assert files - set(modules) == {"drake_ibvs", "drake_ibvs.__main__"}
    assert ".. automodule:: drake_ibvs\n" in _generator().api_page("api_core", "", [])


@pytest.mark.slow
def test_the_site_builds_without_warnings_and_lists_every_field(tmp_path):
    """The HTML build (warnings as errors) renders every schema field into the scenario page."""
    from drake_ibvs.scenarios import Scenario

    out = tmp_path / "html"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphinx",
            "-W",
            "--keep-going",
            "-q",
            "-b",
            "html",
            str(DOCS),
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=900,
        env={**__import__("os").environ, "MPLBACKEND": "Agg"},
    )
    assert done.returncode == 0, done.stdout + done.stderr
    page = (out / "reference" / "scenarios.html").read_text()
    missing = [path for path in _schema_fields(Scenario) if f"{path}</span>" not in page]
    assert missing == []
