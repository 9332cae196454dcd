"""Where the server's time goes in the tick burst: a py-spy profile of ``helpcue serve``
under aligned 30 Hz gaze sessions, split into the bursts and the time between them.

With aligned starts (``benchmarks/server.py``: every session within one sample period)
every session's estimate falls due in the same instant once a second; the engine thread
collects and fuses all of them, then the event loop turns them into messages and writes
them while the next samples arrive. This script runs that load (``--sessions``, 30 Hz, one
sample per message, lateness budget 0) against a ``helpcue serve`` process that py-spy
samples (``--rate`` per second, every thread, with timestamps: py-spy's ``chrometrace``
output), then splits the samples:

* a **burst** starts at the engine thread's first sample in ``SessionState.collect`` after
  a pause and ends with the event loop's last sample turning an estimate into a message
  (``estimate_message`` / ``to_proto``) within 0.9 s of it;
* the rest is the **steady** work: samples arriving, one message each.

For each, the CPU time per thread (the event loop, the engine thread, gRPC's own threads)
and per stage (:data:`STAGES`, by the innermost matching frame), the functions with the
most time of their own, and the heaviest stacks. Results (with the machine, the load guard
and the py-spy version) go to ``benchmarks/results/tick_burst_profile.json``. py-spy is
not a project dependency: give its path (``--py-spy``; e.g. ``pip install py-spy`` in a
throwaway venv).

    .venv/bin/python benchmarks/profile_burst.py --py-spy /tmp/profvenv/bin/py-spy [--sessions 150]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from load_guard import add_arguments, guard_from_args
from provenance import provenance

from server import REPO, pct, run_load, start_helpcue

OUT = REPO / "benchmarks" / "results" / "tick_burst_profile.json"

#: Stages by the innermost frame (file:function) that names them; first match from the leaf up.
STAGES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("fusion: onnxruntime call", ("fusion.py:FusionModel.predict",)),
    ("estimates: NeedEstimate objects", ("engine.py:NeedEngine.estimates",)),
    ("collect: ticks and windows", ("session.py:SessionState.collect",)),
    ("engine: ops applied (samples taken)", ("session_core.py:SessionCore.apply_batch",)),
    ("engine batch: other", ("batcher.py:run_batch",)),
    ("write: estimate → proto", ("wire.py:estimate_message", "servicer.py:NeedServicer.to_proto")),
    ("write: deliver / emit", ("live.py:LiveSession.deliver", "live.py:LiveSession.emit",
                               "live.py:LiveSession.next_output")),
    ("write: stream generator (gRPC send)", ("servicer.py:NeedServicer.Session",)),
    # (the names of older commits too: --server-commit)
    ("read: message → op", ("wire.py:decode", "wire.py:_input_item", "wire.py:gaze_op", "wire.py:gaze_item",
                            "proto_inputs.py:gaze_sample_of")),
    ("read: submit", ("live.py:LiveSession.submit", "live.py:LiveSession._queue", "sessions.py:SessionRegistry.submit",
                      "live.py:LiveSession.try_add_ops", "live.py:LiveSession.add_op")),
    ("read: servicer reader", ("servicer.py:NeedServicer._read_inputs", "servicer.py:NeedServicer._read")),
    ("batcher task", ("batcher.py:Batcher._run",)),
    ("metrics", ("metrics.py", "prometheus_client")),
    ("gRPC (cygrpc) and asyncio", ("_server.pyx.pxi", "aio", "cygrpc", "asyncio", "base_events.py", "events.py",
                                   "selector_events.py", "tasks.py", "queues.py", "locks.py")),
)


#: Innermost frames of a thread that waits (py-spy samples every thread, idle ones too, so
#: that its spans are continuous): a pool worker waiting for a job, the event loop in
#: epoll, gRPC's poller thread (its work is native: counted by :func:`thread_cpu_s`).
IDLE_LEAVES = frozenset({"thread.py:_worker", "selectors.py:EpollSelector.select", "threading.py:Thread.run",
                         "threading.py:Condition.wait", "threading.py:Event.wait", "queue.py:Queue.get"})


def thread_cpu_s(pid: int) -> dict[int, float]:
    """CPU seconds of each thread of ``pid`` so far, by native thread id (``/proc``)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            fields = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(tid)] = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return out


