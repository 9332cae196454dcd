"""``helpcue serve`` chooses its perception as ``helpcue score`` does: ``ServerConfig``'s
``vision_models_dir`` / ``asr_backend`` / ``asr_model_dir`` (flags, environment, file)
make its :class:`~helpcue.perception.PerceptionOptions`, checked at start, and a real
server on port 0 started with another recogniser (pocketsphinx) transcribes a session's
audio with it (real speech, ``tests/data/speech/whisper_jfk.flac``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpcue.audio.pcm import decode_file
from helpcue.engine import NeedEngine
from helpcue.errors import ParameterError
from helpcue.perception import AudioStage, PerceptionOptions
from helpcue.server.config import ServerConfig
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import DATA, RunningServer, run_session


def test_the_config_carries_the_perception_options_from_flags_and_environment(tmp_path: Path) -> None:
    assert ServerConfig().perception == PerceptionOptions(asr_workers=2)  # asr_threads + realtime_threads
    cfg = ServerConfig.from_sources(env={"HELPCUE_ASR_BACKEND": "pocketsphinx"},
                                    overrides={"vision_models_dir": str(tmp_path)})
    assert cfg.perception == PerceptionOptions(vision_models_dir=tmp_path, asr_backend="pocketsphinx", asr_workers=2)
    cfg = ServerConfig.from_sources(overrides={"asr_backend": "vosk", "asr_model_dir": str(tmp_path)})
    assert cfg.perception == PerceptionOptions(asr_backend="vosk", asr_model_dir=str(tmp_path), asr_workers=2)


@pytest.mark.parametrize(("overrides", "field", "message"), [
    ({"asr_backend": "sphinx"}, "asr_backend", "unknown backend 'sphinx'"),
    ({"asr_backend": "vosk"}, "asr_model_dir", "needs a model folder"),
    ({"asr_backend": "pocketsphinx", "asr_model_dir": "/models/en"}, "asr_model_dir", "bundled en-us"),
])
def test_a_bad_perception_setting_stops_the_start_naming_the_option(overrides: dict[str, str], field: str,
                                                                    message: str) -> None:
    with pytest.raises(ParameterError, match=message) as info:
        ServerConfig.from_sources(overrides=overrides)
    assert info.value.field == field


def test_a_server_started_with_another_recogniser_transcribes_with_it(engine: NeedEngine) -> None:
    """pocketsphinx, not faster-whisper, heard the session: its texts are not whisper's
    and are pocketsphinx's kind (lower case, no punctuation, where whisper writes "Ask
    not!"). pocketsphinx's text of a stretch of speech also depends on what the shared
    recogniser heard before (its cepstral mean adapts), so the texts are not compared with
    another run of it."""
    x = decode_file(DATA / "speech" / "whisper_jfk.flac")[: 6 * 16000]
    speech = bytes((np.clip(x, -1.0, 1.0) * 32767).astype("<i2").tobytes())
    stage = AudioStage(PerceptionOptions(), engine.vocabulary)
    whisper = [u.text for u in stage.feed(0.0, 16000, 1, speech) + stage.finish()]
    assert whisper and any(c in "".join(whisper) for c in ",.?!") and any(t != t.lower() for t in whisper)
    with RunningServer(metrics_port=None, warm_up_perception=False,
                       perception=PerceptionOptions(asr_backend="pocketsphinx")) as server, \
            server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.5, backpressure=True),
                          [m.audio_chunk(0.0, speech), *[m.gaze_sample(i / 10, 0.0, 0.3) for i in range(61)]])
    got = [o.transcript for o in out if o.HasField("transcript")]
    assert got and all(t.source == pb.TRANSCRIPT_SOURCE_SERVER_ASR for t in got)
    texts = [t.text for t in got]
    assert texts != whisper
    assert all(t == t.lower() and not any(c in t for c in ",.?!") for t in texts), texts


def test_pocketsphinx_sessions_do_not_share_a_decoder() -> None:
    """pocketsphinx keeps one decoder with state from one utterance to the next (and one
    stream at a time), so each session has its own: two sessions fed in turns, chunk by
    chunk, hear what each hears alone. With one shared decoder, a session starting an
    utterance ended the other's, and transcripts depended on the other session's audio."""
    options = PerceptionOptions(asr_backend="pocketsphinx")
    clips = [DATA / "speech" / "whisper_jfk.flac", DATA / "speech" / "arctic_a0024.wav"]
    pcm = [(np.clip(decode_file(p), -1, 1) * 32767).astype("<i2").tobytes() for p in clips]

    def alone(data: bytes) -> list[tuple[float, float, str]]:
        stage = AudioStage(options)
        out = []
        for i in range(0, len(data), 3200):
            out += stage.feed(i / 32000, 16000, 1, data[i:i + 3200])
        return [(u.start_s, u.end_s, u.text) for u in out + stage.finish()]

    want = [alone(d) for d in pcm]
    assert all(want), want
    stages = [AudioStage(options), AudioStage(options)]
    got: list[list[tuple[float, float, str]]] = [[], []]
    for i in range(0, max(map(len, pcm)), 3200):  # 0.1 s of each session in turn
        for k in (0, 1):
            if i < len(pcm[k]):
                heard = stages[k].feed(i / 32000, 16000, 1, pcm[k][i:i + 3200])
                got[k] += [(u.start_s, u.end_s, u.text) for u in heard]
    for k in (0, 1):
        got[k] += [(u.start_s, u.end_s, u.text) for u in stages[k].finish()]
    assert got == want
