"""Per-frame time of the vision stage on one core at 640×480, beside mediapipe's own runtime.

Frames: every frame of the vendored py-feat clip, resized to 640×480 and JPEG-encoded,
so that decoding is part of the measured work. Ours: decode + detect/track + mesh +
iris (both eyes in one batch) + head pose + gaze, onnxruntime with one intra-op thread,
the process pinned to one core. Mediapipe: ``mediapipe==0.10.21`` FaceMesh (legacy
solution, tracking mode) in a benchmark-only venv (``.cache/venv-mediapipe``, created on
first use with ``pip install mediapipe==0.10.21``), run in a subprocess pinned to the same
core, on the same JPEG bytes, decode included. ``refine_landmarks=True`` is its
counterpart of our mesh + iris (one attention mesh model with iris points);
``refine_landmarks=False`` is mesh only. Both of our landmark variants run in every round:
``helpcue_onnx`` is the configured default, ``helpcue_onnx_mesh_iris`` the plain mesh +
iris model and ``helpcue_onnx_attention`` the converted attention mesh (mediapipe's
refine model); their 478 points are compared with mediapipe's refined output. Last, the
mirror test of both variants on the clip's own frames: the correlation over frames of
``gaze_angle_x`` with minus its value on the mirrored frame. Results go to ``benchmarks/results/vision.json``.

The machine may be shared, so the comparison runs in ``--rounds`` rounds (default 3),
each measuring ours (tracking), ours (detector on every frame) and mediapipe back to
back; every round's medians and its ratio are kept, beside the pooled statistics, the
median of the per-round ratios and the load average before and after. Besides wall
time, CPU time per frame (``time.process_time``, all threads of the measured process)
is recorded: it leaves out time spent descheduled by other jobs on the core, so its
ratio is the steadier one on a busy machine.

    .venv/bin/python benchmarks/vision.py [--frames N] [--rounds R] [--skip-mediapipe]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from helpcue.vision import FaceGazePipeline, VisionConfig, decode_image_bytes
from helpcue_export.mediapipe_models import ensure_perception_models
from load_guard import add_arguments, guard_from_args
from provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
VIDEO = ROOT / "tests" / "data" / "vision" / "pyfeat_WolfgangLanger_Pexels.mp4"
MP_VENV = ROOT / ".cache" / "venv-mediapipe"
OUT = ROOT / "benchmarks" / "results" / "vision.json"
CORE = 0

MP_SCRIPT = r"""
import json, sys, time, cv2, numpy as np, mediapipe as mp
frames = np.load(sys.argv[1], allow_pickle=True)["jpeg"]
out = {}
for refine in (True, False):
    fm = mp.solutions.face_mesh.FaceMesh(static_image_mode=False, max_num_faces=1, refine_landmarks=refine,
                                         min_detection_confidence=0.5, min_tracking_confidence=0.5)
    times, cpu, pts = [], [], []
    for k, b in enumerate(frames):
        t0, c0 = time.perf_counter(), time.process_time()
        img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)
        res = fm.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if res.multi_face_landmarks:
            lm = res.multi_face_landmarks[0].landmark
            pts.append([[p.x * img.shape[1], p.y * img.shape[0]] for p in lm])
        else:
            pts.append(None)
    fm.close()
    out["refine" if refine else "mesh_only"] = {"times_s": times, "cpu_s": cpu, "points": pts}
