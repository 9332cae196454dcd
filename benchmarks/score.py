"""``helpcue score`` throughput as multiples of real time on this machine (2 cores).

    .venv/bin/python benchmarks/score.py [--participants 21] [--out benchmarks/results/score.json]

1. **OpenFace CSV + transcript** (target >= 500x real time): simulated participants
   (``helpcue_export.simulate``, 30 Hz gaze, utterances, labels) written as recording
   folders, scored one after the other in one process: reading the files, the engine's
   component stage, the text model (one call per utterance), fusion (one call per
   recording). Reported without outputs, with the timeline/summary files, and with the
   PNG plot too.
2. **Video + audio** (targets >= 5x real time at 15 fps, >= 12x at every frame): the
   sample face video (``tests/data/vision``, 19.6 s, 640x360, 24 fps) with three espeak-ng
   sentences as its sound track; decode on one thread, vision on two
   (``ScoreOptions.vision_threads``), speech recognition (faster-whisper tiny.en, one
   thread) on another. At ``--max-fps`` 15 (the default) and at every frame, and at every
   frame with vision on one thread too, the three in turns; ``every_frame_overlap_speedup``
   is the ratio of the last two run by run. Model loading (once per process) is timed apart.
   ``cpu_s_per_thread`` is each Python thread's CPU time (``scoring`` the scoring thread's);
   native pools (CTranslate2, FFmpeg's decoder threads) count only in ``cpu_s``. On a busy
   machine the wall-clock figures say little about two idle cores; the largest of half
   ``cpu_s`` and the busiest thread's CPU bounds what they would give
   (``x_real_time_two_idle_cores_critical_path_bound``).

3. **On Ray** (``--ray``): the recordings of part 1 scored by ``helpcue score`` as a user runs
   it (files and plots, model loading included), locally with ``-j 1`` and ``-j 2`` and with
   ``--ray`` on a two-node Ray cluster of one CPU each on this machine (``tests/ray_cluster.py``,
   in a network namespace of its own; the cluster's start is not timed), in one run: the
   overhead of Ray against local scoring on the same cores.

``cpu_s`` is the process's CPU time, so ``2 * duration / cpu_s`` bounds what two
otherwise idle cores give; the wall-clock figure depends on what else the machine runs
(its load average is recorded). The split of time between decode, vision, ASR (VAD + recognition), text and fusion is
the sum over the stage's own thread; stages overlap, so they add up to more than the
wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from helpcue.engine import NeedEngine
from helpcue.recordings.folders import write_recording_dir
from helpcue.scoring import ScoreOptions, parse_input, score_input
from helpcue.scoring.outputs import pooled_scores, write_recording
from helpcue_export.simulate import simulate_participants
from load_guard import add_arguments, guard_from_args
from provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
VIDEO = ROOT / "tests" / "data" / "vision" / "pyfeat_WolfgangLanger_Pexels.mp4"
STAGES = ("decode", "decode_audio", "vision", "asr", "text", "engine", "fusion")


def _split(results: list[Any]) -> dict[str, float]:
    return {k: round(sum(r.timings_s.get(k, 0.0) for r in results), 4) for k in STAGES}


def openface_transcript(engine: NeedEngine, n: int, work: Path) -> dict[str, Any]:
    recs = simulate_participants(n, seed=7, split="heldout")
    folders = []
    for r in recs:
        write_recording_dir(r, work / r.name)
        folders.append(work / r.name)
    total_s = sum(r.duration_s for r in recs)
    specs = [parse_input(str(f)) for f in folders]
    score_input(specs[0], engine)  # warm-up (first onnxruntime runs)
    t0 = time.perf_counter()
    results = [score_input(s, engine) for s in specs]
    scoring_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for res in results:
        write_recording(res, work / "out" / res.name, plot=False)
    files_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for res in results[:3]:
        write_recording(res, work / "out-plot" / res.name, plot=True)
    plot_s_each = (time.perf_counter() - t0) / min(3, len(results))
    pooled = pooled_scores(results, n_boot=200)
    return {
        "recordings": len(results),
        "recorded_s": round(total_s, 1),
        "gaze_samples": sum(r.counts["gaze_samples"] for r in results),
        "utterances": sum(r.counts["utterances"] for r in results),
        "scoring_s": round(scoring_s, 3),
        "x_real_time_scoring": round(total_s / scoring_s, 1),
        "x_real_time_with_files": round(total_s / (scoring_s + files_s), 1),
        "plot_s_per_recording": round(plot_s_each, 3),
        "x_real_time_with_files_and_plots": round(total_s / (scoring_s + files_s + plot_s_each * len(results)), 1),
        "split_s": _split(results),
        "pooled_f1_vs_simulated_labels": round(pooled["f1"], 3) if pooled else None,
        "target_x": 500,
    }


def _speech_clip(work: Path) -> Path:
    parts = []
    for i, text in enumerate(["where does this piece go", "can you help me with this please",
                              "ok I think I have it now"]):
        subprocess.run(["espeak-ng", "-w", str(work / f"s{i}.wav"), text], check=True)
        parts.append(work / f"s{i}.wav")
    filt = "".join(f"[{i}]aresample=16000,adelay={d}[a{i}];" for i, d in enumerate((2000, 8000, 14000)))
    subprocess.run(["ffmpeg", "-y", "-v", "error", *[a for p in parts for a in ("-i", str(p))], "-f", "lavfi",
                    "-i", "anullsrc=r=16000:cl=mono", "-filter_complex",
                    f"{filt}[3][a0][a1][a2]amix=inputs=4:normalize=0,atrim=0:19.5", "-ar", "16000", "-ac", "1",
                    str(work / "speech.wav")], check=True)
    clip = work / "clip.mp4"
    subprocess.run(["ffmpeg", "-y", "-v", "error", "-i", str(VIDEO), "-i", str(work / "speech.wav"), "-map", "0:v",
                    "-map", "1:a", "-c:v", "copy", "-c:a", "aac", "-shortest", str(clip)], check=True)
    return clip


class ThreadCpu:
    """CPU seconds of each Python thread that ends while it is installed, by thread name
    (``threading.Thread.run`` wrapped to read ``time.thread_time()`` as the thread ends),
    so that a run's critical path can be told from its total: native pools (CTranslate2's,
    FFmpeg's decoder threads) show only in the process's CPU time."""

    def __init__(self) -> None:
        self.cpu_s: dict[str, float] = {}
        self._run = threading.Thread.run

    def __enter__(self) -> ThreadCpu:
        run, cpu = self._run, self.cpu_s

        def timed_run(thread: threading.Thread) -> None:
            try:
                run(thread)
            finally:
                cpu[thread.name] = cpu.get(thread.name, 0.0) + time.thread_time()

        threading.Thread.run = timed_run  # type: ignore[method-assign,assignment]
        return self

    def __exit__(self, *exc: object) -> None:
        threading.Thread.run = self._run  # type: ignore[method-assign]


def video_audio(engine: NeedEngine, work: Path, repeats: int) -> dict[str, Any]:
    from helpcue.audio.recognizers import create_recognizer
    from helpcue.vision.pipeline import FaceGazePipeline

    clip = _speech_clip(work)
    t0 = time.perf_counter()
    FaceGazePipeline()
    vision_load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    create_recognizer()
    asr_load_s = time.perf_counter() - t0
    out: dict[str, Any] = {"vision_load_s": round(vision_load_s, 3), "asr_load_s": round(asr_load_s, 3),
                           "target_x": 5}
    spec = parse_input(str(clip))
    score_input(spec, engine, ScoreOptions())  # warm-up: the server stage caches the recogniser
    # (max fps, vision threads): the 15 fps cap, and every frame with vision on one thread
    # (as before the overlap) and overlapped, in turns, so that each pair shares the machine's state
    cases = {"max_fps_15": (15.0, 2), "every_frame_one_vision_thread": (0.0, 1), "every_frame": (0.0, 2)}
    runs: dict[str, list[tuple[float, float, float, Any]]] = {k: [] for k in cases}
    thread_cpu: dict[str, list[dict[str, float]]] = {k: [] for k in cases}
    for _ in range(repeats):
        for key, (fps, threads) in cases.items():
            load = os.getloadavg()[0]
            with ThreadCpu() as threads_cpu:
                t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
                r = score_input(spec, engine, ScoreOptions(max_video_fps=fps, vision_threads=threads))
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                thread_cpu[key].append({"scoring": time.thread_time() - m0, **threads_cpu.cpu_s})
            runs[key].append((wall, cpu, load, r))
    for key, (fps, threads) in cases.items():
        best = min(range(repeats), key=lambda i: runs[key][i][0])
        wall, cpu, _load, r = runs[key][best]
        per_thread = thread_cpu[key][best]
        # on two idle cores no run is shorter than its busiest thread, nor than half its CPU
        critical_s = max(cpu / 2, *per_thread.values())
        out[key] = {
            "max_video_fps": fps, "vision_threads": threads,
            "duration_s": round(r.duration_s, 2), "frames": r.counts["frames"], "wall_s": round(wall, 3),
            "x_real_time": round(r.duration_s / wall, 2), "cpu_s": round(cpu, 3),
            "reported_run": f"the fastest of {repeats} runs",
            "x_real_time_every_run": [round(r.duration_s / w, 2) for w, _, _, _ in runs[key]],
            "load_1min_before_each_run": [round(x, 2) for _, _, x, _ in runs[key]],
            # what two otherwise idle cores would give if the threads shared them perfectly
            "x_real_time_two_idle_cores_bound": round(2 * r.duration_s / cpu, 2), "split_s": _split([r]),
            "cpu_s_per_thread": {k: round(v, 3) for k, v in per_thread.items()},
            # that and the busiest thread's CPU: what two idle cores would give at best
            "x_real_time_two_idle_cores_critical_path_bound": round(r.duration_s / critical_s, 2),
            "utterances": [u.text for u in r.utterances],
        }
    one, two = runs["every_frame_one_vision_thread"], runs["every_frame"]
    speedups = sorted(a[0] / b[0] for a, b in zip(one, two, strict=True))
    out["every_frame_overlap_speedup"] = {
        "what": "wall time of every frame with vision on one thread over the same with vision overlapped, "
                "run by run in turns (a ratio within one machine state)",
        "each_pair": [round(x, 3) for x in speedups], "median": round(speedups[len(speedups) // 2], 3),
        "same_estimates": all([e.p_need for e in a[3].estimates] == [e.p_need for e in b[3].estimates]
                              for a, b in zip(one, two, strict=True)),
    }
    out["target_x_every_frame"] = 12
    return out


_TIMED = ("import subprocess, sys, time; t = time.perf_counter(); r = subprocess.run(sys.argv[1:]); "
          "print('elapsed_s', time.perf_counter() - t, flush=True); sys.exit(r.returncode)")


def ray_vs_local(folders: list[Path], work: Path, total_s: float) -> dict[str, Any]:
    """``helpcue score`` of ``folders`` locally (-j 1, -j 2) and on a two-node Ray cluster."""
    import sys

    def timed(args: list[str], wrap: list[str] | None = None) -> float:
        done = subprocess.run([*(wrap or []), sys.executable, "-c", _TIMED, sys.executable, "-m", "helpcue.cli",
                               "score", *map(str, folders), "--no-progress", *args],
                              cwd=ROOT, capture_output=True, text=True, timeout=3600, check=True)
        return float(next(line.split()[1] for line in done.stdout.splitlines() if line.startswith("elapsed_s")))

    cluster = ["unshare", "--user", "--map-root-user", "--net", "--pid", "--fork", "--mount-proc", sys.executable,
               str(ROOT / "tests" / "ray_cluster.py"), "--"]
    local_1 = timed(["--out", str(work / "j1")])
    local_2 = timed(["--out", str(work / "j2"), "-j", "2"])
    on_ray = timed(["--out", str(work / "ray"), "--ray", "{RAY_HEAD}"], cluster)
    same = all((work / "j1" / f.name / n).read_bytes() == (work / "ray" / f.name / n).read_bytes()
               for f in folders for n in ("timeline.csv", "timeline.jsonl", "utterances.csv", "timeline.png"))
    return {
        "recordings": len(folders), "recorded_s": round(total_s, 1),
        "local_j1_s": round(local_1, 2), "local_j2_s": round(local_2, 2), "ray_2_nodes_1_cpu_each_s": round(on_ray, 2),
        "x_real_time": {"local_j1": round(total_s / local_1, 1), "local_j2": round(total_s / local_2, 1),
                        "ray": round(total_s / on_ray, 1)},
        "ray_overhead_vs_local_j2_s": round(on_ray - local_2, 2),
        "ray_overhead_vs_local_j2_percent": round(100 * (on_ray - local_2) / local_2, 1),
        "outputs_identical_to_local": same,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--participants", type=int, default=21)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--ray", action="store_true", help="also part 3: helpcue score on Ray against local scoring")
    ap.add_argument("--parts", default="openface,video", help="parts 1 and 2 to run (openface, video)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "score.json")
    add_arguments(ap)
    args = ap.parse_args()
    guard = guard_from_args("score", args)
    engine = NeedEngine.load()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        (work / "of").mkdir()
        (work / "video").mkdir()
        parts = set(args.parts.split(","))
        result: dict[str, Any] = {
            "machine": provenance(), "repeats": args.repeats,
            "bundle": f"{engine.name} v{engine.version}",
        }
        if "openface" in parts or args.ray:
            result["openface_transcript"] = openface_transcript(engine, args.participants, work / "of")
        if "video" in parts and shutil.which("espeak-ng") and shutil.which("ffmpeg"):
            result["video_audio"] = video_audio(engine, work / "video", args.repeats)
        if args.ray:
            folders = sorted(p for p in (work / "of").iterdir() if p.is_dir() and not p.name.startswith("out"))
            result["ray_vs_local"] = ray_vs_local(folders, work / "ray", result["openface_transcript"]["recorded_s"])
    print(json.dumps(result, indent=2))
    guard.save(result, args.out)


if __name__ == "__main__":
    main()
