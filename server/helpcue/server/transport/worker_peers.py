"""Inside one worker of ``helpcue serve --workers N``: its peers, the model admin that acts
on every worker, health over all of them, sessions handed over between them.

Each worker (:mod:`helpcue.server.workers` starts them) serves, beside the shared public
port, an internal gRPC server on a Unix socket in the run folder (mode 700: only the
server's own user reaches it), ``worker-<i>.sock``, with the plain local
``helpcue.v1.ModelAdmin`` and four internal calls (JSON bodies):

* ``Status``: whether this worker serves (started, not draining), its pid;
* ``State`` / ``Restore``: its registry's serving state (:mod:`helpcue.server.models.serving_state`
  document), and setting it to a given one (versions loaded or unloaded, defaults,
  histories, canaries);
* ``HandOver`` / ``Holds``: a detached session given up to the worker its client reached
  on reconnect (the kernel spreads connections over the workers: a resumed stream may land
  on another), sealed with the workers' shared snapshot key; whether this worker holds
  a session id (ids are the deployment's, not one worker's).

The public ``ModelAdmin`` of a worker (:class:`WorkerAdmin`) runs a change on every worker,
one change at a time on the host (a lock file in the run folder): the call is made on each
worker through its internal socket (the worker that took it among them), and if any refuses
or cannot be reached, the workers that applied it are set back to the state they had
(``Restore``): all or none. A version that fails to load on one worker is therefore loaded
on none, and a change is refused while a worker is down. ``List`` gathers every worker's
own view (``ListResponse.workers``; ``workers_differ`` when their registries differ) with
the sessions and estimates of all summed in ``versions``.

Health: the worker's public health service says SERVING only while it and every peer say
they serve (asked every :data:`HEALTH_POLL_S`); a peer that does not answer counts as not.
"""

from __future__ import annotations

import asyncio
import fcntl
import functools
import json
import logging
import os
import secrets
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import grpc

from helpcue.errors import HelpcueError, ProtocolError
from helpcue.proto import model_admin_pb2 as apb
from helpcue.proto import model_admin_pb2_grpc as apb_grpc
from helpcue.server.models import serving_state
from helpcue.server.models.registry import ModelRegistry
from helpcue.server.models.validation import load_version
from helpcue.server.sessions.registry import SessionRegistry
from helpcue.server.state.resumable import SessionKey
from helpcue.server.state.state_store import StoredSession
from helpcue.server.transport.admin import ModelAdminServicer
from helpcue.snapshots import SnapshotBinding, SnapshotKeys, seal

__all__ = ["HEALTH_POLL_S", "INTERNAL_SERVICE", "WorkerAdmin", "WorkerContext", "WorkerPeers", "socket_path"]

logger = logging.getLogger(__name__)

if TYPE_CHECKING:
    Context = grpc.aio.ServicerContext[Any, Any]
else:
    Context = grpc.aio.ServicerContext

#: The internal service's name (on the Unix sockets only).
INTERNAL_SERVICE = "helpcue.internal.Worker"
#: How often a worker asks its peers whether they serve (s).
HEALTH_POLL_S = 0.5
#: How long an internal call may take (s); a load may take its own time.
CALL_TIMEOUT_S = 5.0
LOAD_TIMEOUT_S = 600.0
#: How long a handed-over session's seal is valid (s): just for the hand-over.
HAND_OVER_TTL_S = 60.0


@dataclass(frozen=True, slots=True)
class WorkerContext:
    """Which worker this process is, of how many, and the run folder they share."""

    index: int
    count: int
    run_dir: Path


def socket_path(run_dir: Path, index: int) -> Path:
    return run_dir / f"worker-{index}.sock"


def _json(data: Any) -> bytes:
    return json.dumps(data, separators=(",", ":")).encode()


