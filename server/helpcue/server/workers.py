"""``helpcue serve --workers N``: N server processes behind one port.

The parent process never serves gRPC itself. It reserves the port (and the ops port) with
``SO_REUSEPORT``, as grpc's ``examples/python/multiprocessing`` does, then starts N workers
(``multiprocessing``'s *spawn*: no gRPC state is ever forked); each worker is a whole
``helpcue serve`` (:func:`helpcue.server.app.serve`) that binds the same port with
``grpc.so_reuseport``, so the kernel spreads new connections over the workers and a
connection, with every stream on it, stays on the worker that accepted it. What the workers
share lives in a run folder of the parent's (mode 700, removed at exit):

* ``snapshot.keys``: a snapshot key made for the run when the server has no
  ``snapshot_keys_file``, so a session detached on one worker resumes on another and
  ``GetSessionState`` snapshots resume on any;
* ``serving-<i>.json``: each worker's serving state (worker 0 keeps the ``state_file`` given,
  if any, which every worker restores at start), so a worker that is restarted comes back
  with the versions and defaults it had;
* ``worker-<i>.sock``: each worker's internal socket (:mod:`helpcue.server.transport.worker_peers`:
  the model admin on every worker, health over all, sessions handed over between them);
* ``worker-<i>.ports``: its ports, once it serves.

The parent serves the one Prometheus endpoint (``metrics_port``): each worker's metrics
(each worker serves its own on a loopback port of its own) with a ``worker`` label, and
``helpcue_worker_up{worker}``. It writes ``--port-file`` once every worker serves. A
worker that exits is started again (its sessions resume on the others meanwhile, from
the state store or not at all: docs/deploy.md); one that keeps failing at start stops the
server. SIGTERM or SIGINT: every worker drains, then the parent exits 0.
"""

from __future__ import annotations

import contextlib
import ctypes
import http.server
import logging
import multiprocessing
import os
import secrets
import shutil
import signal
import socket
import tempfile
import threading
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import replace
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

from helpcue.server.config import ServerConfig
from helpcue.server.transport.worker_peers import WorkerContext

__all__ = ["merged_metrics", "resolve_workers", "serve_workers"]

logger = logging.getLogger(__name__)

#: A worker that exits within this time of its start counts as failing to start (s).
START_WINDOW_S = 30.0
#: Failed starts in a row after which the server stops.
MAX_FAILED_STARTS = 3


def resolve_workers(value: str) -> int:
    """``"auto"``: the cores of this machine; else the number given."""
    return max(1, os.cpu_count() or 1) if value.strip().lower() == "auto" else int(value)


def _reserve(host: str, port: int) -> socket.socket:
    """A socket bound to ``host:port`` with SO_REUSEPORT, not listening: it holds the port
    (0: a free one) for the workers, which bind it too."""
    family, kind, proto, _name, address = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM)[0]
    sock = socket.socket(family, kind, proto)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    try:
        sock.bind(address)
    except OSError as exc:
        sock.close()
        raise OSError(exc.errno, f"cannot listen on {host}:{port}: {exc.strerror or exc}") from exc
    return sock


