"""Engine throughput on one core, and fusion cost: onnxruntime vs scikit-learn.

    .venv/bin/python benchmarks/engine.py [--seconds 600] [--out benchmarks/results/engine.json]

1. Gaze samples per second through the engine (validation of each ``GazeSample``,
   Gaze Analyzer, gaze models, language interpolation, window, fusion with attribution)
   for a simulated 30 Hz stream, advancing once per second of session time, with the
   fusion at 10 Hz (target: >= 60,000 samples/s). The default bundle fuses at 1 Hz; the
   run overrides its rate (``--rate-hz``), which changes the cost, not the model.
2. One fusion call for 1, 8 and 64 sessions' windows (4 rows each, with attribution):
   onnxruntime (the served model) vs scikit-learn ``predict_proba`` of the same forest
   spec trained on the bundle's DS1.

Pinned to one CPU core (``sched_setaffinity``), onnxruntime with one thread,
scikit-learn with ``n_jobs=1``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
from pathlib import Path

import numpy as np
from helpcue.bundle import resolve_bundle
from helpcue.engine import NeedEngine
from helpcue.inputs import GazeSample
from helpcue_export import train_fusion
from helpcue_export.simulate import simulate_participants
from load_guard import add_arguments, guard_from_args
from provenance import provenance

ROOT = Path(__file__).resolve().parents[1]


def engine_throughput(engine: NeedEngine, seconds: float) -> dict[str, float]:
    recs = simulate_participants(4, seed=123, split="heldout")
    samples = [g for r in recs for g in r.gaze]
    raw = [
        (g.t_s, g.gaze_angle_x, g.gaze_angle_y, g.pose_rx, g.pose_ry, g.pose_rz, g.confidence, g.face)
        for g in recs[0].gaze
    ]
    n_done = 0
    ticks = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds and n_done < 3_000_000:
        session = engine.new_session()
        next_adv = 1.0
        for t, x, y, rx, ry, rz, c, f in raw:
            session.push_gaze(
                GazeSample(
                    t_s=t, gaze_angle_x=x, gaze_angle_y=y, pose_rx=rx, pose_ry=ry, pose_rz=rz, confidence=c, face=f
                )
            )
            if t >= next_adv:
                ticks += len(session.advance(t))
                next_adv += 1.0
        ticks += len(session.finish())
        n_done += len(raw)
    dt = time.perf_counter() - t0
    del samples
    return {
        "gaze_samples": n_done,
        "seconds": dt,
        "gaze_samples_per_s": n_done / dt,
        "estimates": ticks,
        "estimates_per_s": ticks / dt,
    }


def fusion_cost(engine: NeedEngine, bundle_dir: Path, repeats: int) -> dict[str, dict[str, float]]:
    ds1 = [train_fusion.read_ds1(p) for p in sorted((bundle_dir / "ds1" / "train").glob("*.csv"))]
    x, levels, _ = train_fusion.stack(ds1, engine.fusion.layout)
    target = engine.fusion.target
    y = levels if target == "levels" else train_fusion.help_target(levels)
    spec = train_fusion.ForestSpec(n_jobs=1)
    rf = train_fusion.fit_forest(x, y, spec, 0)
    rng = np.random.default_rng(0)
    out: dict[str, dict[str, float]] = {}
    for sessions in (1, 8, 64):
        rows = x[rng.integers(0, len(x), sessions)]
        batch = np.concatenate([rows] * 4)  # what one estimate per session costs, with attribution
        ort_times, skl_times = [], []
        for _ in range(repeats):
            t = time.perf_counter()
            engine.fusion.predict(rows)
            ort_times.append(time.perf_counter() - t)
        for _ in range(max(5, repeats // 20)):
            t = time.perf_counter()
            rf.predict_proba(batch)
            skl_times.append(time.perf_counter() - t)
        o = statistics.median(ort_times)
        s = statistics.median(skl_times)
        out[str(sessions)] = {
            "onnxruntime_ms_per_call": o * 1e3,
            "sklearn_ms_per_call": s * 1e3,
            "onnxruntime_us_per_session": o * 1e6 / sessions,
            "sklearn_us_per_session": s * 1e6 / sessions,
            "speedup": s / o,
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="time budget of the throughput run")
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--rate-hz", type=float, default=10.0, help="fusion rate for the throughput run")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "engine.json")
    add_arguments(ap)
    args = ap.parse_args()
    guard = guard_from_args("engine", args)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    bundle_dir = resolve_bundle("default")
    engine = NeedEngine.load(bundle_dir)
    params = dataclasses.replace(engine.params, fusion=dataclasses.replace(engine.params.fusion, rate_hz=args.rate_hz))
    fast = NeedEngine(dataclasses.replace(engine.ref, params=params), engine.text, engine.fusion)
    result = {
        "bundle": f"{engine.name}/{engine.version}",
        "bundle_fusion_rate_hz": engine.params.fusion.rate_hz,
        "fusion_rate_hz": args.rate_hz,
        "window_len": engine.params.fusion.window_len,
        "fusion_target": engine.fusion.target,
        "machine": {**provenance(), "cores_used": 1},
        "throughput": engine_throughput(fast, args.seconds),
        "fusion_cost": fusion_cost(engine, bundle_dir, args.repeats),
        "target_gaze_samples_per_s": 60_000,
    }
    out = guard.save(result, args.out)
    tp = result["throughput"]
    print(
        f"engine: {tp['gaze_samples_per_s']:,.0f} gaze samples/s on one core "
        f"(target 60,000), {tp['estimates_per_s']:,.0f} estimates/s at {args.rate_hz:g} Hz"
    )
    print("fusion call (windows of N sessions, 4 rows each with attribution):")
    print("  sessions  onnxruntime ms  sklearn ms  speedup")
    for k, v in result["fusion_cost"].items():
        print(
            f"  {k:>8}  {v['onnxruntime_ms_per_call']:>14.3f}  {v['sklearn_ms_per_call']:>10.3f}  {v['speedup']:>7.1f}x"
        )
    print(f"written: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
