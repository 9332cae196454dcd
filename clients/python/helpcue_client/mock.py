"""In-memory transports, as httpx's ``MockTransport``: the whole client with no server::

    def server(msg: pb.ClientMessage, call: MockCall) -> list[pb.ServerMessage]:
        if msg.HasField("config"):
            return [pb.ServerMessage(started=pb.SessionStarted(session_id="s-1", resume_token="t"))]
        if call.index == 0 and len(call.received) == 3:
            raise status(grpc.StatusCode.UNAVAILABLE, "Socket closed")   # the stream breaks
        return []

    client = Client("127.0.0.1:1", transport=MockTransport(server))    # AsyncClient: AsyncMockTransport

The handler is the server side of every ``Session`` call: it is given each client message
as the call reads it, with the call (:class:`MockCall`: which call of the transport it is,
its metadata, what it has received), and returns the server messages to send then; what
it raises (:func:`status`) ends the call with that status. A call ends OK once the
client's requests end. A call the client cancels ends CANCELLED, as grpc's do (the
blocking call raises its error, the asyncio one :class:`asyncio.CancelledError`). The
call reads its requests in the caller's thread or task, so a request side that waits
(for a ``SessionStarted``) waits there. ``ScoreUtterance`` and ``GetSessionState`` answer
with ``unary(request)`` (UNIMPLEMENTED without one).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import grpc

from helpcue_client.core import Metadata
from helpcue_client.proto import helpcue_pb2 as pb

__all__ = ["AsyncMockTransport", "Handler", "MockCall", "MockTransport", "status"]

def status(code: grpc.StatusCode, details: str = "") -> grpc.aio.AioRpcError:
    """The error of a call ended with ``code`` and ``details`` (a handler raises it)."""
    return grpc.aio.AioRpcError(code, grpc.aio.Metadata(), grpc.aio.Metadata(), details=details)


@dataclass
class MockCall:
    """One ``Session`` call of a mock transport, as its handler sees it."""

    #: Which call of the transport it is (0 first).
    index: int
    metadata: Metadata
    #: The client messages received so far, in order.
    received: list[pb.ClientMessage] = field(default_factory=list)
    #: Whether the client cancelled the call.
    cancelled: bool = False

    def cancel(self) -> bool:
        self.cancelled = True
        return True


#: The server side of a mock ``Session`` call (module docstring).
Handler = Callable[[pb.ClientMessage, MockCall], Iterable[pb.ServerMessage]]


class _MockBase:
    def __init__(self, handler: Handler, unary: Callable[[Any], Any] | None = None) -> None:
        self.handler = handler
        self.unary = unary
        #: Every ``Session`` call made, in order.
        self.calls: list[MockCall] = []

    def _open(self, metadata: Metadata) -> MockCall:
        self.calls.append(call := MockCall(len(self.calls), metadata))
        return call

    def replies(self, call: MockCall, msg: pb.ClientMessage) -> Iterable[pb.ServerMessage]:
        """What ``call`` sends when it reads ``msg`` (the handler's answer)."""
        call.received.append(msg)
        return self.handler(msg, call)

    def _answer(self, request: Any) -> Any:
        if self.unary is None:
            raise status(grpc.StatusCode.UNIMPLEMENTED, "the mock transport has no unary handler")
        return self.unary(request)


class _Call:
    def __init__(self, transport: MockTransport, call: MockCall, requests: Iterator[pb.ClientMessage]) -> None:
        self._transport, self._call, self._requests = transport, call, requests
        self.cancel = call.cancel

    def __iter__(self) -> Iterator[pb.ServerMessage]:
        for msg in self._requests:
            yield from self._transport.replies(self._call, msg)
        if self._call.cancelled:
            raise status(grpc.StatusCode.CANCELLED, "Locally cancelled by application!")


class MockTransport(_MockBase):
    """A :class:`~helpcue_client.transport.SessionTransport` in memory (module docstring)."""

    def Session(self, request_iterator: Iterator[pb.ClientMessage], *,  # noqa: N802 (the stub's name)
                metadata: Metadata) -> _Call:
        return _Call(self, self._open(metadata), request_iterator)

    def ScoreUtterance(self, request: pb.ScoreUtteranceRequest, *,  # noqa: N802
                       metadata: Metadata) -> pb.ScoreUtteranceResponse:
        resp: pb.ScoreUtteranceResponse = self._answer(request)
        return resp

    def GetSessionState(self, request: pb.GetSessionStateRequest, *,  # noqa: N802
                        metadata: Metadata) -> pb.GetSessionStateResponse:
        resp: pb.GetSessionStateResponse = self._answer(request)
        return resp


class _AsyncCall:
    def __init__(self, transport: AsyncMockTransport, call: MockCall,
                 requests: AsyncIterator[pb.ClientMessage]) -> None:
        self._transport, self._call, self._requests = transport, call, requests
        self.cancel = call.cancel

    async def _run(self) -> AsyncIterator[pb.ServerMessage]:
        async for msg in self._requests:
            for out in self._transport.replies(self._call, msg):
                yield out
        if self._call.cancelled:
            raise asyncio.CancelledError

    def __aiter__(self) -> AsyncIterator[pb.ServerMessage]:
        return self._run()


class AsyncMockTransport(_MockBase):
    """An :class:`~helpcue_client.transport.AsyncSessionTransport` in memory (module docstring)."""

    def Session(self, request_iterator: AsyncIterator[pb.ClientMessage], *,  # noqa: N802
                metadata: Metadata) -> _AsyncCall:
        return _AsyncCall(self, self._open(metadata), request_iterator)

    async def ScoreUtterance(self, request: pb.ScoreUtteranceRequest, *,  # noqa: N802
                             metadata: Metadata) -> pb.ScoreUtteranceResponse:
        resp: pb.ScoreUtteranceResponse = self._answer(request)
        return resp

    async def GetSessionState(self, request: pb.GetSessionStateRequest, *,  # noqa: N802
                              metadata: Metadata) -> pb.GetSessionStateResponse:
        resp: pb.GetSessionStateResponse = self._answer(request)
        return resp