class WorkerPeers:
    """This worker's internal server and its channels to the others (module docstring)."""

    def __init__(self, context: WorkerContext, *, models: ModelRegistry, sessions: SessionRegistry,
                 local_admin: ModelAdminServicer, keys: SnapshotKeys) -> None:
        self.context = context
        self.models = models
        self.sessions = sessions
        self.local_admin = local_admin
        self.keys = keys
        #: This worker serves (started and not draining).
        self.serving = False
        self.server = grpc.aio.server()
        apb_grpc.add_ModelAdminServicer_to_server(local_admin, self.server)  # type: ignore[no-untyped-call]
        handlers = {
            "Status": self._status, "State": self._state, "Restore": self._restore,
            "HandOver": self._hand_over, "Holds": self._holds,
        }
        self.server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler(INTERNAL_SERVICE, {
            name: grpc.unary_unary_rpc_method_handler(fn, request_deserializer=json.loads, response_serializer=_json)
            for name, fn in handlers.items()}),))
        path = socket_path(context.run_dir, context.index)
        path.unlink(missing_ok=True)
        if not self.server.add_insecure_port(f"unix:{path}"):
            raise OSError(f"cannot listen on {path}")
        self._channels: dict[int, grpc.aio.Channel] = {}
        self._health_task: asyncio.Task[None] | None = None

    # ------------------------------------------------------------ life cycle
    async def start(self, set_health: Callable[[bool], Awaitable[None]]) -> None:
        await self.server.start()
        self._health_task = asyncio.get_running_loop().create_task(self._watch_health(set_health),
                                                                   name="helpcue-worker-health")

    async def stop(self) -> None:
        self.serving = False
        if self._health_task is not None:
            self._health_task.cancel()
        for channel in self._channels.values():
            await channel.close()
        await self.server.stop(0.5)

    def channel(self, index: int) -> grpc.aio.Channel:
        if index not in self._channels:
            self._channels[index] = grpc.aio.insecure_channel(f"unix:{socket_path(self.context.run_dir, index)}")
        return self._channels[index]

    async def call(self, index: int, method: str, body: Any, timeout_s: float = CALL_TIMEOUT_S) -> Any:
        """Internal ``method`` of worker ``index`` (raises grpc.aio.AioRpcError)."""
        fn = self.channel(index).unary_unary(f"/{INTERNAL_SERVICE}/{method}", request_serializer=_json,
                                             response_deserializer=json.loads)
        return await fn(body, timeout=timeout_s)

    @property
    def others(self) -> list[int]:
        return [i for i in range(self.context.count) if i != self.context.index]

    async def _watch_health(self, set_health: Callable[[bool], Awaitable[None]]) -> None:
        shown: bool | None = None
        while True:
            ok = self.serving
            if ok:
                for i in self.others:
                    try:
                        ok = bool((await self.call(i, "Status", {}, timeout_s=1.0))["serving"])
                    except grpc.aio.AioRpcError:
                        ok = False
                    if not ok:
                        break
            if ok != shown:
                await set_health(ok)
                shown = ok
            await asyncio.sleep(HEALTH_POLL_S)

    # ------------------------------------------------------------ internal calls (this worker's side)
    async def _status(self, _body: Any, _context: Context) -> dict[str, Any]:
        return {"serving": self.serving, "pid": os.getpid(), "index": self.context.index}

    async def _state(self, _body: Any, _context: Context) -> dict[str, Any]:
        return serving_state.document(self.models.serving_state())

    async def _restore(self, body: Any, context: Context) -> dict[str, Any]:
        try:
            await apply_serving_state(self.models, self.sessions, body["state"], self.context.run_dir)
        except HelpcueError as exc:
            await context.abort(grpc.StatusCode.FAILED_PRECONDITION, str(exc))
        return {"ok": True}

    async def _hand_over(self, body: Any, _context: Context) -> dict[str, Any]:
        """A detached session here, given up to the worker its client reached (None: no
        such session with that token here)."""
        key: SessionKey = (str(body["principal"]), str(body["session_id"]))
        det = self.sessions.resumable.get(key)
        if det is None or not det.takes(str(body["token"])):
            return {"found": False}
        self.sessions.resumable.pop(key)
        data = await det.snapshot
        binding = SnapshotBinding(key[1], key[0], time.time() + HAND_OVER_TTL_S, secrets.token_hex(16))
        return {"found": True, "sealed": seal(data, self.keys, binding).hex(), "bundle": det.engine.name,
                "version": det.engine.version, "last": det.last_estimate_s}

    async def _holds(self, body: Any, _context: Context) -> dict[str, Any]:
        key: SessionKey = (str(body["principal"]), str(body["session_id"]))
        return {"held": key in self.sessions.active or key in self.sessions.resumable}

    # ------------------------------------------------------------ sessions elsewhere (the asking side)
    async def claim(self, principal: str, session_id: str, token: str) -> StoredSession | None:
        """A session detached on another worker, handed over with ``token`` (None: none has it)."""
        for i in self.others:
            try:
                got = await self.call(i, "HandOver", {"principal": principal, "session_id": session_id,
                                                      "token": token})
            except grpc.aio.AioRpcError as exc:
                logger.warning("worker %d did not answer a hand-over: %s", i, exc.details())
                continue
            if got["found"]:
                return StoredSession(bytes.fromhex(got["sealed"]), str(got["bundle"]), int(got["version"]),
                                     float(got["last"]))
        return None

    async def held(self, principal: str, session_id: str) -> bool:
        for i in self.others:
            try:
                if (await self.call(i, "Holds", {"principal": principal, "session_id": session_id}))["held"]:
                    return True
            except grpc.aio.AioRpcError:
                continue
        return False

    async def use_snapshot(self, binding: SnapshotBinding) -> None:
        """Snapshots are single-use per worker without a state store (docs/deploy.md)."""


