"""Packaging: the wheel (and the sdist) hold the models, and an installed wheel runs anywhere.

The wheel is built from a copy of the source tree (no build/ or egg-info left in the checkout),
installed with pip into a fresh venv in tmp_path (no system site packages), and run from tmp_path,
with no PYTHONPATH: only the installed package can be imported. Drake, NumPy, SciPy and Matplotlib
are lent to that venv by a ``.pth`` line naming the test interpreter's site-packages (appended after
the venv's own, and ``.pth`` files there are not read: an editable drake-ibvs there stays unseen).
"""

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

import drake_ibvs

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
MODEL_FILES = [
    "package.xml",
    "README.md",
    "scara.urdf",
    "meshes/disc.obj",
    "targets/experiment_board.sdf",
    "targets/square_200.sdf",
    "targets/square_300.sdf",
    "scenarios/paper-case1.scenario.yaml",
    "scenarios/paper-case2.scenario.yaml",
    "scenarios/paper-experiment.scenario.yaml",
    "scenarios/paper-experiment-rendered.scenario.yaml",
]
_IGNORE = shutil.ignore_patterns(
    ".git", ".venv*", "build", "dist", "out", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis"
)


def _run(args, **kwargs):
    done = subprocess.run(args, capture_output=True, text=True, timeout=600, **kwargs)
    assert done.returncode == 0, f"{args}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="module")
def dist(tmp_path_factory):
    """(wheel, sdist or None): with ``build``, the sdist and then the wheel built from the sdist."""
    tmp = tmp_path_factory.mktemp("dist")
    source = tmp / "src"
    shutil.copytree(ROOT, source, ignore=_IGNORE)
    out = tmp / "dist"
    if importlib.util.find_spec("build") is not None:
        _run([sys.executable, "-m", "build", "--outdir", str(out), str(source)])
    else:  # the wheel alone (the test extras install ``build``; CI has it)
        _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(out), str(source)])
    (wheel,) = out.glob("drake_ibvs-*.whl")
    sdists = list(out.glob("drake_ibvs-*.tar.gz"))
    return wheel, sdists[0] if sdists else None


@pytest.mark.slow
def test_the_wheel_holds_every_module_and_the_models(dist):
    wheel, _ = dist
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "drake_ibvs").rglob("*.py")}
    assert modules <= names, f"modules missing from the wheel: {sorted(modules - names)}"
    models = {f"drake_ibvs/models/{name}" for name in MODEL_FILES}
    assert models <= names, f"models missing from the wheel: {sorted(models - names)}"
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    metadata = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(metadata).decode()
    assert "License-Expression: BSD-3-Clause" in text and "Requires-Dist: drake>=1.51" in text


def test_the_sdist_holds_the_models_at_the_top_level(dist):
    _, sdist = dist
    if sdist is None:
        pytest.skip("the sdist needs `build` (pip install -e '.[test]')")
    names = {n.split("/", 1)[1] for n in tarfile.open(sdist).getnames() if "/" in n}
    expected = {f"models/{name}" for name in MODEL_FILES} | {"LICENSE", "pyproject.toml"}
    assert expected <= names, f"missing from the sdist: {sorted(expected - names)}"


def _site_packages_of_the_dependencies():
    import matplotlib
    import numpy
    import pydrake
    import scipy

    return sorted(
        {str(Path(m.__file__).resolve().parent.parent) for m in (pydrake, numpy, scipy, matplotlib)}
    )


@pytest.mark.slow
def test_an_installed_wheel_runs_outside_the_checkout(dist, tmp_path):
    wheel, _ = dist
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = venv / "bin" / "python"
    purelib = Path(
        _run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]
        ).stdout.strip()
    )
    (purelib / "_drake_ibvs_test_dependencies.pth").write_text(
        "\n".join(_site_packages_of_the_dependencies()) + "\n"
    )
    _run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index"]
        + ["--quiet", str(wheel)]
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    work = tmp_path / "elsewhere"
    work.mkdir()

    def run(*args):
        return _run(list(args), cwd=work, env=env)

    where = run(
        str(python),
        "-c",
        "import drake_ibvs, drake_ibvs.paths as p; print(drake_ibvs.__file__); print(p.MODELS_DIR)",
    ).stdout.split()
    assert all(Path(w).is_relative_to(venv) for w in where), where
    assert not Path(where[0]).is_relative_to(ROOT)

    drake_ibvs_cli = str(venv / "bin" / "drake-ibvs")
    listed = run(drake_ibvs_cli, "scenarios").stdout
    for name in ("paper-case1", "paper-case2", "paper-experiment", "paper-experiment-rendered"):
        assert name in listed

    # The dynamic SCARA (URDF through the package map), shortened, from a YAML copy.
    for name, duration in (("paper-experiment", "1.0"), ("paper-experiment-rendered", "0.1")):
        text = (drake_ibvs.paths.SCENARIOS_DIR / f"{name}.scenario.yaml").read_text()
        assert "\nduration: 20.0\n" in text
        scenario = work / f"short-{name}.yaml"
        scenario.write_text(text.replace("\nduration: 20.0\n", f"\nduration: {duration}\n"))
        args = [drake_ibvs_cli, "simulate", str(scenario), "--out", f"out-{name}"]
        if name.endswith("rendered"):  # the target's SDF with its package:// mesh, rendered
            args += ["--save-frames", "frames"]
        run(*args)
        summary = json.loads((work / f"out-{name}" / "summary.json").read_text())
        assert summary["robot"] == "scara_dynamic" and summary["steps"] > 0
        assert (work / f"out-{name}" / "trajectory.csv").is_file()
    frames = sorted((work / "frames").glob("frame_*_left.png"))
    assert frames and all(f.stat().st_size > 1000 for f in frames)


def test_the_committed_targets_parse_with_their_package_uris_and_a_scene_graph():
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from drake_ibvs.paths import PACKAGE_NAME, make_parser
    from drake_ibvs.systems import targets

    for sdf in sorted(targets.TARGETS_DIR.glob("*.sdf")):
        assert f"package://{PACKAGE_NAME}/meshes/disc.obj" in sdf.read_text()
        plant, scene_graph = AddMultibodyPlantSceneGraph(DiagramBuilder(), 0.0)
        make_parser(plant).AddModels(str(sdf))
        plant.Finalize()
        assert scene_graph.model_inspector().num_geometries() > 1
