"""The Rerun programs from the ``rerun-sdk`` wheel: its gRPC server with the web viewer, and
the native viewer.

``rerun --serve-web --bind HOST --port GRPC --web-viewer-port WEB`` is one process that
hosts both the gRPC server (SDKs log to it; native viewers connect to
``rerun+http://HOST:GRPC/proxy``) and the web viewer (``http://HOST:WEB/?url=...``), bound
to ``HOST`` only (loopback by default). The gRPC server keeps at most
``server_memory_limit_mb`` of logged data for viewers that connect late, dropping the
oldest first. The SDK's own ``serve_web_viewer`` would bind every interface, which is why
the command-line program is used.

:func:`require_rerun` is the one check that the viewer is installed; everything else
imports ``rerun`` only after it.
"""

from __future__ import annotations

import errno
import importlib.util
import logging
import os
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO
from urllib.parse import quote

from helpcue.errors import BackendError

__all__ = ["INSTALL_HINT", "RerunServer", "free_port", "grpc_url", "require_rerun", "rerun_executable", "web_url"]

logger = logging.getLogger(__name__)

INSTALL_HINT = "the viewer needs the rerun-sdk package: pip install 'helpcue[viewer]' (scripts/setup installs it)"


def require_rerun(field: str = "viewer") -> None:
    """BackendError naming ``field`` unless ``rerun-sdk`` can be imported (nothing is imported here)."""
    try:
        found = importlib.util.find_spec("rerun") is not None and importlib.util.find_spec("rerun_cli") is not None
    except (ImportError, ValueError):  # a module set to None in sys.modules, a broken install
        found = False
    if not found:
        raise BackendError(INSTALL_HINT, field=field)


def rerun_executable() -> Path:
    """The ``rerun`` program inside the installed wheel."""
    require_rerun()
    spec = importlib.util.find_spec("rerun_cli")
    assert spec is not None and spec.submodule_search_locations is not None
    exe = Path(next(iter(spec.submodule_search_locations))) / "rerun"
    if not exe.is_file():
        raise BackendError(f"the rerun-sdk wheel has no rerun program at {exe}", field="viewer")
    return exe


def free_port(host: str = "127.0.0.1") -> int:
    """A port that was free a moment ago on ``host``."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host.strip("[]"), 0))
        return int(s.getsockname()[1])


def port_problem(host: str, port: int) -> str | None:
    """Why ``host:port`` cannot be listened on now (None: it can)."""
    try:
        with socket.socket(socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET) as s:
            s.bind((host.strip("[]"), port))
    except OSError as exc:
        return "address in use" if exc.errno == errno.EADDRINUSE else str(exc.strerror or exc)
    return None


def _url_host(host: str) -> str:
    h = host.strip("[]")
    return f"[{h}]" if ":" in h else h


def grpc_url(host: str, port: int) -> str:
    return f"rerun+http://{_url_host(host)}:{port}/proxy"


def web_url(host: str, web_port: int, grpc_port: int) -> str:
    """The web viewer's address, connected to the gRPC server."""
    return f"http://{_url_host(host)}:{web_port}/?url={quote(grpc_url(host, grpc_port), safe='')}"


def _wait_listening(host: str, port: int, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host.strip("[]"), port), timeout=0.5):
                return
        except OSError:
            pass
        if proc.poll() is not None:
            raise OSError(f"the rerun viewer server exited with status {proc.returncode} (port {port} in use?)")
        if time.monotonic() > deadline:
            raise OSError(f"the rerun viewer server did not listen on {host}:{port} within {timeout_s:g} s")
        time.sleep(0.05)


@dataclass
class RerunServer:
    """A running ``rerun --serve-web`` (see module docstring); :meth:`stop` ends it."""

    host: str
    grpc_port: int
    web_port: int
    process: subprocess.Popen[bytes]
    #: Where the process writes its warnings (a temporary file: a pipe nobody reads could fill).
    stderr: IO[bytes]

    @property
    def grpc_url(self) -> str:
        return grpc_url(self.host, self.grpc_port)

    @property
    def web_url(self) -> str:
        return web_url(self.host, self.web_port, self.grpc_port)

    @classmethod
    def start(cls, *, host: str = "127.0.0.1", grpc_port: int = 0, web_port: int = 0,
              server_memory_limit_mb: int = 512, files: tuple[Path, ...] = (),
              timeout_s: float = 30.0) -> RerunServer:
        """Start it (port 0: a free one) and wait until both ports listen. With ``files``
        (``.rrd``) the server holds their recordings from the start."""
        grpc_port = grpc_port or free_port(host)
        web_port = web_port or free_port(host)
        for what, port in (("gRPC", grpc_port), ("web", web_port)):
            # checked first: a port another program listens on would answer the readiness probe below
            problem = port_problem(host, port)
            if problem is not None:
                raise OSError(errno.EADDRINUSE, f"cannot start the viewer on {host} (gRPC {grpc_port}, web "
                                                f"{web_port}): {what} port {port}: {problem}")
        cmd = [str(rerun_executable()), "--serve-web", "--bind", host.strip("[]"), "--port", str(grpc_port),
               "--web-viewer-port", str(web_port), "--server-memory-limit", f"{server_memory_limit_mb}MiB",
               *[str(f) for f in files]]
        env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "warn")}
        err = tempfile.TemporaryFile()  # noqa: SIM115 - kept open for the process's life, closed by stop()
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err, env=env)
        server = cls(host, grpc_port, web_port, proc, err)
        try:
            _wait_listening(host, grpc_port, proc, timeout_s)
            _wait_listening(host, web_port, proc, timeout_s)
            time.sleep(0.2)
            if proc.poll() is not None:
                raise OSError(f"the rerun viewer server exited with status {proc.returncode}")
        except OSError:
            said = server.stop().strip()
            raise OSError(f"cannot start the viewer on {host} (gRPC {grpc_port}, web {web_port}): "
                          f"{said.splitlines()[-1] if said else 'no message'}") from None
        logger.info("viewer serving", extra={"web_url": server.web_url, "grpc_url": server.grpc_url})
        return server

    def stop(self) -> str:
        """End the process; returns what it wrote to stderr."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.stderr.closed:
            return ""
        self.stderr.seek(0)
        said = self.stderr.read()
        self.stderr.close()
        return said.decode("utf-8", "replace")