json.dump(out, sys.stdout)
"""


def load_frames(n: int | None) -> list[bytes]:
    cap = cv2.VideoCapture(str(VIDEO))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        ok, buf = cv2.imencode(".jpg", cv2.resize(f, (640, 480)), [cv2.IMWRITE_JPEG_QUALITY, 90])
        frames.append(buf.tobytes())
    cap.release()
    return frames[:n] if n else frames


def stats(times_s: list[float], warm: int = 5) -> dict[str, float]:
    """Median, p95 and mean in ms, leaving out the first ``warm`` frames (caches warming up)."""
    a = np.array(times_s[warm:]) * 1e3
    return {"median_ms": round(float(np.median(a)), 3), "p95_ms": round(float(np.percentile(a, 95)), 3),
            "mean_ms": round(float(a.mean()), 3), "frames": int(a.size)}


def run_ours(frames: list[bytes], **config: object) -> tuple[list[float], list[float], list[np.ndarray | None]]:
    """Wall and CPU seconds per frame, tracking, and the landmarks (None without a face).

    Landmarks are the 468 mesh points followed, with the attention mesh, by its ten iris
    points (478 in mediapipe's order), x and y in image pixels.
    """
    pipe = FaceGazePipeline(VisionConfig(**config))  # type: ignore[arg-type]
    times: list[float] = []
    cpu: list[float] = []
    pts: list[np.ndarray | None] = []
    for k, b in enumerate(frames):
        t0, c0 = time.perf_counter(), time.process_time()
        r = pipe.process(decode_image_bytes(b), k / 24.0)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if r.face and r.landmarks_px is not None:
            extra = r.iris_landmarks_px[:, :2] if r.iris_landmarks_px is not None else np.empty((0, 2))
            pts.append(np.concatenate([r.landmarks_px[:, :2], extra]))
        else:
            pts.append(None)
    return times, cpu, pts


def run_detect_every_frame(frames: list[bytes]) -> tuple[list[float], list[float]]:
    """Wall and CPU seconds per frame with the detector on every frame (no tracking)."""
    pipe = FaceGazePipeline(VisionConfig())
    times, cpu = [], []
    for k, b in enumerate(frames):
        t0, c0 = time.perf_counter(), time.process_time()
        pipe.reset()
        pipe.process(decode_image_bytes(b), k / 24.0)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return times, cpu


def mirror_consistency(variant: str) -> dict[str, float]:
    """Correlation over frames of ``gaze_angle_x`` with minus its value on the mirrored frame.

    Mirroring a frame should negate horizontal gaze; 1 is perfectly mirror-consistent. On
    the clip's own frames (640×360, not the stretched 640×480 of the timing runs); both
    passes track from the first frame (a fresh pipeline each).
    """
    from helpcue.vision.media import iter_media_frames

    plain = FaceGazePipeline(VisionConfig(landmark_model=variant))  # type: ignore[arg-type]
    mirrored = FaceGazePipeline(VisionConfig(landmark_model=variant))  # type: ignore[arg-type]
    pairs = []
    for t, img in iter_media_frames(VIDEO):
        a = plain.process(img, t)
        m = mirrored.process(np.ascontiguousarray(img[:, ::-1]), t)
        if a.face and m.face:
            pairs.append((a.gaze_angle_x, -m.gaze_angle_x))
    x = np.array(pairs)
    return {"frames_both": len(pairs), "gaze_x_correlation": round(float(np.corrcoef(x.T)[0, 1]), 3)}


def ensure_mediapipe_venv() -> Path:
    py = MP_VENV / "bin" / "python"
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", str(MP_VENV)], check=True)
        subprocess.run([str(py), "-m", "pip", "install", "-q", "mediapipe==0.10.21"], check=True)
    return py


def run_mediapipe(frames: list[bytes]) -> dict[str, dict[str, object]]:
    py = ensure_mediapipe_venv()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frames.npz"
        np.savez(path, jpeg=np.array(frames, dtype=object))
        env = dict(os.environ, OMP_NUM_THREADS="1", GLOG_minloglevel="3", TF_CPP_MIN_LOG_LEVEL="3")
        res = subprocess.run(["taskset", "-c", str(CORE), str(py), "-c", MP_SCRIPT, str(path)],
                             capture_output=True, text=True, check=True, env=env)
    raw: dict[str, dict[str, object]] = json.loads(res.stdout)
    return raw


def landmark_agreement(ours: list[np.ndarray | None], theirs: list[object], points: slice) -> dict[str, float]:
    """Mean and p95 over frames of the mean distance (px) of the ``points`` both sides have."""
    d = [float(np.linalg.norm(a[points] - np.array(b)[points], axis=1).mean())
         for a, b in zip(ours, theirs, strict=True) if a is not None and b is not None]
    return {"frames_both": len(d), "mean_px": round(float(np.mean(d)), 3) if d else float("nan"),
            "p95_px": round(float(np.percentile(d, 95)), 3) if d else float("nan")}


def _pooled(rounds: list[dict[str, list[float]]], key: str) -> dict[str, float]:
    """Wall-time statistics over all rounds, plus the median CPU time per frame."""
    times: list[float] = []
    cpu: list[float] = []
    for r in rounds:
        times.extend(r[key + "_times_s"])
        cpu.extend(r[key + "_cpu_s"])
    out = stats(times, warm=0)
    out["cpu_median_ms"] = round(float(np.median(cpu)) * 1e3, 3)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=None, help="use only the first N frames")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds of ours and mediapipe")
    parser.add_argument("--skip-mediapipe", action="store_true", help="measure ours only")
    parser.add_argument("--out", type=Path, default=OUT, help="where the JSON goes")
    add_arguments(parser)
    args = parser.parse_args()
    guard = guard_from_args("vision", args)
    os.sched_setaffinity(0, {CORE})
    ensure_perception_models()
    frames = load_frames(args.frames)
    result: dict[str, object] = {"frames": len(frames), "size": "640x480", "core": CORE,
                                 "machine": {**provenance(), "cores_used": 1}, "rounds": args.rounds}
    rounds: list[dict[str, list[float]]] = []
    pts: dict[str, list[np.ndarray | None]] = {}
    mp: dict[str, dict[str, object]] = {}
    default = VisionConfig().landmark_model
    result["default_landmark_model"] = default
    for _ in range(max(1, args.rounds)):
        rnd: dict[str, list[float]] = {}
        for key, variant in (("mesh_iris", "mesh+iris"), ("attention", "attention")):
            times, cpu, pts[key] = run_ours(frames, landmark_model=variant)
            rnd[f"helpcue_onnx_{key}_times_s"], rnd[f"helpcue_onnx_{key}_cpu_s"] = times[5:], cpu[5:]
            if variant == default:
                rnd["helpcue_onnx_times_s"], rnd["helpcue_onnx_cpu_s"] = times[5:], cpu[5:]
        det_times, det_cpu = run_detect_every_frame(frames)
        rnd["helpcue_onnx_detect_every_frame_times_s"] = det_times[5:]
        rnd["helpcue_onnx_detect_every_frame_cpu_s"] = det_cpu[5:]
        if not args.skip_mediapipe:
            mp = run_mediapipe(frames)
            for key, v in mp.items():
                rnd[f"mediapipe_{key}_times_s"] = v["times_s"][5:]  # type: ignore[index]
                rnd[f"mediapipe_{key}_cpu_s"] = v["cpu_s"][5:]  # type: ignore[index]
        rounds.append(rnd)
    ours_keys = ["helpcue_onnx", "helpcue_onnx_mesh_iris", "helpcue_onnx_attention"]
    keys = [*ours_keys, "helpcue_onnx_detect_every_frame"]
    if not args.skip_mediapipe:
        keys += [f"mediapipe_{k}" for k in mp]
    for key in keys:
        result[key] = _pooled(rounds, key)
    med = {key: [stats(r[key + "_times_s"], warm=0)["median_ms"] for r in rounds] for key in keys}
    cpu_med = {key: [round(float(np.median(r[key + "_cpu_s"])) * 1e3, 3) for r in rounds] for key in keys}
    result["per_round_median_ms"] = med
    result["per_round_cpu_median_ms"] = cpu_med
    if not args.skip_mediapipe:
        for ours_key in ours_keys:
            prefix = "ratio" + ours_key.removeprefix("helpcue_onnx")
            for other in ("refine", "mesh_only"):
                for label, table in (("median", med), ("cpu_median", cpu_med)):
                    ratios = [round(a / b, 3) for a, b in zip(table[ours_key], table[f"mediapipe_{other}"],
                                                              strict=True)]
                    result[f"{prefix}_{label}_vs_mediapipe_{other}_per_round"] = ratios
                    result[f"{prefix}_{label}_vs_mediapipe_{other}"] = round(float(np.median(ratios)), 3)
        refine_pts, mesh_pts = mp["refine"]["points"], mp["mesh_only"]["points"]
        result["mesh_agreement_vs_mediapipe_mesh_only"] = landmark_agreement(
            pts["mesh_iris"], mesh_pts, slice(0, 468))  # type: ignore[arg-type]
        result["attention_mesh_agreement_vs_mediapipe_refine"] = landmark_agreement(
            pts["attention"], refine_pts, slice(0, 468))  # type: ignore[arg-type]
        result["attention_iris_agreement_vs_mediapipe_refine"] = landmark_agreement(
            pts["attention"], refine_pts, slice(468, 478))  # type: ignore[arg-type]
    result["mirror_consistency"] = {key: mirror_consistency(variant)
                                    for key, variant in (("mesh_iris", "mesh+iris"), ("attention", "attention"))}
    print(json.dumps(result, indent=2))
    guard.save(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
