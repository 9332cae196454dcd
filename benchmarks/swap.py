"""Live version swaps under load: 50 swaps while 50 sessions stream gaze at 30 Hz.

A repository of small real bundles (``bench`` versions 1-3: Naive Bayes text model,
10-tree forest, fusion at 5 Hz, trained like ``tests/models_testing.py``) is built in a
temporary folder, and ``helpcue serve`` runs on it with version 1 as the default. Two
client processes open 50 gaze sessions (30 Hz, real time, lateness budget 0) that stream
through the whole run. Then, from this process:

1. **baseline** (``--baseline-s``): nothing changes;
2. **swaps**: 50 times, load a version (validate + warm up), make it the default, check
   that a new probe session gets it, and unload the version it replaced (the streaming
   sessions stay pinned to version 1, which is never unloaded);
3. **heavy loads**: the real default bundle (``models/default/1``, MiniLM text model,
   90 MB) is loaded by path and unloaded ``--heavy-loads`` times, if it exists.

Reported: failed streams (must be 0), gaps in estimates (consecutive ticks, must be 0),
versions seen by the streaming sessions (must be only 1), client-side estimate latency
p50/p99 (sending the sample that makes an estimate due → receiving it) in each phase,
and the time to load + warm up a version. Results print and go to
``benchmarks/results/swap.json``. Run: ``.venv/bin/python benchmarks/swap.py [--quick]``.
Bounded: about a minute (``--quick``: about 30 s).
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import math
import multiprocessing as mp
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import grpc
from provenance import load_average, provenance

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "swap.json"
GAZE_HZ = 30.0
RATE_HZ = 5.0
BUNDLE = "bench"


def build_repository(root: Path) -> None:
    from helpcue.params import EngineParams, FusionParams, LanguageParams
    from helpcue_export.build_bundle import BuildSpec, build_bundle
    from helpcue_export.text_models import TextModelSpec
    from helpcue_export.train_fusion import ForestSpec

    params = EngineParams(language=LanguageParams(interpolation="linear", horizon_s=15.0, neutral=0.0),
                          fusion=FusionParams(rate_hz=RATE_HZ, window_len=20, threshold=0.5))
    for version in (1, 2, 3):
        build_bundle(BuildSpec(name=BUNDLE, version=version, seed=version, text=TextModelSpec(kind="naive_bayes"),
                               engine=params, forest=ForestSpec(n_estimators=10, n_jobs=1), n_train_participants=6,
                               n_heldout_participants=3, cv_folds=3, text_report=False), root)


def start_server(models_dir: Path) -> tuple[subprocess.Popen[bytes], int]:
    port_file = models_dir / "ports"
    env = {**os.environ, "HELPCUE_WARM_UP_PERCEPTION": "false"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "off", "--port-file",
         str(port_file), "--models-dir", str(models_dir), "--bundles", f"{BUNDLE}:1", "--idle-timeout-s", "60"],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
    )
    while not port_file.exists():
        if proc.poll() is not None:
            raise RuntimeError("helpcue serve did not start")
        time.sleep(0.05)
    return proc, int(port_file.read_text().split()[0])


# ---------------------------------------------------------------- client load (other processes)
async def _session(target: str, duration_s: float, start_at: float, k: int, out: dict[str, Any]) -> None:
    from helpcue_client import messages as m
    from helpcue_client.proto import helpcue_pb2_grpc as pb_grpc

    loop = asyncio.get_running_loop()
    sent: dict[int, float] = {}
    total = int(duration_s * GAZE_HZ)

    async def requests() -> Any:
        yield m.session_config(session_id=f"stream-{k}", bundle_name=BUNDLE, lateness_budget_s=0.0,
                               outputs=["estimate"])
        t0 = start_at + (k % 30) / GAZE_HZ / 30
        for i in range(total):
            delay = t0 + i / GAZE_HZ - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            sent[i] = time.monotonic()
            yield m.gaze_sample(i / GAZE_HZ, 0.01, 0.42 if ((i + k) // 100) % 2 == 0 else 0.01)
        yield m.end()

    ticks: list[int] = []
    ended = False
    async with grpc.aio.insecure_channel(target) as ch:
        stub = pb_grpc.NeedServiceStub(ch)  # type: ignore[no-untyped-call]
        try:
            async for msg in stub.Session(requests()):
                if msg.HasField("estimate"):
                    e = msg.estimate
                    now = time.monotonic()
                    idx = math.ceil(e.time_s * GAZE_HZ - 1e-6)
                    if idx in sent:
                        out["latency"].append((now, now - sent[idx]))
                    ticks.append(round(e.time_s * RATE_HZ))
                    out["versions"][str(e.bundle_version)] = out["versions"].get(str(e.bundle_version), 0) + 1
                elif msg.HasField("ended"):
                    ended = True
        except grpc.aio.AioRpcError as exc:
            out["errors"].append(exc.code().name)
    out["failed"] += 0 if ended else 1
    out["gaps"] += sum(1 for a, b in itertools.pairwise(ticks) if b != a + 1) + (1 if ticks[:1] != [0] else 0)
    out["estimates"] += len(ticks)


def worker(target: str, first: int, sessions: int, duration_s: float, start_at_unix: float, queue: Any) -> None:
    out: dict[str, Any] = {"latency": [], "versions": {}, "errors": [], "failed": 0, "gaps": 0, "estimates": 0}

    async def main() -> None:
        start_at = asyncio.get_running_loop().time() + (start_at_unix - time.time())
        await asyncio.gather(*(_session(target, duration_s, start_at, first + k, out) for k in range(sessions)))

    asyncio.run(main())
    queue.put(out)


# ---------------------------------------------------------------- swaps (this process)
def probe_version(target: str) -> int:
    from helpcue_client import Client
    from helpcue_client import messages as m

    with Client(target) as client:
        out = list(client.session(m.session_config(bundle_name=BUNDLE), [m.gaze_sample(0.1, 0.0, 0.0)]))
    return int(out[0].started.bundle_version)


def run_swaps(target: str, n: int, pace_s: float) -> dict[str, Any]:
    from helpcue_client import ModelAdminClient

    loads, warms, walls, probes_ok = [], [], [], 0
    with ModelAdminClient(target) as admin:
        current = 1
        for k in range(n):
            nxt = 2 if k % 2 == 0 else 3
            t0 = time.monotonic()
            resp = admin.load(BUNDLE, nxt)
            walls.append(time.monotonic() - t0)
            loads.append(resp.version.load_time_s)
            warms.append(resp.version.warm_time_s)
            admin.set_default(BUNDLE, nxt)
            probes_ok += probe_version(target) == nxt
            if current != 1:
                admin.unload(BUNDLE, current)
            current = nxt
            time.sleep(pace_s)
    return {"swaps": n, "probes_on_new_default": probes_ok, "load_s": loads, "warm_s": warms, "load_call_s": walls}


def run_heavy(target: str, n: int) -> dict[str, Any]:
    from helpcue_client import ModelAdminClient

    folder = REPO / "models" / "default" / "1"
    if not (folder / "manifest.json").is_file():
        return {"skipped": f"no {folder}"}
    loads, warms, walls = [], [], []
    with ModelAdminClient(target) as admin:
        for _ in range(n):
            t0 = time.monotonic()
            resp = admin.load(path=str(folder))
            walls.append(time.monotonic() - t0)
            loads.append(resp.version.load_time_s)
            warms.append(resp.version.warm_time_s)
            admin.unload("default", 1)
    return {"bundle": "default:1 (MiniLM)", "loads": n, "load_s": loads, "warm_s": warms, "load_call_s": walls}


def pct(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, int(q / 100 * len(s)))]


def summary_ms(latency: list[tuple[float, float]], t0: float, t1: float) -> dict[str, float]:
    vals = [lat for at, lat in latency if t0 <= at < t1]
    return {"n": len(vals), "p50_ms": round(pct(vals, 50) * 1000, 2), "p99_ms": round(pct(vals, 99) * 1000, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=50)
    ap.add_argument("--swaps", type=int, default=50)
    ap.add_argument("--baseline-s", type=float, default=10.0)
    ap.add_argument("--swap-pace-s", type=float, default=0.3, help="pause after each swap")
    ap.add_argument("--heavy-loads", type=int, default=5)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="10 sessions, 10 swaps, 5 s baseline, 1 heavy load")
    args = ap.parse_args()
    if args.quick:
        args.sessions, args.swaps, args.baseline_s, args.heavy_loads = 10, 10, 5.0, 1
    machine = provenance()
    root = Path(tempfile.mkdtemp(prefix="helpcue-swap-"))
    t_build = time.monotonic()
    build_repository(root)
    build_s = time.monotonic() - t_build
    proc, port = start_server(root)
    target = f"127.0.0.1:{port}"
    try:
        # Long enough for the baseline, the swaps, the heavy loads and a tail.
        duration = args.baseline_s + args.swaps * (args.swap_pace_s + 0.15) + args.heavy_loads * 4.0 + 10.0
        ctx = mp.get_context("spawn")
        queue = ctx.Queue()
        start_unix = time.time() + 3.0
        per = [args.sessions // args.processes + (i < args.sessions % args.processes) for i in range(args.processes)]
        procs = [ctx.Process(target=worker, args=(target, sum(per[:i]), n, duration, start_unix, queue))
                 for i, n in enumerate(per) if n]
        for p in procs:
            p.start()
        time.sleep(max(0.0, start_unix - time.time()) + args.baseline_s)
        base_end = time.monotonic()
        swaps = run_swaps(target, args.swaps, args.swap_pace_s)
        swaps_end = time.monotonic()
        heavy = run_heavy(target, args.heavy_loads)
        heavy_end = time.monotonic()
        parts = [queue.get(timeout=duration + 120) for _ in procs]
        for p in procs:
            p.join(30)
    finally:
        proc.terminate()
        proc.wait(30)
        shutil.rmtree(root, ignore_errors=True)
    latency = [x for part in parts for x in part["latency"]]
    versions: dict[str, int] = {}
    for part in parts:
        for v, c in part["versions"].items():
            versions[v] = versions.get(v, 0) + c
    result = {
        "machine": {**machine, "platform": platform.platform()},
        "load_average_end": load_average(),
        "setup": {"sessions": args.sessions, "gaze_hz": GAZE_HZ, "fusion_rate_hz": RATE_HZ, "swaps": args.swaps,
                  "processes": args.processes, "build_repository_s": round(build_s, 1)},
        "failed_streams": sum(p["failed"] for p in parts),
        "stream_errors": [e for p in parts for e in p["errors"]],
        "estimate_gaps": sum(p["gaps"] for p in parts),
        "estimates": sum(p["estimates"] for p in parts),
        "versions_seen_by_streaming_sessions": versions,
        "latency_baseline": summary_ms(latency, 0.0, base_end),
        "latency_during_swaps": summary_ms(latency, base_end, swaps_end),
        "latency_during_heavy_loads": summary_ms(latency, swaps_end, heavy_end),
        "swaps": {"probes_on_new_default": swaps["probes_on_new_default"],
                  "load_warm_ms_p50": round(pct([a + b for a, b in zip(swaps["load_s"], swaps["warm_s"],
                                                                        strict=True)], 50) * 1000, 1),
                  "load_call_ms_p50": round(pct(swaps["load_call_s"], 50) * 1000, 1),
                  "load_call_ms_max": round(max(swaps["load_call_s"]) * 1000, 1)},
        "heavy": heavy if "skipped" in heavy else {
            "bundle": heavy["bundle"], "loads": heavy["loads"],
            "load_s": [round(x, 3) for x in heavy["load_s"]], "warm_s": [round(x, 3) for x in heavy["warm_s"]],
            "load_call_s": [round(x, 3) for x in heavy["load_call_s"]]},
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(result, indent=2))
    return 0 if result["failed_streams"] == 0 and result["estimate_gaps"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
