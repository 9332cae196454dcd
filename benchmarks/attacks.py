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
* ``png_bombs``: one session sends PNG frames of 8192 x 8192 pixels (71 KB each) at 30 fps;
* the classes of issue 25 (:mod:`attacks_round2`): ``dense_gaze`` (2 M gaze samples 1e-7 s
  apart, then more), ``mixed`` (two 48 kHz stereo speech floods, two 4K JPEG streams at
  30 fps and ScoreUtterance at once; here the audio victim speaks in real time),
  ``idle_connections`` (1024 idle HTTP/2 connections, reopened as the server closes them;
  health is timed on the main and the ops port), ``id_squat`` (the victims' session ids
  taken first by another token) and ``resumable_churn`` (sessions broken off as fast as
  the server takes them, while a victim's detached session waits to be resumed).

The server runs with a tokens file: the victims and the attacker are two principals
(``robot`` tokens of their own; ``admin`` for the failed loads). Each part records the
server's resident memory before and after it, the load average around it and ``noisy``
(the 1-minute load average above the load guard's bound at its start, 1.0: other jobs
shared the cores; the whole run is judged by :mod:`load_guard`). A victim's
latency is reported at the client and as the server's own share (``server_latency_s``, from
a message's arrival to its estimate); the audio victim's client latency is measured from
sending the later of the gaze sample and the audio chunk that make an estimate due.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import attacks_round2
import grpc
from attacks_round2 import MIXED_PARTS, ROUND2
from load_guard import QUIET_LOAD_1MIN, add_arguments, guard_from_args
from provenance import provenance

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "attacks.json"
VIDEO = REPO / "tests" / "data" / "vision" / "pyfeat_WolfgangLanger_Pexels.mp4"
SPEECH = REPO / "tests" / "data" / "speech" / "whisper_jfk.flac"
LONG_TEXT = " ".join(f"word{i}" for i in range(200))  # the MiniLM model truncates it to 128 tokens
ATTACKS = ("late_utterances", "gaze_jumps", "score_utterance", "audio_flood", "unconfigured_streams", "png_bombs",
           *ROUND2)
VICTIM_TOKEN, ATTACK_TOKEN, ADMIN_TOKEN = "victim-token-0123456789", "attack-token-0123456789", "admin-token-0123456789"
NOISY_LOAD = QUIET_LOAD_1MIN


# ---------------------------------------------------------------- the server
def start_server(workdir: Path, server_root: Path | None = None) -> tuple[subprocess.Popen[bytes], int, int, int]:
    """``helpcue serve`` with the victims', the attacker's and an admin token; its process and
    its gRPC, metrics and ops ports. ``server_root``: run the server of another checkout
    (``git archive COMMIT server clients export``; for a before/after comparison: without
    an ops port, which older servers lack, and with this checkout's models)."""
    port_file, tokens = workdir / "ports", workdir / "tokens"
    tokens.write_text(f"{VICTIM_TOKEN} robot victims\n{ATTACK_TOKEN} robot attacker\n{ADMIN_TOKEN} admin ops\n")
    tokens.chmod(0o600)
    cmd = [sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "0", "--port-file",
           str(port_file), "--idle-timeout-s", "60", "--max-sessions", "64", "--tokens-file", str(tokens)]
    env = dict(os.environ)
    if server_root is None:
        cmd += ["--ops-port", "0"]
    else:
        env["PYTHONPATH"] = os.pathsep.join(str(server_root / d) for d in ("server", "clients/python", "export"))
        env["HELPCUE_MODELS"] = str(REPO / "models")
        cmd += ["--vision-models-dir", str(REPO / "models" / "perception")]
    proc = subprocess.Popen(cmd, cwd=server_root or REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=(workdir / "server.log").open("wb"))
    while not port_file.exists():
        if proc.poll() is not None:
            raise RuntimeError(f"helpcue serve did not start: {(workdir / 'server.log').read_text()[-2000:]}")
        time.sleep(0.05)
    ports = [int(x) for x in port_file.read_text().split()] + [0]
    return proc, ports[0], ports[1], ports[2]


def metric_values(metrics_port: int, name: str) -> dict[str, float]:
    """The samples of metric ``name`` on the server's /metrics, by their labels."""
    import urllib.request

    text = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=10).read().decode()
    out: dict[str, float] = {}
    for line in text.splitlines():
        if line.startswith(name):
            key, _, value = line.rpartition(" ")
            out[key[len(name):] or "value"] = float(value)
    return out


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
async def victim(target: str, duration_s: float, *, audio: str = "", delay_s: float = 0.0,
                 session_id: str = "") -> dict[str, Any]:
    """One victim: gaze at 30 Hz in real time, budget 0; with ``audio`` ("silence" or
    "speech") also 0.1 s of 16 kHz microphone every third sample (budget 0.5). An
    estimate at T is due with the gaze sample, and with audio the chunk, that pass T plus
    the budget: its client latency runs from sending the later of them."""
    from helpcue_client import messages as m
    from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc

    loop = asyncio.get_running_loop()
    budget = 0.5 if audio else 0.0
    gaze_sent: dict[int, float] = {}
    audio_sent: dict[int, float] = {}  # chunk k covers [k/10, (k+1)/10)
    out: dict[str, Any] = {"latency_s": [], "server_latency_s": [], "estimates": 0, "errors": []}
    n = int(duration_s * 30)
    mic = attacks_round2.pcm16(attacks_round2.speech_16k()) if audio == "speech" else b""

    async def requests() -> Any:
        await asyncio.sleep(delay_s)
        yield m.session_config(session_id=session_id, lateness_budget_s=budget, outputs=["estimate"])
        t0 = loop.time()
        for i in range(n):
            delay = t0 + i / 30 - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            if audio and i % 3 == 0:
                k = i // 3
                audio_sent[k] = time.monotonic()
                yield m.audio_chunk(k / 10, mic[k * 3200:(k + 1) * 3200] if mic else bytes(3200))
            gaze_sent[i] = time.monotonic()
            yield m.gaze_sample(i / 30, 0.02, 0.45 if (i // 60) % 2 == 0 else 0.0)
        yield m.end()

    def due_at(t: float) -> float | None:
        g = gaze_sent.get(math.ceil((t + budget) * 30 - 1e-6))
        if not audio or g is None:
            return g
        a = audio_sent.get(max(0, math.ceil((t + budget) * 10 - 1e-6) - 1))  # the chunk that ends past t + budget
        return None if a is None else max(g, a)

    async with grpc.aio.insecure_channel(target) as ch:
        stub = pb_grpc.NeedServiceStub(ch)  # type: ignore[no-untyped-call]
        try:
            async for msg in stub.Session(requests(), metadata=(("authorization", f"Bearer {VICTIM_TOKEN}"),)):
                if msg.HasField("estimate"):
                    out["estimates"] += 1
                    sent = due_at(msg.estimate.time_s)
                    if sent is not None:
                        out["latency_s"].append(time.monotonic() - sent)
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
    from helpcue_client import Client, ConnectOptions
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

    options = ConnectOptions(token=ATTACK_TOKEN)

    def stream(cfg: pb.ClientMessage, inputs: Any) -> None:
        with Client(target, options) as c:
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
            with Client(target, options) as c:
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
                        call: Any = ch.stream_stream("/helpcue.v1.NeedService/Session")(
                            silent(), metadata=(("authorization", f"Bearer {ATTACK_TOKEN}"),))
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


@dataclass(frozen=True)
class Server:
    """The ``helpcue serve`` process under attack."""

    pid: int
    port: int
    metrics_port: int
    ops_port: int

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"


def merged(results: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"latency_s": [], "server_latency_s": [], "estimates": 0, "errors": []}
    for r in results:
        for key in out:
            out[key] += r[key]
    return out


def run_attack(kind: str, server: Server, duration_s: float, victims: int) -> dict[str, Any]:
    """One part: the attack ``kind`` in processes of its own, the victims here; the server's
    memory and the load around it."""
    target = server.target
    load0 = os.getloadavg()[0]
    rss0 = rss_mb(server.pid)
    ctx = mp.get_context("spawn")
    report = ctx.Queue()
    stop_at = time.monotonic() + duration_s + 2.0
    procs = []
    parts = MIXED_PARTS if kind == "mixed" else (kind,)
    for part in parts if kind != "none" else ():
        if part in ROUND2 or part in MIXED_PARTS:
            args = (part, target, stop_at, report, ATTACK_TOKEN, victims)
            procs.append(ctx.Process(target=attacks_round2.attack, args=args))
        else:
            procs.append(ctx.Process(target=attacker, args=(part, target, stop_at, report)))
    for proc in procs:
        proc.start()
    extra: dict[str, Any] = {}
    churn_start, churn_done = threading.Event(), threading.Event()
    churn: list[dict[str, Any]] = []
    if kind == "resumable_churn":  # the victim's session is detached before the churn starts
        evicted0 = metric_values(server.metrics_port, "helpcue_resumable_evicted_total")
        waiter = threading.Thread(target=lambda: churn.append(attacks_round2.resumed_after_churn(
            target, VICTIM_TOKEN, churn_start, churn_done)))
        waiter.start()
        churn_start.wait(30)
    time.sleep(4.0 if kind in ("mixed", "idle_connections") else 2.0)  # the attack is under way
    if kind == "idle_connections":
        extra["health_ms_main_port"] = attacks_round2.health_latency_ms(target)
        extra["health_ms_ops_port"] = (attacks_round2.health_latency_ms(f"127.0.0.1:{server.ops_port}")
                                       if server.ops_port else None)

    async def run_victims() -> list[dict[str, Any]]:
        # Gaze-only victims started over one fusion period (their ticks fall in different batches).
        ids = attacks_round2.victim_ids(victims) if kind == "id_squat" else [""] * victims
        jobs = [victim(target, duration_s, delay_s=k / victims, session_id=ids[k]) for k in range(victims)]
        if kind in ("none", "audio_flood"):
            jobs.append(victim(target, duration_s, audio="silence"))
        if kind in ("none", "mixed"):
            jobs.append(victim(target, duration_s, audio="speech"))
        done = list(await asyncio.gather(*jobs))
        return [merged(done[:victims]), *done[victims:]]

    measured = asyncio.run(run_victims())
    churn_done.set()
    attack: dict[str, Any] = {}
    for proc in procs:
        proc.join(120)
        if proc.is_alive():
            proc.terminate()
    reports = [report.get(timeout=10) for _ in procs if not report.empty()]
    if procs:
        attack = reports[0] if len(reports) == 1 else {"parts": dict(zip(parts, reports, strict=False))}
    if kind == "resumable_churn":
        waiter.join(60)
        evicted = metric_values(server.metrics_port, "helpcue_resumable_evicted_total")  # none before issue 25
        extra["detached_victim"] = churn[0] if churn else {"resumed": False, "error": "no result"}
        extra["evicted"] = {k: v - evicted0.get(k, 0.0) for k, v in evicted.items()}
    out: dict[str, Any] = {"attack": attack, **extra,
                           "load_average_1min": [round(load0, 2), round(os.getloadavg()[0], 2)],
                           "noisy": load0 > NOISY_LOAD,
                           "server_rss_mb": [round(rss0, 1), round(rss_mb(server.pid), 1)]}
    names = ["victim"]
    if kind in ("none", "audio_flood"):
        names.append("victim_with_audio")
    if kind in ("none", "mixed"):
        names.append("victim_speaking")
    for name, v in zip(names, measured, strict=True):
        out[name] = {"client_latency": summary_ms(v["latency_s"]) if v["latency_s"] else None,
                     "server_latency": summary_ms(v["server_latency_s"]), "estimates": v["estimates"],
                     "errors": v["errors"]}
    return out


# ---------------------------------------------------------------- memory
def cancelled_video_sessions(target: str, pid: int, n: int) -> dict[str, Any]:
    """``n`` sessions that stream JPEG frames at 30 fps (with ``frame_gaze`` outputs) and are
    cancelled after 0.5 s, frames still in the pipeline; resident memory before and after."""
    import cv2
    from helpcue_client import Client, ConnectOptions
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

    with Client(target, ConnectOptions(token=VICTIM_TOKEN)) as c:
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
    from helpcue_client import ConnectOptions, ModelAdminClient
    from models_testing import copy_version, read_manifest_json, write_manifest

    bad = copy_version(REPO / "models" / "default" / "1", workdir / "models", 2)
    manifest = read_manifest_json(bad)
    p = manifest["golden"]["text_p_help"][0]
    manifest["golden"]["text_p_help"][0] = 0.0 if p > 0.5 else 1.0
    write_manifest(bad, manifest)
    codes: dict[str, int] = {}
    with ModelAdminClient(target, ConnectOptions(token=ADMIN_TOKEN)) as admin:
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
    parser.add_argument("--server-root", type=Path, help="run the server of this checkout (a before/after run)")
    parser.add_argument("--server-commit", default="", help="the commit --server-root was exported from (recorded)")
    add_arguments(parser)
    args = parser.parse_args()
    guard = guard_from_args("attacks", args)
    parts = args.parts.split(",")
    result: dict[str, Any] = {
        "machine": {**provenance(), "platform": platform.platform()},
        "versions": versions(), "duration_s": args.duration_s, "victims": args.victims,
        "target_victim_p99_ms": 100,
        "target_memory_growth_mb": 50,
        "noisy_if_load_above": NOISY_LOAD,
    }
    workdir = Path(tempfile.mkdtemp(prefix="helpcue-attacks-"))
    proc, port, metrics_port, ops_port = start_server(workdir, args.server_root)
    if args.server_root is not None:
        result["server_root"] = str(args.server_root)
        result["server_commit"] = args.server_commit
    server = Server(proc.pid, port, metrics_port, ops_port)
    target = server.target
    parts_noisy = False
    try:
        time.sleep(1.0)
        result["server_rss_at_start_mb"] = round(rss_mb(proc.pid), 1)
        for kind in parts:
            if kind in ("none", *ATTACKS):
                result[kind] = run_attack(kind, server, args.duration_s, args.victims)
                parts_noisy = parts_noisy or result[kind]["noisy"]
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
    result["parts_noisy"] = parts_noisy
    guard.save(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
