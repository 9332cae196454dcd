"""The three resume gaps of issue 26, each against a real server (a resume must always
work once a failover relies on it):

* audio: the restored state's audio point is not its gaze point. A session whose audio lags
  its gaze is cut while the user speaks; on resume the client resends the audio from where
  the server's speech stage had given out every utterance (``resume_point.audio_time_s``),
  so the utterance spoken across the break is heard. With only ``resumed_after_time_s``
  (the newest gaze) that audio was never resent and the utterance was lost.
* a ``migrate`` sent just before the break (never applied) is sent again after it, in its
  place (``resume_point.migrations``): before, requests without a time were never resent
  and the session stayed on the old version.
* a token rotated in a ``SessionStarted`` the client never received: the token the session
  was resumed with still resumes it once more (before: INVALID_ARGUMENT, the session lost).
"""

from __future__ import annotations

import queue
import subprocess
import threading
import time
import wave
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from helpcue_client import Client
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from models_testing import BUNDLE, repository_config, small_repository
from server_testing import RunningServer, estimates_of, status_of
from test_client_stream import CuttingProxy


def speech_pcm(folder: Path, text: str) -> tuple[bytes, int]:
    """``text`` spoken by espeak-ng: 16-bit mono PCM and its rate."""
    path = folder / "speech.wav"
    subprocess.run(["espeak-ng", "-w", str(path), text], check=True, capture_output=True)
    with wave.open(str(path)) as w:
        return w.readframes(w.getnframes()), w.getframerate()


def test_audio_spoken_across_a_break_is_heard_after_the_resume(tmp_path: Path, default_bundle_dir: object) -> None:
    words, rate = speech_pcm(tmp_path, "where does this little piece go")
    pcm = bytearray(b"\0\0" * rate * 9)  # 9 s of audio: the speech from 3.0 s
    start = 3 * rate * 2
    pcm[start:start + len(words)] = words
    step = rate // 10 * 2  # 0.1 s chunks
    chunks = [m.audio_chunk(k / 10, bytes(pcm[k * step:(k + 1) * step]), sample_rate_hz=rate) for k in range(90)]
    gaze = [m.gaze_sample(i / 30, 0.0, 0.3) for i in range(271)]  # to 9 s
    # The gaze leads the audio by 2 s: audio chunk k goes after the gaze at k / 10 + 2 s.
    inputs: list[pb.ClientMessage] = []
    for i, g in enumerate(gaze):
        inputs.append(g)
        inputs.extend(c for k, c in enumerate(chunks) if round((k / 10 + 2.0) * 30) == i)
    inputs.extend(chunks[70:])
    cut_at = next(k for k, msg in enumerate(inputs) if msg.HasField("audio_chunk")
                  and msg.audio_chunk.capture_time_s >= 3.9)  # the gaze is at 5.9 s, the speech under way
    with RunningServer(warm_up_perception=False) as server:
        proxy = CuttingProxy(server.port)
        reached = threading.Event()

        def source() -> Iterator[pb.ClientMessage]:
            for k, msg in enumerate(inputs):
                if k == cut_at:
                    assert reached.wait(60)
                    proxy.cut()
                yield msg

        got: list[pb.ServerMessage] = []
        try:
            with server.client() as direct, Client(f"127.0.0.1:{proxy.port}") as client:
                config = m.session_config(session_id="speaks", lateness_budget_s=0.5, audio_stall_s=10.0)
                for out in client.session_with_resume(config, source(), backoff_s=0.1):
                    got.append(out)
                    if out.HasField("estimate") and out.estimate.time_s >= 3.0:  # audio to 3.5 s heard
                        reached.set()
                unbroken = list(direct.session(m.session_config(session_id="unbroken", lateness_budget_s=0.5,
                                                                audio_stall_s=10.0), inputs))
        finally:
            proxy.close()
    starts = [o.started for o in got if o.HasField("started")]
    assert len(starts) == 2 and starts[1].resumed
    point = starts[1].resume_point
    assert point.gaze_time_s > 5.0 and point.audio_time_s < 3.5  # the speech had not been given out
    heard = [o.transcript for o in got if o.HasField("transcript")]
    expected = [o.transcript for o in unbroken if o.HasField("transcript")]
    assert len(expected) == 1 and "piece" in expected[0].text
    assert [t.text for t in heard] == [t.text for t in expected]
    assert heard[0].start_s == pytest.approx(expected[0].start_s, abs=0.3)
    assert [e.time_s for e in estimates_of(got)] == [e.time_s for e in estimates_of(unbroken)]


