"""Where the package's data live: ``models/`` (URDF/SDF) and ``models/scenarios/``."""

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
SCENARIOS_DIR = MODELS_DIR / "scenarios"
