"""Reference pages generated from the code at build time, so that they cannot drift.

- ``scenario_fields.md``: every field of the scenario schema (the dataclasses under
  ``drake_ibvs.scenarios.Scenario``), with its type, default, unit, the range the validator
  enforces and the field's own comment in the source. The range is the validator's: each
  numeric field is set to a value outside every range (NaN, or a large negative integer) on a
  scenario where that field is checked, and the interval is read from the ``ScenarioError`` the
  validator raises (brackets included: ``(0, 1)`` is open). The table ``RANGES`` supplies the
  interval where no probe applies; its trailing comments add the side conditions. The choices of
  a text field are read the same way ("must be one of ...").
- ``scenario_limits.md``: the caps of ``drake_ibvs.scenarios.LIMITS`` and the ranges of every pose.
- ``statuses.md``: every member of ``drake_ibvs.conventions.Status`` (code, label), with its
  meaning from ``STATUS_MEANINGS`` below; a status without a meaning, or a meaning without a
  status, is a build warning (an error under ``-W``).
- ``api_*.md``: one API page per layer, listing every module found in the package (``pkgutil``),
  so a module added or split appears without editing the docs.

Used by ``docs/conf.py`` (the ``builder-inited`` event) and by ``tests/docs/test_docs.py`` (the
functions ``scenario_fields`` and ``scenario_reference``), without Sphinx for the latter.
"""

import ast
import dataclasses
import inspect
import io
import math
import pkgutil
import re
import textwrap
import tokenize
import typing
from pathlib import Path

# ---- the scenario schema ----------------------------------------------------------------------


@dataclasses.dataclass
class FieldRow:
    """One field of the scenario schema, as the reference lists it."""

    path: str  # dotted, as in --set and with_overrides
    type: str  # the annotation, as written in the source
    default: str  # YAML-like text
    unit: str
    range: str  # what the validator accepts, e.g. "[0.0001, 1] m" or "stereo | mono_desired"
    note: str  # side conditions from RANGES' comments
    description: str  # the field's comments in the source
    section: bool = False  # a nested section (its fields follow)


def _comments_by_field(cls) -> dict:
    """{field name: its comment text} for a dataclass: the comment lines just above the field and
    the comment at the end of its line(s), joined."""
    lines, _ = inspect.getsourcelines(cls)
    source = textwrap.dedent("".join(lines))
    tree = ast.parse(source)
    body = tree.body[0].body
    source_lines = source.splitlines()
    inline = {}
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            inline.setdefault(token.start[0], []).append(token.string.lstrip("#").strip())
    out = {}
    for node in body:
        if not isinstance(node, ast.AnnAssign) or not isinstance(node.target, ast.Name):
            continue
        above = []
        line = node.lineno - 1  # 1-based line above
        while line >= 1 and source_lines[line - 1].strip().startswith("#"):
            above.insert(0, source_lines[line - 1].strip().lstrip("#").strip())
            line -= 1
        after = []
        for number in range(node.lineno, (node.end_lineno or node.lineno) + 1):
            if not source_lines[number - 1].strip().startswith("#"):
                after += inline.get(number, [])
        out[node.target.id] = (" ".join(above + after), ast.unparse(node.annotation))
    return out


