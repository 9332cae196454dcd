"""``helpcue serve`` on the command line: a port in use is a one-line error (exit 2), and
every yes/no option has its ``--no-...`` form."""

from __future__ import annotations

import socket
import subprocess
import sys

from helpcue.cli import build_parser
from models_testing import BUNDLE, small_repository
from server_testing import REPO


def test_a_port_in_use_is_a_clear_error() -> None:
    repo = small_repository()
    with socket.create_server(("127.0.0.1", 0)) as busy:
        port = busy.getsockname()[1]
        run = subprocess.run(
            [sys.executable, "-m", "helpcue.cli", "serve", "--port", str(port), "--metrics-port", "off",
             "--models-dir", str(repo), "--bundles", f"{BUNDLE}:1", "--no-warm-up-perception"],
            capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 2, run.stderr
    assert f"helpcue serve: error: cannot listen on 127.0.0.1:{port}: address in use" in run.stderr
    assert "Traceback" not in run.stderr


def test_a_metrics_port_in_use_and_an_unwritable_port_file_say_which() -> None:
    repo = small_repository()
    base = [sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--models-dir", str(repo),
            "--bundles", f"{BUNDLE}:1", "--no-warm-up-perception"]
    with socket.create_server(("127.0.0.1", 0)) as busy:
        port = busy.getsockname()[1]
        run = subprocess.run([*base, "--metrics-port", str(port)], capture_output=True, text=True, cwd=REPO,
                             timeout=120)
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    assert f"cannot listen on metrics 127.0.0.1:{port}: " in run.stderr, run.stderr
    run = subprocess.run([*base, "--metrics-port", "off", "--port-file", "/nonexistent-dir/ports"],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 2 and "/nonexistent-dir/ports" in run.stderr, run.stderr


def test_boolean_options_have_a_no_form() -> None:
    parser = build_parser()
    assert parser.parse_args(["serve", "--no-warm-up-perception"]).warm_up_perception == "false"
    assert parser.parse_args(["serve", "--warm-up-perception"]).warm_up_perception == "true"
    assert parser.parse_args(["serve"]).warm_up_perception is None  # unset: file, environment, default
    assert parser.parse_args(["serve", "--no-insecure"]).insecure == "false"


def test_a_bundle_name_that_leaves_the_models_root_stops_the_start() -> None:
    run = subprocess.run([sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "off",
                          "--models-dir", str(small_repository()), "--bundles", "..", "--no-warm-up-perception"],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 2
    assert "helpcue serve: error: bundles: expected a bundle name" in run.stderr and "Traceback" not in run.stderr
