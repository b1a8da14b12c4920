"""Where the package's data live, and a Drake parser that knows them.

The models (URDF, SDF, meshes, scenarios) are the data package ``drake_ibvs.models``: the folder
``models/`` at the top of the repository, mapped into the package by ``pyproject.toml``, so that a
wheel ships them inside ``drake_ibvs/models/`` and an editable install finds them in the clone.
``models/package.xml`` names them ``drake_ibvs`` for Drake's ``PackageMap``: the model files
refer to each other as ``package://drake_ibvs/...``, as Drake's own models do.
"""

import importlib.resources
from pathlib import Path

PACKAGE_NAME = "drake_ibvs"


def _models_dir() -> Path:
    try:
        # A regular package on the file system: files() is a pathlib.Path (wheels install unzipped;
        # Drake reads the files by name).
        return Path(str(importlib.resources.files("drake_ibvs.models")))
    except ModuleNotFoundError:
        # The source tree on sys.path without an install (PYTHONPATH=checkout): models/ beside it.
        return Path(__file__).resolve().parent.parent / "models"


MODELS_DIR = _models_dir()
SCENARIOS_DIR = MODELS_DIR / "scenarios"
PACKAGE_XML = MODELS_DIR / "package.xml"


def package_uri(relative_path: str) -> str:
    """``package://drake_ibvs/RELATIVE_PATH``: a model file's URI for Drake's parsers."""
    return f"package://{PACKAGE_NAME}/{relative_path}"


def add_package(parser):
    """Registers ``models/package.xml`` in ``parser``'s PackageMap (once); returns the parser."""
    package_map = parser.package_map()
    if not package_map.Contains(PACKAGE_NAME):
        package_map.AddPackageXml(str(PACKAGE_XML))
    return parser


def make_parser(plant):
    """A ``Parser`` of ``plant`` that resolves ``package://drake_ibvs/...``."""
    from pydrake.multibody.parsing import Parser

    return add_package(Parser(plant))
