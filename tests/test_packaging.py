"""The project's own packaging metadata builds without warnings.

``scripts/setup`` installs two projects, ``helpcue`` (``pyproject.toml``) and the Python
client (``clients/python/pyproject.toml``). setuptools warns, three times a build, about a
licence written the old way (``license = { text = ... }``); the SPDX string with
``license-files`` is the current form. Each file is read here with setuptools' own reader
(the code that warns) in a fresh interpreter with every warning an error.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

_READ = """
import warnings
warnings.simplefilter("error")
from setuptools.config.pyprojecttoml import apply_configuration
from setuptools.dist import Distribution
dist = apply_configuration(Distribution(), "pyproject.toml")
print(dist.metadata.license_expression, *dist.metadata.license_files)
"""


@pytest.mark.parametrize("project", [".", "clients/python"])
def test_the_metadata_reads_without_warnings_and_names_its_licence(project: str) -> None:
    folder = REPO / project
    done = subprocess.run([sys.executable, "-c", _READ], cwd=folder, capture_output=True, text=True, timeout=120,
                          check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["Apache-2.0", "LICENSE"]
    assert (folder / "LICENSE").read_bytes() == (REPO / "LICENSE").read_bytes()
