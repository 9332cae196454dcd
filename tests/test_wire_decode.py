"""``helpcue.server.transport.wire.decode``: one ClientMessage to its queue item or its in-band
rejections, decoded and validated once (no server: the pure part of the message path)."""

from __future__ import annotations

import math

from helpcue.errors import ProtocolError
from helpcue.ops import GazeOp, RobotSpeechOp
from helpcue.perception import FrameInput
from helpcue.proto import helpcue_pb2 as pb
from helpcue.server.config import ServerConfig
from helpcue.server.sessions.live import MigrateRequest
from helpcue.server.transport.wire import GAZE_SAMPLE_BYTES, WireLimits, decode, end_of_stream

LIMITS = WireLimits.of(ServerConfig())


def _gaze(t_s: float, x: float = 0.1) -> pb.GazeSample:
    return pb.GazeSample(capture_time_s=t_s, gaze_angle_x_rad=x)


def test_a_gaze_sample_is_one_gaze_op_with_its_origin() -> None:
    r = decode(pb.ClientMessage(gaze_sample=_gaze(1.5)), 3, 10.0, LIMITS)
    assert (r.kind, r.index, r.arrival_s, r.rejections, r.fatal) == ("gaze_sample", 3, 10.0, (), None)
    assert r.item is not None and r.item.kind == "gaze" and r.item.size_bytes == GAZE_SAMPLE_BYTES
    op = r.item.payload
    assert isinstance(op, GazeOp) and op.sample.t_s == 1.5 and op.field == "gaze_sample"
    assert (op.origin.arrival_s, op.origin.index, op.origin.input_kind) == (10.0, 3, "gaze_sample")


def test_a_bad_gaze_sample_is_rejected_on_its_proto_field() -> None:
    r = decode(pb.ClientMessage(gaze_sample=_gaze(1.0, x=math.nan)), 2, 0.0, LIMITS)
    assert r.item is None and len(r.rejections) == 1
    rej = r.rejections[0]
    assert (rej.status_code, rej.field, rej.input_kind, rej.message_index) == (
        3, "gaze_sample.gaze_angle_x_rad", "gaze_sample", 2)


def test_a_gaze_samples_message_keeps_its_good_samples_together_and_rejects_each_bad_one() -> None:
    msg = pb.ClientMessage(gaze_samples=pb.GazeSamples(samples=[_gaze(1.0), _gaze(1.1, x=math.inf), _gaze(1.2)]))
    r = decode(msg, 4, 0.0, LIMITS)
    assert [x.field for x in r.rejections] == ["gaze_samples.samples[1].gaze_angle_x_rad"]
    assert r.item is not None and r.item.kind == "gaze_samples" and r.item.weight == 2
    assert r.item.size_bytes == msg.ByteSize()
    assert [op.field for op in r.item.payload] == ["gaze_samples.samples[0]", "gaze_samples.samples[2]"]


def test_too_many_gaze_samples_are_one_resource_exhausted_rejection() -> None:
    limits = WireLimits(max_gaze_samples_per_message=2, max_audio_chunk_s=10.0)
    msg = pb.ClientMessage(gaze_samples=pb.GazeSamples(samples=[_gaze(1.0), _gaze(1.1), _gaze(1.2)]))
    r = decode(msg, 5, 0.0, limits)
    assert r.item is None and [(x.status_code, x.field) for x in r.rejections] == [(8, "gaze_samples.samples")]
    assert r.rejections[0].message.startswith("max_gaze_samples_per_message: 3 samples in one message, at most 2")


def test_the_other_inputs_become_their_items() -> None:
    r = decode(pb.ClientMessage(robot_speech=pb.RobotSpeech(start_s=1.0, end_s=2.0)), 1, 0.0, LIMITS)
    assert r.item is not None and isinstance(r.item.payload, RobotSpeechOp)
    r = decode(pb.ClientMessage(video_frame=pb.VideoFrame(capture_time_s=1.0, data=b"x")), 1, 0.0, LIMITS)
    assert r.item is not None and isinstance(r.item.payload, FrameInput)
    chunk = pb.AudioChunk(capture_time_s=0.0, sample_rate_hz=16000, channels=1, pcm16=b"\0\0" * 1600)
    r = decode(pb.ClientMessage(audio_chunk=chunk), 1, 0.0, LIMITS)
    assert r.item is not None and r.item.kind == "audio_chunk" and r.item.audio_s == 0.1
    short = WireLimits(max_gaze_samples_per_message=10, max_audio_chunk_s=0.05)
    r = decode(pb.ClientMessage(audio_chunk=chunk), 1, 0.0, short)
    assert r.item is None and [(x.status_code, x.field) for x in r.rejections] == [(8, "audio_chunk.pcm16")]


def test_migrate_end_config_and_an_empty_message() -> None:
    r = decode(pb.ClientMessage(migrate=pb.Migrate(bundle_version=2)), 6, 1.0, LIMITS)
    assert r.item is not None and r.item.payload == MigrateRequest(2)  # resolved by the session
    r = decode(pb.ClientMessage(end=pb.End()), 7, 1.0, LIMITS)
    assert r == end_of_stream(7, 1.0) and r.item is not None and r.item.kind == "end"
    r = decode(pb.ClientMessage(config=pb.SessionConfig()), 8, 1.0, LIMITS)
    assert isinstance(r.fatal, ProtocolError) and r.fatal.field == "config" and r.item is None
    r = decode(pb.ClientMessage(), 9, 1.0, LIMITS)
    assert (r.kind, r.item) == ("", None) and [(x.status_code, x.field, x.input_kind) for x in r.rejections] == [
        (3, "kind", "")]
