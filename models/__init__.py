"""The models of drake-ibvs as package data (``drake_ibvs.models``): URDF, SDF, meshes, scenarios.

Not code: this file makes ``importlib.resources.files("drake_ibvs.models")`` a plain folder in every
kind of install. Find the files with ``drake_ibvs.paths.MODELS_DIR``.
"""
