"""A real-time audio session keeps up while other sessions flood the server.

The mixed flood of issue 25, from other processes against a real server on port 0: two
sessions sending chunks of 48 kHz stereo speech (without pauses) as fast as the server
takes them (BACKPRESSURE), two 4K JPEG video streams at 30 fps (LIVE) and ScoreUtterance from four
threads. The victim is a robot that sends its microphone (16 kHz, 0.1 s chunks of a user
speaking) and its gaze at 30 Hz in real time (LIVE). Under that flood it was once ended with
RESOURCE_EXHAUSTED (its audio queue passed max_audio_queue_s). Now its speech work is
real-time work (a thread of its own, ahead of bulk and offline work) and the vision threads
run at a lower CPU priority: its audio queue stays under the limit and it ends normally
with all its estimates. No timing is asserted: the queue's limit is the outcome. (On a
shared 2-core machine the commit before this kept the victim under the limit in 15 s too,
its queue 2-4 s deep against ~1 s now; the scheduling rules themselves are checked exactly
in tests/test_fair_pool.py, and benchmarks/attacks.py measures the mixed flood.)
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import DATA, VIDEO, RunningServer, estimates_of

VICTIM_S = 15.0
#: The floods' chunks: as long as the server takes (max_audio_chunk_s).
FLOOD_CHUNK_S = 10.0


def _speech_48k_stereo() -> list[bytes]:
    """Speech without pauses (three recordings end to end, over and over) as chunks of
    FLOOD_CHUNK_S of 48 kHz stereo: all of it speech to recognise, in segments as long as
    they get."""
    from helpcue.audio.pcm import decode_file

    clips = [decode_file(DATA / "speech" / name) for name in ("whisper_jfk.flac", "arctic_a0024.wav",
                                                                 "deepspeech_LDC93S1.wav")]
    x = np.tile(np.concatenate(clips), 3)
    x48 = np.repeat(np.clip(x, -1.0, 1.0), 3)  # 48 kHz
    pcm = (np.repeat(x48, 2) * 32767).astype("<i2").tobytes()  # stereo, interleaved
    step = round(FLOOD_CHUNK_S * 48000) * 2 * 2
    return [pcm[i:i + step] for i in range(0, len(pcm) - step + 1, step)]


def _frame_4k() -> bytes:
    import cv2

    cap = cv2.VideoCapture(str(VIDEO))
    ok, frame = cap.read()
    assert ok
    return bytes(cv2.imencode(".jpg", cv2.resize(frame, (3840, 2160)), [cv2.IMWRITE_JPEG_QUALITY, 90])[1])


def flood(kind: str, target: str, stop_at: float) -> None:
    """One attacker process: ``audio`` (two BACKPRESSURE sessions of 48 kHz stereo speech),
    ``video`` (two 4K JPEG streams at 30 fps) or ``score`` (ScoreUtterance from 4 threads)."""
    import grpc
    from helpcue_client import Client

    def until_stop(items: Iterator[pb.ClientMessage]) -> Iterator[pb.ClientMessage]:
        for item in items:
            if time.monotonic() > stop_at:
                return
            yield item

    def session(cfg: pb.ClientMessage, inputs: Iterator[pb.ClientMessage]) -> None:
        with Client(target) as c:
            try:
                for _ in c.session(cfg, until_stop(inputs)):
                    if time.monotonic() > stop_at:
                        break
            except grpc.RpcError:
                pass

    def audio() -> Iterator[pb.ClientMessage]:
        chunks, k = _speech_48k_stereo(), 0
        while True:
            yield m.audio_chunk(FLOOD_CHUNK_S * k, chunks[k % len(chunks)], sample_rate_hz=48000, channels=2)
            k += 1

    def video() -> Iterator[pb.ClientMessage]:
        jpg, t0 = _frame_4k(), time.monotonic()
        for i in range(10**6):
            time.sleep(max(0.0, t0 + i / 30 - time.monotonic()))
            yield m.video_frame(i / 30, jpg)

    def score() -> None:
        with Client(target) as c:
            while time.monotonic() < stop_at:
                with contextlib.suppress(grpc.RpcError):  # RESOURCE_EXHAUSTED: retry at once
                    c.score_utterance(" ".join(f"word{i}" for i in range(200)))

    jobs: list[Any]
    if kind == "audio":
        jobs = [lambda: session(m.session_config(lateness_budget_s=0.5, backpressure=True), audio())] * 2
    elif kind == "video":
        jobs = [lambda: session(m.session_config(lateness_budget_s=0.0), video())] * 2
    else:
        jobs = [score] * 4
    threads = [threading.Thread(target=job) for job in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def _victim_speech() -> np.ndarray:
    """The victim's microphone at 16 kHz: a spoken sentence, then a second of quiet, over and over."""
    from helpcue.audio.pcm import decode_file

    said = decode_file(DATA / "speech" / "arctic_a0024.wav")
    quiet = np.random.default_rng(7).normal(0.0, 0.001, 16000).astype(np.float32)
    one = np.concatenate([said, quiet])
    reps = int(VICTIM_S * 16000 / len(one)) + 2
    pcm: np.ndarray = (np.clip(np.tile(one, reps), -1.0, 1.0) * 32767).astype("<i2")
    return pcm


