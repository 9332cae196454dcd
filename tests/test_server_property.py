"""Hypothesis throws malformed and out-of-order message streams at a live server.

Whatever a stream holds, the server answers every call with a status (OK or one of the
documented codes, never INTERNAL or UNKNOWN), keeps running, and leaks no session.
"""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import pytest
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from server_testing import RunningServer

ALLOWED = {
    grpc.StatusCode.OK,
    grpc.StatusCode.INVALID_ARGUMENT,
    grpc.StatusCode.FAILED_PRECONDITION,
    grpc.StatusCode.RESOURCE_EXHAUSTED,
    grpc.StatusCode.UNIMPLEMENTED,
}

times = st.one_of(
    st.floats(min_value=-5, max_value=20, allow_nan=False),
    st.sampled_from([float("nan"), float("inf"), -0.0, 1e12]),
)
angles = st.one_of(st.floats(min_value=-1.2, max_value=1.2), st.sampled_from([float("nan"), 7.0, -4.0]))
texts = st.one_of(st.sampled_from(["where does it go", "", "   ", "x" * 2500, "ok", "\x00"]), st.text(max_size=30))

gaze_msgs = st.builds(
    m.gaze_sample, times, angles, angles,
    confidence=st.one_of(st.none(), st.floats(min_value=-1, max_value=2), st.just(float("nan"))),
    success=st.one_of(st.none(), st.booleans()),
)
batch_msgs = st.lists(gaze_msgs, max_size=4).map(m.gaze_samples)
utterance_msgs = st.builds(m.utterance, times, times, texts)
speech_msgs = st.builds(m.robot_speech, times, times)
frame_msgs = st.builds(
    lambda t, data, enc, w, h: pb.ClientMessage(video_frame=pb.VideoFrame(
        capture_time_s=t, data=data, encoding=enc, width_px=w, height_px=h)),
    times, st.binary(max_size=64), st.integers(0, 6), st.integers(0, 20), st.integers(0, 20),
)
audio_msgs = st.builds(
    lambda t, data, rate, ch: pb.ClientMessage(audio_chunk=pb.AudioChunk(
        capture_time_s=t, pcm16=data, sample_rate_hz=rate, channels=ch)),
    times, st.binary(max_size=64), st.sampled_from([0, 16000, 44100, 12345]), st.integers(0, 3),
)
config_msgs = st.builds(
    lambda sid, budget, dec, policy, snap, start: m.session_config(
        session_id=sid, lateness_budget_s=budget, estimate_decimation=dec, resume_snapshot=snap, start_s=start,
    ) if policy is None else pb.ClientMessage(config=pb.SessionConfig(queue_policy=policy)),
    st.sampled_from(["", "p1", "bad id", "p" * 200]),
    st.one_of(st.none(), st.floats(min_value=-1, max_value=20), st.just(float("nan"))),
    st.integers(0, 200),
    st.one_of(st.none(), st.integers(0, 7)),
    st.sampled_from([b"", b"{}", b"[1]", b'{"format": 1}']),
    st.one_of(st.none(), times),
)
input_msgs = st.one_of(
    gaze_msgs, gaze_msgs, gaze_msgs, batch_msgs, utterance_msgs, speech_msgs, frame_msgs, audio_msgs,
    st.just(pb.ClientMessage()), st.just(m.end()),
)
# Mostly a config first (else FAILED_PRECONDITION ends most streams at once); now and then
# a second config, or none at all.
streams = st.tuples(
    st.integers(0, 9).flatmap(lambda i: config_msgs if i < 8 else input_msgs),
    st.lists(st.integers(0, 19).flatmap(lambda i: input_msgs if i else config_msgs), max_size=25),
)


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer(idle_timeout_s=5.0, first_message_timeout_s=2.0) as s:
        yield s


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(stream=streams)
def test_any_stream_gets_a_status_and_leaks_no_session(
    server: RunningServer, stream: tuple[pb.ClientMessage, list[pb.ClientMessage]]
) -> None:
    first, rest = stream
    with server.client() as c:
        call = c.stub.Session(iter([first, *rest]), timeout=20)
        try:
            for _out in call:
                pass
            code = call.code()
        except grpc.RpcError as exc:
            assert isinstance(exc, grpc.Call)
            code = exc.code()
            assert code in ALLOWED, (code, exc.details())
        assert code in ALLOWED
        event(f"status {code.name}")
    assert server.wait_inactive(5.0) == 0
    assert server.server is not None
    # The server is still healthy and answering.
    with server.client() as c:
        assert 0.0 <= c.score_utterance("is it still up") <= 1.0
