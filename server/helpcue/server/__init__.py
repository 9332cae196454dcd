"""The gRPC server: ``helpcue serve``.

One concept per module: :mod:`~helpcue.server.config` (the frozen :class:`ServerConfig`),
:mod:`~helpcue.server.app` (:func:`create_server`, :func:`serve`, drain),
:mod:`~helpcue.server.servicer` (proto ↔ engine translation only),
:mod:`~helpcue.server.sessions` (live sessions, the batching scheduler, resume),
:mod:`~helpcue.server.queues` (per-session input queues and their policies),
:mod:`~helpcue.server.backends` (perception backends for frames and audio),
:mod:`~helpcue.server.status` (the one error → gRPC status mapping),
:mod:`~helpcue.server.security` (TLS, bearer tokens, bind rules),
:mod:`~helpcue.server.metrics` (Prometheus), :mod:`~helpcue.server.logs` (structured logs).
"""

from __future__ import annotations

from helpcue.server.config import ServerConfig

__all__ = ["ServerConfig"]
