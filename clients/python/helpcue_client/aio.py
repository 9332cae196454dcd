"""Asyncio client, the same calls as :class:`helpcue_client.Client`::

    async with AsyncClient("127.0.0.1:50051") as client:
        async for out in client.session(m.session_config(), inputs):
            ...

``inputs`` may be a plain or an async iterable of client messages.
"""

from __future__ import annotations

from collections.abc import AsyncIterable, AsyncIterator, Iterable
from types import TracebackType

import grpc

from helpcue_client.client import ConnectOptions, channel_args
from helpcue_client.messages import end
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc

__all__ = ["AsyncClient"]


class AsyncClient:
    """A ``grpc.aio`` channel to one helpcue server."""

    def __init__(self, target: str, options: ConnectOptions | None = None) -> None:
        self.target = target
        self.options = options or ConnectOptions()
        creds = self.options.credentials()
        args = channel_args(self.options)
        self.channel = (grpc.aio.secure_channel(target, creds, options=args) if creds is not None
                        else grpc.aio.insecure_channel(target, options=args))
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

        async def requests() -> AsyncIterator[pb.ClientMessage]:
            yield config
            if isinstance(inputs, AsyncIterable):
                async for msg in inputs:
                    yield msg
            else:
                for msg in inputs:
                    yield msg
            if send_end:
                yield end()

        call = self.stub.Session(requests(), metadata=self.options.metadata())
        try:
            async for out in call:
                yield out
        finally:
            call.cancel()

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
