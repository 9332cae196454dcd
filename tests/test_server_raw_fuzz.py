"""Fuzz of the session stream as raw bytes against a real server on port 0.

Each example sends a first message and a few later ones as bytes through a raw
``stream_stream`` call (no client-side serialisation): arbitrary bytes, or ClientMessages
built from every field with extreme values (NaN, infinities, 1e308, the largest
integers, text that is not text), then mutated (bytes flipped, cut, appended). Whatever
is sent, the call ends within its deadline with a status a client can act on (OK,
INVALID_ARGUMENT, FAILED_PRECONDITION, RESOURCE_EXHAUSTED, UNIMPLEMENTED): never UNKNOWN
or INTERNAL, never a hang; the server logs no error, stays SERVING and serves another
session's estimates after each.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator

import grpc
import pytest
from grpc_health.v1 import health_pb2
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from server_testing import RunningServer, health_stub, run_session

C = grpc.StatusCode
ALLOWED = {C.OK, C.INVALID_ARGUMENT, C.FAILED_PRECONDITION, C.RESOURCE_EXHAUSTED, C.UNIMPLEMENTED}
DEADLINE_S = 20.0

doubles = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1.0, 0.5, 3.0, 599.9, 600.1, 604_800.0, 604_801.0, 1e300, -1e300, 1e-308,
                     5e-324, 2.0**63, 1e9]),
)
uint32s = st.one_of(st.integers(0, 2**32 - 1), st.sampled_from([0, 1, 2, 3, 4, 5, 8000, 16000, 48000, 2**31,
                                                                2**32 - 1]))
texts = st.one_of(st.text(max_size=40), st.sampled_from(["where does this go", "", " ", "\x00", "a" * 2001]))
blobs = st.one_of(st.binary(max_size=300), st.sampled_from([b"", b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n" + b"\0" * 30]))


def gaze_of(draw: st.DrawFn) -> pb.GazeSample:
    g = pb.GazeSample(capture_time_s=draw(doubles), gaze_angle_x_rad=draw(doubles), gaze_angle_y_rad=draw(doubles),
                      pose_rx_rad=draw(doubles), pose_ry_rad=draw(doubles), pose_rz_rad=draw(doubles))
    if draw(st.booleans()):
        g.confidence = draw(doubles)
    if draw(st.booleans()):
        g.success = draw(st.booleans())
    return g


@st.composite
def client_messages(draw: st.DrawFn) -> pb.ClientMessage:
    """A ClientMessage of any kind, every field drawn from its extremes."""
    kind = draw(st.sampled_from(["config", "gaze_sample", "gaze_samples", "video_frame", "audio_chunk",
                                 "utterance", "robot_speech", "end", "migrate"]))
    msg = pb.ClientMessage()
    if kind == "config":
        c = msg.config
        c.session_id = draw(st.one_of(st.just(""), st.text(alphabet="abcXYZ019._:-", max_size=12), texts))
        c.bundle_name = draw(st.one_of(st.just(""), st.just("default"), texts))
        c.bundle_version = draw(uint32s)
        c.camera.fx_px, c.camera.fy_px = draw(doubles), draw(doubles)
        c.camera.cx_px, c.camera.cy_px = draw(doubles), draw(doubles)
        c.calibration.center_offset_x_rad = draw(doubles)
        c.calibration.center_offset_y_rad = draw(doubles)
        c.outputs.extend(draw(st.lists(st.integers(0, 2**31 - 1), max_size=3)))  # type: ignore[arg-type]
        c.estimate_decimation = draw(uint32s)
        c.queue_policy = draw(st.integers(0, 5))  # type: ignore[assignment]
        c.resume_token = draw(st.one_of(st.just(""), texts))
        c.resume_snapshot = draw(st.one_of(st.just(b""), blobs))
        for name in ("lateness_budget_s", "start_s", "audio_stall_s"):
            if draw(st.booleans()):
                setattr(c, name, draw(doubles))
    elif kind == "gaze_sample":
        msg.gaze_sample.CopyFrom(gaze_of(draw))
    elif kind == "gaze_samples":
        msg.gaze_samples.samples.extend(gaze_of(draw) for _ in range(draw(st.integers(0, 4))))
    elif kind == "video_frame":
        msg.video_frame.CopyFrom(pb.VideoFrame(capture_time_s=draw(doubles),
                                               encoding=draw(st.integers(0, 6)),  # type: ignore[arg-type]
                                               data=draw(blobs), width_px=draw(uint32s), height_px=draw(uint32s)))
    elif kind == "audio_chunk":
        msg.audio_chunk.CopyFrom(pb.AudioChunk(capture_time_s=draw(doubles), sample_rate_hz=draw(uint32s),
                                               channels=draw(uint32s), pcm16=draw(blobs)))
    elif kind == "utterance":
        msg.utterance.CopyFrom(pb.Utterance(start_s=draw(doubles), end_s=draw(doubles), text=draw(texts)))
    elif kind == "robot_speech":
        msg.robot_speech.CopyFrom(pb.RobotSpeech(start_s=draw(doubles), end_s=draw(doubles)))
    elif kind == "end":
        msg.end.SetInParent()
    else:
        msg.migrate.bundle_version = draw(uint32s)
    return msg


@st.composite
def mutated(draw: st.DrawFn, base: st.SearchStrategy[bytes]) -> bytes:
    """Bytes of ``base``, maybe with bytes flipped, cut off or appended."""
    data = bytearray(draw(base))
    for _ in range(draw(st.integers(0, 3))):
        how = draw(st.sampled_from(["flip", "cut", "append", "utf8"]))
        if how == "flip" and data:
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif how == "cut" and data:
            del data[draw(st.integers(0, len(data) - 1)):]
        elif how == "append":
            data += draw(st.binary(max_size=20))
        else:  # an utterance whose text is not UTF-8 (field 5, holding field 3 = b"\xff\xfe")
            data += b"\x2a\x04\x1a\x02\xff\xfe"
    return bytes(data)


def valid_config() -> bytes:
    return m.session_config(lateness_budget_s=0.0).SerializeToString()


first_messages = st.one_of(
    st.binary(max_size=200),
    mutated(client_messages().map(lambda msg: msg.SerializeToString())),
    st.just(valid_config()),
    mutated(st.just(valid_config())),
)
later_messages = st.lists(
    st.one_of(
        st.binary(max_size=100),
        client_messages().map(lambda msg: msg.SerializeToString()),
        mutated(client_messages().map(lambda msg: msg.SerializeToString())),
        st.just(m.gaze_sample(0.5, 0.0, 0.3).SerializeToString()),
    ),
    max_size=5,
)


class ErrorLog(logging.Handler):
    """Every record at ERROR or above, from any logger (gRPC's own included)."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer(metrics_port=None, first_message_timeout_s=2.0, idle_timeout_s=5.0,
                       warm_up_perception=False) as s:
        yield s


