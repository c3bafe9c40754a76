"""Where the packaged MJCF models live."""

from __future__ import annotations

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
ARM_XML = MODELS_DIR / "miniarm.xml"
