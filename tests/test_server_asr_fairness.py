"""Speech recognition is shared fairly, against a real server on port 0 with the real
recogniser on real speech (``tests/data/speech/whisper_jfk.flac``).

An audio chunk is at most ``max_audio_chunk_s`` (10 s); the server feeds it to the
recogniser in 1 s slices, each its own turn on the ASR thread, least-used session first.
Speech is found (VAD) on threads apart from those that recognise it. The slices, and the
two steps, give the same utterances as the whole chunk in one step. A LIVE real-time
session with audio keeps getting estimates, and is not ended for its audio queue, while
another floods BACKPRESSURE speech without pause (it used to be ended RESOURCE_EXHAUSTED
after 10 s with no estimate);
and the flooding session is not ended by the idle timeout while the server still works
on its audio (it used to be).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import grpc
import numpy as np
import pytest
from helpcue.audio.pcm import decode_file
from helpcue.engine import NeedEngine
from helpcue.perception import AudioStage, PerceptionOptions
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import DATA, RunningServer, estimates_of, run_session

JFK = DATA / "speech" / "whisper_jfk.flac"


@pytest.fixture(scope="module")
def speech() -> bytes:
    """10 s of real speech as 16 kHz PCM16."""
    x = decode_file(JFK)[: 10 * 16000]
    return bytes((np.clip(x, -1.0, 1.0) * 32767).astype("<i2").tobytes())


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer(metrics_port=None, idle_timeout_s=3.0) as s:
        yield s


def test_a_chunk_fed_in_slices_gives_the_utterances_of_the_whole_chunk(server: RunningServer, engine: NeedEngine,
                                                                       speech: bytes) -> None:
    stage = AudioStage(PerceptionOptions(), engine.vocabulary)  # the session's vocabulary: the bundle's
    want = stage.feed(0.0, 16000, 1, speech) + stage.finish()
    assert len(want) >= 3
    with server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.5, backpressure=True),
                          [m.audio_chunk(0.0, speech), *[m.gaze_sample(i / 10, 0.0, 0.3) for i in range(101)]])
    got = [o.transcript for o in out if o.HasField("transcript")]
    assert [(t.start_s, t.end_s, t.text) for t in got] == [(u.start_s, u.end_s, u.text) for u in want]
    assert [t.p_help for t in got] == [float(engine.score_texts([u.text])[0]) for u in want]
    assert out[-1].ended.reason == pb.END_REASON_CLIENT_END


def test_the_server_working_on_a_sessions_audio_is_not_idleness(default_bundle_dir: object, speech: bytes) -> None:
    """Three 10 s chunks of speech take the recogniser longer than a 1 s idle timeout
    after the client has sent them all (about 3 s of recognition on one idle core here)."""
    with RunningServer(metrics_port=None, idle_timeout_s=1.0) as server, server.client() as c:
        t0 = time.monotonic()
        out = run_session(c, m.session_config(lateness_budget_s=0.5, backpressure=True),
                          [m.audio_chunk(10.0 * k, speech) for k in range(3)])
    assert time.monotonic() - t0 > 1.0  # the test means something only if the work outlasted the timeout
    assert out[-1].ended.reason == pb.END_REASON_CLIENT_END
    assert sum(o.HasField("transcript") for o in out) >= 9


@pytest.mark.slow
def test_a_live_session_keeps_its_estimates_while_another_floods_speech(default_bundle_dir: object,
                                                                        speech: bytes) -> None:
    duration_s = 12.0
    silence = bytes(2 * 1600)  # 0.1 s
    victim_out: list[pb.ServerMessage] = []
    errors: list[BaseException] = []

    def victim_inputs() -> Iterator[pb.ClientMessage]:
        t0 = time.monotonic()
        for i in range(int(duration_s * 30)):
            time.sleep(max(0.0, t0 + i / 30 - time.monotonic()))
            if i % 3 == 0:
                yield m.audio_chunk(i / 30, silence)
            yield m.gaze_sample(i / 30, 0.02, 0.45 if (i // 60) % 2 == 0 else 0.0)

    with RunningServer(metrics_port=None) as server, server.client() as vc, server.client() as ac:
        def victim() -> None:
            try:
                victim_out.extend(vc.session(m.session_config(lateness_budget_s=0.5), victim_inputs()))
            except BaseException as exc:  # recorded for the test
                errors.append(exc)

        thread = threading.Thread(target=victim, daemon=True)
        thread.start()
        time.sleep(1.0)
        stop = threading.Event()
        transcripts: list[pb.Transcript] = []

        def speech_until_stopped() -> Iterator[pb.ClientMessage]:
            k = 0
            while not stop.is_set():
                yield m.audio_chunk(10.0 * k, speech)
                k += 1

        def flood() -> None:
            outputs = ac.session(m.session_config(lateness_budget_s=0.5, backpressure=True), speech_until_stopped())
            for out in outputs:
                if out.HasField("transcript"):
                    transcripts.append(out.transcript)
                if stop.is_set():
                    break
            outputs.close()

        flooder = threading.Thread(target=flood, daemon=True)
        flooder.start()
        thread.join(120)
        stop.set()
        flooder.join(120)
    assert not errors, [e.details() if isinstance(e, grpc.Call) else e for e in errors]
    ests = estimates_of(victim_out)
    assert victim_out[-1].ended.reason == pb.END_REASON_CLIENT_END
    assert [e.time_s for e in ests] == [float(k) for k in range(12)]
    assert len(transcripts) >= 3  # the flood was recognised meanwhile