def test_a_migration_sent_before_a_break_is_sent_again_after_it() -> None:
    inputs = [m.gaze_sample(i / 30, 0.0, 0.4 if (i // 45) % 2 else 0.0) for i in range(181)]  # to 6 s
    inputs.insert(91, m.migrate(2))  # after the gaze at 3 s
    config = repository_config(small_repository())
    with RunningServer(config, bundles=(f"{BUNDLE}:1", f"{BUNDLE}:2")) as server:
        proxy = CuttingProxy(server.port)
        reached = threading.Event()

        def source() -> Iterator[pb.ClientMessage]:
            for k, msg in enumerate(inputs):
                if k == 91:  # the migrate never reaches the server before the break
                    assert reached.wait(60)
                    proxy.cut()
                yield msg

        got: list[pb.ServerMessage] = []
        try:
            with server.client() as direct, Client(f"127.0.0.1:{proxy.port}") as client:
                cfg = m.session_config(session_id="moves", bundle_name=BUNDLE, bundle_version=1, lateness_budget_s=0)
                for out in client.session_with_resume(cfg, source(), backoff_s=0.1):
                    got.append(out)
                    if out.HasField("estimate") and out.estimate.time_s >= 3.0:
                        reached.set()
                unbroken = list(direct.session(m.session_config(session_id="stays", bundle_name=BUNDLE,
                                                                bundle_version=1, lateness_budget_s=0), inputs))
        finally:
            proxy.close()
    starts = [o.started for o in got if o.HasField("started")]
    assert len(starts) == 2 and starts[1].resume_point.migrations == 0
    assert [o.migrated.bundle_version for o in got if o.HasField("migrated")] == [2]
    versions = {e.time_s: e.bundle_version for e in estimates_of(got)}
    assert versions[3.0] == 1 and versions[6.0] == 2
    assert [(e.time_s, e.bundle_version, e.p_need) for e in estimates_of(got)] == [
        (e.time_s, e.bundle_version, e.p_need) for e in estimates_of(unbroken)]


def _open(server: RunningServer, config: pb.ClientMessage,
          inputs: list[pb.ClientMessage]) -> tuple[grpc.Future[object], pb.SessionStarted]:
    """A stream with ``config`` and ``inputs``, left open: its call and its SessionStarted."""
    requests: queue.Queue[pb.ClientMessage | None] = queue.Queue()
    for msg in (config, *inputs):
        requests.put(msg)
    client = server.client()
    call = client.stub.Session(iter(requests.get, None), timeout=60)
    started = next(call).started
    return call, started


def test_the_token_a_session_was_resumed_with_resumes_it_again() -> None:
    with RunningServer(repository_config(small_repository())) as server:
        cfg = m.session_config(session_id="rotated", bundle_name=BUNDLE, lateness_budget_s=0)
        call, first = _open(server, cfg, [m.gaze_sample(i / 30, 0.0, 0.3) for i in range(31)])
        time.sleep(0.2)
        call.cancel()
        assert server.wait_inactive() == 0
        # The resume with t1 is made, but its SessionStarted (with t2) never reaches the client.
        again = m.session_config(session_id="rotated", bundle_name=BUNDLE, lateness_budget_s=0,
                                 resume_token=first.resume_token)
        call, lost = _open(server, again, [])
        assert lost.resumed and lost.resume_token != first.resume_token
        call.cancel()
        assert server.wait_inactive() == 0
        # The client still has t1 only: it resumes the session (once more), and so t2 would have.
        call, third = _open(server, again, [])
        assert third.resumed and third.resumed_after_time_s == pytest.approx(1.0)
        call.cancel()
        assert server.wait_inactive() == 0
        with server.client() as client:  # t2, never presented, is now gone; t3 and t1 resume
            stale = m.session_config(session_id="rotated", bundle_name=BUNDLE, resume_token=lost.resume_token)
            code, details = status_of(lambda: list(client.session(stale, [])))
            assert code == grpc.StatusCode.INVALID_ARGUMENT and "no resumable session" in details
            ok = m.session_config(session_id="rotated", bundle_name=BUNDLE, resume_token=third.resume_token)
            out = list(client.session(ok, []))
            assert out[0].started.resumed and out[-1].HasField("ended")
