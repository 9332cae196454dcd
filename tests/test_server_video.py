"""A full session from a real video (JPEG frames) with speech audio (PCM16 chunks): the
server's estimates equal the offline path (vision pipeline, transcriber, engine) run on
the same inputs, and keep-newest drops frames under the live policy."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from helpcue.audio.recognizers import create_recognizer
from helpcue.audio.transcriber import StreamingTranscriber
from helpcue.audio.word_error_rate import word_error_rate
from helpcue.engine import NeedEngine
from helpcue.scoring import parse_input, score_input
from helpcue.vision.decode import decode_image_bytes
from helpcue.vision.pipeline import FaceGazePipeline
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from helpcue_client.sources import merge, video_frames, wav_audio
from server_testing import DATA, VIDEO, RunningServer, estimates_of, run_session, same

SPEECH = DATA / "speech" / "deepspeech_LDC93S1.wav"  # 2.9 s: "She had your dark suit in greasy wash water all year."
SPEECH_START_S = 1.0


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def session_inputs() -> list[pb.ClientMessage]:
    frames = video_frames(VIDEO, fps=8.0, max_frames=48)  # 6 s of the video
    return list(merge(frames, wav_audio(SPEECH, chunk_s=0.1, start_s=SPEECH_START_S)))


def offline(engine: NeedEngine, inputs: list[pb.ClientMessage]) -> list[object]:
    pipeline = FaceGazePipeline()
    transcriber = StreamingTranscriber(create_recognizer(), sample_rate_hz=16000, channels=1,
                                       vocabulary=engine.vocabulary.entries)  # the session's: the bundle's
    session = engine.new_session()
    for msg in inputs:
        if msg.HasField("video_frame"):
            f = msg.video_frame
            session.push_gaze(pipeline.process(decode_image_bytes(f.data), f.capture_time_s).to_sample())
        elif msg.HasField("audio_chunk"):
            a = msg.audio_chunk
            for u in transcriber.feed(a.pcm16, a.capture_time_s):
                session.push_utterance(u)
    for u in transcriber.finish():
        session.push_utterance(u)
    return list(session.finish())


def test_video_with_audio_session_equals_the_offline_path(server: RunningServer, engine: NeedEngine) -> None:
    inputs = session_inputs()
    cfg = m.session_config(outputs=["estimate", "transcript", "frame_gaze"], backpressure=True)
    with server.client() as c:
        out = run_session(c, cfg, inputs)
    assert not [o for o in out if o.HasField("input_rejected")]
    gazes = [o.frame_gaze for o in out if o.HasField("frame_gaze")]
    assert len(gazes) == 48 and sum(g.face_found for g in gazes) >= 40
    transcripts = [o.transcript for o in out if o.HasField("transcript")]
    assert transcripts and all(t.source == pb.TRANSCRIPT_SOURCE_SERVER_ASR for t in transcripts)
    # What the recogniser hears depends on the CPU's kernels; seen: "she had your dark suit in
    # greasy wash water all year" (AVX2), "she had your dog suit in greasy wash for all year"
    # (AVX-512): 2 of 11 words. The bound allows three.
    heard = " ".join(t.text for t in transcripts)
    assert word_error_rate("she had your dark suit in greasy wash water all year", heard) <= 3 / 11, heard
    assert SPEECH_START_S - 0.3 <= transcripts[0].start_s <= SPEECH_START_S + 1.0
    same(estimates_of(out), offline(engine, inputs))  # type: ignore[arg-type]


def test_live_policy_keeps_the_newest_frames(engine: NeedEngine, tmp_path: Path) -> None:
    frames = list(video_frames(VIDEO, fps=24.0, max_frames=72))
    cfg = m.session_config(session_id="dropping", outputs=["estimate", "frame_gaze"])
    cfg.config.record = True
    with RunningServer(max_frame_queue=1, perception_threads=1, record_dir=tmp_path) as s, s.client() as c:
        out = run_session(c, cfg, frames)  # sent at once
    ended = out[-1].ended
    warnings = [o.warning for o in out if o.HasField("warning")]
    gazes = [o.frame_gaze for o in out if o.HasField("frame_gaze")]
    assert ended.frames_dropped > 0 and ended.frames_dropped + len(gazes) == len(frames)
    assert warnings and warnings[-1].kind == pb.WARNING_KIND_FRAMES_DROPPED
    assert warnings[-1].count == ended.frames_dropped
    assert gazes[-1].capture_time_s == pytest.approx(frames[-1].video_frame.capture_time_s)  # the newest is kept
    # The recording holds every frame as it arrived; its replay says the live queue dropped some.
    result = score_input(parse_input(str(tmp_path / "dropping.mcap")), engine)
    assert any(f"dropped {ended.frames_dropped} video frame(s)" in w for w in result.warnings), result.warnings
