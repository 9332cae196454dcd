"""Build, start, drain and stop the server.

``server, port = await create_server(config)`` loads, validates and warms up the
bundles into the model registry (:mod:`helpcue.server.models.registry`; a
:class:`~helpcue.errors.BundleError` fails the start), builds the ``grpc.aio`` server with
the session servicer, the model admin service (:mod:`helpcue.server.transport.admin`), the health
service (NOT_SERVING until :meth:`HelpcueServer.start` has warmed up perception) and
reflection (``v1`` and ``v1alpha``, :mod:`helpcue.server.transport.reflection`), and binds
cannot be bound is an :class:`OSError` "cannot listen on HOST:PORT: address in use").
``await serve(config)`` runs it until SIGTERM/SIGINT, then drains.

Drain (:meth:`HelpcueServer.drain`): health goes NOT_SERVING, new calls get UNAVAILABLE,
every open session is ended cleanly with its last estimates within ``drain_grace_s``,
then the gRPC server stops.

Connections (:func:`grpc_options`, :mod:`helpcue.server.transport.connections`): gRPC closes a
connection beyond ``max_connections`` as it is accepted, one that does not finish its
handshake, one idle or too old; the connection guard closes one that makes no call in
time and a peer's excess; the file-descriptor limit is raised to what the limits need.
With ``ops_port`` a second gRPC server serves health, reflection and ``ModelAdmin`` only,
on connections of its own (at most :data:`OPS_MAX_CONNECTIONS`), so they answer while the
main port is at its limits.

With ``config.viewer`` the server is also an observer's host (:mod:`helpcue.observer`): a
:class:`helpcue.viewer.live.LiveViewer` watches the sessions it is told to, started
before the server reports SERVING and stopped after the last session closed.
"""

from __future__ import annotations

import asyncio
import dataclasses
import errno
import gc
import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc

from helpcue.errors import ParameterError
from helpcue.perception import warm_up_perception
from helpcue.proto import helpcue_pb2, helpcue_pb2_grpc, model_admin_pb2, model_admin_pb2_grpc
from helpcue.server.config import LOOPBACK_HOSTS, ServerConfig
from helpcue.server.models.registry import ModelRegistry
from helpcue.server.observability.metrics import Metrics
from helpcue.server.sessions.checkpoints import Checkpoints
from helpcue.server.sessions.registry import SessionRegistry
from helpcue.server.state.state_store import RedisStateStore
from helpcue.server.transport.admin import ModelAdminServicer
from helpcue.server.transport.connections import CallInterceptor, ConnectionGuard
from helpcue.server.transport.reflection import enable_reflection
from helpcue.server.transport.security import AuthInterceptor, exposure_warnings, load_tokens, server_credentials
from helpcue.server.transport.servicer import NeedServicer
from helpcue.server.transport.worker_peers import WorkerAdmin, WorkerContext, WorkerPeers
from helpcue.snapshots import SnapshotKeys

__all__ = ["ADMIN_SERVICE_NAME", "OPS_MAX_CONNECTIONS", "SERVICE_NAME", "HelpcueServer", "bind_problem",
           "connection_limit", "create_server", "grpc_options", "load_models", "lower_thread_priority", "serve"]

logger = logging.getLogger(__name__)

SERVICE_NAME = helpcue_pb2.DESCRIPTOR.services_by_name["NeedService"].full_name


ADMIN_SERVICE_NAME = model_admin_pb2.DESCRIPTOR.services_by_name["ModelAdmin"].full_name


def bind_problem(host: str, port: int) -> tuple[str, int]:
    """Why ``host:port`` cannot be bound (after gRPC failed to): ``("address in use",
    EADDRINUSE)``, or the operating system's own words and errno."""
    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM)
        for family, kind, proto, _name, address in infos:
            with socket.socket(family, kind, proto) as probe:
                probe.bind(address)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            return "address in use", errno.EADDRINUSE
        return str(exc.strerror or exc), exc.errno or errno.EINVAL
    return "gRPC could not bind it", errno.EINVAL


