"""What ``helpcue serve --viewer`` costs the server: CPU with the viewer off and on, same load.

Two loads, each run against a server without the viewer and one with it (every session
shown; no browser connected), alternating off/on ``--rounds`` times:

1. 10 video sessions, JPEG frames of the sample video at 15 fps in real time;
2. 100 gaze sessions, gaze samples at 30 Hz in real time (one sample per message).

The load comes from separate processes (``benchmarks/server.py``'s workers). Reported per
run: the server process's CPU seconds per second, and (viewer on) the CPU of the viewer's
two child processes (the logger process and ``rerun --serve-web``), which the server's
cores also carry. The target is the server process: at most 10 % more CPU with the viewer
on. Estimates: one deterministic gaze session and one video session (lossless, on the idle
server) are run on both servers and must give identical estimates.

Results print and go to ``benchmarks/results/viewer.json``. Run:
``.venv/bin/python benchmarks/viewer.py [--duration 15] [--rounds 2]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from provenance import load_average, provenance

import server as load  # benchmarks/server.py: its load workers and /proc readers

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "viewer.json"


def start(viewer: bool) -> tuple[subprocess.Popen[bytes], int]:
    from helpcue.viewer.rerun_app import free_port

    port_file = Path(tempfile.mkdtemp()) / "ports"
    cmd = [sys.executable, "-m", "helpcue.cli", "serve", "--port", "0", "--metrics-port", "off", "--port-file",
           str(port_file), "--max-sessions", "200", "--idle-timeout-s", "60"]
    if viewer:
        cmd += ["--viewer", "--viewer-grpc-port", str(free_port()), "--viewer-web-port", str(free_port())]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not port_file.exists():
        if proc.poll() is not None:
            raise RuntimeError("helpcue serve did not start")
        time.sleep(0.05)
    return proc, int(port_file.read_text().split()[0])


def name(pid: int) -> str:
    """``logger`` (the viewer's logger process) or ``rerun`` (its viewer server)."""
    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    return "logger" if any(b"logger_process" in c for c in cmd) else Path(cmd[0].decode()).name


def children(pid: int) -> list[int]:
    """The process's descendants (the viewer's logger process and rerun server)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        for c in (task / "children").read_text().split():
            out += [int(c), *children(int(c))]
    return out


def deterministic_estimates(target: str) -> dict[str, list[tuple[float, float]]]:
    """(time, P) of one synthetic gaze session and one video session, lossless."""
    from helpcue_client import Client
    from helpcue_client import messages as m
    from helpcue_client.sources import video_frames

    gaze = [m.gaze_sample(i / 30, *load._gaze(i, 7)) for i in range(900)]
    video = list(video_frames(load.VIDEO, fps=15.0, max_frames=150))
    out = {}
    with Client(target) as c:
        for name, inputs in (("gaze", gaze), ("video", video)):
            msgs = c.session(m.session_config(backpressure=True, outputs=["estimate"]), inputs)
            out[name] = [(o.estimate.time_s, o.estimate.p_need) for o in msgs if o.HasField("estimate")]
    return out


def run_once(viewer: bool, duration: float) -> dict[str, Any]:
    proc, port = start(viewer)
    target = f"127.0.0.1:{port}"
    try:
        time.sleep(1.0)
        kids = children(proc.pid)
        result: dict[str, Any] = {"viewer": viewer, "viewer_processes": len(kids)}
        for label, kind, sessions in (("video_10", "video", 10), ("gaze_100", "gaze", 100)):
            load_before = os.getloadavg()[0]
            c0 = load.cpu_s(proc.pid)
            k0 = {k: load.cpu_s(k) for k in kids}
            r = load.run_load(kind, target, sessions, duration, 2)
            per_kid = {name(k): (load.cpu_s(k) - k0[k]) / duration for k in kids}
            result[label] = {
                "server_cpu_s_per_s": (load.cpu_s(proc.pid) - c0) / duration,
                "viewer_processes_cpu_s_per_s": sum(per_kid.values()),
                "viewer_process_cpu_s_per_s": per_kid,
                "estimates": r["estimates"], "frames_sent": r["sent"] if kind == "video" else 0,
                "frames_dropped": r["frames_dropped"], "errors": sorted(set(r["errors"])),
                "sessions_ended": r["ended"], "p99_server_latency_ms": 1000 * load.pct(r["server_latency_s"], 99),
                "load_average_1min": [load_before, os.getloadavg()[0]],
            }
            if kind == "video":  # frames dropped under load differ between runs: CPU per frame processed
                done = max(1, r["sent"] - r["frames_dropped"])
                result[label]["server_cpu_ms_per_frame_processed"] = 1000 * (load.cpu_s(proc.pid) - c0) / done
            print(json.dumps({"viewer": viewer, label: result[label]}), flush=True)
        result["estimates_check"] = deterministic_estimates(target)
        return result
    finally:
        proc.terminate()
        proc.wait(60)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=15.0, help="seconds of load per run")
    parser.add_argument("--rounds", type=int, default=2, help="off/on pairs")
    args = parser.parse_args()
    machine = provenance()
    runs = []
    for _ in range(args.rounds):
        for viewer in (False, True):
            runs.append(run_once(viewer, args.duration))
    summary: dict[str, Any] = {}
    for name in ("video_10", "gaze_100"):
        off = [r[name]["server_cpu_s_per_s"] for r in runs if not r["viewer"]]
        on = [r[name]["server_cpu_s_per_s"] for r in runs if r["viewer"]]
        kids = [r[name]["viewer_processes_cpu_s_per_s"] for r in runs if r["viewer"]]
        summary[name] = {
            "server_cpu_off_s_per_s": off, "server_cpu_on_s_per_s": on,
            "ratios_per_round": [b / a for a, b in zip(off, on, strict=True)],
            "ratio_of_means": (sum(on) / len(on)) / (sum(off) / len(off)),
            "viewer_processes_cpu_s_per_s": kids,
            "target_ratio": 1.10,
        }
        summary[name]["holds"] = summary[name]["ratio_of_means"] <= 1.10
        if name == "video_10":
            per_off = [r[name]["server_cpu_ms_per_frame_processed"] for r in runs if not r["viewer"]]
            per_on = [r[name]["server_cpu_ms_per_frame_processed"] for r in runs if r["viewer"]]
            summary[name]["server_cpu_ms_per_frame_processed_off"] = per_off
            summary[name]["server_cpu_ms_per_frame_processed_on"] = per_on
            summary[name]["per_frame_ratio_of_means"] = (sum(per_on) / len(per_on)) / (sum(per_off) / len(per_off))
    checks = [r["estimates_check"] for r in runs]
    summary["estimates_identical_off_and_on"] = all(c == checks[0] for c in checks)
    summary["estimates_checked"] = {k: len(v) for k, v in checks[0].items()}
    doc = {
        "machine": {**machine, "platform": platform.platform(),
                    "note": "other jobs may run on the machine (see load_average_1min per run)"},
        "load_average_end": load_average(),
        "duration_s": args.duration, "rounds": args.rounds, "summary": summary,
        "runs": [{k: v for k, v in r.items() if k != "estimates_check"} for r in runs],
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