async def apply_serving_state(models: ModelRegistry, sessions: SessionRegistry, doc: dict[str, Any],
                              run_dir: Path) -> None:
    """Set ``models`` to the serving state ``doc`` (a :func:`serving_state.document`):
    versions it lists and this registry lacks are loaded (validated, warmed up), versions
    it does not list are unloaded (their sessions, if any, migrate to the default), then the
    defaults, histories and canaries are set. BundleError when a version cannot be loaded."""
    path = run_dir / f"restore-{os.getpid()}-{secrets.token_hex(4)}.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    try:
        state = serving_state.read_state(path)
    finally:
        path.unlink(missing_ok=True)
    loop = asyncio.get_running_loop()
    wanted = {(name, v) for name, b in state.bundles.items() for v, _ in b.loaded}
    for name, b in state.bundles.items():
        for version, folder in b.loaded:
            if (name, version) not in models.versions:
                loaded = await loop.run_in_executor(models.pool, functools.partial(load_version, folder, name=name,
                                                                                   version=version))
                models.publish(loaded)
    models.set_tracks(state)
    for key in [k for k in models.versions if k not in wanted]:
        if sessions.sessions_on(models.engines[key]):
            raise ProtocolError(f"bundle {key[0]!r} version {key[1]} has sessions on this worker",
                                field="bundle_version")
        models.remove(key[0], key[1])
    models.persist()


