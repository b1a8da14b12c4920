"""The public Python API: the README's example runs, scenario edits are validated, runs describe
themselves (scenario.yaml re-runs to the same numbers), failures say why, plots return figures."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

import drake_ibvs
from drake_ibvs.scenarios import ScenarioError, load_scenario
from drake_ibvs.simulation import simulate

README = Path(__file__).resolve().parent.parent / "README.md"


def readme_api_example() -> str:
    text = README.read_text()
    section = text.split("\n## API\n", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, re.S)
    return code


def test_the_readme_api_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile(readme_api_example(), "README.md (API)", "exec"), namespace)
    assert namespace["result"].status is drake_ibvs.Status.CONVERGED


def test_the_public_names_are_exported():
    for name in (
        "load_scenario",
        "Scenario",
        "ScenarioError",
        "simulate",
        "Result",
        "build_loop",
        "linearize",
        "JacobianKind",
        "Status",
        "run_sweep",
        "SweepSpec",
    ):
        assert hasattr(drake_ibvs, name), name
    assert re.fullmatch(r"\d+\.\d+\.\d+", drake_ibvs.__version__)
    from drake_ibvs.paths import PACKAGE_XML

    assert f"<version>{drake_ibvs.__version__}</version>" in PACKAGE_XML.read_text()


def test_the_old_names_still_answer_with_a_deprecation_warning():
    import drake_ibvs.simulation
    from drake_ibvs.outcome import ROUND_OFF_FLOOR
    from drake_ibvs.stability import linearization

    assert "linearize_at_goal" not in dir(drake_ibvs)
    with pytest.warns(DeprecationWarning, match="call linearize"):
        assert drake_ibvs.linearize_at_goal is drake_ibvs.linearize
    with pytest.warns(DeprecationWarning, match="linearize_at_goal is deprecated"):
        assert linearization.linearize_at_goal is linearization.linearize
    with pytest.warns(DeprecationWarning, match="ROUND_OFF_FLOOR"):
        assert drake_ibvs.simulation.CONVERGENCE_FLOOR == ROUND_OFF_FLOOR
    with pytest.raises(AttributeError):
        linearization.no_such_name  # noqa: B018


def test_importing_the_package_and_its_plots_never_selects_a_backend():
    code = (
        "import matplotlib; matplotlib.use('svg'); import drake_ibvs, drake_ibvs.reporting.plotting,"
        " drake_ibvs.reporting.frames, drake_ibvs.reporting.stability_report, drake_ibvs.reporting.reproduce,"
        " drake_ibvs.studies.stability_study, drake_ibvs.studies.reproduction, drake_ibvs.studies.certificates;"
        " print(matplotlib.get_backend())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "svg"


def test_with_overrides_changes_values_and_revalidates(case2):
    edited = case2.with_overrides(
        {
            "controller.gain": 2,
            "camera.baseline": "0.1",
            "duration": 1.0,
            "camera.sensor.width": 1920,
            "camera.sensor.height": 1440,
        }
    )
    assert edited.controller.gain == 2.0 and isinstance(edited.controller.gain, float)
    assert edited.camera.baseline == 0.1 and edited.duration == 1.0
    assert (
        edited.camera.sensor.width == 1920 and edited.camera.sensor.pixel_size == 10e-6
    )  # default
    assert case2.controller.gain == 1.0 and case2.camera.sensor is None  # the original is unchanged
    pose = edited.with_overrides(
        {"initial_error": "{translation: [0, 0, 0.1], rotation: !Rpy {deg: [0, 0, 10]}}"}
    )
    X_err = pose.initial_error.GetDeterministicValue()
    np.testing.assert_allclose(X_err.translation(), [0, 0, 0.1])
    np.testing.assert_allclose(RollPitchYaw(X_err.rotation()).vector(), [0, 0, np.radians(10)])


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"controller.gain": -1.0}, "controller.gain"),
        ({"controller.jacobian": "stero"}, "controller.jacobian"),
        ({"controller.gian": 1.0}, "controller.gian"),
        ({"camera.focal_length": "abc"}, "camera.focal_length"),
        ({"desired.translation": [1, 2]}, "desired.translation"),
        ({"robot": "ur5"}, "robot"),
        ({"camera.sensor.width": 0}, "camera.sensor.width"),
    ],
)
def test_with_overrides_names_the_field_it_refuses(case2, overrides, field):
    with pytest.raises(ScenarioError) as error:
        case2.with_overrides(overrides)
    assert error.value.field == field
    assert str(error.value).startswith(f"{field}: ")


def test_simulate_validates_a_hand_built_scenario(case2):
    import dataclasses

    bad = dataclasses.replace(case2, controller=dataclasses.replace(case2.controller, period=-0.05))
    with pytest.raises(ScenarioError, match=r"^controller.period: "):
        simulate(bad)
    bad = dataclasses.replace(case2, camera=dataclasses.replace(case2.camera, focal_length=-0.016))
    with pytest.raises(ScenarioError, match=r"^camera.focal_length: "):
        simulate(bad)


def test_a_run_folder_reruns_from_its_own_scenario_yaml(tmp_path, experiment):
    from drake_ibvs.reporting.records import write_run

    scenario = experiment.with_overrides({"duration": 2.0, "robot": "scara_kinematic"})
    first = write_run(simulate(scenario), tmp_path / "first")
    again = write_run(
        simulate(load_scenario(str(tmp_path / "first" / "scenario.yaml"))), tmp_path / "again"
    )
    for key in (
        "status",
        "steps",
        "initial_error_norm",
        "final_error_norm",
        "final_p_OC",
        "final_joint_positions",
    ):
        assert again[key] == first[key], key
    summary = json.loads((tmp_path / "first" / "summary.json").read_text())
    assert summary["files"][-1] == "summary.json" and "scenario.yaml" in summary["files"]
    assert summary["versions"]["drake_ibvs"] == drake_ibvs.__version__
    assert summary["versions"]["drake"]
    assert summary["camera"] == {"focal_length": 0.016, "baseline": 0.13}


def test_a_failure_says_which_point_and_why(case2):
    behind = case2.with_initial_error(RigidTransform([0.0, 0.0, 0.4995]))  # 0.5 mm from it
    result = simulate(behind)
    # At the start: an infeasible start (issue 10 item 3), with the camera's reason.
    assert result.status is drake_ibvs.Status.INFEASIBLE_START
    assert re.match(
        r"target point \d is at depth Z = .* nearer than camera.min_depth", result.failure_reason
    )
    out_of_view = case2.with_overrides(
        {"camera.sensor.width": 1920, "camera.sensor.height": 1440}
    ).with_initial_error(RigidTransform(RollPitchYaw(0, 0.5, 0), [0.0, 0.0, 0.0]))
    result = simulate(out_of_view)
    assert result.status is drake_ibvs.Status.INFEASIBLE_START
    assert re.match(r"target point \d left (left|right) image \(pixel", result.failure_reason)
    assert simulate(case2.with_overrides({"duration": 1.0})).failure_reason.startswith(
        "the error ended at"
    )
    assert simulate(case2).failure_reason is None


def test_plots_return_figures_and_draw_into_a_given_one(case1):
    from matplotlib.figure import Figure

    from drake_ibvs.reporting.plotting import comparison_figures, plot_run

    result = simulate(case1.with_overrides({"duration": 0.5}))
    fig = plot_run(result)
    assert isinstance(fig, Figure) and len(fig.axes) == 4
    mine = Figure()
    assert plot_run(result, fig=mine) is mine
    figures = comparison_figures([result], "case1")
    assert set(figures) == {"errors", "image_trajectories"}


@pytest.mark.parametrize("name", ["paper-case1", "paper-experiment"])
def test_every_summary_key_is_documented_in_the_readme(name):
    """``summary.json``'s keys (a free camera and a SCARA run) each appear in the README's
    description of the file."""
    text = README.read_text()
    described = text[text.index("- `summary.json`") : text.index("- `trajectory.csv`")]
    summary = simulate(load_scenario(name).with_overrides({"duration": 0.1})).summary()
    assert [key for key in summary if f"`{key}`" not in described] == []


# ---- exceptions that name their argument (issue 22) ------------------------------------------


def test_load_scenario_refuses_a_bad_name_with_a_scenario_error_or_a_type_error():
    from drake_ibvs.scenarios import ScenarioError, load_scenario

    with pytest.raises(ScenarioError, match="scenario: cannot read .*too long"):
        load_scenario("a" * 5000)
    for value in (5, None, 1.5):
        with pytest.raises(TypeError, match="name_or_path"):
            load_scenario(value)


def test_linearize_raises_its_own_errors(case1):
    import numpy as np

    from drake_ibvs.stability.linearization import LinearizationError, linearize

    with pytest.raises(TypeError, match="scenario"):
        linearize(None)
    # A state of zeros (a zero quaternion): a division by zero; NaNs: an SVD that fails.
    for at, cause in ((np.zeros(7), "ZeroDivisionError"), (np.full(7, np.nan), "LinAlgError")):
        with pytest.raises(LinearizationError, match=f"at: .*{cause}"):
            linearize(case1, at=at)


def test_numpy_scalars_are_accepted_where_a_float_is(case1, tmp_path):
    import dataclasses
    import json

    import numpy as np

    from drake_ibvs.reporting.records import write_run
    from drake_ibvs.scenarios import validate
    from drake_ibvs.simulation import simulate

    controller = dataclasses.replace(case1.controller, gain=np.float32(1.0))
    scenario = dataclasses.replace(case1, controller=controller, duration=np.float64(1.0))
    validate(scenario)
    write_run(simulate(scenario), tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text())["status"]


def test_the_package_has_no_import_cycle():
    """Imports point one way, lazy ones (inside functions) included: no module of the package
    reaches itself again through the modules it imports."""
    import ast
    import pathlib

    root = pathlib.Path(drake_ibvs.__file__).parent
    modules = {}
    for path in root.rglob("*.py"):
        parts = path.relative_to(root.parent).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    imports = {}
    for name, path in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for target in targets:
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    found.add(target)
        imports[name] = found

    def cycle_from(start):
        path, seen = [start], set()

        def walk(module):
            for nxt in sorted(imports[module]):
                if nxt == start:
                    return [*path, start]
                if nxt not in seen:
                    seen.add(nxt)
                    path.append(nxt)
                    if found := walk(nxt):
                        return found
                    path.pop()
            return None

        return walk(start)

    cycles = [" -> ".join(c) for c in map(cycle_from, sorted(imports)) if c]
    assert cycles == []
