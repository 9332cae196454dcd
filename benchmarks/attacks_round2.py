"""The attack classes of issue 25 ("hostile clients, round two"), run by ``attacks.py``.

Each attacker runs in a process of its own against ``target`` until ``stop_at``
(monotonic) and puts its counts in ``report``; ``token`` is the attacker's bearer token
(the server runs with a tokens file, so the attacker and the victims are two principals):

* ``dense_gaze``: 20 ``gaze_samples`` messages of 100 000 samples 1e-7 s apart (2 M
  samples; they all fit in the lateness window), then messages of 1000 such samples as
  fast as the server takes them;
* ``mixed_audio`` / ``mixed_video`` / ``mixed_score``: the three parts of the mixed flood,
  run at once: two BACKPRESSURE sessions of 48 kHz stereo speech without pauses in 10 s
  chunks; two 4K JPEG streams at 30 fps (LIVE); ScoreUtterance from four threads;
* ``idle_connections``: 1024 TCP connections that send the HTTP/2 preface and SETTINGS,
  then nothing; each one the server closes is opened again;
* ``id_squat``: the victims' session ids taken first (each opened, broken off, resumed
  again and again before ``idle_timeout_s``), with the attacker's own token;
* ``resumable_churn``: sessions opened and broken off as fast as the server takes them.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import numpy as np

REPO = Path(__file__).resolve().parents[1]
SPEECH_DIR = REPO / "tests" / "data" / "speech"
VIDEO = REPO / "tests" / "data" / "vision" / "pyfeat_WolfgangLanger_Pexels.mp4"
PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
IDLE_CONNECTIONS = 1024
LONG_TEXT = " ".join(f"word{i}" for i in range(200))
ROUND2 = ("dense_gaze", "mixed", "idle_connections", "id_squat", "resumable_churn")
MIXED_PARTS = ("mixed_audio", "mixed_video", "mixed_score")


def victim_ids(n: int) -> list[str]:
    """The session ids the victims use (and ``id_squat`` takes first)."""
    return [f"victim-{k}" for k in range(n)]


def speech_16k() -> np.ndarray:
    """A speaking robot's microphone: a sentence, then a second of quiet, over and over (float32)."""
    from helpcue.audio.pcm import decode_file

    said = decode_file(SPEECH_DIR / "arctic_a0024.wav")
    quiet = np.random.default_rng(7).normal(0.0, 0.001, 16000).astype(np.float32)
    out: np.ndarray = np.tile(np.concatenate([said, quiet]), 20)
    return out


def pcm16(x: np.ndarray) -> bytes:
    return bytes((np.clip(x, -1.0, 1.0) * 32767).astype("<i2").tobytes())


def _speech_48k_stereo_chunks() -> list[bytes]:
    from helpcue.audio.pcm import decode_file

    clips = [decode_file(SPEECH_DIR / n) for n in ("whisper_jfk.flac", "arctic_a0024.wav", "deepspeech_LDC93S1.wav")]
    pcm = pcm16(np.repeat(np.repeat(np.tile(np.concatenate(clips), 3), 3), 2))  # 48 kHz, stereo
    step = 10 * 48000 * 2 * 2
    return [pcm[i:i + step] for i in range(0, len(pcm) - step + 1, step)]


def _frame_4k() -> bytes:
    import cv2

    ok, frame = cv2.VideoCapture(str(VIDEO)).read()
    assert ok
    return bytes(cv2.imencode(".jpg", cv2.resize(frame, (3840, 2160)), [cv2.IMWRITE_JPEG_QUALITY, 90])[1])


def _dense(first: int, n: int) -> Any:
    from helpcue_client.proto import helpcue_pb2 as pb

    msg = pb.ClientMessage()
    add = msg.gaze_samples.samples.add
    for i in range(first, first + n):
        add(capture_time_s=1e-7 * i, gaze_angle_x_rad=0.01, gaze_angle_y_rad=0.3)
    return msg


