"""Helpers of the tests past one process: a real ``redis-server`` on a free port, real
``helpcue serve`` processes (one or several workers), their metrics, free ports.

Every process is started with bounded resources (Redis without persistence and at most
64 MB; servers without perception warm-up) and stopped by its own id when the test ends.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from types import TracebackType

from prometheus_client.parser import text_string_to_metric_families
from server_testing import REPO

__all__ = ["RedisServer", "ServeProcess", "free_port", "metric", "write_snapshot_keys"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_snapshot_keys(path: Path) -> Path:
    """A snapshot keys file shared by the servers of a test (mode 600)."""
    path.write_text(f"test-key {os.urandom(32).hex()}\n", encoding="utf-8")
    path.chmod(0o600)
    return path


class RedisServer:
    """Debian's ``redis-server`` on a free loopback port, no persistence (a context manager)."""

    def __init__(self, folder: Path, port: int | None = None) -> None:
        self.folder = folder
        self.port = port or free_port()
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> RedisServer:
        self.folder.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
             "--maxmemory", "64mb", "--dir", str(self.folder), "--protected-mode", "yes"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 20
        while not self.ping():
            assert self.proc.poll() is None, "redis-server exited"
            assert time.monotonic() < deadline, "redis-server did not start"
            time.sleep(0.05)
        return self

    def ping(self) -> bool:
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=0.5) as s:
                s.sendall(b"PING\r\n")
                return s.recv(16).startswith(b"+PONG")
        except OSError:
            return False

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)
        self.proc = None

    def __enter__(self) -> RedisServer:
        return self.start()

    def __exit__(self, *exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.kill()


class ServeProcess:
    """``helpcue serve`` in a process of its own on a free port (a context manager): its
    gRPC, metrics and ops ports from ``--port-file``."""

    def __init__(self, folder: Path, *args: str, env: dict[str, str] | None = None, name: str = "server") -> None:
        self.folder = folder
        self.args = args
        self.env = env or {}
        self.name = name
        self.port = self.metrics_port = 0
        self.proc: subprocess.Popen[bytes] | None = None
        self.log = folder / f"{name}.log"

    def start(self, timeout_s: float = 180.0) -> ServeProcess:
        self.folder.mkdir(parents=True, exist_ok=True)
        port_file = self.folder / f"{self.name}.ports"
        port_file.unlink(missing_ok=True)
        env = dict(os.environ, **self.env)
        with self.log.open("ab") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "0", "--port-file",
                 str(port_file), "--no-warm-up-perception", "--log-format", "json", *self.args],
                cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while not port_file.exists():
            assert self.proc.poll() is None, self.log.read_text()[-4000:]
            assert time.monotonic() < deadline, "server did not start"
            time.sleep(0.05)
        lines = port_file.read_text().split()
        self.port, self.metrics_port = int(lines[0]), int(lines[1])
        return self

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"

    def metrics_text(self) -> str:
        with urllib.request.urlopen(f"http://127.0.0.1:{self.metrics_port}/metrics", timeout=5) as r:
            text: str = r.read().decode()
            return text

    def sigkill(self) -> None:
        """SIGKILL the server (every process of its group: a parent and its workers)."""
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        code = self.proc.returncode
        with contextlib.suppress(ProcessLookupError):  # workers left behind by a parent that was killed
            os.killpg(self.proc.pid, signal.SIGKILL)
        return code

    def __enter__(self) -> ServeProcess:
        return self.start()

    def __exit__(self, *exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.stop()


def metric(text: str, name: str, /, **labels: str) -> float:
    """The sum of the samples of ``name`` with ``labels`` in Prometheus text (0 if none)."""
    total = 0.0
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items()):
                total += sample.value
    return total
