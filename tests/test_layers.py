"""The package's layers hold: ``lint-imports`` (import-linter) keeps the contracts of
``[tool.importlinter]`` in pyproject.toml — engine ← perception ← scoring / server ←
commands, scoring and the server never import each other, no import cycles within a
package, onnxruntime imported by :mod:`helpcue.onnx_runtime` alone — and breaks them
when a module imports against them (checked on a copy of the package with one import
added)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint(root: Path) -> subprocess.CompletedProcess[str]:
    """``lint-imports`` on the ``helpcue`` package under ``root/server`` with ``root``'s pyproject.toml."""
    env = {**os.environ, "PYTHONPATH": str(root / "server")}
    return subprocess.run([str(LINT_IMPORTS), "--no-cache", "--no-logo", "--config", str(root / "pyproject.toml")],
                          cwd=root, env=env, capture_output=True, text=True, timeout=300, check=False)


def test_the_package_keeps_its_layer_contracts() -> None:
    done = _lint(REPO)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Contracts: 4 kept, 0 broken." in done.stdout, done.stdout


@pytest.mark.parametrize(("module", "line", "broken"), [
    # scoring may not import the server (nor the server scoring)
    ("scoring/offline.py", "import helpcue.server.config", "engine ← perception ← scoring / server ← commands"),
    # the engine may not import perception
    ("session.py", "import helpcue.perception", "engine ← perception ← scoring / server ← commands"),
    # perception may not import the server
    ("perception/video.py", "import helpcue.server.sessions.events",
     "engine ← perception ← scoring / server ← commands"),
    # two modules of one package may not import each other
    ("server/status.py", "import helpcue.server.transport.servicer",
     "no import cycles between the modules of one package"),
    # a session never reaches up into the gRPC surface, nor the model versions into sessions
    ("server/sessions/live.py", "import helpcue.server.transport.wire", "server packages by role"),
    ("server/models/registry.py", "import helpcue.server.sessions.live", "server packages by role"),
    # onnxruntime sessions are made in one place
    ("fusion.py", "import onnxruntime", "onnxruntime sessions are created in helpcue.onnx_runtime only"),
])
def test_an_import_against_the_layers_breaks_a_contract(tmp_path: Path, module: str, line: str, broken: str) -> None:
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    shutil.copytree(REPO / "server" / "helpcue", tmp_path / "server" / "helpcue",
                    ignore=shutil.ignore_patterns("__pycache__"))
    target = tmp_path / "server" / "helpcue" / module
    target.write_text(target.read_text(encoding="utf-8") + f"\n{line}  # noqa\n", encoding="utf-8")
    done = _lint(tmp_path)
    assert done.returncode == 1, done.stdout + done.stderr
    # (an import up the layers also makes a cycle, so both contracts may break)
    assert f"{broken} BROKEN" in done.stdout, done.stdout


def test_the_module_maps_name_every_module() -> None:
    """``helpcue.server``'s docstring names each of its modules, and the README's module
    table each module and package of ``helpcue`` (the generated ``proto`` aside)."""
    import helpcue.server

    package = REPO / "server" / "helpcue"
    doc = helpcue.server.__doc__ or ""
    missing = [p.stem for p in sorted((package / "server").glob("*.py"))
               if p.stem != "__init__" and f"helpcue.server.{p.stem}`" not in doc]
    assert not missing, f"not in server/__init__.py's module map: {missing}"
    table = (REPO / "README.md").read_text(encoding="utf-8").split("| stage | module |", 1)[1].split("\n\n", 1)[0]
    names = [p.stem for p in sorted(package.glob("*.py")) if p.stem != "__init__"]
    names += [p.name for p in sorted(package.iterdir()) if (p / "__init__.py").is_file() and p.name != "proto"]
    missing = [n for n in names if f"`helpcue.{n}`" not in table and f"`{n}.py`" not in table]
    assert not missing, f"not in the README's module table: {missing}"