#: Calls beyond the sessions and the streams waiting for their config that the server
#: takes at once (health checks, admin calls, ScoreUtterance, GetSessionState).
OTHER_CALLS = 64
#: Connections the ops port (health, reflection, ModelAdmin) takes at once.
OPS_MAX_CONNECTIONS = 64
#: File descriptors a server needs besides its connections (models, logs, pipes, threads' files).
FD_RESERVE = 256
#: HTTP/2 pings: the server pings an idle client every 20 s and drops one that does not answer
#: within 10 s; a client may ping at most every 5 s without data, 2 strikes and it is dropped.
KEEPALIVE_TIME_MS, KEEPALIVE_TIMEOUT_MS, MIN_PING_INTERVAL_MS, MAX_PING_STRIKES = 20_000, 10_000, 5_000, 2


def grpc_options(config: ServerConfig, *, max_connections: int, reuse_port: bool = False) -> list[tuple[str, Any]]:
    """The gRPC server arguments of a port: messages, pings, handshake, connection limits
    (a connection past its age is sent GOAWAY; its calls in progress go on, without limit);
    ``reuse_port``: the port is shared with the other workers (SO_REUSEPORT)."""
    return [
        ("grpc.max_receive_message_length", config.max_message_bytes),
        ("grpc.max_send_message_length", config.max_message_bytes),
        ("grpc.keepalive_time_ms", KEEPALIVE_TIME_MS),
        ("grpc.keepalive_timeout_ms", KEEPALIVE_TIMEOUT_MS),
        ("grpc.http2.min_ping_interval_without_data_ms", MIN_PING_INTERVAL_MS),
        ("grpc.http2.max_ping_strikes", MAX_PING_STRIKES),
        ("grpc.keepalive_permit_without_calls", 1),
        ("grpc.so_reuseport", 1 if reuse_port else 0),
        ("grpc.server_handshake_timeout_ms", round(config.handshake_timeout_s * 1000)),
        ("grpc.max_connection_idle_ms", round(config.max_connection_idle_s * 1000)),
        ("grpc.max_connection_age_ms", round(config.max_connection_age_s * 1000)),
        ("grpc.max_allowed_incoming_connections", max_connections),
        ("grpc.max_concurrent_streams", config.max_streams_per_connection),
    ]


#: The most connections a derived ``max_connections`` (None) allows.
MAX_DERIVED_CONNECTIONS = 16_384


def connection_limit(config: ServerConfig) -> tuple[int, int]:
    """The main port's connection limit and this process's soft open-file limit, raised to
    what the limit needs (up to the hard limit). ``max_connections`` None: the hard limit
    less :data:`FD_RESERVE` (and the ops port's), at most :data:`MAX_DERIVED_CONNECTIONS`;
    a set value the hard limit cannot hold is a ParameterError naming it."""
    import resource

    extra = FD_RESERVE + (OPS_MAX_CONNECTIONS if config.ops_port is not None else 0)
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    room = MAX_DERIVED_CONNECTIONS if hard == resource.RLIM_INFINITY else max(1, hard - extra)
    limit = config.max_connections if config.max_connections is not None else min(MAX_DERIVED_CONNECTIONS, room)
    need = limit + extra
    if hard != resource.RLIM_INFINITY and hard < need:
        raise ParameterError(f"this process may open at most {hard} files (ulimit -Hn); max_connections="
                             f"{limit} needs {need}: lower it or raise the limit", field="max_connections")
    if soft != resource.RLIM_INFINITY and soft < need:
        soft = need
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    return limit, int(soft)


def lower_thread_priority(nice: int) -> None:
    """Make the calling thread ``nice`` (Linux: a thread's own niceness; raising it needs no
    privilege). Elsewhere, or if it cannot, the thread keeps the process's priority."""
    if nice <= 0 or not hasattr(os, "setpriority"):
        return
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, max(nice, os.getpriority(os.PRIO_PROCESS, tid)))
    except OSError as exc:  # pragma: no cover - a sandbox that forbids it
        logger.warning("cannot lower the vision threads' priority: %s", exc)


def max_concurrent_rpcs(config: ServerConfig) -> int:
    """gRPC's limit of calls in progress: every session, every stream waiting for its
    config, and :data:`OTHER_CALLS` more, so health and admin calls always find room."""
    return config.max_sessions + config.max_unconfigured_streams + OTHER_CALLS


def load_models(config: ServerConfig) -> ModelRegistry:
    """Every bundle of ``config.bundles``, loaded, validated and warmed up (blocking;
    BundleError if one cannot be)."""
    return ModelRegistry.from_config(config)


