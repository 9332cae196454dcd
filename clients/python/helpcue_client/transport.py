"""The seam between the clients and gRPC: what :class:`~helpcue_client.Client` and
:class:`~helpcue_client.AsyncClient` call, as httpx's clients call only
``BaseTransport.handle_request``.

A transport has the shape of the generated ``NeedServiceStub`` (its method names are
the service's, hence CamelCase), so the stub of a real channel is the transport as it
is, and :mod:`helpcue_client.mock` is one in memory: the clients' resume loops run
against it with no server. :class:`SessionTransport` is the blocking stub's shape,
:class:`AsyncSessionTransport` the ``grpc.aio`` one's. A transport raises grpc's errors
(a :class:`grpc.RpcError` with ``.code()`` and ``.details()``); the clients turn them into
:mod:`helpcue_client.errors`.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Iterator
from typing import Protocol

from helpcue_client.core import Metadata
from helpcue_client.proto import helpcue_pb2 as pb

__all__ = ["AsyncSessionCall", "AsyncSessionTransport", "SessionCall", "SessionTransport"]

class SessionCall(Protocol):
    """A blocking ``Session`` call: its server messages (iterating raises the call's
    error), and ``cancel``."""

    def __iter__(self) -> Iterator[pb.ServerMessage]: ...

    def cancel(self) -> bool: ...


class AsyncSessionCall(Protocol):
    """A ``grpc.aio`` ``Session`` call: its server messages, and ``cancel`` (after which
    iterating raises :class:`asyncio.CancelledError`)."""

    def __aiter__(self) -> AsyncIterator[pb.ServerMessage]: ...

    def cancel(self) -> bool: ...


class SessionTransport(Protocol):
    """What :class:`~helpcue_client.Client` calls (the blocking ``NeedServiceStub``)."""

    def Session(self, request_iterator: Iterator[pb.ClientMessage], *,  # noqa: N802 (the stub's name)
                metadata: Metadata) -> SessionCall: ...

    def ScoreUtterance(self, request: pb.ScoreUtteranceRequest, *,  # noqa: N802
                       metadata: Metadata) -> pb.ScoreUtteranceResponse: ...

    def GetSessionState(self, request: pb.GetSessionStateRequest, *,  # noqa: N802
                        metadata: Metadata) -> pb.GetSessionStateResponse: ...


class AsyncSessionTransport(Protocol):
    """What :class:`~helpcue_client.AsyncClient` calls (the ``grpc.aio`` ``NeedServiceStub``)."""

    def Session(self, request_iterator: AsyncIterator[pb.ClientMessage], *,  # noqa: N802
                metadata: Metadata) -> AsyncSessionCall: ...

    def ScoreUtterance(self, request: pb.ScoreUtteranceRequest, *,  # noqa: N802
                       metadata: Metadata) -> Awaitable[pb.ScoreUtteranceResponse]: ...

    def GetSessionState(self, request: pb.GetSessionStateRequest, *,  # noqa: N802
                        metadata: Metadata) -> Awaitable[pb.GetSessionStateResponse]: ...