def _die_with_parent() -> None:
    """Linux: this process gets SIGTERM when its parent dies (no orphaned workers)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _worker_main(config: ServerConfig, context: WorkerContext, log_format: str, level: int) -> None:
    """One worker process: a whole server on the shared port."""
    import asyncio

    from helpcue.server.app import serve
    from helpcue.server.observability.logs import configure_logging

    _die_with_parent()
    configure_logging(level, log_format)
    port_file = context.run_dir / f"worker-{context.index}.ports"
    asyncio.run(serve(config, port_file=port_file, worker=context))


def worker_configs(config: ServerConfig, run_dir: Path, count: int, port: int,
                   ops_port: int | None) -> list[ServerConfig]:
    """Each worker's config: the shared ports and snapshot key, its own state file and
    metrics port (module docstring)."""
    keys = config.snapshot_keys_file
    if keys is None:
        keys = run_dir / "snapshot.keys"
        keys.write_text(f"run-{secrets.token_hex(4)} {secrets.token_hex(32)}\n", encoding="utf-8")
        keys.chmod(0o600)
    out = []
    for i in range(count):
        state = run_dir / f"serving-{i}.json"
        if config.state_file is not None:
            if i == 0:
                state = config.state_file
            elif config.state_file.exists():
                shutil.copyfile(config.state_file, state)
        out.append(replace(config, port=port, ops_port=ops_port, snapshot_keys_file=keys, state_file=state,
                           metrics_host="127.0.0.1", metrics_port=None if config.metrics_port is None else 0,
                           workers=1))
    return out


def _worker_ports(run_dir: Path, index: int) -> list[int] | None:
    try:
        return [int(x) for x in (run_dir / f"worker-{index}.ports").read_text().split()]
    except (OSError, ValueError):
        return None


def merged_metrics(run_dir: Path, count: int) -> bytes:
    """Every worker's metrics in Prometheus text, each sample with its ``worker`` label, and
    ``helpcue_worker_up{worker}`` (0 for a worker whose metrics did not answer)."""
    from prometheus_client import CollectorRegistry, generate_latest
    from prometheus_client.metrics_core import Metric
    from prometheus_client.parser import text_string_to_metric_families

    families: dict[str, Metric] = {}
    up = Metric("helpcue_worker_up", "1 while the worker's metrics answer", "gauge")
    for i in range(count):
        ports = _worker_ports(run_dir, i)
        try:
            if not ports or len(ports) < 2 or not ports[1]:
                raise OSError("not serving")
            with urllib.request.urlopen(f"http://127.0.0.1:{ports[1]}/metrics", timeout=2.0) as r:
                text = r.read().decode()
        except OSError:
            up.add_sample("helpcue_worker_up", {"worker": str(i)}, 0.0)
            continue
        up.add_sample("helpcue_worker_up", {"worker": str(i)}, 1.0)
        for fam in text_string_to_metric_families(text):
            merged = families.get(fam.name)
            if merged is None:
                merged = families[fam.name] = Metric(fam.name, fam.documentation, fam.type, fam.unit)
            for s in fam.samples:
                merged.add_sample(s.name, {**s.labels, "worker": str(i)}, s.value, s.timestamp)

    class _Merged:
        def collect(self) -> Iterator[Metric]:
            yield up
            yield from families.values()

    registry = CollectorRegistry(auto_describe=False)
    registry.register(_Merged())
    return bytes(generate_latest(registry))


def _serve_metrics(host: str, port: int, run_dir: Path, count: int) -> http.server.ThreadingHTTPServer:
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            if self.path.split("?", 1)[0] not in ("/metrics", "/"):
                self.send_error(404)
                return
            body = merged_metrics(run_dir, count)
            self.send_response(200)
            self.send_header("Content-Type", "text/plain; version=0.0.4; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: Any) -> None:
            pass

    try:
        server = http.server.ThreadingHTTPServer((host, port), Handler)
    except OSError as exc:
        raise OSError(exc.errno, f"cannot listen on metrics {host}:{port}: {exc.strerror or exc}") from exc
    threading.Thread(target=server.serve_forever, name="helpcue-metrics", daemon=True).start()
    return server


def serve_workers(config: ServerConfig, *, port_file: Path | None = None, log_format: str = "text",
                  level: int = logging.INFO) -> int:
    """Run ``config.workers`` workers until SIGTERM or SIGINT (module docstring); the exit status."""
    count = config.workers
    run_dir = Path(tempfile.mkdtemp(prefix="helpcue-workers-"))
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
    held = [_reserve(config.host, config.port)]
    try:
        port = int(held[0].getsockname()[1])
        ops_port = None
        if config.ops_port is not None:
            held.append(_reserve(config.ops_host, config.ops_port))
            ops_port = int(held[1].getsockname()[1])
        configs = worker_configs(config, run_dir, count, port, ops_port)
        ctx = multiprocessing.get_context("spawn")

        def start(i: int) -> BaseProcess:
            (run_dir / f"worker-{i}.ports").unlink(missing_ok=True)
            proc = ctx.Process(target=_worker_main, name=f"helpcue-worker-{i}",
                               args=(configs[i], WorkerContext(i, count, run_dir), log_format, level))
            proc.start()
            return proc

        procs = [start(i) for i in range(count)]
        started = [time.monotonic()] * count
        failures = [0] * count
        while not all(_worker_ports(run_dir, i) for i in range(count)):
            if stop.is_set() or any(p.exitcode is not None for p in procs):
                logger.error("a worker did not start; stopping")
                return _stop(procs, config) or 2
            time.sleep(0.05)
        metrics = None
        if config.metrics_port is not None:
            metrics = _serve_metrics(config.metrics_host, config.metrics_port, run_dir, count)
        if port_file is not None:
            tmp = port_file.with_suffix(port_file.suffix + ".tmp")
            metrics_port = 0 if metrics is None else metrics.server_address[1]
            tmp.write_text(f"{port}\n{metrics_port}\n{ops_port or 0}\n", encoding="utf-8")
            tmp.replace(port_file)
        logger.info("serving", extra={"address": f"{config.host}:{port}", "workers": count,
                                      "pids": [p.pid for p in procs]})
        while not stop.wait(0.2):
            for i, p in enumerate(procs):
                if p.exitcode is None:
                    continue
                quick = time.monotonic() - started[i] < START_WINDOW_S
                failures[i] = failures[i] + 1 if quick else 1
                logger.warning("worker %d exited (%s); starting it again", i, p.exitcode)
                if failures[i] >= MAX_FAILED_STARTS:
                    logger.error("worker %d failed %d times in a row; stopping", i, failures[i])
                    _stop(procs, config)
                    return 1
                procs[i], started[i] = start(i), time.monotonic()
        code = _stop(procs, config)
        if metrics is not None:
            metrics.shutdown()
        return code
    finally:
        for sock in held:
            sock.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        shutil.rmtree(run_dir, ignore_errors=True)


def _stop(procs: list[BaseProcess], config: ServerConfig) -> int:
    """SIGTERM every worker (each drains), wait, kill what is left; 0 when all exited 0."""
    for p in procs:
        if p.exitcode is None and p.pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + config.drain_grace_s + 15.0
    for p in procs:
        p.join(max(0.1, deadline - time.monotonic()))
        if p.exitcode is None:
            p.kill()
            p.join(5)
    return 0 if all(p.exitcode == 0 for p in procs) else 1
