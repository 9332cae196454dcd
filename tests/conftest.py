"""Shared fixtures: the default model bundle (built by scripts/setup; built here if absent)."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpcue.bundle import default_models_dir
from helpcue.engine import NeedEngine

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def default_bundle_dir() -> Path:
    """Folder of ``default`` version 1, rebuilt first if stale (a no-op after scripts/setup)."""
    from helpcue_export.build_bundle import ensure_default_bundle

    return ensure_default_bundle(default_models_dir())


@pytest.fixture(scope="session")
def engine(default_bundle_dir: Path) -> NeedEngine:
    return NeedEngine.load(default_bundle_dir)