@pytest.fixture()
def errors() -> Iterator[ErrorLog]:
    handler = ErrorLog()
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        yield handler
    finally:
        root.removeHandler(handler)


def send_raw(server: RunningServer, messages: list[bytes]) -> tuple[grpc.StatusCode, str]:
    """Send ``messages`` as they are, then half-close; the call's status and details."""
    with grpc.insecure_channel(server.target) as channel:
        call = channel.stream_stream("/helpcue.v1.NeedService/Session", request_serializer=lambda b: b,
                                     response_deserializer=lambda b: b)
        try:
            for _ in call(iter(messages), timeout=DEADLINE_S):
                pass
        except grpc.RpcError as exc:
            assert isinstance(exc, grpc.Call)
            return exc.code(), exc.details() or ""
    return C.OK, ""


def still_serving(server: RunningServer) -> None:
    with grpc.insecure_channel(server.target) as channel:
        status = health_stub(channel).Check(health_pb2.HealthCheckRequest(service=""), timeout=5)
        assert status.status == health_pb2.HealthCheckResponse.SERVING
    with server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.0), [m.gaze_sample(i / 10, 0.0, 0.3)
                                                                       for i in range(21)])
    assert sum(o.HasField("estimate") for o in out) >= 2


def check(server: RunningServer, errors: ErrorLog, messages: list[bytes]) -> None:
    t0 = time.monotonic()
    code, details = send_raw(server, messages)
    assert code in ALLOWED, (code, details, messages)
    assert time.monotonic() - t0 < DEADLINE_S - 1
    assert not errors.records, [r.getMessage() for r in errors.records]
    still_serving(server)


def test_garbage_first_message_is_invalid_argument(server: RunningServer, errors: ErrorLog) -> None:
    """It used to end UNKNOWN with gRPC's ERROR traceback in the log."""
    code, details = send_raw(server, [b"\xff\xff\xff"])
    assert code == C.INVALID_ARGUMENT and details.startswith("config: message 1 of the stream is not a valid"), details
    assert not errors.records
    still_serving(server)


@pytest.mark.parametrize("later", [
    b"\xff\xff\xff",  # not a message at all
    pb.ClientMessage(utterance=pb.Utterance(start_s=0.1, end_s=0.4, text="hi")).SerializeToString()
    .replace(b"hi", b"\xff\xfe"),  # an utterance whose text is not UTF-8
])
def test_a_corrupt_message_after_the_config_ends_the_call_at_once(server: RunningServer, errors: ErrorLog,
                                                                  later: bytes) -> None:
    """The reader used to die silently: later inputs were ignored until the idle timeout."""
    gaze = m.gaze_sample(0.0, 0.0, 0.3).SerializeToString()
    t0 = time.monotonic()
    code, details = send_raw(server, [valid_config(), gaze, later, gaze])
    assert code == C.INVALID_ARGUMENT, details
    assert details.startswith("message: message 2 of the stream is not a valid helpcue.v1.ClientMessage"), details
    assert time.monotonic() - t0 < 3.0  # not the 5 s idle timeout
    assert not errors.records
    still_serving(server)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(first=first_messages, later=later_messages)
def test_raw_streams_end_with_a_client_status(server: RunningServer, errors: ErrorLog, first: bytes,
                                              later: list[bytes]) -> None:
    check(server, errors, [first, *later])


@pytest.mark.slow
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(first=first_messages, later=later_messages)
def test_raw_streams_end_with_a_client_status_many(server: RunningServer, errors: ErrorLog, first: bytes,
                                                   later: list[bytes]) -> None:
    check(server, errors, [first, *later])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(later=st.lists(client_messages().map(lambda msg: msg.SerializeToString()), min_size=1, max_size=8))
def test_valid_config_then_extreme_messages(server: RunningServer, errors: ErrorLog, later: list[bytes]) -> None:
    check(server, errors, [valid_config(), *later])