def attack(kind: str, target: str, stop_at: float, report: Any, token: str, victims: int) -> None:
    """Run attack ``kind`` (module docstring) until ``stop_at``; its counts go to ``report``."""
    from helpcue_client import Client, ConnectOptions
    from helpcue_client import messages as m

    counts: dict[str, Any] = {"sent": 0, "outputs": 0, "rejected": 0, "errors": {}}
    options = ConnectOptions(token=token)

    def error(exc: grpc.RpcError) -> None:
        code = getattr(exc, "code", None)
        name = code().name if callable(code) else type(exc).__name__
        counts["errors"][name] = counts["errors"].get(name, 0) + 1

    def until_stop(items: Iterator[Any]) -> Iterator[Any]:
        for item in items:
            if time.monotonic() > stop_at:
                return
            counts["sent"] += 1
            yield item

    def stream(cfg: Any, inputs: Iterator[Any]) -> None:
        with Client(target, options) as c:
            outputs = c.session(cfg, until_stop(inputs))
            try:
                for out in outputs:
                    counts["outputs"] += 1
                    counts["rejected"] += out.HasField("input_rejected")
                    if time.monotonic() > stop_at:
                        break
            except grpc.RpcError as exc:
                error(exc)
            finally:
                outputs.close()

    def detach(c: Client, cfg: Any, inputs: list[Any]) -> str:
        """Open a session, take its first output past ``started``, break it off."""
        hold = threading.Event()

        def held() -> Iterator[Any]:
            yield from inputs
            hold.wait(30)

        outputs = c.session(cfg, held(), send_end=False)
        try:
            resume_token = str(next(outputs).started.resume_token)
            if inputs:
                next(outputs, None)  # an output past the start: the inputs are in
            counts["sent"] += 1
            return resume_token
        finally:
            outputs.close()
            hold.set()

    if kind == "dense_gaze":
        def dense() -> Iterator[Any]:
            for k in range(20):
                yield _dense(1 + k * 100_000, 100_000)
            k = 0
            while True:
                yield _dense(1 + 2_000_000 + k * 1000, 1000)
                k += 1

        stream(m.session_config(lateness_budget_s=0.5), dense())
    elif kind == "mixed_audio":
        chunks = _speech_48k_stereo_chunks()

        def audio() -> Iterator[Any]:
            k = 0
            while True:
                yield m.audio_chunk(10.0 * k, chunks[k % len(chunks)], sample_rate_hz=48000, channels=2)
                k += 1

        jobs = [threading.Thread(target=stream, args=(m.session_config(lateness_budget_s=0.5, backpressure=True),
                                                      audio())) for _ in range(2)]
        for t in jobs:
            t.start()
        for t in jobs:
            t.join()
    elif kind == "mixed_video":
        jpg = _frame_4k()

        def video() -> Iterator[Any]:
            t0 = time.monotonic()
            for i in range(10**7):
                time.sleep(max(0.0, t0 + i / 30 - time.monotonic()))
                yield m.video_frame(i / 30, jpg)

        jobs = [threading.Thread(target=stream, args=(m.session_config(lateness_budget_s=0.0), video()))
                for _ in range(2)]
        for t in jobs:
            t.start()
        for t in jobs:
            t.join()
    elif kind == "mixed_score":
        def hammer() -> None:
            with Client(target, options) as c:
                while time.monotonic() < stop_at:
                    try:
                        c.score_utterance(LONG_TEXT)
                        counts["outputs"] += 1
                    except grpc.RpcError as exc:
                        error(exc)
                    counts["sent"] += 1

        jobs = [threading.Thread(target=hammer) for _ in range(4)]
        for t in jobs:
            t.start()
        for t in jobs:
            t.join()
    elif kind == "idle_connections":
        host, _, port = target.rpartition(":")
        socks: list[socket.socket | None] = [None] * IDLE_CONNECTIONS
        counts["reopened"] = 0
        while time.monotonic() < stop_at:
            for i, held in enumerate(socks):
                if held is not None:
                    held.setblocking(False)
                    try:
                        closed = held.recv(65536) == b""  # b"": closed by the server
                    except BlockingIOError:
                        closed = False
                    except OSError:
                        closed = True
                    if closed:
                        held.close()
                        socks[i] = None
                if socks[i] is None:
                    try:
                        fresh = socket.create_connection((host, int(port)), timeout=5)
                        socks[i] = fresh
                        fresh.sendall(PREFACE)
                        counts["sent"] += 1
                        counts["reopened"] += counts["sent"] > IDLE_CONNECTIONS
                    except OSError as exc:
                        counts["errors"][type(exc).__name__] = counts["errors"].get(type(exc).__name__, 0) + 1
            time.sleep(0.2)
        for held in socks:
            if held is not None:
                held.close()
    elif kind == "id_squat":
        gaze = [m.gaze_sample(i / 30, 0.0, 0.3) for i in range(31)]
        with Client(target, options) as c:
            tokens = {sid: detach(c, m.session_config(session_id=sid, lateness_budget_s=0.0), gaze)
                      for sid in victim_ids(victims)}
            while time.monotonic() < stop_at:  # resume and break off again, before idle_timeout_s
                for sid, tok in list(tokens.items()):
                    try:
                        tokens[sid] = detach(c, m.session_config(session_id=sid, resume_token=tok,
                                                                 lateness_budget_s=0.0), [])
                    except grpc.RpcError as exc:
                        error(exc)
                time.sleep(1.0)
    elif kind == "resumable_churn":
        gaze = [m.gaze_sample(0.0, 0.0, 0.3)]
        with Client(target, options) as c:
            k = 0
            while time.monotonic() < stop_at:
                try:
                    detach(c, m.session_config(session_id=f"churn-{k}", lateness_budget_s=0.0), gaze)
                except grpc.RpcError as exc:
                    error(exc)
                k += 1
    else:
        raise SystemExit(f"unknown attack {kind!r}")
    report.put(counts)


