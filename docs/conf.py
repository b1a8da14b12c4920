"""Sphinx configuration of the drake-ibvs documentation (``bash scripts/docs.sh``).

The scenario reference, the status table and the API pages are generated at build time from
the code (``_ext/ibvs_reference.py``); the pages are Markdown (MyST).
"""

import doctest
import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # the doctests draw figures; never a window

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(DOCS.parent))  # the package of this checkout, installed or not

import drake_ibvs  # noqa: E402

project = "drake-ibvs"
author = "the drake-ibvs authors"
copyright = "the drake-ibvs authors (BSD-3-Clause)"
release = drake_ibvs.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.doctest",
    "sphinx.ext.mathjax",
    "ibvs_reference",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "_generated", "README.md"]
myst_enable_extensions = ["colon_fence", "dollarmath"]
myst_heading_anchors = 3

# Autodoc: the Google-style docstrings of the code (napoleon), members in source order.
autodoc_default_options = {"member-order": "bysource"}
autodoc_typehints = "none"  # the signatures carry them; Drake's template types are not linkable
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_attr_annotations = False

# The doctests run in the docs folder's build tree, never writing into the checkout.
doctest_global_setup = f"""
import os, pathlib, tempfile
DOCS = pathlib.Path({str(DOCS)!r})
os.chdir(tempfile.mkdtemp(prefix="drake-ibvs-doctest-"))
import numpy as np
np.set_printoptions(precision=6, suppress=True)
"""
doctest_default_flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE

html_theme = "alabaster"
html_title = f"drake-ibvs {release}"
html_theme_options = {"description": "Stereo IBVS of a SCARA robot as a Drake systems model"}
html_static_path = []

# Cross-references to names outside these pages (pydrake, numpy) are not resolved: they stay
# text, without a warning.
nitpicky = False
os.environ.setdefault("MPLBACKEND", "Agg")