class HelpcueServer:
    """The running pieces of one server (see module docstring)."""

    def __init__(self, config: ServerConfig, models: ModelRegistry, worker: WorkerContext | None = None) -> None:
        self.config = config
        #: Which worker of ``helpcue serve --workers N`` this is (None: the only process).
        self.worker = worker
        self.models = models
        self.engines = models.engines  # the registry's live dict of loaded versions
        self.metrics = Metrics()
        models.attach_metrics(self.metrics)
        self.engine_pool = ThreadPoolExecutor(1, thread_name_prefix="helpcue-engine")
        # Vision runs at a lower CPU priority: decoding and face models cannot take the cores
        # from speech, the engine and the event loop (docs/server.md, Fair share).
        self.perception_pool = ThreadPoolExecutor(config.perception_threads, thread_name_prefix="helpcue-vision",
                                                  initializer=lower_thread_priority, initargs=(config.perception_nice,))
        self.asr_pool = ThreadPoolExecutor(config.asr_threads + config.realtime_threads,
                                           thread_name_prefix="helpcue-asr")
        self.vad_pool = ThreadPoolExecutor(config.vad_threads + config.realtime_threads,
                                           thread_name_prefix="helpcue-vad")
        self.text_pool = ThreadPoolExecutor(config.text_threads + config.realtime_threads,
                                            thread_name_prefix="helpcue-text")
        self.perception = config.perception
        if config.snapshot_keys_file is not None:
            snapshot_keys = SnapshotKeys.from_file(config.snapshot_keys_file)
        else:
            snapshot_keys = SnapshotKeys.random()
            logger.info("no snapshot_keys_file: snapshots from GetSessionState resume on this process only")
        #: The session state store and each session's checkpoints in it (None: no store).
        self.store: RedisStateStore | None = None
        checkpoints = None
        if config.state_store is not None:
            self.store = RedisStateStore(config.state_store, ttl_s=config.state_store_ttl_s,
                                         on_up=lambda up: self.metrics.state_store_up.set(1 if up else 0))
            self.metrics.state_store_up.set(1)
            checkpoints = Checkpoints(self.store, engine_pool=self.engine_pool, keys=snapshot_keys,
                                      interval_s=config.checkpoint_interval_s, max_bytes=config.max_checkpoint_bytes,
                                      snapshot_ttl_s=config.snapshot_ttl_s, metrics=self.metrics)
        self.viewer: Any = None
        if config.viewer is not None:
            from helpcue.viewer.live import LiveViewer, isolation_problem

            isolate = not (config.insecure and isolation_problem() is not None)
            if not isolate:
                logger.warning("viewer: no user namespaces here (--insecure): its gRPC port takes writes from any "
                               "local user")
            self.viewer = LiveViewer(dataclasses.replace(
                config.viewer, any_user=config.viewer.host not in LOOPBACK_HOSTS, isolate=isolate))
        self.registry = SessionRegistry(
            config, models.engines, metrics=self.metrics, engine_pool=self.engine_pool,
            perception_pool=self.perception_pool, asr_pool=self.asr_pool, vad_pool=self.vad_pool,
            text_pool=self.text_pool,
            perception=self.perception,
            default_of=lambda name: models.resolve(name, 0, ""), snapshot_keys=snapshot_keys, observer=self.viewer,
            checkpoints=checkpoints,
        )
        self.max_connections, self.fd_limit = connection_limit(config)
        tokens = load_tokens(config.tokens_file) if config.tokens_file is not None else None
        self.guard = ConnectionGuard(0, per_peer=config.max_connections_per_peer,
                                     first_request_timeout_s=config.first_request_timeout_s,
                                     on_close=lambda reason: self.metrics.connections_closed.labels(reason).inc())
        self.servicer = NeedServicer(config, self.registry, self.metrics, models, tokens, on_call=self.guard.seen)
        self.admin = ModelAdminServicer(models, self.registry, self.metrics)
        public_admin: ModelAdminServicer | WorkerAdmin = self.admin
        self.peers: WorkerPeers | None = None
        if worker is not None:  # the admin acts on every worker; resumes find sessions on the others
            self.peers = WorkerPeers(worker, models=models, sessions=self.registry, local_admin=self.admin,
                                     keys=snapshot_keys)
            self.registry.elsewhere = self.registry.checkpoints or self.peers
            public_admin = WorkerAdmin(self.peers, self.admin)
        auth: list[grpc.aio.ServerInterceptor] = []
        if tokens is not None:
            auth.append(
                AuthInterceptor(tokens, on_denied=lambda _m, code: self.metrics.errors.labels(code.name).inc())
            )
        calls = CallInterceptor(self.guard, marked_by_servicer=frozenset({f"/{SERVICE_NAME}/Session"}))
        self.grpc = grpc.aio.server(interceptors=[*auth, calls],
                                    options=grpc_options(config, max_connections=self.max_connections,
                                                         reuse_port=worker is not None),
                                    maximum_concurrent_rpcs=max_concurrent_rpcs(config))
        helpcue_pb2_grpc.add_NeedServiceServicer_to_server(self.servicer, self.grpc)  # type: ignore[no-untyped-call]
        self.health = health.aio.HealthServicer()
        services = (SERVICE_NAME, ADMIN_SERVICE_NAME, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name)
        self.ops: grpc.aio.Server | None = None
        if config.ops_port is not None:
            self.ops = grpc.aio.server(interceptors=auth, options=grpc_options(
                config, max_connections=OPS_MAX_CONNECTIONS, reuse_port=worker is not None),
                maximum_concurrent_rpcs=OTHER_CALLS)
        for server in (self.grpc, self.ops):
            if server is None:
                continue
            model_admin_pb2_grpc.add_ModelAdminServicer_to_server(public_admin, server)  # type: ignore[no-untyped-call]
            health_pb2_grpc.add_HealthServicer_to_server(self.health, server)
            enable_reflection(server, services if server is self.grpc else services[1:])
        creds = server_credentials(config)
        try:
            if creds is None:
                self.port = self.grpc.add_insecure_port(config.address)
            else:
                self.port = self.grpc.add_secure_port(config.address, creds)
        except RuntimeError:  # gRPC says only "Failed to bind"; find out why
            self.port = 0
        if self.port == 0:
            reason, code = bind_problem(config.host, config.port)
            raise OSError(code, f"cannot listen on {config.address}: {reason}")
        self.guard.port = self.port
        self.ops_port: int | None = None
        if self.ops is not None:
            assert config.ops_port is not None
            host = f"[{config.ops_host}]" if ":" in config.ops_host and not config.ops_host.startswith("[") \
                else config.ops_host
            address = f"{host}:{config.ops_port}"
            try:
                self.ops_port = (self.ops.add_insecure_port(address) if creds is None
                                 else self.ops.add_secure_port(address, creds))
            except RuntimeError:
                self.ops_port = 0
            if not self.ops_port:
                reason, code = bind_problem(config.ops_host, config.ops_port)
                raise OSError(code, f"cannot listen on {address} (ops_port): {reason}")
        self.metrics_port: int | None = None
        self._stopped = asyncio.Event()

    async def _set_health(self, status: Any) -> None:
        for service in ("", SERVICE_NAME):
            await self.health.set(service, status)

    async def start(self) -> None:
        """Start serving: NOT_SERVING while perception warms up (the bundles were warmed up
        as they were loaded), then SERVING."""
        await self._set_health(health_pb2.HealthCheckResponse.NOT_SERVING)
        if self.peers is not None:
            await self.peers.start(self._set_serving)
        await self.grpc.start()
        if self.ops is not None:
            await self.ops.start()
        self.guard.start()
        loop = asyncio.get_running_loop()
        t0 = time.monotonic()
        if self.config.warm_up_perception:
            for problem in await loop.run_in_executor(self.perception_pool, warm_up_perception, self.perception):
                logger.warning("perception not available: %s", problem)
        if self.viewer is not None:
            await loop.run_in_executor(None, self.viewer.start)
        self.registry.start()
        if self.store is not None and not await self.store.ping():
            logger.warning("state store %s not reachable at start: sessions are not checkpointed until it is",
                           self.store.url)
        if self.config.metrics_port is not None:
            self.metrics_port = self.metrics.serve_http(self.config.metrics_host, self.config.metrics_port)
        if self.peers is not None:  # SERVING once every worker serves (WorkerPeers watches them)
            self.peers.serving = True
        else:
            await self._set_health(health_pb2.HealthCheckResponse.SERVING)
        for warning in exposure_warnings(self.config):
            logger.warning("%s", warning)
        logger.info("serving", extra={"address": f"{self.config.host}:{self.port}", "metrics_port": self.metrics_port,
                                      "ops_port": self.ops_port, "fd_limit": self.fd_limit,
                                      "max_connections": self.max_connections,
                                      "bundles": [f"{n}:{v}" for n, v in self.engines],
                                      "warm_up_s": round(time.monotonic() - t0, 3),
                                      "tls": self.config.tls_cert_file is not None,
                                      "viewer": self.viewer.web_url if self.viewer is not None else None,
                                      "tokens": self.config.tokens_file is not None})

    async def drain(self) -> None:
        """NOT_SERVING, end open sessions cleanly, stop (see module docstring)."""
        if self._stopped.is_set():
            return
        logger.info("draining", extra={"active_sessions": len(self.registry.active)})
        if self.peers is not None:
            self.peers.serving = False
        await self.health.enter_graceful_shutdown()
        await self.registry.drain(self.config.drain_grace_s)
        await self.stop(grace_s=1.0)

    async def stop(self, grace_s: float | None = 0.0) -> None:
        if self._stopped.is_set():
            return
        self._stopped.set()
        await self.guard.stop()
        if self.ops is not None:
            await self.ops.stop(grace_s)
        await self.grpc.stop(grace_s)
        await self.registry.stop()
        if self.peers is not None:
            await self.peers.stop()
        if self.store is not None:
            await self.store.close()
        if self.viewer is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.viewer.stop)
        self.metrics.close()
        for pool in (self.engine_pool, self.perception_pool, self.asr_pool, self.vad_pool, self.text_pool):
            pool.shutdown(wait=False, cancel_futures=True)
        self.models.close()
        logger.info("stopped")

    async def _set_serving(self, serving: bool) -> None:
        await self._set_health(health_pb2.HealthCheckResponse.SERVING if serving
                               else health_pb2.HealthCheckResponse.NOT_SERVING)

    async def wait_for_termination(self) -> None:
        await self._stopped.wait()