def resumed_after_churn(target: str, token: str, start: threading.Event, done: threading.Event) -> dict[str, Any]:
    """The victim of ``resumable_churn``: a session broken off as the churn starts, resumed
    with its token once it is over."""
    from helpcue_client import Client, ConnectOptions
    from helpcue_client import messages as m

    gaze = [m.gaze_sample(i / 30, 0.02, 0.4) for i in range(91)]
    with Client(target, ConnectOptions(token=token)) as c:
        hold = threading.Event()

        def held() -> Iterator[Any]:
            yield from gaze[:31]
            hold.wait(60)

        outputs = c.session(m.session_config(session_id="detached-victim", lateness_budget_s=0.0), held(),
                            send_end=False)
        resume_token = next(outputs).started.resume_token
        next(outputs, None)
        outputs.close()
        hold.set()
        start.set()
        done.wait(120)
        try:
            out = list(c.session(m.session_config(session_id="detached-victim", resume_token=resume_token,
                                                  lateness_budget_s=0.0), iter(gaze[31:])))
        except grpc.RpcError as exc:
            assert isinstance(exc, grpc.Call)
            return {"resumed": False, "error": f"{exc.code().name}: {exc.details()}"}
    return {"resumed": bool(out[0].started.resumed), "estimates": sum(o.HasField("estimate") for o in out)}


def health_latency_ms(address: str, timeout_s: float = 20.0) -> float | str:
    """How long a health check takes (wait for ready), or the status it fails with."""
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    t0 = time.monotonic()
    with grpc.insecure_channel(address) as channel:
        stub: Any = health_pb2_grpc.HealthStub(channel)
        try:
            stub.Check(health_pb2.HealthCheckRequest(), timeout=timeout_s, wait_for_ready=True)
        except grpc.RpcError as exc:
            return exc.code().name if isinstance(exc, grpc.Call) else "failed"
    return round((time.monotonic() - t0) * 1000, 1)
