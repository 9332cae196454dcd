"""Several servers behind one client: each session id on one of them, by gRPC's ``ring_hash``.

``Client(["10.0.0.1:50051", "10.0.0.2:50051", "10.0.0.3:50051"])`` (or the same as one
comma-separated string) opens one channel over all of them: the target becomes an
``ipv4:`` (or ``ipv6:``) list and the channel's service config picks a backend per call by
a consistent hash of the call's ``session-id`` header (gRFC A76)::

    {"loadBalancingConfig": [{"ring_hash_experimental": {"requestHashHeader": "session-id"}}]}

Every session call carries that header with its session id (one the client draws when
the config has none), so a session's streams, and its resumes, go to the same server
while it is up; when that server fails its ring position falls to the next server on the
ring, where the session resumes from the state store (docs/deploy.md). Host names are
resolved once, here (``ipv4:`` takes addresses only). A single target is used as given.
"""

from __future__ import annotations

import json
import secrets
import socket
from collections.abc import Sequence

from helpcue_client.proto import helpcue_pb2 as pb

__all__ = ["RING_HASH_SERVICE_CONFIG", "SESSION_ID_HEADER", "channel_target", "parse_targets", "with_session_id"]

#: The header the ring hash is keyed by (lower case, as gRPC metadata keys are).
SESSION_ID_HEADER = "session-id"
#: The service config of a channel over several servers.
RING_HASH_SERVICE_CONFIG = json.dumps(
    {"loadBalancingConfig": [{"ring_hash_experimental": {"requestHashHeader": SESSION_ID_HEADER}}]})


def parse_targets(target: str | Sequence[str]) -> list[str]:
    """``"a:1,b:2"`` or ``["a:1", "b:2"]`` → ``["a:1", "b:2"]`` (blanks dropped)."""
    items = target.split(",") if isinstance(target, str) else list(target)
    out = [t.strip() for t in items if t.strip()]
    if not out:
        raise ValueError("expected at least one target HOST:PORT")
    return out


def _split(target: str) -> tuple[str, int]:
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ValueError(f"expected HOST:PORT, got {target!r}")
    return host.strip("[]"), int(port)


def channel_target(targets: Sequence[str]) -> tuple[str, list[tuple[str, str]]]:
    """The channel target and the channel options for ``targets``: one target as it is
    (no options), several as an address list with the ring-hash service config."""
    if len(targets) == 1:
        return targets[0], []
    v4: list[str] = []
    v6: list[str] = []
    for target in targets:
        host, port = _split(target)
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except socket.gaierror as exc:
            raise ValueError(f"cannot resolve {target!r}: {exc}") from None
        family, *_rest, address = infos[0]
        if family == socket.AF_INET:
            v4.append(f"{address[0]}:{port}")
        else:
            v6.append(f"[{address[0]}]:{port}")
    if v4 and v6:
        raise ValueError("the targets mix IPv4 and IPv6 addresses; one channel takes one family")
    scheme, addresses = ("ipv4", v4) if v4 else ("ipv6", v6)
    return f"{scheme}:{','.join(addresses)}", [("grpc.service_config", RING_HASH_SERVICE_CONFIG)]


def with_session_id(config: pb.ClientMessage) -> pb.ClientMessage:
    """``config`` with a session id: its own, or a fresh random one (the ring hash needs it
    before the server could choose one)."""
    if config.config.session_id:
        return config
    msg = pb.ClientMessage()
    msg.CopyFrom(config)
    msg.config.session_id = secrets.token_hex(8)
    return msg
