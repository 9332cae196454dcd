"""Both clients' own loops (Client and AsyncClient, session and session_with_resume) over
the in-memory transport (helpcue_client.mock), with no server: breaks, resumes, token
rotation, a resume whose SessionStarted does not come, refusals; and the error tree each
failure becomes (helpcue_client.errors). The same clients against a real server:
tests/test_client_stream.py."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import grpc
import pytest
from helpcue_client import (
    AsyncClient,
    BrokenStreamError,
    CallError,
    Client,
    RefusedError,
    ResumeTimeoutError,
    ServerError,
)
from helpcue_client import messages as m
from helpcue_client.cli import describe
from helpcue_client.errors import LOCAL_WRITE_FAILURE, call_error, mapped_errors
from helpcue_client.mock import AsyncMockTransport, MockCall, MockTransport, status
from helpcue_client.proto import helpcue_pb2 as pb

C = grpc.StatusCode
GAZE = [m.gaze_sample(float(t), 0.0, 0.3) for t in range(6)]
CONFIG = m.session_config(session_id="s-1")
FLAVOURS = ["sync", "async"]


class ScriptedServer:
    """A server that breaks call ``i`` after ``breaks[i]`` inputs (None: never), answers
    each gaze sample with an estimate at its time, starts every call (but those in
    ``silent``) with a new token, and resumes after the newest gaze it has seen."""

    def __init__(self, breaks: Sequence[int | None] = (), *, silent: Iterable[int] = (),
                 code: grpc.StatusCode = C.UNAVAILABLE, details: str = "Socket closed") -> None:
        self.breaks = list(breaks)
        self.silent = set(silent)
        self.code, self.details = code, details
        self.gaze_s: float | None = None

    def __call__(self, msg: pb.ClientMessage, call: MockCall) -> list[pb.ServerMessage]:
        if msg.HasField("config"):
            if call.index in self.silent:
                return []
            started = pb.SessionStarted(session_id="s-1", resume_token=f"tok-{call.index + 1}",
                                        resumed=call.index > 0)
            if call.index > 0 and self.gaze_s is not None:
                started.resumed_after_time_s = self.gaze_s
                started.resume_point.gaze_time_s = self.gaze_s
            return [pb.ServerMessage(started=started)]
        if msg.HasField("end"):
            return [pb.ServerMessage(ended=pb.SessionEnded())]
        limit = self.breaks[call.index] if call.index < len(self.breaks) else None
        if limit is not None and len(call.received) - 1 > limit:
            raise status(self.code, self.details)
        self.gaze_s = msg.gaze_sample.capture_time_s
        return [pb.ServerMessage(estimate=pb.NeedEstimate(time_s=self.gaze_s))]


@dataclass
class Run:
    outs: list[pb.ServerMessage]
    calls: list[MockCall]
    error: BaseException | None


def _run(flavour: str, handler: Any, *, resume: bool = True, **kw: Any) -> Run:
    """One session of the ``flavour`` client over a mock transport: what it yielded, the
    calls the transport saw and what the session raised."""
    outs: list[pb.ServerMessage] = []
    error: BaseException | None = None
    if flavour == "sync":
        transport = MockTransport(handler)
        with Client("127.0.0.1:1", transport=transport) as client:
            try:
                run = client.session_with_resume(CONFIG, GAZE, **kw) if resume else client.session(CONFIG, GAZE)
                outs.extend(run)
            except Exception as exc:
                error = exc
        return Run(outs, transport.calls, error)

    atransport = AsyncMockTransport(handler)

    async def session() -> None:
        nonlocal error
        async with AsyncClient("127.0.0.1:1", transport=atransport) as client:
            try:
                run = client.session_with_resume(CONFIG, GAZE, **kw) if resume else client.session(CONFIG, GAZE)
                async for out in run:
                    outs.append(out)
            except Exception as exc:
                error = exc

    asyncio.run(session())
    return Run(outs, atransport.calls, error)


def _gaze_times(call: MockCall) -> list[float]:
    return [msg.gaze_sample.capture_time_s for msg in call.received if msg.HasField("gaze_sample")]


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_a_stream_that_breaks_twice_is_resumed_with_each_new_token(flavour: str) -> None:
    run = _run(flavour, ScriptedServer([2, 1, None]), backoff_s=0.0)
    assert run.error is None
    assert [o.estimate.time_s for o in run.outs if o.HasField("estimate")] == [0, 1, 2, 3, 4, 5]
    assert [o.started.resume_token for o in run.outs if o.HasField("started")] == ["tok-1", "tok-2", "tok-3"]
    assert run.outs[-1].HasField("ended")
    # Each stream resumes with the token of the one before and resends what the server lacks.
    assert [c.received[0].config.resume_token for c in run.calls] == ["", "tok-1", "tok-2"]
    assert [_gaze_times(c) for c in run.calls] == [[0, 1, 2], [2, 3], [3, 4, 5]]
    assert [any(msg.HasField("end") for msg in c.received) for c in run.calls] == [False, False, True]
    assert all(("session-id", "s-1") in c.metadata for c in run.calls)


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_a_resume_whose_session_started_does_not_come_is_cancelled_not_ended(flavour: str) -> None:
    run = _run(flavour, ScriptedServer([1], silent=[1]), backoff_s=0.0, started_timeout_s=0.05)
    assert isinstance(run.error, ResumeTimeoutError)
    assert isinstance(run.error, BrokenStreamError | TimeoutError | grpc.RpcError)
    assert run.error.session_id == "s-1" and run.error.code() == C.CANCELLED
    assert run.error.__cause__ is not None
    second = run.calls[1]
    assert second.cancelled and [msg.WhichOneof("kind") for msg in second.received] == ["config"]
    assert "no SessionStarted within 0.05 s" in describe(run.error)


@pytest.mark.parametrize("flavour", FLAVOURS)
@pytest.mark.parametrize("resume", [False, True])
def test_a_refusal_is_raised_with_its_field_and_not_resumed(flavour: str, resume: bool) -> None:
    def refuse(msg: pb.ClientMessage, call: MockCall) -> list[pb.ServerMessage]:
        raise status(C.INVALID_ARGUMENT, "config.bundle_name: unknown bundle 'x'; loaded: default")

    run = _run(flavour, refuse, resume=resume)
    assert isinstance(run.error, RefusedError) and len(run.calls) == 1
    assert (run.error.code(), run.error.field, run.error.detail) == (
        C.INVALID_ARGUMENT, "config.bundle_name", "unknown bundle 'x'; loaded: default")
    # Still what callers caught before: a grpc.RpcError that is a grpc.Call, grpc's error as its cause.
    assert isinstance(run.error, grpc.RpcError) and isinstance(run.error, grpc.Call)
    assert run.error.details() == "config.bundle_name: unknown bundle 'x'; loaded: default"
    assert isinstance(run.error.__cause__, grpc.aio.AioRpcError)
    assert describe(run.error) == ("the server refused the call: INVALID_ARGUMENT: "
                                   "config.bundle_name: unknown bundle 'x'; loaded: default")


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_a_stream_that_keeps_breaking_raises_broken_stream_after_its_last_attempt(flavour: str) -> None:
    run = _run(flavour, ScriptedServer([1, 0, 0]), backoff_s=0.0, max_attempts=3)
    assert type(run.error) is BrokenStreamError and run.error.code() == C.UNAVAILABLE
    assert len(run.calls) == 3
    # Before any SessionStarted there is no session to resume: the first break is raised.
    run = _run(flavour, ScriptedServer([0], silent=[0]), backoff_s=0.0)
    assert type(run.error) is BrokenStreamError and len(run.calls) == 1


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_a_server_failure_is_a_server_error_and_not_resumed(flavour: str) -> None:
    server = ScriptedServer([1], code=C.INTERNAL, details="internal error (KeyError); the server log has the details")
    run = _run(flavour, server, backoff_s=0.0)
    assert isinstance(run.error, ServerError) and run.error.field == "" and len(run.calls) == 1
    # grpc's own INTERNAL for a write on a dropped connection is a broken stream: resumed.
    run = _run(flavour, ScriptedServer([1], code=C.INTERNAL, details=LOCAL_WRITE_FAILURE), backoff_s=0.0)
    assert run.error is None and len(run.calls) == 2


@pytest.mark.parametrize(("code", "details", "kind", "field"), [
    (C.INVALID_ARGUMENT, "gaze_samples.samples[2].capture_time_s: expected a finite number", RefusedError,
     "gaze_samples.samples[2].capture_time_s"),
    (C.RESOURCE_EXHAUSTED, "max_sessions: 64 sessions already", RefusedError, "max_sessions"),
    (C.UNAUTHENTICATED, "missing bearer token", RefusedError, ""),
    (C.UNAVAILABLE, "the server is shutting down", BrokenStreamError, ""),
    (C.UNKNOWN, "Exception iterating responses", ServerError, ""),
    (C.DEADLINE_EXCEEDED, "Deadline Exceeded", CallError, ""),
    (C.CANCELLED, "Locally cancelled by application!", CallError, ""),
])
def test_each_status_maps_to_one_class_of_the_tree(code: grpc.StatusCode, details: str, kind: type[CallError],
                                                   field: str) -> None:
    cause = status(code, details)
    with pytest.raises(CallError) as info, mapped_errors():
        raise cause
    assert type(info.value) is kind and info.value.__cause__ is cause
    assert (info.value.code(), info.value.details(), info.value.field) == (code, details, field)
    assert call_error(info.value) is info.value  # mapped once


def test_unary_calls_go_through_the_transport_and_their_errors_are_mapped() -> None:
    def unary(request: Any) -> Any:
        if isinstance(request, pb.GetSessionStateRequest):
            raise status(C.NOT_FOUND, "session_id: no session 'x' for this token")
        return pb.ScoreUtteranceResponse(p_help=0.75)

    with Client("127.0.0.1:1", transport=MockTransport(ScriptedServer(), unary)) as client:
        assert client.score_utterance("where does this go") == 0.75
        with pytest.raises(RefusedError) as info:
            client.get_session_state("x", "tok")
    assert info.value.field == "session_id"

    async def aio() -> float:
        async with AsyncClient("127.0.0.1:1", transport=AsyncMockTransport(ScriptedServer(), unary)) as client:
            with pytest.raises(RefusedError):
                await client.get_session_state("x", "tok")
            return await client.score_utterance("where does this go")

    assert asyncio.run(aio()) == 0.75


def test_a_caller_that_leaves_or_cancels_ends_the_call_and_opens_no_other() -> None:
    transport = MockTransport(ScriptedServer())
    with Client("127.0.0.1:1", transport=transport) as client:
        run = client.session_with_resume(CONFIG, GAZE)
        assert next(run).HasField("started")
        run.close()  # the caller leaves the loop
    assert len(transport.calls) == 1 and transport.calls[0].cancelled

    atransport = AsyncMockTransport(ScriptedServer())

    async def inputs() -> AsyncIterator[pb.ClientMessage]:
        yield GAZE[0]
        await asyncio.Event().wait()  # a source that has nothing more for now

    async def consume() -> None:
        async with AsyncClient("127.0.0.1:1", transport=atransport) as client:
            async for _ in client.session_with_resume(CONFIG, inputs()):
                pass

    async def main() -> None:
        task = asyncio.create_task(consume())
        while not atransport.calls or len(atransport.calls[0].received) < 2:
            await asyncio.sleep(0)
        task.cancel()  # the caller's own task: not a broken stream
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())
    assert len(atransport.calls) == 1 and atransport.calls[0].cancelled
