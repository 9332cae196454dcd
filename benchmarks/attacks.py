"""A victim session's estimate latency while an attacker floods the server, and the
server's memory over sessions and loads that end badly.

The server is a ``helpcue serve`` process (default bundle, fusion at 1 Hz). The victims
are sessions in this process (``--victims``, default 4, started over one second) that
stream gaze samples at 30 Hz in real time with a lateness budget of 0; latency is
measured at the client, from sending the sample that makes an estimate due to receiving
the estimate (and the server's own ``server_latency_s``), over all victims' estimates.
The attacker runs in another process, one class at a time:

* ``late_utterances``: one session sends utterances of 128 tokens that end before its
  last estimate (late), as fast as the server takes them;
* ``gaze_jumps``: one session jumps its gaze 599 s at a time (599 ticks each) up to the
  one-week limit, estimates decimated by 100;
* ``score_utterance``: eight threads call ScoreUtterance with a 128-token text in a loop
  (retrying at once after RESOURCE_EXHAUSTED);
* ``audio_flood``: one BACKPRESSURE session sends 10 s chunks of real speech in a loop;
  here a second victim, a LIVE session with real-time audio (silence) and gaze, is
  measured too (its estimates wait for its own audio, which waits for the recogniser);
* ``unconfigured_streams``: 300 streams that never send a config, opened again as the
  server ends them;
* ``png_bombs``: one session sends PNG frames of 8192 x 8192 pixels (71 KB each) at 30 fps.

Then memory: the server's resident memory after 200 cancelled video sessions (JPEG
frames at 30 fps, cancelled after 0.5 s with frames in the pipeline) and after 50 failed loads of a
bundle whose golden check fails after its models are loaded, each against the memory
after a warm-up of the same.

Targets: victim p99 <= 100 ms at budget 0 under each attack; memory within 50 MB of the
start. Results print and go to ``benchmarks/results/attacks.json`` with the machine, the
load average around each part, the versions and the commit. Run:
``.venv/bin/python benchmarks/attacks.py [--duration-s 20] [--parts ...]``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import multiprocessing as mp
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import grpc
from provenance import load_average, provenance

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "attacks.json"
VIDEO = REPO / "tests" / "data" / "vision" / "pyfeat_WolfgangLanger_Pexels.mp4"
SPEECH = REPO / "tests" / "data" / "speech" / "whisper_jfk.flac"
LONG_TEXT = " ".join(f"word{i}" for i in range(200))  # the MiniLM model truncates it to 128 tokens
ATTACKS = ("late_utterances", "gaze_jumps", "score_utterance", "audio_flood", "unconfigured_streams", "png_bombs")


# ---------------------------------------------------------------- the server
def start_server(workdir: Path) -> tuple[subprocess.Popen[bytes], int]:
    port_file = workdir / "ports"
    proc = subprocess.Popen(
        [sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "off", "--port-file",
         str(port_file), "--idle-timeout-s", "60", "--max-sessions", "64"],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=(workdir / "server.log").open("wb"),
    )
    while not port_file.exists():
        if proc.poll() is not None:
            raise RuntimeError(f"helpcue serve did not start: {(workdir / 'server.log').read_text()[-2000:]}")
        time.sleep(0.05)
    return proc, int(port_file.read_text().split()[0])


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return math.nan


def pct(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, math.ceil(q * len(s)) - 1)]


def summary_ms(values: list[float]) -> dict[str, float]:
    return {"n": len(values), "p50_ms": round(pct(values, 0.5) * 1000, 1), "p99_ms": round(pct(values, 0.99) * 1000, 1),
            "max_ms": round(max(values, default=math.nan) * 1000, 1)}


# ---------------------------------------------------------------- the victims
async def victim(target: str, duration_s: float, *, with_audio: bool = False, delay_s: float = 0.0) -> dict[str, Any]:
    from helpcue_client import messages as m
    from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc

    loop = asyncio.get_running_loop()
    sent: dict[int, float] = {}
    out: dict[str, Any] = {"latency_s": [], "server_latency_s": [], "estimates": 0, "errors": []}
    n = int(duration_s * 30)

    async def requests() -> Any:
        await asyncio.sleep(delay_s)
        yield m.session_config(lateness_budget_s=0.5 if with_audio else 0.0, outputs=["estimate"])
        t0 = loop.time()
        for i in range(n):
            delay = t0 + i / 30 - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            if with_audio and i % 3 == 0:
                yield m.audio_chunk(i / 30, bytes(3200))
            sent[i] = time.monotonic()
            yield m.gaze_sample(i / 30, 0.02, 0.45 if (i // 60) % 2 == 0 else 0.0)
        yield m.end()

    async with grpc.aio.insecure_channel(target) as ch:
        stub = pb_grpc.NeedServiceStub(ch)  # type: ignore[no-untyped-call]
        try:
            async for msg in stub.Session(requests()):
                if msg.HasField("estimate"):
                    out["estimates"] += 1
                    idx = math.ceil(msg.estimate.time_s * 30 - 1e-6)
                    if idx in sent and not with_audio:  # with audio, the due input is the audio mark
                        out["latency_s"].append(time.monotonic() - sent[idx])
                    out["server_latency_s"].append(msg.estimate.server_latency_s)
        except grpc.aio.AioRpcError as exc:
            out["errors"].append(f"{exc.code().name}: {exc.details()}")
    return out


# ---------------------------------------------------------------- the attackers
def speech_pcm() -> bytes:
    import numpy as np
    from helpcue.audio.pcm import decode_file

    x = decode_file(SPEECH)[: 10 * 16000]
    return bytes((np.clip(x, -1.0, 1.0) * 32767).astype("<i2").tobytes())


def png_bomb() -> bytes:
    import struct
    import zlib

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))

    z = zlib.compressobj(9)
    idat = b"".join(z.compress(bytes(8193) * 512) for _ in range(16)) + z.flush()
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 8192, 8192, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", idat) + chunk(b"IEND", b""))


def attacker(kind: str, target: str, stop_at: float, report: Any) -> None:
    """Flood ``target`` with ``kind`` until ``stop_at`` (monotonic); put counts in ``report``."""
    from helpcue_client import Client
    from helpcue_client import messages as m
    from helpcue_client.proto import helpcue_pb2 as pb

    counts: dict[str, Any] = {"sent": 0, "outputs": 0, "errors": {}}

    def error(exc: grpc.RpcError) -> None:
        code = getattr(exc, "code", None)
        name = code().name if callable(code) else type(exc).__name__
        counts["errors"][name] = counts["errors"].get(name, 0) + 1

    def until_stop(items: Any) -> Any:
        for item in items:
            if time.monotonic() > stop_at:
                return
            counts["sent"] += 1
            yield item

    def stream(cfg: pb.ClientMessage, inputs: Any) -> None:
        with Client(target) as c:
            outputs = c.session(cfg, until_stop(inputs))
            try:
                for _out in outputs:
                    counts["outputs"] += 1
                    if time.monotonic() > stop_at:
                        break  # cancels the call: the server drops what it still has queued
            except grpc.RpcError as exc:
                error(exc)
            finally:
                outputs.close()

    if kind == "late_utterances":
        def late() -> Any:
            yield from (m.gaze_sample(i / 10, 0.0, 0.3) for i in range(101))
            k = 0
            while True:
                k += 1
                yield m.utterance(0.1, 0.2 + (k % 1000) * 1e-4, LONG_TEXT)

        stream(m.session_config(lateness_budget_s=0.0, backpressure=True), late())
    elif kind == "gaze_jumps":
        def jumps() -> Any:
            for k in range(1010):
                yield m.gaze_sample(min(599.0 * k, 604_000.0), 0.02, 0.45 if k % 2 else 0.0)

        while time.monotonic() < stop_at:
            stream(m.session_config(lateness_budget_s=0.0, estimate_decimation=100, backpressure=True), jumps())
    elif kind == "score_utterance":
        def hammer() -> None:
            with Client(target) as c:
                while time.monotonic() < stop_at:
                    try:
                        c.score_utterance(LONG_TEXT)
                        counts["outputs"] += 1
                    except grpc.RpcError as exc:
                        error(exc)
                    counts["sent"] += 1

        threads = [threading.Thread(target=hammer) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    elif kind == "audio_flood":
        pcm = speech_pcm()

        def chunks() -> Any:
            k = 0
            while True:
                yield m.audio_chunk(10.0 * k, pcm)
                k += 1

        stream(m.session_config(lateness_budget_s=0.5, backpressure=True), chunks())
    elif kind == "unconfigured_streams":
        async def hold() -> None:  # asyncio: 300 streams without 300 client threads
            async def silent() -> Any:
                await asyncio.sleep(max(0.0, stop_at - time.monotonic()))
                if False:  # pragma: no cover - makes this an async generator that sends nothing
                    yield b""

            async def one(ch: grpc.aio.Channel) -> None:
                while time.monotonic() < stop_at:
                    counts["sent"] += 1
                    try:
                        call: Any = ch.stream_stream("/helpcue.v1.NeedService/Session")(silent())
                        async for _out in call:
                            pass
                    except grpc.aio.AioRpcError as exc:
                        error(exc)
                    await asyncio.sleep(0.01)

            async with grpc.aio.insecure_channel(target) as ch:
                await asyncio.gather(*(one(ch) for _ in range(300)))

        asyncio.run(hold())
    elif kind == "png_bombs":
        bomb = png_bomb()

        def frames() -> Any:
            t0 = time.monotonic()
            for i in range(100_000):
                time.sleep(max(0.0, t0 + i / 30 - time.monotonic()))
                yield pb.ClientMessage(video_frame=pb.VideoFrame(capture_time_s=i / 30, encoding=pb.IMAGE_ENCODING_PNG,
                                                                 data=bomb))

        stream(m.session_config(lateness_budget_s=0.0), frames())
    report.put(counts)


def merged(results: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"latency_s": [], "server_latency_s": [], "estimates": 0, "errors": []}
    for r in results:
        for key in out:
            out[key] += r[key]
    return out


def run_attack(kind: str, target: str, duration_s: float, victims: int) -> dict[str, Any]:
    load0 = os.getloadavg()[0]
    ctx = mp.get_context("spawn")
    report = ctx.Queue()
    stop_at = time.monotonic() + duration_s + 2.0
    proc = None
    if kind != "none":
        proc = ctx.Process(target=attacker, args=(kind, target, stop_at, report))
        proc.start()
        time.sleep(2.0)  # the attack is under way

    async def run_victims() -> list[dict[str, Any]]:
        # Gaze-only victims started over one fusion period (their ticks fall in different batches).
        jobs = [victim(target, duration_s, delay_s=k / victims) for k in range(victims)]
        if kind in ("none", "audio_flood"):
            jobs.append(victim(target, duration_s, with_audio=True))
        done = list(await asyncio.gather(*jobs))
        return [merged(done[:victims]), *done[victims:]]

    measured = asyncio.run(run_victims())
    attack: dict[str, Any] = {}
    if proc is not None:
        proc.join(120)
        if proc.is_alive():
            proc.terminate()
        attack = report.get(timeout=10) if not report.empty() else {"report": "none"}
    out: dict[str, Any] = {"attack": attack, "load_average_1min": [round(load0, 2), round(os.getloadavg()[0], 2)]}
    for name, v in zip(("victim", "victim_with_audio"), measured, strict=False):
        out[name] = {"client_latency": summary_ms(v["latency_s"]) if v["latency_s"] else None,
                     "server_latency": summary_ms(v["server_latency_s"]), "estimates": v["estimates"],
                     "errors": v["errors"]}
    return out


# ---------------------------------------------------------------- memory
def cancelled_video_sessions(target: str, pid: int, n: int) -> dict[str, Any]:
    """``n`` sessions that stream JPEG frames at 30 fps (with ``frame_gaze`` outputs) and are
    cancelled after 0.5 s, frames still in the pipeline; resident memory before and after."""
    import cv2
    from helpcue_client import Client
    from helpcue_client import messages as m

    cap = cv2.VideoCapture(str(VIDEO))
    frames = [cv2.imencode(".jpg", cap.read()[1])[1].tobytes() for _ in range(30)]

    def one(i: int, c: Client) -> None:
        def inputs() -> Any:
            t0 = time.monotonic()
            for k, jpg in enumerate(frames):
                time.sleep(max(0.0, t0 + k / 30 - time.monotonic()))
                yield m.video_frame(k / 30, jpg)
            time.sleep(5.0)

        stream = c.session(m.session_config(session_id=f"bench-video-{i}", outputs=["estimate", "frame_gaze"]),
                           inputs(), send_end=False)
        t0 = time.monotonic()
        for _out in stream:
            if time.monotonic() - t0 > 0.5:
                break
        stream.close()

    with Client(target) as c:
        for i in range(10):
            one(i, c)
        time.sleep(1.0)
        start = rss_mb(pid)
        trace = []
        for i in range(10, 10 + n):
            one(i, c)
            if (i - 9) % 50 == 0:
                trace.append(round(rss_mb(pid), 1))
        time.sleep(1.0)
        end = rss_mb(pid)
    return {"sessions": n, "rss_start_mb": round(start, 1), "rss_end_mb": round(end, 1),
            "grown_mb": round(end - start, 1), "rss_every_50_mb": trace}


def failed_loads(target: str, pid: int, n: int, workdir: Path) -> dict[str, Any]:
    sys.path.insert(0, str(REPO / "tests"))
    from helpcue_client import ModelAdminClient
    from models_testing import copy_version, read_manifest_json, write_manifest

    bad = copy_version(REPO / "models" / "default" / "1", workdir / "models", 2)
    manifest = read_manifest_json(bad)
    p = manifest["golden"]["text_p_help"][0]
    manifest["golden"]["text_p_help"][0] = 0.0 if p > 0.5 else 1.0
    write_manifest(bad, manifest)
    codes: dict[str, int] = {}
    with ModelAdminClient(target) as admin:
        def one() -> None:
            try:
                admin.load(path=str(bad))
                codes["OK"] = codes.get("OK", 0) + 1
            except grpc.RpcError as exc:
                name = exc.code().name if isinstance(exc, grpc.Call) else "?"
                codes[name] = codes.get(name, 0) + 1

        for _ in range(2):
            one()
        start = rss_mb(pid)
        trace = []
        for i in range(n):
            one()
            if (i + 1) % 10 == 0:
                trace.append(round(rss_mb(pid), 1))
        end = rss_mb(pid)
    return {"loads": n, "codes": codes, "rss_start_mb": round(start, 1), "rss_end_mb": round(end, 1),
            "grown_mb": round(end - start, 1), "rss_every_10_mb": trace}


# ---------------------------------------------------------------- main
def versions() -> dict[str, str]:
    from importlib.metadata import version

    out = {"python": platform.python_version()}
    for pkg in ("grpcio", "onnxruntime", "protobuf", "faster-whisper", "numpy", "opencv-python-headless"):
        try:
            out[pkg] = version(pkg)
        except Exception:  # not installed under that name
            continue
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=20.0, help="victim streaming time per attack")
    parser.add_argument("--victims", type=int, default=4, help="gaze-only victim sessions per attack")
    parser.add_argument("--parts", default=",".join(("none", *ATTACKS, "video_memory", "load_memory")),
                        help="what to run, comma-separated")
    parser.add_argument("--video-sessions", type=int, default=200)
    parser.add_argument("--failed-loads", type=int, default=50)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    parts = args.parts.split(",")
    result: dict[str, Any] = {
        "machine": {**provenance(), "platform": platform.platform()},
        "versions": versions(), "duration_s": args.duration_s, "victims": args.victims,
        "target_victim_p99_ms": 100,
        "target_memory_growth_mb": 50,
    }
    workdir = Path(tempfile.mkdtemp(prefix="helpcue-attacks-"))
    proc, port = start_server(workdir)
    target = f"127.0.0.1:{port}"
    try:
        time.sleep(1.0)
        result["server_rss_at_start_mb"] = round(rss_mb(proc.pid), 1)
        for kind in parts:
            if kind in ("none", *ATTACKS):
                result[kind] = run_attack(kind, target, args.duration_s, args.victims)
            elif kind == "video_memory":
                load0 = os.getloadavg()[0]
                result[kind] = cancelled_video_sessions(target, proc.pid, args.video_sessions)
                result[kind]["load_average_1min"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
            elif kind == "load_memory":
                load0 = os.getloadavg()[0]
                result[kind] = failed_loads(target, proc.pid, args.failed_loads, workdir)
                result[kind]["load_average_1min"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
            else:
                raise SystemExit(f"unknown part {kind!r}")
            print(kind, json.dumps(result[kind]), flush=True)
        result["server_errors_logged"] = sum(" ERROR " in line or "Traceback" in line
                                             for line in (workdir / "server.log").read_text().splitlines())
    finally:
        proc.terminate()
        proc.wait(30)
        shutil.rmtree(workdir, ignore_errors=True)
    result["load_average_end"] = load_average()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
