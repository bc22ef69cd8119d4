"""Bundled sample runs (HIRO snap assembly, ODbL: see ATTRIBUTION.md) and default models, as package data.

Found through this package, so an installed wheel works from any folder.
"""

from importlib.resources import files
from pathlib import Path

__all__ = ["FOLDER", "MODELS"]

FOLDER = Path(str(files(__name__)))
"""The bundled ``*.mcap`` recordings."""
MODELS = FOLDER / "models"
"""The default ``*.pagmodel`` files (behavior, outcome, kind)."""
