"""Shared fixtures: the default model bundle (shipped in models/default/1; scripts/setup
assembles its text model, and so does this fixture when it is missing)."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpcue.bundle import default_models_dir
from helpcue.engine import NeedEngine

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def default_bundle_dir() -> Path:
    """Folder of ``default`` version 1, complete and verified (a no-op after scripts/setup)."""
    from helpcue_export.default_bundle import ensure_default_bundle

    return ensure_default_bundle(default_models_dir())


@pytest.fixture(scope="session")
def engine(default_bundle_dir: Path) -> NeedEngine:
    return NeedEngine.load(default_bundle_dir)
