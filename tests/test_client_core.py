"""The sans-I/O core both Python clients drive (helpcue_client.core), with no network: the
steps a stream's requests ask for, fed the replies a transport would give, and the server
messages and call failures a transport would report. The clients against a real server:
tests/test_client_stream.py."""

from __future__ import annotations

import asyncio

import grpc
import pytest
from helpcue_client import messages as m
from helpcue_client.core import CANCEL, PULL, AwaitStarted, ClientCore, ConnectOptions, RequestSteps, Step
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.resume import STARTED_TIMEOUT_S, ResumeTimeoutError
from helpcue_client.targets import RING_HASH_SERVICE_CONFIG, SESSION_ID_HEADER

C = grpc.StatusCode


def _error(code: grpc.StatusCode, details: str = "") -> grpc.aio.AioRpcError:
    return grpc.aio.AioRpcError(code, grpc.aio.Metadata(), grpc.aio.Metadata(), details=details)


def _started(after_s: float = 0.0, token: str = "tok-1", point: pb.ResumePoint | None = None) -> pb.ServerMessage:
    started = pb.SessionStarted(session_id="s-1", resume_token=token, resumed_after_time_s=after_s,
                                resumed=after_s > 0)
    if point is not None:
        started.resume_point.CopyFrom(point)
    return pb.ServerMessage(started=started)


def _estimate(t_s: float) -> pb.ServerMessage:
    return pb.ServerMessage(estimate=pb.NeedEstimate(time_s=t_s))


def _sent(steps: RequestSteps, inputs: list[pb.ClientMessage], first: Step | None = None) -> list[Step]:
    """The messages ``steps`` sends while a transport answers its pulls from ``inputs`` (then
    None), up to its last step or a step that is neither a message nor a pull."""
    got: list[Step] = []
    step = steps.next() if first is None else first
    while step is not None:
        if step is PULL:
            step = steps.next(inputs.pop(0) if inputs else None)
            continue
        got.append(step)
        if not isinstance(step, pb.ClientMessage):
            break
        step = steps.next()
    return got


GAZE = [m.gaze_sample(t, 0.0, 0.3) for t in (0.0, 0.5, 1.0, 1.5, 2.0)]


def test_a_session_call_sends_the_config_each_input_then_end() -> None:
    core = ClientCore("127.0.0.1:1", ConnectOptions(token="secret"))
    config = m.session_config(session_id="robot-1")
    steps, metadata = core.session_call(config)
    assert _sent(steps, list(GAZE[:2])) == [config, *GAZE[:2], m.end()]
    assert metadata == (("authorization", "Bearer secret"), (SESSION_ID_HEADER, "robot-1"))
    steps, _ = core.session_call(config, send_end=False)
    assert _sent(steps, list(GAZE[:2])) == [config, *GAZE[:2]]
    assert core.metadata() == (("authorization", "Bearer secret"),)
    assert not core.sticky and core.target == "127.0.0.1:1" and core.credentials is None


def test_several_servers_give_every_session_an_id_its_calls_are_keyed_by() -> None:
    core = ClientCore("127.0.0.1:1,127.0.0.1:2")
    assert core.sticky and core.target == "ipv4:127.0.0.1:1,127.0.0.1:2"
    assert core.channel_args[-1] == ("grpc.service_config", RING_HASH_SERVICE_CONFIG)
    steps, metadata = core.session_call(m.session_config())
    config = steps.next()
    assert isinstance(config, pb.ClientMessage) and config.config.session_id
    assert metadata == ((SESSION_ID_HEADER, config.config.session_id),)
    flow = core.resume_flow(m.session_config())
    assert flow.metadata[0][0] == SESSION_ID_HEADER and flow.state.config.config.session_id


def test_a_broken_stream_resumes_with_the_token_and_resends_what_the_server_lacks() -> None:
    flow = ClientCore("127.0.0.1:1").resume_flow(m.session_config(session_id="s-1"), backoff_s=0.25)
    woken: list[int] = []
    first = flow.open_stream(wake=lambda: woken.append(1))
    assert not first.resumed
    inputs = list(GAZE)
    steps = first.requests
    assert steps.next() == flow.state.config  # the config as given
    assert steps.next() is PULL and steps.next(inputs.pop(0)) == GAZE[0]
    assert [first.received(o) for o in (_started(), _estimate(0.0))] == [True, True]
    assert woken == [1] and first.point is None  # the first stream sends everything
    assert steps.next() is PULL and steps.next(inputs.pop(0)) == GAZE[1]
    assert steps.next() is PULL and steps.next(inputs.pop(0)) == GAZE[2]
    assert first.broke(_error(C.UNAVAILABLE, "Socket closed")) == pytest.approx(0.25)

    second = flow.open_stream(wake=lambda: woken.append(2))
    assert second.resumed
    hello = second.requests.next()
    assert isinstance(hello, pb.ClientMessage)
    assert (hello.config.session_id, hello.config.resume_token) == ("s-1", "tok-1")
    assert second.requests.next() == AwaitStarted(STARTED_TIMEOUT_S)  # inputs wait for SessionStarted
    # The server restored gaze up to 0.5 s: the estimate at 0 s comes again and is dropped.
    assert second.received(_started(0.5, "tok-2", pb.ResumePoint(gaze_time_s=0.5))) and woken == [1, 2]
    assert [second.received(o) for o in (_estimate(0.0), _estimate(1.0))] == [False, True]
    assert _sent(second.requests, inputs, first=second.requests.next(True)) == [GAZE[2], GAZE[3], GAZE[4], m.end()]
    assert flow.state.first_message().config.resume_token == "tok-2"


