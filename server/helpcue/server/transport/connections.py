"""Connection limits beyond what gRPC checks itself: a deadline for a connection's first
call, and a limit per peer address.

gRPC (C core) bounds the connections of the main port (``grpc.max_allowed_incoming_connections``
= ``max_connections``: one more is closed as it is accepted, before any handshake), the
handshake time (``handshake_timeout_s``), idle and old connections (``max_connection_idle_s``,
``max_connection_age_s``) and the pings it accepts. It does not say which connections exist,
so it cannot tell a robot's connection from one that finished its HTTP/2 handshake and sent
nothing since (free before authentication: 1024 of them once used up the file descriptors).
The :class:`ConnectionGuard` does, on Linux, from the kernel's socket table:

* every ``interval_s`` it lists the process's own TCP connections of the main port: the
  socket descriptors of ``/proc/self/fd``, each new socket's local and peer address read
  once (``getsockname``/``getpeername`` on a duplicate of its descriptor) and kept by its
  inode. (The kernel's socket table, ``/proc/self/net/tcp*``, walks every bucket of the
  machine's TCP hash table on each read: ~20 ms a sweep, whatever this process holds.);
* a connection counts as *called* once a call of it reached a handler (the servicer, or
  a handler wrapped by :class:`CallInterceptor`; a call refused by the token check does
  not count);
* a connection not called within ``first_request_timeout_s`` of being first seen is
  closed (``first_request_timeout``);
* a peer address (the client's IP, whatever its port) with more than ``per_peer``
  connections has the excess closed: those never called first, oldest first, then its
  newest (``per_peer``).

A connection is closed by shutting down a duplicate of its descriptor (checked to be the
same socket): gRPC sees the connection end and frees it as for a peer that went away.
Each closing is counted (``on_close(reason)``: ``helpcue_connections_closed_total``). On a
system without ``/proc/self/fd`` the guard does nothing (logged once).
"""

from __future__ import annotations

import asyncio
import inspect
import ipaddress
import logging
import os
import socket
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import grpc

from helpcue.server.tasks import cancel_and_wait

__all__ = ["CallInterceptor", "ConnectionGuard", "peer_key"]

logger = logging.getLogger(__name__)

#: (peer IP, peer port): one connection, as gRPC's peer string and the socket's peer name give it.
PeerKey = tuple[str, int]


def peer_key(peer: str) -> PeerKey | None:
    """A call's connection from gRPC's peer string (``ipv4:10.0.0.7:5000``,
    ``ipv6:[::1]:5000``; an IPv4 address mapped into IPv6 counts as the IPv4 one)."""
    kind, _, rest = peer.partition(":")
    if kind not in ("ipv4", "ipv6") or ":" not in rest:
        return None
    host, _, port = rest.rpartition(":")
    try:
        ip = ipaddress.ip_address(host.strip("[]"))
        if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
            ip = ip.ipv4_mapped
        return str(ip), int(port)
    except ValueError:
        return None


@dataclass(slots=True)
class _Conn:
    peer: PeerKey
    inode: int
    fd: int
    first_seen_s: float


class ConnectionGuard:
    """See the module docstring. ``seen`` may be called from the event loop; the sweep
    runs on a worker thread."""

    def __init__(self, port: int, *, per_peer: int, first_request_timeout_s: float,
                 on_close: Callable[[str], None] | None = None, interval_s: float | None = None) -> None:
        self.port = port
        self.per_peer = per_peer
        self.first_request_timeout_s = first_request_timeout_s
        self.interval_s = interval_s if interval_s is not None else min(1.0, first_request_timeout_s / 4)
        self._on_close = on_close
        self._called: set[PeerKey] = set()
        self._conns: dict[int, _Conn] = {}  # by inode
        #: Every socket inode of this process seen so far: its peer when it is a connection
        #: of the port, None when not (a listener, another port, not TCP).
        self._sockets: dict[int, PeerKey | None] = {}
        self._task: asyncio.Task[None] | None = None
        self.available = Path("/proc/self/fd").is_dir()

    def seen(self, peer: str) -> None:
        """A call of the connection ``peer`` (gRPC's peer string) reached a handler."""
        key = peer_key(peer)
        if key is not None:
            self._called.add(key)

    def start(self) -> None:
        if not self.available:
            logger.warning("no /proc/self/fd: first_request_timeout_s and max_connections_per_peer are not "
                           "enforced on this system (max_connections still is)")
            return
        self._task = asyncio.get_running_loop().create_task(self._run(), name="helpcue-connection-guard")

    async def stop(self) -> None:
        await cancel_and_wait(self._task)
        self._task = None

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        closed: list[str] = []
        while True:
            # Under a flood (the last sweep closed some) sweep four times as often.
            await asyncio.sleep(self.interval_s / 4 if closed else self.interval_s)
            try:
                closed = await loop.run_in_executor(None, self.sweep, time.monotonic())
            except OSError as exc:  # pragma: no cover - /proc went away
                logger.warning("connection guard: %s", exc)
                closed = []
                continue
            for reason in closed:
                if self._on_close is not None:
                    self._on_close(reason)

    # ------------------------------------------------------------ one sweep
    def _table(self) -> dict[int, tuple[PeerKey, int]]:
        """The connections of the port: inode → (peer, a descriptor of this process that holds it)."""
        out: dict[int, tuple[PeerKey, int]] = {}
        known = self._sockets
        now: dict[int, PeerKey | None] = {}
        with os.scandir("/proc/self/fd") as entries:
            for entry in entries:
                try:
                    target = os.readlink(entry.path)
                except OSError:
                    continue
                if not target.startswith("socket:["):
                    continue
                inode, fd = int(target[8:-1]), int(entry.name)
                peer = known[inode] if inode in known else _peer_of(fd, inode, self.port)
                now[inode] = peer
                if peer is not None:
                    out[inode] = (peer, fd)
        self._sockets = now  # sockets closed since are forgotten
        return out

    def sweep(self, now_s: float) -> list[str]:
        """Apply the rules once (module docstring); the reasons of the connections closed."""
        conns: dict[int, _Conn] = {}
        for inode, (peer, fd) in self._table().items():
            old = self._conns.get(inode)
            conns[inode] = _Conn(peer, inode, fd, old.first_seen_s if old is not None else now_s)
        self._conns = conns
        live_peers = {c.peer for c in conns.values()}
        self._called &= live_peers  # a key of a connection that is gone must not vouch for a new one
        called = self._called
        closing: dict[int, str] = {}
        for c in conns.values():
            if c.peer not in called and now_s - c.first_seen_s >= self.first_request_timeout_s:
                closing[c.inode] = "first_request_timeout"
        by_ip: dict[str, list[_Conn]] = {}
        for c in conns.values():
            if c.inode not in closing:
                by_ip.setdefault(c.peer[0], []).append(c)
        for group in by_ip.values():
            excess = len(group) - self.per_peer
            if excess <= 0:
                continue
            # Never called, oldest first; then the newest.
            order = sorted(group, key=lambda c: (c.peer in called, c.first_seen_s if c.peer not in called
                                                 else -c.first_seen_s))
            for c in order[:excess]:
                closing[c.inode] = "per_peer"
        done = []
        for inode, reason in closing.items():
            if _shut(conns[inode]):
                done.append(reason)
                del self._conns[inode]
        if done:
            logger.info("connections closed", extra={"closed": len(done), "reasons": sorted(set(done))})
        return done