def stage_of(stack: tuple[str, ...]) -> str:
    for frame in reversed(stack):
        for name, keys in STAGES:
            if any(k in frame for k in keys):
                return name
    return "other"


def intervals(trace: list[dict[str, Any]]) -> dict[str, list[tuple[float, float, tuple[str, ...]]]]:
    """Per thread (its native id), the (start s, end s, stack) intervals of py-spy's
    chrometrace events (B/E pairs of frames; a stack holds between two events)."""
    by_tid: dict[int, list[dict[str, Any]]] = defaultdict(list)
    for ev in trace:
        by_tid[ev["tid"]].append(ev)
    out: dict[str, list[tuple[float, float, tuple[str, ...]]]] = {}
    for events in by_tid.values():
        events.sort(key=lambda e: e["ts"])  # stable: B/E at one ts stay in file order
        stack: list[str] = []
        name = ""
        spans: list[tuple[float, float, tuple[str, ...]]] = []
        last_ts = None
        for ev in events:
            ts = ev["ts"] / 1e6
            if last_ts is not None and ts > last_ts and len(stack) > 1:
                spans.append((last_ts, ts, tuple(stack[1:])))
            last_ts = ts
            frame = f"{Path(ev['args'].get('filename') or '').name}:{ev['name']}"
            if ev["ph"] == "B":
                if not stack:
                    name = ev["name"]  # "thread (NATIVE_ID)"
                stack.append(frame)
            elif ev["ph"] == "E" and stack:
                stack.pop()
        out.setdefault(name, []).extend(spans)
    return out


def thread_role(spans: list[tuple[float, float, tuple[str, ...]]], name: str, pid: int) -> str:
    if name.startswith(f"thread ({pid})"):
        return "event loop (main thread)"
    if "_poll_wrapper" in name:
        return "gRPC poller thread"
    if any("batcher.py:run_batch" in s for _, _, st in spans[:2000] for s in st):
        return "engine thread"
    if any("grpc" in s or "cygrpc" in s or ".pyx" in s for _, _, st in spans[:200] for s in st):
        return "gRPC threads"
    return "other threads"


def bursts(engine_spans: list[tuple[float, float, tuple[str, ...]]],
           loop_spans: list[tuple[float, float, tuple[str, ...]]]) -> list[tuple[float, float]]:
    """The bursts' (start, end) times (module docstring)."""
    starts: list[float] = []
    for a, _b, st in engine_spans:
        if any("session.py:SessionState.collect" in f for f in st) and (not starts or a - starts[-1] > 0.5):
            starts.append(a)
    writes = sorted(b for _a, b, st in loop_spans
                    if any("estimate_message" in f or "servicer.py:NeedServicer.to_proto" in f for f in st))
    out = []
    for s in starts:
        ends = [w for w in writes if s < w < s + 0.9]
        out.append((s, max(ends) if ends else s))
    return out


def _top(values: dict[str, float], n: int | None = None) -> list[tuple[str, float]]:
    """The largest ``n`` entries (all when None), largest first."""
    return sorted(values.items(), key=lambda kv: -kv[1])[:n]