class WorkerAdmin(apb_grpc.ModelAdminServicer):
    """The public ``helpcue.v1.ModelAdmin`` of a worker: every change on every worker, all
    or none; ``List`` with each worker's view (module docstring)."""

    def __init__(self, peers: WorkerPeers, local: ModelAdminServicer) -> None:
        self.peers = peers
        self.local = local
        #: One change at a time from this worker (the host's lock file orders the workers).
        self._lock = asyncio.Lock()

    def _stub(self, index: int) -> apb_grpc.ModelAdminStub:
        return apb_grpc.ModelAdminStub(self.peers.channel(index))  # type: ignore[no-untyped-call]

    async def _abort(self, context: Context, code: grpc.StatusCode, details: str) -> NoReturn:
        self.local.metrics.errors.labels(code.name).inc()
        await context.abort(code, details)
        raise AssertionError("unreachable")  # pragma: no cover - abort raises

    async def _host_lock(self) -> int:
        """The run folder's admin lock (one change at a time on the host); its descriptor."""
        fd = os.open(self.peers.context.run_dir / "admin.lock", os.O_RDWR | os.O_CREAT, 0o600)
        await asyncio.get_running_loop().run_in_executor(None, fcntl.flock, fd, fcntl.LOCK_EX)
        return fd

    async def _everywhere(self, method: str, request: Any, context: Context, timeout_s: float) -> Any:
        """``method`` on every worker, all or none (module docstring); this worker's answer."""
        async with self._lock:
            fd = await self._host_lock()
            try:
                before = serving_state.document(self.local.models.serving_state())
                indices = range(self.peers.context.count)
                calls = [getattr(self._stub(i), method)(request, timeout=timeout_s) for i in indices]
                results = await asyncio.gather(*calls, return_exceptions=True)
                failed = [(i, r) for i, r in zip(indices, results, strict=True) if isinstance(r, BaseException)]
                if not failed:
                    return results[self.peers.context.index]
                for i, r in zip(indices, results, strict=True):  # set back those that applied it
                    if not isinstance(r, BaseException):
                        try:
                            await self.peers.call(i, "Restore", {"state": before}, timeout_s=LOAD_TIMEOUT_S)
                        except grpc.aio.AioRpcError as exc:
                            logger.error("worker %d not set back after a refused change: %s", i, exc.details())
                i, error = failed[0]
                if isinstance(error, grpc.aio.AioRpcError):
                    code = error.code()
                    if code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED):
                        code, details = grpc.StatusCode.UNAVAILABLE, (
                            f"worker {i} did not answer ({error.details()}): the change was made on no worker")
                    else:
                        details = error.details() or ""
                        if len(failed) < self.peers.context.count:
                            details += f" (worker {i}; the change was made on no worker)"
                    await self._abort(context, code, details)
                raise error
            finally:
                os.close(fd)

    async def Load(self, request: apb.LoadRequest, context: Context) -> apb.LoadResponse:  # noqa: N802
        resp: apb.LoadResponse = await self._everywhere("Load", request, context, LOAD_TIMEOUT_S)
        return resp

    async def SetDefault(self, request: apb.SetDefaultRequest,  # noqa: N802
                         context: Context) -> apb.SetDefaultResponse:
        resp: apb.SetDefaultResponse = await self._everywhere("SetDefault", request, context, CALL_TIMEOUT_S)
        return resp

    async def SetCanary(self, request: apb.SetCanaryRequest,  # noqa: N802
                        context: Context) -> apb.SetCanaryResponse:
        resp: apb.SetCanaryResponse = await self._everywhere("SetCanary", request, context, CALL_TIMEOUT_S)
        return resp

    async def Rollback(self, request: apb.RollbackRequest, context: Context) -> apb.RollbackResponse:  # noqa: N802
        resp: apb.RollbackResponse = await self._everywhere("Rollback", request, context, CALL_TIMEOUT_S)
        return resp

    async def Unload(self, request: apb.UnloadRequest, context: Context) -> apb.UnloadResponse:  # noqa: N802
        resp: apb.UnloadResponse = await self._everywhere("Unload", request, context, CALL_TIMEOUT_S)
        total = resp.sessions_migrated
        return apb.UnloadResponse(sessions_migrated=total)

    async def Validate(self, request: apb.ValidateRequest,  # noqa: N802
                       context: Context) -> apb.ValidateResponse:
        return await self.local.Validate(request, context)

    async def List(self, request: apb.ListRequest, context: Context) -> apb.ListResponse:  # noqa: N802
        async def view(i: int) -> apb.WorkerView:
            try:
                got: apb.ListResponse = await self._stub(i).List(request, timeout=CALL_TIMEOUT_S)
                pid = (await self.peers.call(i, "Status", {}))["pid"]
            except grpc.aio.AioRpcError as exc:
                return apb.WorkerView(worker=i, reachable=False, problem=f"{exc.code().name}: {exc.details()}")
            return apb.WorkerView(worker=i, pid=int(pid), versions=got.versions, reachable=True,
                                  server_default_bundle=got.server_default_bundle, server_default=got.server_default)

        views = await asyncio.gather(*(view(i) for i in range(self.peers.context.count)))
        mine = views[self.peers.context.index]
        summed = []
        for v in mine.versions:
            total = apb.VersionInfo()
            total.CopyFrom(v)
            for other in views:
                if other is mine:
                    continue
                for o in other.versions:
                    if (o.bundle_name, o.bundle_version) == (v.bundle_name, v.bundle_version):
                        total.active_sessions += o.active_sessions
                        total.resumable_sessions += o.resumable_sessions
                        total.sessions_default += o.sessions_default
                        total.sessions_canary += o.sessions_canary
                        total.sessions_explicit += o.sessions_explicit
                        total.sessions_migrated += o.sessions_migrated
                        total.estimates += o.estimates
            summed.append(total)
        return apb.ListResponse(versions=summed, server_default_bundle=mine.server_default_bundle,
                                server_default=mine.server_default, workers=views,
                                workers_differ=len({registry_view(v) for v in views}) > 1)


def registry_view(view: apb.WorkerView) -> tuple[Any, ...]:
    """What must agree between workers: each version's files and role, the server's default
    and canary (not their sessions); an unreachable worker differs."""
    if not view.reachable:
        return ("unreachable", view.worker)
    versions = tuple(sorted((v.bundle_name, v.bundle_version, v.files_sha256, v.status, v.canary_percent,
                             v.server_default, v.server_canary_percent) for v in view.versions))
    sd = view.server_default
    return versions, view.server_default_bundle, sd.bundle_name, sd.bundle_version, sd.canary_percent
