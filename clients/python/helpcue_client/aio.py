"""Asyncio client, the same calls as :class:`helpcue_client.Client`::

    async with AsyncClient("127.0.0.1:50051") as client:
        async for out in client.session(m.session_config(), inputs):
            ...

``inputs`` may be a plain or an async iterable of client messages.
:meth:`AsyncClient.session_with_resume` reconnects with the resume token when the stream
breaks, like :meth:`helpcue_client.Client.session_with_resume`.

What to send and when, which messages to yield and whether to resume are
:mod:`helpcue_client.core`'s, shared with :class:`~helpcue_client.Client`; this module
only performs them on a ``grpc.aio`` channel: grpc's request task pulls the caller's
inputs and waits on an :class:`asyncio.Event`. The calls go through an
:class:`~helpcue_client.transport.AsyncSessionTransport` (the channel's stub, or
:class:`~helpcue_client.mock.AsyncMockTransport`), inside :func:`~helpcue_client.errors.mapped_errors`.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterable, AsyncIterator, Iterable, Iterator, Sequence
from contextlib import contextmanager
from types import TracebackType
from typing import Any

import grpc

from helpcue_client import core
from helpcue_client.core import AwaitStarted, Cancel, ClientCore, ConnectOptions, Pull
from helpcue_client.errors import mapped_errors
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc
from helpcue_client.resume import STARTED_TIMEOUT_S
from helpcue_client.transport import AsyncSessionCall, AsyncSessionTransport

__all__ = ["AsyncClient"]

_Inputs = Iterable[pb.ClientMessage] | AsyncIterable[pb.ClientMessage]


async def _aiter(inputs: _Inputs) -> AsyncIterator[pb.ClientMessage]:
    if isinstance(inputs, AsyncIterable):
        async for msg in inputs:
            yield msg
    else:
        for msg in inputs:
            yield msg


class _Gate:
    """Where a stream's request task waits for its ``SessionStarted``, and its call (set
    before grpc's request task first runs)."""

    def __init__(self) -> None:
        self.ready = asyncio.Event()
        self.call: AsyncSessionCall | None = None

    @contextmanager
    def open(self, call: AsyncSessionCall) -> Iterator[AsyncSessionCall]:
        """The call, cancelled at the end however it ends, and the waiting task released."""
        self.call = call
        try:
            yield call
        finally:
            call.cancel()
            self.ready.set()

    async def wait(self, timeout_s: float) -> bool:
        try:
            await asyncio.wait_for(self.ready.wait(), timeout_s)
        except TimeoutError:
            return False
        return True

    def cancel(self) -> None:
        assert self.call is not None
        self.call.cancel()


async def _requests(steps: core.RequestSteps, source: AsyncIterator[pb.ClientMessage], lock: asyncio.Lock,
                    gate: _Gate) -> AsyncIterator[pb.ClientMessage]:
    """Performs a stream's request steps (:mod:`helpcue_client.core`) in grpc's request task."""
    reply: core.Reply = None
    while True:
        async with lock:  # a broken call's request task may still be pulling
            step = steps.next(reply)
            while isinstance(step, Pull):
                step = steps.next(await anext(source, None))
        if step is None:
            return
        reply = None
        if isinstance(step, AwaitStarted):
            reply = await gate.wait(step.timeout_s)
        elif isinstance(step, Cancel):
            gate.cancel()
        else:
            yield step


def _caller_cancelled(exc: BaseException) -> bool:
    """Whether ``exc`` is the caller's task being cancelled (not our own call's cancel)."""
    task = asyncio.current_task()
    return isinstance(exc, asyncio.CancelledError) and task is not None and task.cancelling() > 0


class AsyncClient(ClientCore):
    """A ``grpc.aio`` channel to one helpcue server, or to several, or a ``transport``
    (as :class:`~helpcue_client.Client`; :class:`~helpcue_client.mock.AsyncMockTransport`)."""

    def __init__(self, target: str | Sequence[str], options: ConnectOptions | None = None, *,
                 transport: AsyncSessionTransport | None = None) -> None:
        super().__init__(target, options)
        self.channel: grpc.aio.Channel | None = None
        self.stub: Any = None
        if transport is None:
            self.channel = self.open_channel(grpc.aio.secure_channel, grpc.aio.insecure_channel)
            self.stub = transport = pb_grpc.NeedServiceStub(self.channel)  # type: ignore[no-untyped-call]
        self.transport: AsyncSessionTransport = transport

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object | TracebackType | None) -> None:
        await self.close()

    async def close(self) -> None:
        if self.channel is not None:
            await self.channel.close()

    async def wait_ready(self) -> None:
        if self.channel is not None:
            await self.channel.channel_ready()

    async def session(self, config: pb.ClientMessage, inputs: _Inputs, *,
                      send_end: bool = True) -> AsyncIterator[pb.ServerMessage]:
        """Run one session; yields server messages; a call error raises a
        :class:`~helpcue_client.errors.CallError` (a ``grpc.RpcError``, not ``grpc.aio.AioRpcError``)."""
        steps, metadata = self.session_call(config, send_end=send_end)
        async for out in self._call(steps, metadata, _aiter(inputs), asyncio.Lock(), _Gate()):
            yield out

    async def session_with_resume(self, config: pb.ClientMessage, inputs: _Inputs, *, max_attempts: int = 5,
                                  backoff_s: float = 0.5, started_timeout_s: float = STARTED_TIMEOUT_S,
                                  ) -> AsyncIterator[pb.ServerMessage]:
        """:meth:`Client.session_with_resume <helpcue_client.Client.session_with_resume>`
        on asyncio: the same rules (:mod:`helpcue_client.resume`), the same parameters."""
        flow = self.resume_flow(config, max_attempts, backoff_s, started_timeout_s)
        source, lock = _aiter(inputs), asyncio.Lock()
        while True:
            stream = flow.open_stream(wake=(gate := _Gate()).ready.set)
            try:
                async for out in self._call(stream.requests, flow.metadata, source, lock, gate, stream.received):
                    yield out
                return
            except (grpc.RpcError, asyncio.CancelledError) as exc:
                if _caller_cancelled(exc):
                    raise
                await asyncio.sleep(stream.broke(exc))

    async def _call(self, steps: core.RequestSteps, metadata: core.Metadata, source: AsyncIterator[pb.ClientMessage],
                    lock: asyncio.Lock, gate: _Gate, keep: core.Keep | None = None) -> AsyncIterator[pb.ServerMessage]:
        """One ``Session`` call, as :meth:`Client._call <helpcue_client.Client._call>`."""
        with mapped_errors(), gate.open(self.transport.Session(_requests(steps, source, lock, gate),
                                                               metadata=metadata)) as call:
            async for out in call:
                if keep is None or keep(out):
                    yield out

    async def score_utterance(self, text: str, *, bundle_name: str = "", bundle_version: int = 0) -> float:
        with mapped_errors():
            resp = await self.transport.ScoreUtterance(self.score_request(text, bundle_name, bundle_version),
                                                       metadata=self.metadata())
        return float(resp.p_help)

    async def get_session_state(self, session_id: str, resume_token: str) -> pb.GetSessionStateResponse:
        with mapped_errors():
            return await self.transport.GetSessionState(self.state_request(session_id, resume_token),
                                                        metadata=self.metadata())
