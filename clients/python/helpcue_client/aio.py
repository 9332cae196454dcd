"""Asyncio client, the same calls as :class:`helpcue_client.Client`::

    async with AsyncClient("127.0.0.1:50051") as client:
        async for out in client.session(m.session_config(), inputs):
            ...

``inputs`` may be a plain or an async iterable of client messages.
:meth:`AsyncClient.session_with_resume` reconnects with the resume token when the stream
breaks, like :meth:`helpcue_client.Client.session_with_resume`.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterable, AsyncIterator, Iterable, Sequence
from types import TracebackType

import grpc

from helpcue_client.client import ConnectOptions, channel_args, session_metadata
from helpcue_client.messages import end
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc
from helpcue_client.resume import STARTED_TIMEOUT_S, ResendPoint, ResumeState, ResumeTimeoutError
from helpcue_client.targets import channel_target, parse_targets, with_session_id

__all__ = ["AsyncClient"]

logger = logging.getLogger(__name__)


async def _aiter(inputs: Iterable[pb.ClientMessage] | AsyncIterable[pb.ClientMessage]
                 ) -> AsyncIterator[pb.ClientMessage]:
    if isinstance(inputs, AsyncIterable):
        async for msg in inputs:
            yield msg
    else:
        for msg in inputs:
            yield msg


class _Resumed:
    """A resumed stream: where its ``SessionStarted`` says to resend from (None: the call
    ended first), its call, and whether it was cancelled for a late ``SessionStarted``."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.after: asyncio.Future[ResendPoint | None] = loop.create_future()
        self.call: grpc.aio.StreamStreamCall[pb.ClientMessage, pb.ServerMessage] | None = None
        self.timed_out = False


class AsyncClient:
    """A ``grpc.aio`` channel to one helpcue server."""

    def __init__(self, target: str | Sequence[str], options: ConnectOptions | None = None) -> None:
        self.targets = parse_targets(target)
        self.target, lb_args = channel_target(self.targets)
        self.sticky = len(self.targets) > 1
        self.options = options or ConnectOptions()
        creds = self.options.credentials()
        args = channel_args(self.options) + lb_args
        self.channel = (grpc.aio.secure_channel(self.target, creds, options=args) if creds is not None
                        else grpc.aio.insecure_channel(self.target, options=args))
        self.stub = pb_grpc.NeedServiceStub(self.channel)  # type: ignore[no-untyped-call]

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object | TracebackType | None) -> None:
        await self.close()

    async def close(self) -> None:
        await self.channel.close()

    async def wait_ready(self) -> None:
        await self.channel.channel_ready()

    async def session(
        self,
        config: pb.ClientMessage,
        inputs: Iterable[pb.ClientMessage] | AsyncIterable[pb.ClientMessage],
        *,
        send_end: bool = True,
    ) -> AsyncIterator[pb.ServerMessage]:
        """Run one session; yields server messages; a call error raises ``grpc.aio.AioRpcError``."""
        if self.sticky:
            config = with_session_id(config)

        async def requests() -> AsyncIterator[pb.ClientMessage]:
            yield config
            async for msg in _aiter(inputs):
                yield msg
            if send_end:
                yield end()

        call = self.stub.Session(requests(), metadata=session_metadata(self.options, config))
        try:
            async for out in call:
                yield out
        finally:
            call.cancel()

    async def session_with_resume(
        self,
        config: pb.ClientMessage,
        inputs: Iterable[pb.ClientMessage] | AsyncIterable[pb.ClientMessage],
        *,
        max_attempts: int = 5,
        backoff_s: float = 0.5,
        started_timeout_s: float = STARTED_TIMEOUT_S,
    ) -> AsyncIterator[pb.ServerMessage]:
        """:meth:`Client.session_with_resume <helpcue_client.Client.session_with_resume>`
        on asyncio: the same rules (:mod:`helpcue_client.resume`), the same parameters."""
        resume = ResumeState(with_session_id(config) if self.sticky else config, max_attempts=max_attempts,
                             backoff_s=backoff_s, started_timeout_s=started_timeout_s)
        source = _aiter(inputs)
        lock = asyncio.Lock()
        done = False

        async def stream(held: _Resumed | None) -> AsyncIterator[pb.ClientMessage]:
            nonlocal done
            yield resume.first_message()
            after = None
            if held is not None:  # a resume: wait for the server's resend point
                try:
                    after = await asyncio.wait_for(asyncio.shield(held.after), resume.started_timeout_s)
                except TimeoutError:
                    held.timed_out = True
                    assert held.call is not None  # set before grpc's request task first runs
                    held.call.cancel()  # not a half-close: that would end the session
                    return
                if after is None:  # the call ended before its SessionStarted
                    return
            i = migrations = 0
            while True:
                async with lock:  # a broken call's request task may still be pulling
                    if i == len(resume.sent) and not done:
                        try:
                            resume.sent.append(await anext(source))
                        except StopAsyncIteration:
                            done = True
                    msg = resume.sent[i] if i < len(resume.sent) else None
                if msg is None:  # the caller's inputs are exhausted (End is yielded outside the lock)
                    yield end()
                    return
                i += 1
                migrations += msg.HasField("migrate")
                again = resume.resend(msg, after, migrations)
                if again is not None:
                    yield again

        held: _Resumed | None = None
        while True:
            call = self.stub.Session(stream(held), metadata=session_metadata(self.options, resume.config))
            if held is not None:
                held.call = call
            try:
                try:
                    async for out in call:
                        if out.HasField("started"):
                            after = resume.on_started(out.started)
                            if held is not None and not held.after.done():
                                held.after.set_result(after)
                        if resume.fresh(out):
                            yield out
                finally:
                    call.cancel()
                    if held is not None and not held.after.done():
                        held.after.set_result(None)  # release a request task still waiting
                return
            except (grpc.RpcError, asyncio.CancelledError) as exc:
                task = asyncio.current_task()
                if isinstance(exc, asyncio.CancelledError) and task is not None and task.cancelling():
                    raise  # the caller's task is being cancelled
                if held is not None and held.timed_out:
                    assert resume.started is not None
                    raise ResumeTimeoutError(resume.started.session_id, resume.started_timeout_s) from exc
                if isinstance(exc, asyncio.CancelledError):
                    raise
                code, details = ((exc.code(), exc.details()) if isinstance(exc, grpc.aio.AioRpcError)
                                 else (None, None))
                wait_s = resume.on_break(code, details)
                if wait_s is None:
                    raise
                logger.warning("stream broke (%s); resuming session %s (attempt %d)", code,
                               resume.started.session_id if resume.started else "", resume.attempt)
                await asyncio.sleep(wait_s)
                held = _Resumed(asyncio.get_running_loop())

    async def score_utterance(self, text: str, *, bundle_name: str = "", bundle_version: int = 0) -> float:
        resp = await self.stub.ScoreUtterance(
            pb.ScoreUtteranceRequest(text=text, bundle_name=bundle_name, bundle_version=bundle_version),
            metadata=self.options.metadata(),
        )
        return float(resp.p_help)

    async def get_session_state(self, session_id: str, resume_token: str) -> pb.GetSessionStateResponse:
        resp: pb.GetSessionStateResponse = await self.stub.GetSessionState(
            pb.GetSessionStateRequest(session_id=session_id, resume_token=resume_token),
            metadata=self.options.metadata(),
        )
        return resp
