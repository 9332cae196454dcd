"""Past one process: ``helpcue serve --workers 1`` against ``--workers 2`` in one run, and
the time a failover takes.

1. Workers: aligned 30 Hz gaze sessions (every session's estimate due at the same
   instants, lateness budget 0; the load generator of ``benchmarks/server.py``, its clients
   in ``--processes`` processes of their own on the same machine), stepped up until p99
   latency at the client passes 50 ms, first against one worker, then against two behind
   the same port. Each step records the server's CPU (the whole process tree: parent and
   workers) and the clients'.
2. Failover: two ``helpcue serve`` with a Redis state store (a ``redis-server`` started
   here on a free port) and a client over both (ring hash); a session streams gaze in real
   time, the server holding it is SIGKILLed, and the time from the kill to the first new
   estimate the client gets (resumed on the other server) is measured, ``--failovers`` times.

Results go to ``benchmarks/results/cluster.json`` (noisy runs to ``noisy/``, as every
benchmark's: ``benchmarks/load_guard.py``). Run: ``.venv/bin/python benchmarks/cluster.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
from load_guard import _own_cpu_s, _tree, add_arguments, guard_from_args
from provenance import provenance

from server import pct, run_load

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "cluster.json"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_serve(folder: Path, name: str, *args: str) -> tuple[subprocess.Popen[bytes], int]:
    """``helpcue serve`` in a process group of its own; its gRPC port once it serves."""
    port_file = folder / f"{name}.ports"
    log = (folder / f"{name}.log").open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "off",
                             "--port-file", str(port_file), "--no-warm-up-perception", *args],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
    deadline = time.monotonic() + 300
    while not port_file.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"{name} did not start: {(folder / f'{name}.log').read_text()[-2000:]}")
        time.sleep(0.05)
    return proc, int(port_file.read_text().split()[0])


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


def workers_steps(folder: Path, workers: int, levels: list[int], duration_s: float, processes: int) -> dict[str, Any]:
    proc, port = start_serve(folder, f"workers{workers}", "--workers", str(workers), "--max-sessions",
                             str(max(levels) + 16), "--idle-timeout-s", "60")
    target = f"127.0.0.1:{port}"
    steps, held = [], 0
    try:
        time.sleep(2.0)  # every worker's health watch has seen the others
        for n in levels:
            cpu0 = _own_cpu_s(_tree(proc.pid))
            load0 = os.getloadavg()[0]
            r = run_load("gaze", target, n, duration_s, processes)
            step = {
                "sessions": n, "estimates": r["estimates"], "sessions_ended_cleanly": r["ended"],
                "errors": sorted(set(r["errors"])),
                "p50_latency_ms": 1000 * pct(r["latency_s"], 50), "p99_latency_ms": 1000 * pct(r["latency_s"], 99),
                "p99_server_latency_ms": 1000 * pct(r["server_latency_s"], 99),
                "server_cpu_s_per_s": (_own_cpu_s(_tree(proc.pid)) - cpu0) / duration_s,
                "client_cpu_s_per_s": r["client_cpu_s"] / (duration_s + 1.0),
                "load_average_1min": [load0, os.getloadavg()[0]],
            }
            ok = (not r["errors"] and r["ended"] == n and r["estimates"] == r["estimates_reported"]
                  and step["p99_latency_ms"] <= 50.0)
            step["holds"] = ok
            steps.append(step)
            print(json.dumps({"workers": workers, **step}), flush=True)
            if not ok:
                break
            held = n
    finally:
        stop(proc)
    return {"workers": workers, "steps": steps, "sessions_held_p99_le_50ms": held}


def failovers(folder: Path, rounds: int) -> dict[str, Any]:
    from helpcue_client import Client
    from helpcue_client import messages as m

    keys = folder / "snapshot.keys"
    keys.write_text(f"bench {secrets.token_hex(32)}\n")
    keys.chmod(0o600)
    redis_port = free_port()
    redis = subprocess.Popen(["redis-server", "--port", str(redis_port), "--bind", "127.0.0.1", "--save", "",
                              "--appendonly", "no", "--maxmemory", "64mb"], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    store = ("--state-store", f"redis://127.0.0.1:{redis_port}/0", "--snapshot-keys-file", str(keys))
    times: list[float] = []
    resumed: list[float] = []
    try:
        servers = [start_serve(folder, f"node{k}", *store) for k in range(2)]
        for r in range(rounds):
            kill_at: list[float] = []
            first_after: list[float] = []
            started_after: list[float] = []

            def paced() -> Iterator[Any]:
                t0 = time.monotonic()
                for i in range(30 * 12):
                    delay = t0 + i / 30 - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    yield m.gaze_sample(i / 30, 0.0, 0.4 if (i // 90) % 2 == 0 else 0.0)

            with Client([f"127.0.0.1:{port}" for _, port in servers]) as client:
                config = m.session_config(session_id=f"failover-{r}-{secrets.token_hex(3)}", lateness_budget_s=0)
                for out in client.session_with_resume(config, paced(), backoff_s=0.2):
                    if out.HasField("started") and kill_at and not started_after:
                        started_after.append(time.monotonic())
                    if not out.HasField("estimate"):
                        continue
                    if kill_at and not first_after:
                        first_after.append(time.monotonic())
                    if not kill_at and out.estimate.time_s >= 5.0:
                        holder = next(k for k, (proc, port) in enumerate(servers) if _holds(port))
                        kill_at.append(time.monotonic())
                        os.killpg(servers[holder][0].pid, signal.SIGKILL)
                        servers[holder][0].wait(10)
                        threading.Thread(target=lambda k=holder, again=r: servers.__setitem__(
                            k, start_serve(folder, f"node{k}-{again}", *store)), daemon=True).start()
            times.append(first_after[0] - kill_at[0])
            resumed.append(started_after[0] - kill_at[0])
            print(json.dumps({"failover": r, "kill_to_first_resumed_estimate_s": times[-1],
                              "kill_to_session_resumed_s": resumed[-1]}), flush=True)
            deadline = time.monotonic() + 300
            while any(proc.poll() is not None for proc, _ in servers) and time.monotonic() < deadline:
                time.sleep(0.2)  # the killed one started again
            time.sleep(1.0)
    finally:
        for proc, _ in servers:
            stop(proc)
        redis.kill()
        redis.wait(10)
    # The session sends gaze in real time and the estimate after the one the kill followed
    # falls due a fusion period (1 s) later, so the first new estimate waits for its gaze:
    # the resume itself is the time to the new stream's SessionStarted.
    return {"rounds": rounds, "kill_to_first_resumed_estimate_s": times,
            "median_s": statistics.median(times), "max_s": max(times), "target_s": 2.0,
            "kill_to_session_resumed_s": resumed, "resumed_median_s": statistics.median(resumed),
            "resumed_max_s": max(resumed), "kill_after_estimate": "at once, after the estimate at 5 s"}


def _holds(port: int) -> bool:
    """Whether the server on ``port`` has an attached session (its ModelAdmin List)."""
    from helpcue_client import ModelAdminClient

    try:
        with ModelAdminClient(f"127.0.0.1:{port}", timeout_s=2.0) as admin:
            return any(v.active_sessions for v in admin.list())
    except grpc.RpcError:
        return False


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=15.0)
    parser.add_argument("--processes", type=int, default=2, help="load processes")
    parser.add_argument("--levels", default="50,100,150,200,300,400", help="gaze session counts")
    parser.add_argument("--failovers", type=int, default=5)
    parser.add_argument("--parts", default="workers,failover")
    parser.add_argument("--out", type=Path, default=RESULTS)
    add_arguments(parser)
    args = parser.parse_args()
    guard = guard_from_args("cluster", args)
    levels = [int(x) for x in args.levels.split(",")]
    parts = set(args.parts.split(","))
    result: dict[str, Any] = {"machine": {**provenance(), "grpcio": grpc.__version__},
                              "duration_s": args.duration_s, "load_processes": args.processes}
    with tempfile.TemporaryDirectory(prefix="helpcue-bench-") as tmp:
        folder = Path(tmp)
        if "workers" in parts:
            result["gaze_30hz_aligned"] = [workers_steps(folder, w, levels, args.duration_s, args.processes)
                                           for w in (1, 2)]
        if "failover" in parts:
            result["failover"] = failovers(folder, args.failovers)
            print(json.dumps(result["failover"]), flush=True)
    guard.save(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
