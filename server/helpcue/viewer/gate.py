"""The live viewer's door: the Rerun viewer server out of everyone's reach but the server's
user, its ports served through a gate that lets in that user's connections only.

``rerun --serve-web``'s gRPC port is a message proxy: whoever reaches it can read every
session shown, and *write* into the recordings (its ``WriteMessages`` takes any client), and
it has no tokens. So the live viewer keeps it where no one else can reach it:

* the server makes the two listening sockets, on ``viewer_host`` (:func:`listen`), and
  starts the logger process in a network namespace of its own (``unshare --user
  --map-root-user --net``: Linux user namespaces, no privilege needed) with them;
* in there the logger brings up its own loopback (:func:`loopback_up`) and starts the
  viewer server on it: no socket of the machine's network reaches it, whoever asks;
* :class:`Gate` accepts on the server's sockets (they belong to the machine's network,
  wherever the process that holds them is) and lets a connection through to the viewer
  server only when it comes from a process of the server's own user: the kernel's socket
  table (``/proc/SERVER_PID/net/tcp``, ``tcp6``) names the user of the connecting socket.
  Any other connection is closed at once.

That is the trust of a Unix socket of mode 0600: the logger (the server's child) writes,
the server's user reads (native and web viewers run as that user, or reach the machine
with ``ssh -L`` as it); another local user can neither write nor read. With
``viewer_host`` off loopback (``--insecure``) the table does not hold the far end's
user, so the gate lets everyone in, as the option says.
"""

from __future__ import annotations

import contextlib
import fcntl
import ipaddress
import logging
import os
import socket
import struct
import threading
from pathlib import Path

__all__ = ["Gate", "listen", "loopback_up", "peer_uid"]

logger = logging.getLogger(__name__)

_SIOCGIFFLAGS, _SIOCSIFFLAGS, _IFF_UP = 0x8913, 0x8914, 0x1
_BUFFER = 65536


def listen(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (0: a free port), inheritable by a child."""
    h = host.strip("[]")
    sock = socket.socket(socket.AF_INET6 if ":" in h else socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((h, port))
    sock.listen(64)
    sock.set_inheritable(True)
    return sock


def loopback_up() -> None:
    """Bring up ``lo`` in this (new) network namespace (it starts down)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        request = struct.pack("16sh", b"lo", 0)
        flags = struct.unpack("16sh", fcntl.ioctl(s, _SIOCGIFFLAGS, request))[1]
        fcntl.ioctl(s, _SIOCSIFFLAGS, struct.pack("16sh", b"lo", flags | _IFF_UP))


def _hex_address(host: str, port: int) -> str:
    """``host:port`` as ``/proc/net/tcp*`` writes it (the IP in 32-bit words of host order)."""
    ip = ipaddress.ip_address(host)
    raw = ip.packed
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return f"{words.hex().upper()}:{port:04X}"


def peer_uid(peer: tuple[str, int], listener: tuple[str, int], table_pid: int) -> int | None:
    """The user (as this process's user namespace sees it) of the socket that connected
    from ``peer`` to ``listener``, from the socket table of process ``table_pid``'s network;
    None when the table does not hold it (a peer on another machine)."""
    ip = ipaddress.ip_address(peer[0])
    v4 = ip.ipv4_mapped if isinstance(ip, ipaddress.IPv6Address) else None
    candidates = []
    for host in {str(ip), *([str(v4)] if v4 else []), *([f"::ffff:{v4}"] if v4 else [])}:
        for lhost in {listener[0], *(["::ffff:" + listener[0]] if ":" not in listener[0] else [])}:
            with contextlib.suppress(ValueError):
                candidates.append((_hex_address(host, peer[1]), _hex_address(lhost, listener[1])))
    for name in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/{table_pid}/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            if len(parts) > 7 and (parts[1], parts[2]) in candidates:
                return int(parts[7])
    return None


class Gate:
    """Accept on ``listeners``, and forward each connection of the server's user to
    ``target`` (module docstring). Runs on daemon threads; :meth:`close` stops accepting."""

    def __init__(self, routes: list[tuple[socket.socket, tuple[str, int]]], *, table_pid: int,
                 check_user: bool) -> None:
        self._routes = routes
        self._table_pid = table_pid
        self._check_user = check_user
        self._uid = os.getuid()
        self.refused = 0
        self._threads = [threading.Thread(target=self._accept, args=route, daemon=True, name="viewer-gate")
                         for route in routes]

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def close(self) -> None:
        for listener, _target in self._routes:
            with contextlib.suppress(OSError):
                listener.close()

    def _accept(self, listener: socket.socket, target: tuple[str, int]) -> None:
        local = listener.getsockname()[:2]
        while True:
            try:
                conn, peer = listener.accept()
            except OSError:
                return  # closed
            if self._check_user and peer_uid(peer[:2], local, self._table_pid) != self._uid:
                self.refused += 1
                if self.refused % 100 == 1:
                    logger.warning("viewer: a connection from %s of another user was refused (%d so far)",
                                   peer[0], self.refused)
                conn.close()
                continue
            threading.Thread(target=self._forward, args=(conn, target), daemon=True).start()

    @staticmethod
    def _forward(conn: socket.socket, target: tuple[str, int]) -> None:
        try:
            upstream = socket.create_connection(target, timeout=10)
        except OSError:
            conn.close()
            return
        upstream.settimeout(None)
        pump = threading.Thread(target=_pump, args=(upstream, conn), daemon=True)
        pump.start()
        _pump(conn, upstream)
        pump.join()
        for s in (conn, upstream):
            s.close()


def _pump(src: socket.socket, dst: socket.socket) -> None:
    """Copy ``src`` to ``dst`` until ``src`` ends; then end ``dst``'s sending side."""
    buffer = bytearray(_BUFFER)
    view = memoryview(buffer)
    try:
        while True:
            n = src.recv_into(buffer)
            if n == 0:
                break
            dst.sendall(view[:n])
    except OSError:
        pass
    with contextlib.suppress(OSError):
        dst.shutdown(socket.SHUT_WR)
