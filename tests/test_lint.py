"""``ruff check`` and ``mypy`` (strict, as configured in pyproject.toml) pass on the project.

Both run as subprocesses from the repository root, so they read the same configuration as
a developer running plain ``ruff check`` and ``mypy``: the server, the export package, the
Python client, the tests and the benchmarks (generated protobuf code excluded). mypy keeps
its incremental cache in ``.mypy_cache/``; a cold run takes about a minute and a half on
two cores, a warm one a few seconds.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True, timeout=600,
                          check=False)


def test_ruff_check_passes() -> None:
    done = _run("ruff", "check", "--no-fix", ".")
    assert done.returncode == 0, done.stdout + done.stderr


def test_mypy_passes() -> None:
    done = _run("mypy")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Success: no issues found" in done.stdout