def victim_inputs(stop: threading.Event) -> Iterator[pb.ClientMessage]:
    """Real time: gaze at 30 Hz, and every third sample the next 0.1 s of the microphone (speech)."""
    pcm = _victim_speech()
    t0 = time.monotonic()
    for i in range(int(VICTIM_S * 30) + 1):
        time.sleep(max(0.0, t0 + i / 30 - time.monotonic()))
        if i % 3 == 0:
            k = i // 3
            yield m.audio_chunk(k / 10, pcm[k * 1600:(k + 1) * 1600].tobytes())
        yield m.gaze_sample(i / 30, 0.02, 0.45 if (i // 60) % 2 == 0 else 0.0)
        if stop.is_set():
            return
    yield m.end()


@pytest.mark.slow
def test_a_real_time_audio_session_keeps_up_under_the_mixed_flood(default_bundle_dir: object) -> None:
    with RunningServer(metrics_port=None, max_sessions=16) as server:
        assert server.server is not None
        registry = server.server.registry
        ctx = mp.get_context("spawn")
        stop_at = time.monotonic() + VICTIM_S + 8.0
        attackers = [ctx.Process(target=flood, args=(kind, server.target, stop_at)) for kind in ("audio", "video",
                                                                                                 "score")]
        for p in attackers:
            p.start()
        deepest = [0.0]
        watching = threading.Event()

        def watch() -> None:  # the victim's audio queue, as the server holds it
            while not watching.is_set():
                live = registry.active.get(("anonymous", "victim"))
                if live is not None:
                    deepest[0] = max(deepest[0], live.queue.audio_queued_s)
                time.sleep(0.02)

        watcher = threading.Thread(target=watch)
        stop = threading.Event()
        try:
            time.sleep(4.0)  # the flood is under way
            watcher.start()
            with server.client() as c:
                out = list(c.session(m.session_config(session_id="victim", lateness_budget_s=0.5,
                                                      outputs=["estimate"]), victim_inputs(stop), send_end=False))
        finally:
            stop.set()
            watching.set()
            for p in attackers:
                p.join(60)
                if p.is_alive():
                    p.terminate()
            if watcher.is_alive():
                watcher.join(5)
    assert out[-1].HasField("ended") and out[-1].ended.reason == pb.END_REASON_CLIENT_END
    assert [e.time_s for e in estimates_of(out)] == [float(t) for t in range(int(VICTIM_S) + 1)]
    assert deepest[0] < server.config.max_audio_queue_s