def _peer_of(fd: int, inode: int, port: int) -> PeerKey | None:
    """The peer of the TCP connection on local ``port`` that descriptor ``fd`` holds (still
    socket ``inode``), or None (not such a connection, or the descriptor went away)."""
    try:
        dup = os.dup(fd)
    except OSError:
        return None
    try:
        with socket.socket(fileno=dup) as s:
            if os.fstat(s.fileno()).st_ino != inode or s.type != socket.SOCK_STREAM:
                return None
            if s.family not in (socket.AF_INET, socket.AF_INET6) or s.getsockname()[1] != port:
                return None
            host, peer_port = s.getpeername()[:2]
    except OSError:  # a listener (not connected), or closed meanwhile
        return None
    ip: ipaddress.IPv4Address | ipaddress.IPv6Address = ipaddress.ip_address(host.split("%", 1)[0])
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return str(ip), int(peer_port)


def _shut(conn: _Conn) -> bool:
    """Shut ``conn`` down through a duplicate of its descriptor, if it is still that socket."""
    try:
        dup = os.dup(conn.fd)
    except OSError:
        return False
    try:
        if os.fstat(dup).st_ino != conn.inode:  # the descriptor was closed and reused meanwhile
            return False
        with socket.socket(fileno=os.dup(dup)) as s:
            s.shutdown(socket.SHUT_RDWR)
        return True
    except OSError:
        return False
    finally:
        os.close(dup)


if TYPE_CHECKING:
    Handler = grpc.RpcMethodHandler[Any, Any]
    Context = grpc.aio.ServicerContext[Any, Any]
else:
    Handler = grpc.RpcMethodHandler
    Context = grpc.aio.ServicerContext


class CallInterceptor(grpc.aio.ServerInterceptor):
    """Tells the guard of every call that reaches a handler (wrapping the handler), except
    the methods in ``marked_by_servicer``, whose servicer tells it itself (so that its
    streams carry no wrapper). Put it after the token check, so that a refused call does
    not count."""

    def __init__(self, guard: ConnectionGuard, marked_by_servicer: frozenset[str] = frozenset()) -> None:
        self._guard = guard
        self._skip = marked_by_servicer

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[Handler | None]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> Handler | None:
        handler = await continuation(handler_call_details)
        if handler is None or handler_call_details.method in self._skip:
            return handler
        return _marking(handler, self._guard)


def _marking(handler: Handler, guard: ConnectionGuard) -> Handler:
    """``handler``, telling ``guard`` of each call first (a streaming behavior stays what
    it was: an async generator, or a coroutine that writes with ``context.write``)."""
    des, ser = handler.request_deserializer, handler.response_serializer
    for kind, make in (("unary_unary", grpc.unary_unary_rpc_method_handler),
                       ("unary_stream", grpc.unary_stream_rpc_method_handler),
                       ("stream_unary", grpc.stream_unary_rpc_method_handler),
                       ("stream_stream", grpc.stream_stream_rpc_method_handler)):
        inner = getattr(handler, kind)
        if inner is not None:
            return make(_marked(inner, guard), des, ser)
    return handler  # pragma: no cover - a handler has one behavior


def _marked(inner: Callable[..., Any], guard: ConnectionGuard) -> Callable[..., Any]:
    if inspect.isasyncgenfunction(inner):
        async def generator(request: Any, context: Context) -> Any:
            guard.seen(context.peer())
            async for out in inner(request, context):
                yield out

        return generator

    async def coroutine(request: Any, context: Context) -> Any:
        guard.seen(context.peer())
        result = inner(request, context)
        return await result if inspect.isawaitable(result) else result

    return coroutine
