"""Hostile clients against a real server on port 0: streams that never send a config,
session-id squatting, camera intrinsics out of range, two authorization headers, silent
TCP connections, a decompression bomb, and what a start logs about its binds."""

from __future__ import annotations

import logging
import socket
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import grpc
import pytest
from grpc_health.v1 import health_pb2
from helpcue.server.config import ServerConfig
from helpcue.server.transport.security import exposure_warnings
from helpcue.vision.decode import MAX_FRAME_PIXELS
from helpcue_client import ConnectOptions, ModelAdminClient
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import VIDEO, RunningServer, estimates_of, health_stub, run_session, status_of

C = grpc.StatusCode
GAZE = [m.gaze_sample(i / 30, 0.02, 0.45 if (i // 60) % 2 == 0 else 0.0) for i in range(150)]


def serving(server: RunningServer) -> bool:
    with grpc.insecure_channel(server.target) as channel:
        status = health_stub(channel).Check(health_pb2.HealthCheckRequest(service=""), timeout=5)
    return bool(status.status == health_pb2.HealthCheckResponse.SERVING)


def test_streams_without_a_config_have_a_limit_of_their_own(default_bundle_dir: object) -> None:
    """80 streams that never send a config used to fill gRPC's concurrent-call limit
    (max_sessions + 64): health, admin and new sessions all failed with 0 sessions open.
    Now only 8 wait at once (each new one ends the oldest on the connection with the most),
    and a real session gets in."""
    with RunningServer(max_sessions=4, max_unconfigured_streams=8, first_message_timeout_s=60.0,
                       metrics_port=None, warm_up_perception=False) as server:
        stop = threading.Event()

        def silent() -> Iterator[bytes]:
            stop.wait(60)
            yield from ()

        with grpc.insecure_channel(server.target) as channel:
            session = channel.stream_stream("/helpcue.v1.NeedService/Session", request_serializer=lambda b: b,
                                            response_deserializer=lambda b: b)
            calls: list[Any] = [session(silent(), timeout=60) for _ in range(80)]
            deadline = time.monotonic() + 10
            while sum(c.done() for c in calls) < 72 and time.monotonic() < deadline:
                time.sleep(0.05)
            refused = [c for c in calls if c.done()]
            assert len(refused) == 72
            assert {c.code() for c in refused} == {C.RESOURCE_EXHAUSTED}
            assert all(c.details().startswith("max_unconfigured_streams: more than 8 streams were waiting")
                       for c in refused)
            assert serving(server)
            # A real session on its own connection, while the flood keeps opening streams
            # on its connection: the flood ends its own streams, not the session.
            flood = [session(silent(), timeout=60) for _ in range(20)]
            assert serving(server)
            with ModelAdminClient(server.target) as admin:
                assert [v.bundle_version for v in admin.list()] == [1]
            with server.client() as c:
                assert len(estimates_of(run_session(c, m.session_config(lateness_budget_s=0.0), GAZE))) == 5
            for c in calls + flood:
                c.cancel()
            stop.set()


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer(metrics_port=None) as s:
        yield s


def test_a_detached_session_id_is_not_taken_without_its_token(server: RunningServer) -> None:
    """A fresh stream with a detached session's id, then cancelled, used to overwrite its
    resumable state: the victim's own token was then refused."""
    with server.client() as c:
        stream = c.session(m.session_config(session_id="victim", lateness_budget_s=0.0), iter(GAZE[:90]),
                           send_end=False)
        token = next(stream).started.resume_token
        for out in stream:
            if out.HasField("estimate") and out.estimate.time_s >= 2.0:
                break
        stream.close()
    assert server.wait_inactive() == 0
    with server.client() as c:
        squat = c.session(m.session_config(session_id="victim"), iter(GAZE[:10]), send_end=False)
        code, details = status_of(lambda: next(squat))
        squat.close()
        assert code == C.FAILED_PRECONDITION
        assert details.startswith("config.session_id: session 'victim' is detached and kept for a resume"), details
        resumed = run_session(c, m.session_config(session_id="victim", resume_token=token, lateness_budget_s=0.0),
                              GAZE[90:])
    assert resumed[0].started.resumed
    assert [e.time_s for e in estimates_of(resumed)][-1] == 4.0


@pytest.mark.parametrize(("camera", "field", "expected"), [
    ((1e9, 0.0, 0.0, 0.0), "config.camera.fx_px", "[1, 100000]"),
    ((1e-308, 0.0, 0.0, 0.0), "config.camera.fx_px", "[1, 100000]"),
    ((500.0, float("inf"), 0.0, 0.0), "config.camera.fy_px", "[1, 100000]"),
    ((500.0, 500.0, 1e12, 0.0), "config.camera.cx_px", "[0, 8192]"),
    ((500.0, 500.0, 320.0, float("nan")), "config.camera.cy_px", "[0, 8192]"),
])
def test_camera_intrinsics_out_of_range_are_refused_at_config_time(server: RunningServer, camera: tuple[float, ...],
                                                                   field: str, expected: str) -> None:
    fx, fy, cx, cy = camera
    """fx = 1e9 or 1e-308 used to be accepted; the first face frame then ended INTERNAL."""
    with server.client() as c:
        code, details = status_of(lambda: run_session(c, m.session_config(camera_px=(fx, fy, cx, cy)), GAZE[:3]))
    assert code == C.INVALID_ARGUMENT
    assert details.startswith(f"{field}: expected pixels in {expected}"), details


def video_frames(n: int) -> list[pb.ClientMessage]:
    cap = cv2.VideoCapture(str(VIDEO))
    out = []
    for i in range(n):
        ok, frame = cap.read()
        assert ok
        out.append(m.video_frame(i / 15, cv2.imencode(".jpg", frame)[1].tobytes()))
    return out


def test_a_focal_length_too_long_for_the_frame_is_rejected_per_frame(server: RunningServer) -> None:
    """A focal length within the bounds but 78 times the 640 px frame: each frame is rejected
    in-band naming config.camera.fx_px, and the session goes on (it used to end INTERNAL
    on an assertion of OpenCV's pose solver)."""
    with server.client() as c:
        out = run_session(c, m.session_config(camera_px=(50_000.0, 50_000.0, 0.0, 0.0), lateness_budget_s=0.0),
                          [*video_frames(2), *GAZE[60:90]])
    rejected = [o.input_rejected for o in out if o.HasField("input_rejected")]
    assert [r.message_index for r in rejected] == [1, 2]
    assert {r.field for r in rejected} == {"config.camera.fx_px"}
    assert "more than 16 times the frame's longer side (640 px)" in rejected[0].message
    assert out[-1].HasField("ended") and estimates_of(out)


def test_two_authorization_headers_are_unauthenticated(tmp_path: Path, default_bundle_dir: object) -> None:
    """The last one used to count."""
    good, other = "robot-token-0123456789abcdef", "other-token-0123456789abcdef"
    tokens = tmp_path / "tokens"
    tokens.write_text(f"{good} robot\n{other} robot\n")
    tokens.chmod(0o600)
    with RunningServer(tokens_file=tokens, metrics_port=None, warm_up_perception=False) as s:
        with s.client(ConnectOptions(token=good)) as c:
            assert estimates_of(run_session(c, m.session_config(lateness_budget_s=0.0), GAZE[:40]))
        with grpc.insecure_channel(s.target) as channel:
            stub = channel.unary_unary("/helpcue.v1.NeedService/ScoreUtterance",
                                       request_serializer=pb.ScoreUtteranceRequest.SerializeToString,
                                       response_deserializer=pb.ScoreUtteranceResponse.FromString)
            request = pb.ScoreUtteranceRequest(text="where does this go")
            assert stub(request, metadata=(("authorization", f"Bearer {good}"),), timeout=10).p_help > 0
            def twice(first: str, second: str) -> None:
                stub(request, metadata=(("authorization", first), ("authorization", second)), timeout=10)

            for first, second in (("Bearer nope-nope-nope-nope", f"Bearer {good}"),
                                  (f"Bearer {good}", f"Bearer {other}")):
                code, details = status_of(lambda a=first, b=second: twice(a, b))
                assert code == C.UNAUTHENTICATED and "2 'authorization' headers" in details


def test_silent_tcp_connections_are_closed_after_the_handshake_timeout(default_bundle_dir: object) -> None:
    """Connections that connect and send nothing used to stay open (gRPC's default: 120 s)."""
    with RunningServer(handshake_timeout_s=1.0, metrics_port=None, warm_up_perception=False) as server:
        socks = [socket.create_connection(("127.0.0.1", server.port), timeout=10) for _ in range(20)]
        deadline = time.monotonic() + 5.0
        closed = 0
        for s in socks:
            s.settimeout(max(0.1, deadline - time.monotonic()))
            try:
                while s.recv(4096):  # the server's HTTP/2 settings, then the end when it closes
                    pass
                closed += 1
            except ConnectionResetError:
                closed += 1
            except TimeoutError:
                pass
            s.close()
        assert closed == 20
        assert serving(server)


def _gray_png(width: int, height: int) -> bytes:
    """An 8-bit gray PNG of zeros: tens of KB that decode to width x height pixels."""
    def chunk(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))

    z = zlib.compressobj(9)
    idat = b"".join(z.compress(bytes(1 + width) * 512) for _ in range(height // 512)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _status_kb(name: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(name + ":"):
            return int(line.split()[1])
    raise AssertionError(name)


def test_a_decompression_bomb_is_refused_from_its_header(server: RunningServer) -> None:
    """A 71 KB PNG of 8192 x 8192 pixels (inside the 8192 px side cap) used to be decoded:
    +380 MB for one frame. Now rejected in-band before decoding; peak memory stays put."""
    bomb = _gray_png(8192, 8192)
    assert len(bomb) < 200_000
    with server.client() as c:
        run_session(c, m.session_config(), [video_frames(1)[0]])  # the vision models are loaded
        Path("/proc/self/clear_refs").write_text("5")  # peak RSS := RSS now
        before = _status_kb("VmHWM")
        out = run_session(c, m.session_config(), [pb.ClientMessage(video_frame=pb.VideoFrame(
            capture_time_s=0.0, encoding=pb.IMAGE_ENCODING_PNG, data=bomb))])
        peak = _status_kb("VmHWM")
    rejected = [o.input_rejected for o in out if o.HasField("input_rejected")]
    assert len(rejected) == 1 and rejected[0].field == "video_frame.data"
    assert f"expected at most {MAX_FRAME_PIXELS} pixels (3840x2160), got 8192x8192" in rejected[0].message
    assert (peak - before) / 1024 < 50, f"peak RSS grew by {(peak - before) / 1024:.0f} MB"


def test_a_start_says_what_its_binds_expose(caplog: pytest.LogCaptureFixture, default_bundle_dir: object) -> None:
    """--insecure on every interface and a metrics endpoint on 0.0.0.0 used to start silently."""
    cfg = ServerConfig(host="0.0.0.0", port=0, insecure=True, metrics_host="0.0.0.0", metrics_port=0,
                       warm_up_perception=False)
    assert exposure_warnings(ServerConfig(port=0)) == []
    with caplog.at_level(logging.WARNING, logger="helpcue.server.app"), RunningServer(cfg):
        pass
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(w.startswith("listening on every network interface (0.0.0.0:") for w in warnings), warnings
    assert "--insecure: 0.0.0.0 is served without TLS and tokens: anyone who can reach it can open sessions and " \
           "manage models" in warnings
    assert "metrics endpoint on 0.0.0.0 (every interface): plain HTTP without authentication" in warnings