def _ranges_comments(module) -> dict:
    """{RANGES key: the comment on its line in the source}."""
    source = inspect.getsource(module)
    tree = ast.parse(source)
    comments = {}
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            comments[token.start[0]] = token.string.lstrip("#").strip()
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Assign):
            targets = [t.id for t in node.targets if isinstance(t, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            targets = [node.target.id]
        if "RANGES" in targets and isinstance(node.value, ast.Dict):
            return {
                key.value: comments.get(key.lineno, "")
                for key in node.value.keys
                if isinstance(key, ast.Constant)
            }
    return {}


def _ranges_notes(scenarios) -> dict:
    """``_ranges_comments`` of the module whose source defines ``RANGES``: ``drake_ibvs.scenarios``,
    or, should it re-export the table, the loaded ``drake_ibvs`` module that holds it."""
    import sys

    notes = _ranges_comments(scenarios)
    for name in sorted(m for m in sys.modules if m.startswith("drake_ibvs.")):
        if notes:
            break
        module = sys.modules[name]
        if getattr(module, "RANGES", None) is scenarios.RANGES:
            try:
                notes = _ranges_comments(module)
            except (OSError, TypeError):
                continue
    return notes


def _inner(annotation):
    """(the type inside an Optional, whether it was optional)."""
    args = typing.get_args(annotation)
    if type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return (rest[0] if len(rest) == 1 else annotation), True
    return annotation, False


def _yaml(value) -> str:
    from pydrake.common.schema import Rotation, Transform

    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return value if value else '""'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if hasattr(value, "tolist"):
        return _yaml(value.tolist())
    if isinstance(value, Transform):
        parts = [f"translation: {_yaml([float(x) for x in value.translation])}"]
        rotation = value.rotation.value
        if isinstance(rotation, Rotation.Rpy):
            parts.append(f"rotation: !Rpy {{deg: {_yaml([float(x) for x in rotation.deg])}}}")
        elif isinstance(rotation, Rotation.AngleAxis):
            parts.append(f"rotation: !AngleAxis {{angle_deg: {rotation.angle_deg:g}, ...}}")
        return "{" + ", ".join(parts) + "}"
    return repr(value)


def _number_text(x) -> str:
    if isinstance(x, int) and not isinstance(x, bool):
        return str(x)
    return f"{x:g}"


_SENSOR = {"camera.sensor.width": 1920, "camera.sensor.height": 1440}


def _probe_scenarios():
    """Scenarios on which each group of fields is validated (a field of an optional section is
    checked only when the section is there, the SCARA's only for a SCARA, ...)."""
    return [
        {},
        {**_SENSOR, "measurement.quantize": True},
        {"robot": "scara_kinematic"},
        {"vision": "rendered", **_SENSOR},
        {"controller.adaptive_gain.at_zero": 4.0},
        {"calibration.focal_length": 0.016, "calibration.baseline": 0.13},
    ]


def _bad_value(path, inner):
    """A value of ``path`` that every range refuses."""
    special = {
        "name": "",
        "description": "\x00",
        "target.points": [[0.0, 0.0, 0.0]],
        "camera.sensor.principal_point": [1e12, 1e12],
    }
    if path in special:
        return special[path]
    if inner is str:
        return "__not_a_choice__"
    if inner is int:
        return -(10**12)
    if inner is float:
        return math.nan
    return None


def _probe(Scenario, ScenarioError, path, bad):
    """What the validator says of ``bad`` as the value of ``path``: ("interval", "[0, 1)"),
    ("choices", "a | b"), ("rule", "must be ..."), or None when no probe reaches the field."""
    for base in _probe_scenarios():
        try:
            Scenario().with_overrides({**base, path: bad})
        except ScenarioError as error:
            if error.field != path:
                continue
            message = str(error)[len(path) + 2 :]
            found = re.match(r"must be a finite number in (.*?) \(got", message)
            if found:
                return "interval", found.group(1)
            found = re.match(r"must be one of (.*?) \(got", message)
            if found:
                return "choices", " | ".join(c.strip() for c in found.group(1).split(","))
            rule = re.sub(r"\s*\(got .*$", "", message)
            return "rule", re.sub(r"; got .*$", ")", rule)
        except Exception:  # noqa: BLE001 - a probe that cannot run says nothing
            continue
    return None


def scenario_fields() -> list:
    """Every field of the scenario schema, depth first, as ``FieldRow``s."""
    from pydrake.common.schema import Transform

    from drake_ibvs import scenarios

    ranges = scenarios.RANGES
    notes = _ranges_notes(scenarios)
    rows = []

    def walk(cls, prefix, instance):
        comments = _comments_by_field(cls)
        for field in dataclasses.fields(cls):
            path = f"{prefix}{field.name}"
            description, annotation = comments.get(field.name, ("", str(field.type)))
            value = getattr(instance, field.name)
            inner, optional = _inner(field.type)
            if dataclasses.is_dataclass(inner):
                doc = inspect.getdoc(inner) or ""
                text = " ".join(doc.split("\n\n")[0].split())
                rows.append(
                    FieldRow(
                        path,
                        annotation,
                        "null (absent)" if value is None else "section",
                        "",
                        "",
                        "",
                        " ".join(part for part in (description, text) if part),
                        section=True,
                    )
                )
                walk(inner, path + ".", value if value is not None else inner())
                continue
            unit, interval, note = "", "", ""
            probed = None
            bad = _bad_value(path, inner)
            if bad is not None:
                probed = _probe(scenarios.Scenario, scenarios.ScenarioError, path, bad)
            if path in ranges:
                low, high, unit = ranges[path]
                note = notes.get(path, "")
                brackets = "[]"
                if probed and probed[0] == "interval":
                    text = probed[1]
                    brackets = text[0] + max((text.rfind(c), c) for c in ")]")[1]
                elif re.fullmatch(r"[\(\[][^\]\)]*[\)\]]", note):
                    brackets = note[0] + note[-1]
                if re.fullmatch(r"[\(\[][^\]\)]*[\)\]]", note):
                    note = ""  # the interval itself
                interval = f"{brackets[0]}{_number_text(low)}, {_number_text(high)}{brackets[1]}"
            elif probed:
                interval = probed[1]
            elif inner is bool:
                interval = "true or false"
            if inner is Transform:
                unit = "m, deg"
                interval = "pose (see the pose ranges)"
            rows.append(FieldRow(path, annotation, _yaml(value), unit, interval, note, description))

    walk(scenarios.Scenario, "", scenarios.Scenario())
    return rows


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _code(text: str) -> str:
    return f"`{text}`" if text else ""


def scenario_reference() -> str:
    """The field table of the scenario reference (Markdown)."""
    lines = [
        "| field | type | default | unit | range | description |",
        "|---|---|---|---|---|---|",
    ]
    for row in scenario_fields():
        if row.section:
            lines.append(
                f"| **`{row.path}`** | {_code(_cell(row.type))} | {_cell(row.default)} | | section | "
                f"{_cell(row.description)} |"
            )
            continue
        interval = _cell(row.range)
        if row.note:
            interval = f"{interval}; {_cell(row.note)}" if interval else _cell(row.note)
        lines.append(
            f"| `{row.path}` | {_code(_cell(row.type))} | {_code(_cell(row.default))} | {row.unit} | "
            f"{interval} | {_cell(row.description)} |"
        )
    return "\n".join(lines) + "\n"


def scenario_limits() -> str:
    """The caps on one scenario's work and the ranges shared by every pose (Markdown)."""
    from drake_ibvs import scenarios

    lines = ["| cap | value | meaning |", "|---|---|---|"]
    comments = _comments_by_field(type(scenarios.LIMITS))
    for field in dataclasses.fields(scenarios.LIMITS):
        value = getattr(scenarios.LIMITS, field.name)
        comment = comments.get(field.name, ("", ""))[0]
        lines.append(f"| `LIMITS.{field.name}` | {value} | {_cell(comment)} |")
    for name in ("MAX_POINTS", "MAX_GAIN_TIMES_PERIOD"):
        if hasattr(scenarios, name):
            lines.append(f"| `{name}` | {_number_text(getattr(scenarios, name))} | |")
    lines += ["", "| every pose's | range | note |", "|---|---|---|"]
    notes = _ranges_notes(scenarios)
    for key, (low, high, unit) in scenarios.RANGES.items():
        if key.split(".")[0] in ("translation", "rotation"):
            text = f"[{_number_text(low)}, {_number_text(high)}] {unit}".rstrip()
            lines.append(f"| `{key}` | {text} | {_cell(notes.get(key, ''))} |")
    return "\n".join(lines) + "\n"


# ---- statuses ---------------------------------------------------------------------------------

# The meaning of each status (``drake_ibvs.conventions.Status``); the code and the label come
# from the enum. The rule itself is ``drake_ibvs.outcome.classify``.
STATUS_MEANINGS = {
    "running": "Internal: no failure so far (the loop's status while it runs). Never a final "
    "status.",
    "converged": "The error reached `convergence_tolerance` (default 1e-6) times its initial "
    "value, or the floor: round-off for exact geometric features, a tenth of a pixel per "
    "coordinate for rendered ones (a start at the goal). `time_to_tolerance` is the first time it "
    "did. With a `measurement` model (noise, rounding, dropped frames) the floor is "
    "3 sigma sqrt(nf), three times the measurement error's expected norm, and the run converges "
    "at the first sample from which its error *stays* at or below the threshold to the end of "
    "the run.",
    "converging": "At the end of the run, still on its way: the contraction rate (least-squares "
    "slope of log error against time) over the last quarter of the run, and over the last "
    "eighth, are both at most -0.01 /s; `time_to_tolerance` is extrapolated at that rate.",
    "stalled": "At the end of the run, no steady progress (a rate slower than -0.01 /s, or "
    "rising).",
    "infeasible_start": "The start is already behind the camera, out of a finite sensor's view, "
    "or with a non-positive disparity (or, in sweeps, out of the SCARA's reach): the loop stops at "
    "sample 0. Sweeps never run it and leave it out of basin fractions; `failure_reason` says "
    "which point.",
    "diverged": "The error grew above `divergence_ratio` (default 100) times the initial one (the "
    "loop stops), or ended above the initial one.",
    "point_behind_camera": "A target point nearer than `camera.min_depth` (default 1 mm) along "
    "the optical axis (the loop stops).",
    "feature_out_of_view": "With a finite sensor, a feature left either image (the loop stops).",
    "singular_jacobian": "sigma_min / sigma_max of the Jacobian below "
    "`controller.rank_tolerance` (the loop stops; the Jacobian is never inverted).",
    "invalid_disparity": "A stereo disparity Lx - Rx at or below zero (the loop stops).",
    "joint_limit": "SCARA: did not converge, and a joint was stopped at a position limit on the "
    "way.",
    "unreachable": "SCARA: the goal needs a roll or pitch of the head (or is out of reach); the "
    "loop runs and ends at the best pose the arm can reach.",
    "arm_singularity": "SCARA: the arm's Jacobian lost rank (elbow stretched or folded; the loop "
    "stops).",
    "feature_lost": "Rendered vision: a blob lost, merged, split, leaving the image, or a stereo "
    "pair off its epipolar line (the loop stops).",
    "pose_estimation_failed": "`mono_estimated`: the pose estimate from the image did not "
    "converge, puts a point nearer than `camera.min_depth`, or leaves an rms reprojection "
    "residual above 0.01 f (the loop stops; `failure_reason` says which).",
}


def statuses() -> tuple:
    """(the status table in Markdown, a list of problems: statuses without a meaning and
    meanings without a status)."""
    from drake_ibvs.conventions import Status

    lines = ["| code | status | meaning |", "|---|---|---|"]
    problems = []
    for status in Status:
        meaning = STATUS_MEANINGS.get(status.label)
        if meaning is None:
            problems.append(f"status {status.label!r} has no meaning in STATUS_MEANINGS")
            meaning = "(undocumented)"
        lines.append(f"| {int(status)} | `{status.label}` | {_cell(meaning)} |")
    labels = {status.label for status in Status}
    problems += [
        f"STATUS_MEANINGS has {label!r}, which is no status"
        for label in STATUS_MEANINGS
        if label not in labels
    ]
    return "\n".join(lines) + "\n", problems


# ---- the command line -------------------------------------------------------------------------


def cli_reference() -> str:
    """``--help`` of ``drake-ibvs`` and of each command (``drake_ibvs.cli.make_parser``), and the
    table of the options' ranges (``drake_ibvs.arguments.RANGES``), in Markdown."""
    import argparse
    import os

    from drake_ibvs import arguments, cli

    previous = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"
    try:
        parser = cli.make_parser()
        parser.prog = "drake-ibvs"
        blocks = [("drake-ibvs", parser.format_help())]
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    sub.prog = f"drake-ibvs {name}"
                    blocks.append((f"drake-ibvs {name}", sub.format_help()))
    finally:
        if previous is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = previous
    lines = []
    for title, text in blocks:
        lines += [f"### `{title}`", "", "```text", text.rstrip(), "```", ""]
    lines += [
        "### Option ranges",
        "",
        "`drake_ibvs.arguments.RANGES`, the one table the command line and a script",
        "(`drake_ibvs.arguments.check`) check the options against; both ends included:",
        "",
        "| option | range | what it is |",
        "|---|---|---|",
    ]
    for name, (_, _, _, what) in arguments.RANGES.items():
        lines.append(
            f"| `{arguments.option(name)}` | {arguments.range_text(name)} | {_cell(what)} |"
        )
    return "\n".join(lines) + "\n"


# ---- API pages --------------------------------------------------------------------------------

# (page, title, the modules it holds: a package's own modules, or the top-level modules)
API_LAYERS = [
    ("api_core", "Conventions, scenarios, the loop, simulation", None),
    ("api_geometry", "geometry: the image model, SE(3), pose estimation", "drake_ibvs.geometry"),
    ("api_laws", "laws: every block's rule", "drake_ibvs.laws"),
    ("api_systems", "systems: the LeafSystems", "drake_ibvs.systems"),
    ("api_stability", "stability: linearisation, basins, certificates", "drake_ibvs.stability"),
    ("api_reporting", "reporting: records, figures, reports", "drake_ibvs.reporting"),
    ("api_studies", "studies: the experiments that produce the findings", "drake_ibvs.studies"),
]
SKIPPED_MODULES = {"drake_ibvs.__main__"}  # runs the command line when imported


def api_modules() -> dict:
    """{page: [module names]}, every module of the package on exactly one page."""
    import drake_ibvs

    pages = {page: [] for page, _, _ in API_LAYERS}
    packages = {package: page for page, _, package in API_LAYERS if package}
    for info in pkgutil.walk_packages(drake_ibvs.__path__, "drake_ibvs."):
        name = info.name
        if name in SKIPPED_MODULES:
            continue
        top = ".".join(name.split(".")[:2])
        pages[packages.get(top, "api_core")].append(name)
    return {page: sorted(names) for page, names in pages.items()}


def api_page(page: str, title: str, modules: list) -> str:
    lines = [f"# {title}", ""]
    if page == "api_core":
        lines += [
            "```{eval-rst}",
            ".. automodule:: drake_ibvs",
            "   :no-members:",
            "```",
            "",
        ]
    for name in modules:
        lines += [
            f"## `{name}`",
            "",
            "```{eval-rst}",
            f".. automodule:: {name}",
            "   :members:",
            "   :show-inheritance:",
            "```",
            "",
        ]
    return "\n".join(lines)


# ---- docstrings: Drake's port diagrams, and bars that are norms -------------------------------


def port_diagram(name: str, inputs: list, outputs: list) -> str:
    """A system's ports as a box, inputs on the left and outputs on the right (the picture
    Drake's ``.. pydrake_system::`` draws)."""
    width = max(len(name), 8) + 4
    left = max([len(port) for port in inputs] + [0])
    rows = max(len(inputs), len(outputs), 1)
    lines = [" " * (left + 4) + "+" + "-" * width + "+"]
    for i in range(rows):
        port_in = inputs[i] if i < len(inputs) else ""
        port_out = outputs[i] if i < len(outputs) else ""
        arrow_in = " -> " if port_in else "    "
        arrow_out = " -> " + port_out if port_out else ""
        label = name if i == (rows - 1) // 2 else ""
        lines.append(f"{port_in:>{left}}{arrow_in}|{label:^{width}}|{arrow_out}")
    lines.append(" " * (left + 4) + "+" + "-" * width + "+")
    return "\n".join(lines)


def _parse_ports(lines: list) -> tuple:
    """(name, input ports, output ports) of a ``pydrake_system`` block's YAML-like content."""
    name, ports, current = "", {"input_ports": [], "output_ports": []}, None
    for line in lines:
        text = line.strip()
        if text.startswith("name:"):
            name = text[len("name:") :].strip()
        elif text.rstrip(":") in ports:
            current = text.rstrip(":")
        elif text.startswith("- ") and current:
            ports[current].append(text[2:].strip())
    return name, ports["input_ports"], ports["output_ports"]


def _escape_bars(text: str) -> str:
    """``|x|`` and ``||e||`` in prose are norms, not reStructuredText substitutions: escaped
    outside inline literals."""
    parts = re.split(r"(``.*?``)", text)
    return "".join(
        part if part.startswith("``") else re.sub(r"(?<!\\)\|", r"\\|", part) for part in parts
    )


def process_docstring(app, what, name, obj, options, lines):
    """Leaves literal blocks, doctest lines and tables alone; escapes the bars elsewhere."""
    literal_indent = None
    for i, line in enumerate(lines):
        stripped = line.lstrip()
        indent = len(line) - len(stripped)
        if literal_indent is not None:
            if stripped and indent <= literal_indent:
                literal_indent = None
            else:
                continue
        if stripped.startswith((">>>", "...", "+-", "+=")):
            continue  # doctest lines and grid-table borders
        if stripped.startswith("|") and stripped.rstrip().endswith("|") and " | " in stripped:
            continue  # a grid-table row
        if stripped.startswith(".. ") and stripped.endswith("::"):
            literal_indent = indent  # a directive's body: its own syntax
            continue
        lines[i] = _escape_bars(line)
        if stripped.endswith("::"):
            literal_indent = indent


def skip_member(app, what, name, obj, skip, options):
    """Drake's own methods (pybind11 bindings a template system inherits) are Drake's to
    document: skipped."""
    module = getattr(obj, "__module__", None) or ""
    if str(module).startswith("pydrake") or type(obj).__name__ in (
        "instancemethod",
        "builtin_function_or_method",
    ):
        return True
    return None


def _system_directive():
    from docutils import nodes
    from docutils.parsers.rst import Directive

    class PydrakeSystem(Directive):
        """``.. pydrake_system::`` (as in Drake's docs): the system's name and ports, drawn."""

        has_content = True

        def run(self):
            name, inputs, outputs = _parse_ports(list(self.content))
            text = port_diagram(name, inputs, outputs)
            return [nodes.literal_block(text, text)]

    return PydrakeSystem


# ---- writing ----------------------------------------------------------------------------------


def _write(path: Path, text: str) -> None:
    """Writes only when the text changed (Sphinx then re-reads only what depends on it)."""
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def generate(docs_dir: Path) -> list:
    """Writes the generated tables into ``docs/_generated`` (included by the reference pages) and
    the API pages into ``docs/api``; returns the problems found (build warnings)."""
    tables, api = docs_dir / "_generated", docs_dir / "api"
    tables.mkdir(parents=True, exist_ok=True)
    api.mkdir(parents=True, exist_ok=True)
    _write(tables / "scenario_fields.md", scenario_reference())
    _write(tables / "scenario_limits.md", scenario_limits())
    _write(tables / "cli.md", cli_reference())
    table, problems = statuses()
    _write(tables / "statuses.md", table)
    modules = api_modules()
    for page, title, _ in API_LAYERS:
        _write(api / f"{page}.md", api_page(page, title, modules[page]))
    return problems


def setup(app):
    from sphinx.util import logging

    logger = logging.getLogger(__name__)

    def on_builder_inited(app):
        for problem in generate(Path(app.srcdir)):
            logger.warning(problem)

    app.connect("builder-inited", on_builder_inited)
    app.connect("autodoc-process-docstring", process_docstring, priority=1000)  # after napoleon
    app.add_directive("pydrake_system", _system_directive())
    app.connect("autodoc-skip-member", skip_member)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
