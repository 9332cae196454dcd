"""With no server answering, ``helpcue models`` and ``--from-server`` say which address they
tried and how to start a server, instead of gRPC's bare UNAVAILABLE."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

from server_testing import OPENFACE_V1, REPO


def free_port() -> int:
    """A port nothing listens on (bound, then released)."""
    with socket.create_server(("127.0.0.1", 0)) as s:
        port: int = s.getsockname()[1]
    return port


def helpcue(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "helpcue.cli", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=120)


def test_models_names_the_address_and_how_to_start_a_server() -> None:
    target = f"127.0.0.1:{free_port()}"
    for args in (["list"], ["load", "lab", "1"], ["set-default", "lab", "1", "--server-default"]):
        run = helpcue("models", *args, "--target", target)
        assert run.returncode == 1, run.stderr
        line = run.stderr.strip()
        assert line.startswith(f"helpcue models {args[0]}: no helpcue server answered at {target} ("), line
        assert "start one with 'helpcue serve'" in line and "--target HOST:PORT" in line
        assert "Traceback" not in run.stderr


def test_from_server_with_no_server_is_a_usage_error(tmp_path: Path) -> None:
    target = f"127.0.0.1:{free_port()}"
    run = helpcue("score", str(OPENFACE_V1), "--from-server", target, "--out", str(tmp_path / "o"))
    assert run.returncode == 2, run.stderr
    assert run.stderr.startswith(f"helpcue score: error: --from-server: no helpcue server answered at {target} (")
    assert "start one with 'helpcue serve'" in run.stderr
    run = helpcue("evaluate", "--from-server", target, "--out", str(tmp_path / "r"))
    assert run.returncode == 2 and f"--from-server: no helpcue server answered at {target}" in run.stderr
    assert not (tmp_path / "o").exists()  # nothing scored with a guess
