"""In-band rejections name the ClientMessage field and kind the client sent; the documented
audio formats and the pending-utterance limit hold; on a real server."""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import grpc
import numpy as np
import pytest
from helpcue.session import MAX_PENDING_UTTERANCES
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import RunningServer, estimates_of, run_session

#: The rates docs/server.md and helpcue.proto list.
DOCUMENTED_RATES_HZ = (8000, 11025, 16000, 22050, 24000, 32000, 44100, 48000)


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def rejected(out: list[pb.ServerMessage]) -> list[pb.InputRejected]:
    return [o.input_rejected for o in out if o.HasField("input_rejected")]


def tone(rate: int, seconds: float, channels: int = 1) -> bytes:
    t = np.arange(int(rate * seconds)) / rate
    x = (0.2 * np.sin(2 * np.pi * 440.0 * t) * 32767).astype("<i2")
    return np.repeat(x, channels).tobytes()


@pytest.mark.parametrize("rate", DOCUMENTED_RATES_HZ)
def test_every_documented_audio_rate_is_accepted(server: RunningServer, rate: int) -> None:
    audio = [m.audio_chunk(float(k), tone(rate, 1.0, 2), sample_rate_hz=rate, channels=2) for k in range(2)]
    with server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.0), audio)
    assert not rejected(out)
    assert [e.time_s for e in estimates_of(out)] == [0.0, 1.0, 2.0]  # the audio stream alone moves the watermark


@pytest.mark.parametrize(("rate", "channels", "field"), [
    (12000, 1, "audio_chunk.sample_rate_hz"),
    (0, 1, "audio_chunk.sample_rate_hz"),
    (16000, 0, "audio_chunk.channels"),
    (16000, 3, "audio_chunk.channels"),
])
def test_a_bad_audio_format_names_its_field(server: RunningServer, rate: int, channels: int, field: str) -> None:
    with server.client() as c:
        out = run_session(c, m.session_config(), [m.audio_chunk(0.0, b"\x00" * 1200, sample_rate_hz=rate,
                                                                channels=channels)])
    assert [(r.field, r.input_kind, r.status_code) for r in rejected(out)] == [(field, "audio_chunk", 3)]


def test_at_most_max_pending_utterances_ahead_of_the_gaze(server: RunningServer) -> None:
    limit = server.config.max_pending_utterances
    assert limit == 64 <= MAX_PENDING_UTTERANCES
    utts = [m.utterance(0.001 * k, 0.001 * k + 0.5, f"utterance {k}") for k in range(limit + 5)]
    with server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.0), utts)
    got = rejected(out)
    assert [r.message_index for r in got] == list(range(limit + 1, limit + 6))
    assert {(r.field, r.input_kind, r.status_code) for r in got} == {("utterance.end_s", "utterance", 8)}
    assert got[0].message.startswith(f"max_pending_utterances: already {limit} utterances ahead of the gaze stream")


def test_time_order_and_gap_rejections_name_the_message_they_came_in(server: RunningServer) -> None:
    samples = [m.gaze_sample(t, 0.0, 0.1) for t in (1.0, 1.1, 0.5, 1.2)]
    inputs = [
        m.gaze_sample(0.9, 0.0, 0.1),
        m.gaze_samples(samples),  # samples[2] goes back in time
        m.gaze_sample(0.2, 0.0, 0.1),  # back in time
        m.gaze_sample(1000.0, 0.0, 0.1),  # more than max_input_gap_s after the previous one
        m.gaze_samples([m.gaze_sample(1.3, 0.0, 0.1), m.gaze_sample(2000.0, 0.0, 0.1)]),
    ]
    with server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.0), inputs)
    assert [(r.field, r.input_kind, r.message_index) for r in rejected(out)] == [
        ("gaze_samples.samples[2].capture_time_s", "gaze_samples", 2),
        ("gaze_sample.capture_time_s", "gaze_sample", 3),
        ("gaze_sample.capture_time_s", "gaze_sample", 4),
        ("gaze_samples.samples[1].capture_time_s", "gaze_samples", 5),
    ]
    assert server.server is not None
    for counter in (server.server.metrics.inputs_rejected, server.server.metrics.inputs):
        kinds = {s.labels["kind"] for metric in counter.collect() for s in metric.samples}
        assert "gaze" not in kinds and {"gaze_sample", "gaze_samples"} <= kinds


def image(encoding: str) -> bytes:
    ok, buf = cv2.imencode(".jpg" if encoding == "jpeg" else ".png", np.full((48, 64, 3), 128, np.uint8))
    assert ok
    return bytes(buf.tobytes())


def test_a_frame_back_in_time_is_rejected_before_it_is_decoded(server: RunningServer) -> None:
    jpeg = image("jpeg")
    inputs = [m.video_frame(1.0, jpeg), m.gaze_sample(1.5, 0.0, 0.1), m.video_frame(1.2, jpeg),
              m.video_frame(2.0, jpeg)]
    cfg = m.session_config(lateness_budget_s=0.0)
    cfg.config.outputs.extend([pb.OUTPUT_KIND_NEED_ESTIMATE, pb.OUTPUT_KIND_FRAME_GAZE])
    with server.client() as c:
        out = run_session(c, cfg, inputs)
    assert [(r.field, r.input_kind, r.message_index) for r in rejected(out)] == [
        ("video_frame.capture_time_s", "video_frame", 3)]
    assert [o.frame_gaze.capture_time_s for o in out if o.HasField("frame_gaze")] == [1.0, 2.0]