async def create_server(config: ServerConfig, worker: WorkerContext | None = None) -> tuple[HelpcueServer, int]:
    """Load the bundles and build the server (not started); returns it and its port."""
    loop = asyncio.get_running_loop()
    models = await loop.run_in_executor(None, load_models, config)
    server = HelpcueServer(config, models, worker)
    return server, server.port


#: Young-generation threshold of the garbage collector in a serving process (default 700).
GC_GEN0_THRESHOLD = 10_000


def settle_gc() -> None:
    """Collect once, then move everything alive (bundles, models, modules) to the
    collector's permanent generation, and collect the young generation less often.

    Without this a full collection walks every object of the loaded models, and under
    load stalls the event loop for tens of milliseconds (up to 300 ms seen at 200
    sessions); after it, collections only see the objects made while serving. Objects
    frozen here are still freed by reference counting; only reference cycles among them
    are never collected, which is right for things that live as long as the process.
    """
    gc.collect()
    gc.freeze()
    _gen0, gen1, gen2 = gc.get_threshold()
    gc.set_threshold(GC_GEN0_THRESHOLD, gen1, gen2)


async def serve(config: ServerConfig, *, port_file: Path | None = None,
                on_ready: Callable[[HelpcueServer], None] | None = None, worker: WorkerContext | None = None) -> None:
    """Run until SIGTERM or SIGINT, then drain and exit (the process is the server:
    its garbage collector is settled with :func:`settle_gc` before it serves). ``worker``:
    one of ``helpcue serve --workers N`` (:mod:`helpcue.server.workers`)."""
    server, port = await create_server(config, worker)
    settle_gc()
    await server.start()
    if port_file is not None:
        tmp = port_file.with_suffix(port_file.suffix + ".tmp")
        tmp.write_text(f"{port}\n{server.metrics_port or 0}\n{server.ops_port or 0}\n", encoding="utf-8")
        tmp.replace(port_file)
    if on_ready is not None:
        on_ready(server)
    loop = asyncio.get_running_loop()
    drain_task: list[asyncio.Task[None]] = []

    def on_signal(signum: int) -> None:
        logger.info("signal %s received", signal.Signals(signum).name)
        if not drain_task:
            drain_task.append(loop.create_task(server.drain()))

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, on_signal, sig)
    await server.wait_for_termination()
    if drain_task:
        await drain_task[0]
