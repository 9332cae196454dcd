"""Shared fixtures: the default model bundle (shipped in models/default/1; scripts/setup
assembles its text model, and so does this fixture when it is missing). And how many
pytest-xdist workers ``-n auto`` (pyproject's addopts) starts."""

from __future__ import annotations

import os
import shutil
import tempfile
import uuid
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


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Files holding a test marked slow run first, each file's tests in their order: with
    ``--dist loadfile`` the long files start together and the short ones fill in after,
    instead of one long file left running alone at the end."""
    slow_files = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow_files)


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """Workers for ``-n auto``: one per core this process may run on, at most one per test
    file named on the command line (``--dist loadfile`` keeps a file on one worker), and
    none when that leaves one: ``pytest tests/test_x.py`` runs in this process, as without
    xdist. ``PYTEST_XDIST_AUTO_NUM_WORKERS`` overrides it, as in xdist itself."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS", "").isdigit():
        return int(os.environ["PYTEST_XDIST_AUTO_NUM_WORKERS"])
    cores = len(os.sched_getaffinity(0))
    paths = [Path(arg.split("::", 1)[0]) for arg in config.args]
    files = cores if any(p.is_dir() for p in paths) else len(set(paths))
    workers = min(cores, files)
    return workers if workers > 1 else 0


def pytest_configure(config: pytest.Config) -> None:
    """The run's id, chosen here (not by xdist) so that :func:`pytest_unconfigure` knows
    which folder the workers shared (``models_testing._built_once``)."""
    if getattr(config.option, "numprocesses", None) and not config.option.testrunuid and not _is_worker(config):
        config.option.testrunuid = uuid.uuid4().hex


def pytest_unconfigure(config: pytest.Config) -> None:
    if getattr(config.option, "testrunuid", None) and not _is_worker(config):
        from models_testing import SHARED_RUN_DIR

        shutil.rmtree(Path(tempfile.gettempdir()) / SHARED_RUN_DIR.format(config.option.testrunuid), ignore_errors=True)


def _is_worker(config: pytest.Config) -> bool:
    return hasattr(config, "workerinput")