def test_a_frame_that_could_not_be_used_does_not_move_the_gaze_stream(server: RunningServer) -> None:
    """Only gaze the engine was given orders the frames: after a corrupt frame at 3.0 s, a
    good one at 2.0 s is used (as the batch scorer's replay uses it)."""
    jpeg = image("jpeg")
    inputs = [m.video_frame(1.0, jpeg), m.video_frame(3.0, jpeg[: len(jpeg) // 2]), m.video_frame(2.0, jpeg),
              m.video_frame(4.0, jpeg)]
    cfg = m.session_config(lateness_budget_s=0.0, backpressure=True)
    cfg.config.outputs.extend([pb.OUTPUT_KIND_NEED_ESTIMATE, pb.OUTPUT_KIND_FRAME_GAZE])
    with server.client() as c:
        out = run_session(c, cfg, inputs)
    assert [(r.field, r.message_index) for r in rejected(out)] == [("video_frame.data", 2)]
    assert [o.frame_gaze.capture_time_s for o in out if o.HasField("frame_gaze")] == [1.0, 2.0, 4.0]


def test_the_encoding_check_is_the_frame_stage_s(default_bundle_dir: object) -> None:
    """The check lives in the perception stage that the server and the batch scorer's
    replay share, so a recorded session replays with the same rejection."""
    from helpcue.errors import InputError
    from helpcue.perception import FrameInput, FrameStage, PerceptionOptions

    stage = FrameStage(PerceptionOptions(), (None, None, None, None))
    with pytest.raises(InputError) as info:
        stage.process(FrameInput(0.0, pb.IMAGE_ENCODING_JPEG, image("png"), 0, 0))
    assert info.value.field == "video_frame.encoding"


@pytest.mark.parametrize(("data", "encoding"), [("png", "jpeg"), ("jpeg", "png")])
def test_image_bytes_of_the_other_encoding_are_rejected(server: RunningServer, data: str, encoding: str) -> None:
    cfg = m.session_config(lateness_budget_s=0.0)
    with server.client() as c:
        out = run_session(c, cfg, [m.video_frame(0.0, image(data), encoding=encoding),
                                   m.video_frame(0.1, image(encoding), encoding=encoding)])
    got = rejected(out)
    assert [(r.field, r.input_kind, r.status_code, r.message_index) for r in got] == [
        ("video_frame.encoding", "video_frame", 3, 1)]
    assert data.upper() in got[0].message


def test_get_session_state_with_a_wrong_token_names_the_token(server: RunningServer) -> None:
    with server.client() as c:
        cfg = m.session_config(session_id="state-token-1")
        details: list[tuple[grpc.StatusCode, str | None]] = []
        for sid in ("state-token-1", "no-such-session"):
            def inputs(sid: str = sid) -> Iterator[pb.ClientMessage]:
                yield m.gaze_sample(0.0, 0.0, 0.1)
                try:
                    c.get_session_state(sid, "wrong-token-wrong-token")
                except grpc.RpcError as exc:
                    assert isinstance(exc, grpc.Call)
                    details.append((exc.code(), exc.details()))
                yield m.end()
            run_session(c, cfg, inputs())
    assert [d[0] for d in details] == [grpc.StatusCode.INVALID_ARGUMENT] * 2
    texts = [d[1] or "" for d in details]
    assert all(t.startswith("resume_token: no session ") for t in texts)
    assert texts[0].replace("state-token-1", "X") == texts[1].replace("no-such-session", "X")


def test_an_audio_gap_names_the_end_of_the_chunk(server: RunningServer) -> None:
    audio = [m.audio_chunk(0.0, tone(16000, 0.1, 1)), m.audio_chunk(700.0, tone(16000, 0.1, 1))]
    with server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.0), audio)
    (r,) = rejected(out)
    assert (r.field, r.input_kind, r.message_index) == ("audio_chunk.capture_time_s", "audio_chunk", 2)
    assert r.message.startswith("audio up to 700.100 s is 700 s after the previous input"), r.message


def test_outputs_come_in_the_order_the_inputs_made_them(server: RunningServer) -> None:
    """Estimates that fell due before a late utterance come before its transcript and its
    LATE_UTTERANCE warning (they used to follow every other output of the same batch)."""
    inputs = [m.gaze_sample(0.0, 0.0, 0.1), m.gaze_sample(3.0, 0.0, 0.1), m.utterance(0.5, 1.5, "where does it go"),
              m.gaze_sample(4.0, 0.0, 0.1)]
    cfg = m.session_config(lateness_budget_s=0.0, outputs=["estimate", "transcript"])
    with server.client() as c:
        out = run_session(c, cfg, inputs)
    kinds = [(o.WhichOneof("kind"), o.estimate.time_s if o.HasField("estimate") else None) for o in out]
    late = next(i for i, o in enumerate(out) if o.HasField("warning")
                and o.warning.kind == pb.WARNING_KIND_LATE_UTTERANCE)
    transcript = next(i for i, o in enumerate(out) if o.HasField("transcript"))
    at_3 = kinds.index(("estimate", 3.0))
    assert at_3 < transcript and at_3 < late, kinds
    assert kinds.index(("estimate", 4.0)) > max(transcript, late), kinds