def summarise(spans_by_role: dict[str, list[tuple[float, float, tuple[str, ...]]]],
              windows: list[tuple[float, float]], inside: bool, span_s: float) -> dict[str, Any]:
    """CPU seconds per role and stage, top self functions and stacks, in (or outside) ``windows``."""
    role_s: dict[str, float] = defaultdict(float)
    stage_s: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    self_s: dict[str, float] = defaultdict(float)
    stacks: dict[str, float] = defaultdict(float)
    for role, spans in spans_by_role.items():
        k = 0
        for a, b, st in spans:
            while k < len(windows) and windows[k][1] < a:
                k += 1
            in_burst = k < len(windows) and windows[k][0] <= a <= windows[k][1]
            if in_burst != inside or st[-1] in IDLE_LEAVES:
                continue
            d = b - a
            role_s[role] += d
            stage_s[role][stage_of(st)] += d
            self_s[st[-1]] += d
            stacks[";".join(st[-12:])] += d
    return {
        "seconds_of_wall_time": round(span_s, 3),
        "cpu_s_per_thread": {r: round(v, 3) for r, v in _top(role_s)},
        "cpu_s_per_stage": {r: {k: round(v, 3) for k, v in _top(c)} for r, c in stage_s.items()},
        "top_self_functions_s": {k: round(v, 4) for k, v in _top(self_s, 30)},
        "top_stacks_s": {k: round(v, 4) for k, v in _top(stacks, 15)},
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--py-spy", required=True, help="path of a py-spy executable")
    parser.add_argument("--sessions", type=int, default=150)
    parser.add_argument("--duration-s", type=float, default=15.0)
    parser.add_argument("--processes", type=int, default=2, help="load processes")
    parser.add_argument("--rate", type=int, default=250, help="py-spy samples per second")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--server-root", type=Path,
                        help="profile the server of this checkout (git archive COMMIT server clients export)")
    parser.add_argument("--server-commit", default="", help="the commit --server-root was exported from")
    add_arguments(parser)
    args = parser.parse_args()
    guard = guard_from_args("profile_burst", args)
    version = subprocess.run([args.py_spy, "--version"], capture_output=True, text=True, check=True).stdout.strip()
    proc, port = start_helpcue(args.sessions + 16, args.server_root)
    trace_file = Path(tempfile.mkdtemp()) / "trace.json"
    try:
        time.sleep(1.0)
        spy = subprocess.Popen([args.py_spy, "record", "-p", str(proc.pid), "-f", "chrometrace", "-t", "-i",
                                "--nonblocking", "-r", str(args.rate), "-d", str(int(args.duration_s + 4)),
                                "-o", str(trace_file)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(0.5)
        cpu0 = thread_cpu_s(proc.pid)
        load = run_load("gaze", f"127.0.0.1:{port}", args.sessions, args.duration_s, args.processes)
        cpu1 = thread_cpu_s(proc.pid)
        spy.wait(120)
    finally:
        proc.terminate()
        proc.wait(30)
    trace = json.loads(trace_file.read_text())
    by_name = intervals(trace)
    by_role: dict[str, list[tuple[float, float, tuple[str, ...]]]] = defaultdict(list)
    role_cpu: dict[str, float] = defaultdict(float)
    for name, spans in by_name.items():
        role = thread_role(spans, name, proc.pid)
        by_role[role].extend(spans)
        tid = int(name.split("(", 1)[1].split(")", 1)[0]) if "(" in name else -1
        role_cpu[role] += cpu1.get(tid, 0.0) - cpu0.get(tid, 0.0)
    role_cpu["threads py-spy did not see"] = (sum(cpu1.values()) - sum(cpu0.values())) - sum(role_cpu.values())
    for spans in by_role.values():
        spans.sort()
    windows = bursts(by_role.get("engine thread", []), by_role.get("event loop (main thread)", []))
    all_spans = [s for spans in by_role.values() for s in spans]
    total = (max(b for _, b, _ in all_spans) - min(a for a, _, _ in all_spans)) if all_spans else 0.0
    in_burst = sum(b - a for a, b in windows)
    durations = [1000 * (b - a) for a, b in windows]
    result: dict[str, Any] = {
        "machine": provenance(),
        "server_commit": args.server_commit or "this checkout",
        "py_spy": version,
        "sampling_rate_hz": args.rate,
        "sessions": args.sessions,
        "samples_per_message": 1,
        "start": "aligned",
        "duration_s": args.duration_s,
        "client": {"estimates": load["estimates"], "errors": sorted(set(load["errors"])),
                   "p50_latency_ms": 1000 * pct(load["latency_s"], 50),
                   "p99_latency_ms": 1000 * pct(load["latency_s"], 99),
                   "p99_server_latency_ms": 1000 * pct(load["server_latency_s"], 99)},
        "server_cpu_s_per_thread_during_load": {k: round(v, 3) for k, v in _top(role_cpu)},
        "bursts": {"count": len(windows), "median_ms": round(pct(durations, 50), 1),
                   "max_ms": round(max(durations, default=0.0), 1)},
        "burst": summarise(by_role, windows, True, in_burst),
        "steady": summarise(by_role, windows, False, total - in_burst),
        "stages": [name for name, _ in STAGES],
    }
    print(json.dumps({k: result[k] for k in ("client", "bursts")}, indent=2))
    for part in ("burst", "steady"):
        print(part, json.dumps(result[part]["cpu_s_per_stage"], indent=1))
    guard.save(result, args.out)
    if os.environ.get("KEEP_TRACE"):
        print(f"trace kept: {trace_file}")
    else:
        os.unlink(trace_file)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
