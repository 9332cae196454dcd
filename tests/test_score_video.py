"""helpcue score on the sample face video with speech added (espeak-ng): what it hears and
sees, and the same estimates as the video streamed to a live server, and as the MCAP
recording of that session replayed."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import cv2
import pytest
from helpcue.audio.word_error_rate import word_error_rate
from helpcue.engine import NeedEngine
from helpcue.proto import helpcue_pb2 as pb
from helpcue.recordings.mcap import SessionRecorder
from helpcue.scoring import ScoreOptions, parse_input, score_input
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as cpb
from helpcue_client.sources import merge, video_audio
from media_testing import speech_media
from server_testing import VIDEO, RunningServer, estimates_of, run_session, same

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("espeak-ng") is None or shutil.which("ffmpeg") is None,
                       reason="needs espeak-ng and ffmpeg (apt-get install espeak-ng ffmpeg)"),
]

SPEECH = [(2.0, "where does this piece go"), (8.0, "can you help me with this please"),
          (14.0, "ok I think I have it now")]
FPS = 10.0


@pytest.fixture(scope="module")
def media(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """speech.wav (16 kHz mono, three sentences at SPEECH times) and clip.mp4 (the sample
    video with that speech as its sound track)."""
    return speech_media(tmp_path_factory.mktemp("media"), SPEECH)


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer() as s:
        yield s


def raw_frames(path: Path, fps: float) -> Iterator[cpb.ClientMessage]:
    """The video's frames as raw BGR messages, subsampled like the client's ``video_frames``."""
    cap = cv2.VideoCapture(str(path))
    native = cap.get(cv2.CAP_PROP_FPS)
    i, next_t = 0, 0.0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        t = i / native
        i += 1
        if t + 1e-9 < next_t:
            continue
        next_t = t + 1.0 / fps
        h, w = frame.shape[:2]
        yield m.video_frame(t, frame.tobytes(), encoding="bgr", width_px=w, height_px=h)
    cap.release()


def test_scoring_hears_the_speech_and_sees_the_face(engine: NeedEngine, media: dict[str, Path]) -> None:
    result = score_input(parse_input(str(media["clip"])), engine, ScoreOptions(max_video_fps=FPS))
    heard = [u.text for u in result.utterances]
    assert len(heard) == len(SPEECH)
    assert word_error_rate(" ".join(s for _t, s in SPEECH), " ".join(heard)) < 0.25
    for u, (t, _s) in zip(result.utterances, SPEECH, strict=True):
        assert t - 0.5 < u.start_s < t + 0.5
    assert result.counts["frames"] == sum(1 for _ in raw_frames(media["clip"], FPS))
    assert result.counts["frames_with_face"] > 0.9 * result.counts["frames"]
    assert len(result.estimates) == 20
    help_p = {u.text: u.p_help for u in result.utterances}
    assert max(help_p.values()) == help_p[heard[1]]  # "can you help me..." is the request
    # A separate wav gives the same utterances as the muxed track: the same segments, heard
    # as well. Not always the same words: the track is the wav through an AAC encoder, and
    # the recogniser's kernels follow the CPU (on AVX-512, seen: "ok, i think i have it,
    # oh," from the track, "okay, i think i have it out" from the wav).
    separate = score_input(parse_input(f"{VIDEO}+{media['wav']}"), engine, ScoreOptions(max_video_fps=FPS))
    assert len(separate.utterances) == len(heard)
    for a, b in zip(separate.utterances, result.utterances, strict=True):
        assert abs(a.start_s - b.start_s) < 0.25 and abs(a.end_s - b.end_s) < 0.25
    assert word_error_rate(" ".join(s for _t, s in SPEECH), " ".join(u.text for u in separate.utterances)) < 0.25


def test_video_and_audio_equal_a_live_session_and_its_replay(server: RunningServer, engine: NeedEngine,
                                                             media: dict[str, Path], tmp_path: Path) -> None:
    """Same engine, same answer, on frames + audio: offline, live, and the MCAP replay."""
    offline = score_input(parse_input(str(media["clip"])), engine, ScoreOptions(max_video_fps=FPS))
    inputs = list(merge(raw_frames(media["clip"], FPS), video_audio(media["clip"])))
    config = m.session_config(session_id="video-1", backpressure=True)
    with server.client() as c:
        out = run_session(c, config, inputs)
    assert not [o for o in out if o.HasField("input_rejected")]
    live = estimates_of(out)
    same(live, offline.estimates)
    asr = [o.transcript.text for o in out if o.HasField("transcript")]
    assert asr == [u.text for u in offline.utterances]

    rec = SessionRecorder(tmp_path, "video-1", pb.SessionConfig.FromString(config.config.SerializeToString()))
    for msg in [*inputs, m.end()]:
        kind = msg.WhichOneof("kind")
        rec.input(kind, getattr(pb.ClientMessage.FromString(msg.SerializeToString()), kind))
    for o in out:
        rec.output(pb.ServerMessage.FromString(o.SerializeToString()))
    rec.close()
    replay = score_input(parse_input(str(rec.path)), engine)
    assert replay.replay is not None and replay.replay["identical"], replay.replay
    same(live, replay.estimates)
    assert [u.source for u in replay.utterances] == ["asr"] * len(SPEECH)
