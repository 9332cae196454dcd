"""Load benchmark of the gRPC server, with the client load in separate processes.

1. Gaze sessions: N concurrent sessions, each sending OpenFace-style gaze samples at 30 Hz
   in real time (lateness budget 0, as for a robot without its own ASR). Estimate latency
   is measured at the client, from sending the gaze sample that makes an estimate due to
   receiving it. N steps up until p99 > 50 ms or a session falls behind. Run with
   *aligned* starts (all sessions within one sample period: every estimate falls due at
   the same instants, the worst case), with one and with three samples per message, and
   with starts *staggered* over one fusion period (1 s), as for independent robots. Each
   step also records the load processes' CPU and the load average before and after.
2. Video sessions: M concurrent sessions sending JPEG frames of a real video at 15 fps
   (live policy: keep the newest frame); M steps up until frames are dropped (> 1 %).
3. Memory: the server's resident memory per open gaze session.
4. Cost per message: the server's CPU time per input message at a fixed load, against a
   bare ``grpc.aio`` echo server (bytes in, the same bytes out) measured in the same run.

Results print and go to ``benchmarks/results/server.json``. Run:
``.venv/bin/python benchmarks/server.py [--quick]``. The machine's cores are shared by the
server and the load processes, so the numbers are a floor for a dedicated server.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import grpc
from load_guard import add_arguments, guard_from_args
from provenance import provenance

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "server.json"
VIDEO = REPO / "tests" / "data" / "vision" / "pyfeat_WolfgangLanger_Pexels.mp4"
GAZE_HZ = 30.0
ECHO_METHOD = "/bench.Echo/Echo"


# ---------------------------------------------------------------- server processes
def start_helpcue(max_sessions: int, root: Path | None = None) -> tuple[subprocess.Popen[bytes], int]:
    """``helpcue serve`` of this checkout, or of the checkout at ``root`` (``git archive COMMIT
    server clients export``: a baseline measured in the same run, with this checkout's models)."""
    port_file = Path(tempfile.mkdtemp()) / "ports"
    cmd = [sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "off", "--port-file",
           str(port_file), "--max-sessions", str(max_sessions), "--idle-timeout-s", "60"]
    env = dict(os.environ)
    if root is not None:
        env["PYTHONPATH"] = os.pathsep.join(str(root / d) for d in ("server", "clients/python", "export"))
        env["HELPCUE_MODELS"] = str(REPO / "models")
        cmd += ["--vision-models-dir", str(REPO / "models" / "perception")]
    proc = subprocess.Popen(cmd, cwd=root or REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not port_file.exists():
        if proc.poll() is not None:
            raise RuntimeError("helpcue serve did not start")
        time.sleep(0.05)
    return proc, int(port_file.read_text().split()[0])


ECHO_SERVER = """
import asyncio, grpc, sys
async def echo(requests, context):
    async for r in requests:
        yield r
async def main():
    server = grpc.aio.server()
    handler = grpc.method_handlers_generic_handler("bench.Echo", {"Echo": grpc.stream_stream_rpc_method_handler(echo)})
    server.add_generic_rpc_handlers((handler,))
    port = server.add_insecure_port("127.0.0.1:0")
    await server.start()
    print(port, flush=True)
    await server.wait_for_termination()
asyncio.run(main())
"""


def start_echo() -> tuple[subprocess.Popen[bytes], int]:
    proc = subprocess.Popen([sys.executable, "-c", ECHO_SERVER], stdout=subprocess.PIPE)
    assert proc.stdout is not None
    return proc, int(proc.stdout.readline())


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return math.nan


# ---------------------------------------------------------------- load workers
#: Sessions a load process puts on one connection. grpc shares one connection between the
#: channels of a process that have the same target and arguments, and the server takes at
#: most max_streams_per_connection (100) streams on one: streams past that wait in the
#: client, which the ladder would read as the server's latency.
SESSIONS_PER_CONNECTION = 50


def _channel(target: str, group: int) -> grpc.aio.Channel:
    """A channel on the connection of ``group`` (an argument of its own keeps it apart)."""
    return grpc.aio.insecure_channel(target, options=[("helpcue.benchmark_connection", group)])


def _gaze(i: int, phase: int) -> tuple[float, float]:
    """A user who looks at the task, then at the robot, in turns of a few seconds."""
    return (0.01, 0.42) if ((i + phase) // 100) % 2 == 0 else (0.02, 0.01)


async def _gaze_session(target: str, batch: int, duration_s: float, start_at: float, k: int,
                        out: dict[str, Any], stagger_s: float = 0.0) -> None:
    from helpcue_client import messages as m

    loop = asyncio.get_running_loop()
    sent: dict[int, float] = {}
    total = int(duration_s * GAZE_HZ)

    async def requests() -> Any:
        yield m.session_config(lateness_budget_s=0.0, outputs=["estimate"])
        # Aligned: spread over one sample period only, so every session's estimates fall due
        # at the same instants (the worst case). Staggered: session starts spread over
        # ``stagger_s`` (one fusion period), as for robots started independently.
        t0 = start_at + ((k % 30) / GAZE_HZ / 30 if stagger_s <= 0 else stagger_s * ((k * 0.618034) % 1.0))
        pending = []
        for i in range(total):
            x, y = _gaze(i, k)
            pending.append(m.gaze_sample(i / GAZE_HZ, x, y))
            if len(pending) < batch and i < total - 1:
                continue
            delay = t0 + i / GAZE_HZ - loop.time()  # a message goes out when its last sample is taken
            if delay > 0:
                await asyncio.sleep(delay)
            now = time.monotonic()
            for j in range(i - len(pending) + 1, i + 1):
                sent[j] = now
            yield pending[0] if batch == 1 else m.gaze_samples(pending)
            pending = []
        yield m.end()

    async with _channel(target, k // SESSIONS_PER_CONNECTION) as ch:
        from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc

        stub = pb_grpc.NeedServiceStub(ch)  # type: ignore[no-untyped-call]
        try:
            async for msg in stub.Session(requests()):
                if msg.HasField("estimate"):
                    idx = math.ceil(msg.estimate.time_s * GAZE_HZ - 1e-6)
                    if idx in sent:
                        out["latency_s"].append(time.monotonic() - sent[idx])
                        out["server_latency_s"].append(msg.estimate.server_latency_s)
                    out["estimates"] += 1
                elif msg.HasField("ended"):
                    out["ended"] += 1
                    out["estimates_reported"] += msg.ended.estimates_sent
        except grpc.aio.AioRpcError as exc:
            out["errors"].append(exc.code().name)
    out["sent"] += len(sent)


async def _video_session(target: str, frames: list[bytes], fps: float, start_at: float, out: dict[str, Any]) -> None:
    from helpcue_client import messages as m
    from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc

    loop = asyncio.get_running_loop()

    async def requests() -> Any:
        yield m.session_config(lateness_budget_s=0.0, outputs=["estimate"])
        for i, data in enumerate(frames):
            delay = start_at + i / fps - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            yield m.video_frame(i / fps, data)
        yield m.end()

    async with grpc.aio.insecure_channel(target) as ch:
        stub = pb_grpc.NeedServiceStub(ch)  # type: ignore[no-untyped-call]
        try:
            async for msg in stub.Session(requests()):
                if msg.HasField("estimate"):
                    out["estimates"] += 1
                    out["server_latency_s"].append(msg.estimate.server_latency_s)
                elif msg.HasField("ended"):
                    out["frames_dropped"] += msg.ended.frames_dropped
                    out["ended"] += 1
        except grpc.aio.AioRpcError as exc:
            out["errors"].append(exc.code().name)
    out["sent"] += len(frames)


async def _echo_session(target: str, n: int, start_at: float, k: int, out: dict[str, Any]) -> None:
    from helpcue_client import messages as m

    loop = asyncio.get_running_loop()
    payload = m.gaze_sample(1.0, 0.01, 0.42).SerializeToString()

    async def requests() -> Any:
        t0 = start_at + (k % 30) / GAZE_HZ / 30
        for i in range(n):
            delay = t0 + i / GAZE_HZ - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            yield payload

    async with _channel(target, k // SESSIONS_PER_CONNECTION) as ch:
        call: Any = ch.stream_stream(ECHO_METHOD)(requests())
        async for _ in call:
            out["estimates"] += 1
    out["sent"] += n


def worker(kind: str, target: str, sessions: int, duration_s: float, offset: int, queue: Any,
           stagger_s: float = 0.0) -> None:
    out: dict[str, Any] = {"latency_s": [], "server_latency_s": [], "estimates": 0, "ended": 0, "errors": [],
                           "sent": 0, "frames_dropped": 0, "estimates_reported": 0, "client_cpu_s": 0.0}
    cpu0 = time.process_time()

    async def main() -> None:
        start_at = asyncio.get_running_loop().time() + 1.0
        if kind.startswith("gaze"):
            batch = int(kind[4:] or 1)
            jobs = [_gaze_session(target, batch, duration_s, start_at, offset + k, out, stagger_s)
                    for k in range(sessions)]
        elif kind == "echo":
            n = int(duration_s * GAZE_HZ)
            jobs = [_echo_session(target, n, start_at, offset + k, out) for k in range(sessions)]
        else:
            from helpcue_client.sources import video_frames

            frames = [f.video_frame.data for f in video_frames(VIDEO, fps=15.0, max_frames=int(duration_s * 15))]
            jobs = [_video_session(target, frames, 15.0, start_at, out) for _ in range(sessions)]
        await asyncio.gather(*jobs)

    asyncio.run(main())
    out["client_cpu_s"] = time.process_time() - cpu0
    queue.put(out)


def run_load(kind: str, target: str, sessions: int, duration_s: float, processes: int,
             stagger_s: float = 0.0) -> dict[str, Any]:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    per = [sessions // processes + (1 if i < sessions % processes else 0) for i in range(processes)]
    procs = [ctx.Process(target=worker, args=(kind, target, n, duration_s, sum(per[:i]), queue, stagger_s))
             for i, n in enumerate(per) if n]
    for p in procs:
        p.start()
    parts = [queue.get(timeout=duration_s + 120) for _ in procs]
    for p in procs:
        p.join(30)
    merged: dict[str, Any] = {"latency_s": [], "server_latency_s": [], "estimates": 0, "ended": 0, "errors": [],
                              "sent": 0, "frames_dropped": 0, "estimates_reported": 0, "client_cpu_s": 0.0}
    for part in parts:
        for key, value in part.items():
            merged[key] = merged[key] + value
    return merged


def pct(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, int(q / 100 * len(s)))]


# ---------------------------------------------------------------- the benchmark
def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short steps (for a smoke run)")
    parser.add_argument("--duration-s", type=float, default=15.0)
    parser.add_argument("--processes", type=int, default=2, help="load processes")
    parser.add_argument("--levels", default="", help="gaze session counts, comma-separated (default: a ladder)")
    parser.add_argument("--parts", default="gaze,gaze3,staggered,memory,cost,video",
                        help="what to run, comma-separated (default: everything)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="where the JSON goes")
    parser.add_argument("--cost-rounds", type=int, default=3, help="alternating rounds of the cost part")
    parser.add_argument("--baseline-root", type=Path,
                        help="also measure the cost part on the server of this checkout (git archive COMMIT server "
                             "clients export), in the same rounds")
    parser.add_argument("--baseline-commit", default="", help="the commit --baseline-root was exported from")
    parser.add_argument("--server-root", type=Path,
                        help="run every part against the server of this checkout instead (a before/after run)")
    add_arguments(parser)
    args = parser.parse_args()
    guard = guard_from_args("server", args)
    duration = 5.0 if args.quick else args.duration_s
    levels = [25, 50] if args.quick else [25, 50, 100, 150, 200, 300, 400, 500]
    if args.levels:
        levels = [int(x) for x in args.levels.split(",")]
    parts = set(args.parts.split(","))
    result: dict[str, Any] = {"machine": {**provenance(), "grpcio": grpc.__version__}, "duration_s": duration}
    if args.baseline_root is not None:
        result["baseline_commit"] = args.baseline_commit

    proc, port = start_helpcue(max(levels) + 16, args.server_root)
    if args.server_root is not None:
        result["server_root"] = str(args.server_root)
    target = f"127.0.0.1:{port}"
    try:
        time.sleep(1.0)
        base_rss = rss_mb(proc.pid)
        # Aligned starts (every session's estimates due at the same instants: the worst case)
        # with 1 and 3 samples per message, then starts staggered over one fusion period.
        for part, key, batch, stagger in (("gaze", "gaze_30hz", 1, 0.0),
                                          ("gaze3", "gaze_30hz_3_per_message", 3, 0.0),
                                          ("staggered", "gaze_30hz_staggered", 1, 1.0)):
            if part in parts:
                result[key] = gaze_steps(proc.pid, target, levels, duration, args.processes, batch, stagger)
                result[key]["start"] = "aligned" if stagger <= 0 else f"staggered over {stagger:g} s"
        if "memory" in parts:  # open sessions that stay open (idle) and measure the server's RSS
            result["memory"] = measure_memory(target, proc.pid, 500 if not args.quick else 20, base_rss)
            print(json.dumps(result["memory"]), flush=True)
        if "cost" in parts:  # cost per message at a fixed load, helpcue vs a bare echo server
            result["cost_per_message"] = measure_cost(proc.pid, target, duration, args.processes, args.cost_rounds,
                                                      args.baseline_root)
            print(json.dumps(result["cost_per_message"]), flush=True)
        if "video" in parts:
            result["video_15fps"] = video_steps(proc.pid, target, duration, args.processes, args.quick)
    finally:
        proc.terminate()
        proc.wait(30)
    guard.save(result, args.out)
    return 0


def measure_cost(pid: int, target: str, duration: float, processes: int, rounds: int = 3,
                 baseline_root: Path | None = None) -> dict[str, Any]:
    """Server CPU per input message at 50 sessions, against a bare grpc.aio echo server
    (and, with ``baseline_root``, the server of another checkout), in alternating rounds."""
    n_cost = 50

    def cost_of(server_pid: int, server_target: str, kind: str) -> float:
        c0 = cpu_s(server_pid)
        r = run_load(kind, server_target, n_cost, duration, processes)
        return (cpu_s(server_pid) - c0) / max(1, r["sent"])

    per_round: dict[str, list[float]] = {"helpcue": [], "echo": []}
    if baseline_root is not None:
        per_round["baseline"] = []
    for _ in range(max(1, rounds)):
        per_round["helpcue"].append(cost_of(pid, target, "gaze"))
        if baseline_root is not None:
            base, base_port = start_helpcue(n_cost + 16, baseline_root)
            try:
                time.sleep(1.0)
                per_round["baseline"].append(cost_of(base.pid, f"127.0.0.1:{base_port}", "gaze"))
            finally:
                base.terminate()
                base.wait(30)
        echo, echo_port = start_echo()
        try:
            per_round["echo"].append(cost_of(echo.pid, f"127.0.0.1:{echo_port}", "echo"))
        finally:
            echo.kill()
            echo.wait()
    ratios = [h / e for h, e in zip(per_round["helpcue"], per_round["echo"], strict=True)]
    out: dict[str, Any] = {
        "sessions": n_cost, "rounds": len(ratios),
        "helpcue_cpu_us_per_input": 1e6 * statistics.median(per_round["helpcue"]),
        "echo_cpu_us_per_message": 1e6 * statistics.median(per_round["echo"]),
        "ratio": statistics.median(ratios), "ratio_per_round": ratios,
        "per_round_us": {k: [1e6 * v for v in vs] for k, vs in per_round.items()},
    }
    if baseline_root is not None:
        base_ratios = [h / b for h, b in zip(per_round["helpcue"], per_round["baseline"], strict=True)]
        out["baseline_cpu_us_per_input"] = 1e6 * statistics.median(per_round["baseline"])
        out["ratio_to_baseline"] = statistics.median(base_ratios)
        out["ratio_to_baseline_per_round"] = base_ratios
    return out


def video_steps(pid: int, target: str, duration: float, processes: int, quick: bool) -> dict[str, Any]:
    """Video sessions at 15 fps, stepped up until more than 1 % of the frames are dropped."""
    steps = []
    held_v = 0
    for mcount in ([1, 2] if quick else [1, 2, 4, 6, 8, 10, 12, 14, 16, 20]):
        c0 = cpu_s(pid)
        r = run_load("video", target, mcount, duration, min(processes, mcount))
        step = {"sessions": mcount, "frames_sent": r["sent"], "frames_dropped": r["frames_dropped"],
                "drop_fraction": r["frames_dropped"] / max(1, r["sent"]), "errors": sorted(set(r["errors"])),
                "p50_server_latency_ms": 1000 * pct(r["server_latency_s"], 50),
                "p95_server_latency_ms": 1000 * pct(r["server_latency_s"], 95),
                "p99_server_latency_ms": 1000 * pct(r["server_latency_s"], 99),
                "server_cpu_s_per_s": (cpu_s(pid) - c0) / duration}
        step["holds"] = not r["errors"] and step["drop_fraction"] <= 0.01
        steps.append(step)
        print(json.dumps(step), flush=True)
        if step["holds"]:
            held_v = mcount
        else:
            break
    return {"steps": steps, "sessions_held_without_drops": held_v}


def gaze_steps(pid: int, target: str, levels: list[int], duration: float, processes: int,
               batch: int, stagger_s: float = 0.0) -> dict[str, Any]:
    """Step the number of 30 Hz gaze sessions up until p99 latency > 50 ms or a session fails."""
    steps = []
    held = 0
    for n in levels:
        rss_before, cpu_before = rss_mb(pid), cpu_s(pid)
        load0 = os.getloadavg()[0]
        r = run_load("gaze" if batch == 1 else f"gaze{batch}", target, n, duration, processes, stagger_s)
        step = {
            "sessions": n,
            "samples_per_message": batch,
            "estimates": r["estimates"],
            "sessions_ended_cleanly": r["ended"],
            "gaze_samples": r["sent"],
            "latency_samples": len(r["latency_s"]),
            "errors": sorted(set(r["errors"])),
            "p50_latency_ms": 1000 * pct(r["latency_s"], 50),
            "p99_latency_ms": 1000 * pct(r["latency_s"], 99),
            "p99_server_latency_ms": 1000 * pct(r["server_latency_s"], 99),
            "server_cpu_s_per_s": (cpu_s(pid) - cpu_before) / duration,
            "client_cpu_s_per_s": r["client_cpu_s"] / (duration + 1.0),
            "load_average_1min": [load0, os.getloadavg()[0]],
            "rss_mb_before": rss_before,
        }
        ok = (not r["errors"] and r["ended"] == n and r["estimates"] == r["estimates_reported"]
              and step["p99_latency_ms"] <= 50.0)
        step["holds"] = ok
        steps.append(step)
        print(json.dumps(step), flush=True)
        if not ok:
            break
        held = n
    return {"steps": steps, "sessions_held_p99_le_50ms": held}


#: Sessions the memory part opens at once (below the server's max_unconfigured_streams).
OPEN_BATCH = 32


def measure_memory(target: str, pid: int, n: int, base_rss: float) -> dict[str, float]:
    """RSS growth per open session: n sessions each with 10 s of gaze, held open."""
    from helpcue_client import messages as m
    from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc

    async def run() -> dict[str, float]:
        stop = asyncio.Event()
        # One connection per OPEN_BATCH sessions (see SESSIONS_PER_CONNECTION).
        channels = [_channel(target, g) for g in range(math.ceil(n / OPEN_BATCH))]
        try:
            stubs = [pb_grpc.NeedServiceStub(ch) for ch in channels]  # type: ignore[no-untyped-call]
            stub = stubs[0]
            before = rss_mb(pid)

            async def requests() -> Any:
                yield m.session_config(lateness_budget_s=0.0)
                for i in range(300):
                    yield m.gaze_sample(i / GAZE_HZ, *_gaze(i, 0))
                await stop.wait()

            # Opened OPEN_BATCH at a time, each batch started before the next: the server lets
            # at most max_unconfigured_streams (64) wait for their SessionConfig at once.
            calls: list[Any] = []
            firsts: list[Any] = []
            readers: list[asyncio.Future[None]] = []
            for k in range(0, n, OPEN_BATCH):
                batch = [stubs[k // OPEN_BATCH].Session(requests()) for _ in range(min(OPEN_BATCH, n - k))]
                calls += batch
                readers += [asyncio.ensure_future(_drain(c, firsts)) for c in batch]
                deadline = time.monotonic() + 30.0
                while len(firsts) < len(calls) and time.monotonic() < deadline:
                    await asyncio.sleep(0.02)
            await asyncio.sleep(5.0)
            during = rss_mb(pid)
            from helpcue_client.proto import helpcue_pb2 as pb

            s0 = firsts[0].started
            state = await stub.GetSessionState(pb.GetSessionStateRequest(session_id=s0.session_id,
                                                                         resume_token=s0.resume_token))
            stop.set()
            for c in calls:
                c.cancel()
            await asyncio.gather(*readers, return_exceptions=True)
        finally:
            for ch in channels:
                await ch.close()
        return {"sessions": n, "rss_mb_idle_server": base_rss, "rss_mb_before": before, "rss_mb_with_sessions": during,
                "kb_per_session": 1024 * (during - before) / n, "snapshot_bytes_per_session": len(state.snapshot)}

    return asyncio.run(run())


async def _drain(call: Any, firsts: list[Any]) -> None:
    async for msg in call:
        if msg.HasField("started"):
            firsts.append(msg)


if __name__ == "__main__":
    sys.exit(main())