def test_a_resumed_stream_whose_session_started_is_late_is_cancelled_not_ended() -> None:
    flow = ClientCore("127.0.0.1:1").resume_flow(m.session_config(), started_timeout_s=2.0)
    first = flow.open_stream(wake=lambda: None)
    first.received(_started())
    assert first.broke(_error(C.UNAVAILABLE)) == pytest.approx(0.5)
    second = flow.open_stream(wake=lambda: None)
    assert _sent(second.requests, list(GAZE))[1:] == [AwaitStarted(2.0)]
    assert second.requests.next(False) is CANCEL  # no End: the server keeps the session
    assert second.requests.next() is None
    cancelled = _error(C.CANCELLED, "Locally cancelled by application!")
    with pytest.raises(ResumeTimeoutError, match="session 's-1': no SessionStarted within 2 s") as info:
        second.broke(cancelled)
    assert info.value.__cause__ is cancelled


def test_a_resumed_call_that_ends_before_its_session_started_sends_nothing_more() -> None:
    flow = ClientCore("127.0.0.1:1").resume_flow(m.session_config())
    first = flow.open_stream(wake=lambda: None)
    first.received(_started())
    first.broke(_error(C.UNAVAILABLE))
    second = flow.open_stream(wake=lambda: None)
    assert _sent(second.requests, list(GAZE))[1:] == [AwaitStarted(STARTED_TIMEOUT_S)]
    assert second.requests.next(True) is None  # woken by the call's end, not by a SessionStarted


def test_the_streams_of_a_session_share_its_inputs() -> None:
    """A broken call's request thread may still pull: what it pulls is sent on the next
    stream too, and pulled from the caller once."""
    flow = ClientCore("127.0.0.1:1").resume_flow(m.session_config())
    first = flow.open_stream(wake=lambda: None)
    assert first.requests.next() == flow.state.config
    assert first.requests.next() is PULL and first.requests.next(GAZE[0]) == GAZE[0]
    first.received(_started())
    assert first.broke(_error(C.INTERNAL, "Internal error from Core")) == pytest.approx(0.5)
    second = flow.open_stream(wake=lambda: None)
    second.requests.next()
    assert second.requests.next() == AwaitStarted(STARTED_TIMEOUT_S)
    assert first.requests.next() is PULL and first.requests.next(GAZE[1]) == GAZE[1]  # the old stream pulls
    second.received(_started(0.25, point=pb.ResumePoint(gaze_time_s=0.25)))
    assert _sent(second.requests, [GAZE[2]], first=second.requests.next(True)) == [GAZE[1], GAZE[2], m.end()]
    assert flow.state.sent == GAZE[:3] and flow.exhausted


@pytest.mark.parametrize("started", [False, True])
def test_only_a_broken_stream_of_a_started_session_is_resumed_and_the_error_is_the_callers(started: bool) -> None:
    flow = ClientCore("127.0.0.1:1").resume_flow(m.session_config(), max_attempts=2)
    stream = flow.open_stream(wake=lambda: None)
    if started:
        stream.received(_started())
    refused = _error(C.INVALID_ARGUMENT, "config.bundle_name: unknown")
    with pytest.raises(grpc.aio.AioRpcError) as info:
        stream.broke(refused)
    assert info.value is refused
    broken = _error(C.UNAVAILABLE)
    if not started:  # no session to resume yet
        with pytest.raises(grpc.aio.AioRpcError):
            stream.broke(broken)
        return
    with pytest.raises(grpc.aio.AioRpcError) as info:  # the refusal counted: no attempt left
        flow.open_stream(wake=lambda: None).broke(broken)
    assert info.value is broken
    with pytest.raises(asyncio.CancelledError):  # not a call's error: the caller's own
        flow.open_stream(wake=lambda: None).broke(asyncio.CancelledError())
