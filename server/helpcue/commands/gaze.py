"""``helpcue gaze PATH``: gaze and head pose per frame of a video or image, one JSON line each.

Each line is ``{"t": s, "face": bool, "confidence": float, "gaze_angle_x": rad,
"gaze_angle_y": rad, "pose_Rx": rad, "pose_Ry": rad, "pose_Rz": rad, "direction": name}``
with OpenFace 2.0 angle conventions. ``direction`` is the Gaze Analyzer's (default
parameters: the robot straight ahead of the camera), the string ``"None"`` (the Gaze
Analyzer's no-face direction) while no face is seen.
Frames without a face are reported with ``"face": false`` and zero angles. ``t`` is the
frame's presentation time in the video (0 for an image), so variable-frame-rate videos
keep their real timing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from helpcue.errors import ParameterError
from helpcue.gaze_analyzer import GazeAnalyzer
from helpcue.params import GazeAnalyzerParams
from helpcue.vision.config import CameraIntrinsics, VisionConfig, default_models_dir
from helpcue.vision.media import iter_media_frames
from helpcue.vision.pipeline import FaceGazePipeline


def add_parser(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "gaze",
        help="gaze angles, head pose and direction per frame of a video/image (JSON lines)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("path", help="video (mp4, avi, ...) or image (jpg, png)")
    p.add_argument("--models-dir", type=Path, default=None, help=f"perception models (default {default_models_dir()})")
    p.add_argument("--fx", type=float, default=None, help="focal length in pixels (default: frame width)")
    p.add_argument("--fy", type=float, default=None, help="vertical focal length in pixels (default: fx)")
    p.add_argument("--cx", type=float, default=None, help="principal point x in pixels (default: centre)")
    p.add_argument("--cy", type=float, default=None, help="principal point y in pixels (default: centre)")
    p.add_argument("--face", choices=("largest", "nearest"), default="largest",
                   help="which face to follow when several are present: the largest, or the one nearest "
                        "the image centre (VisionConfig.target_xy_norm, default (0.5, 0.5))")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads")
    p.add_argument("--overlay-dir", type=Path, default=None,
                   help="also write each frame's overlay PNG to this folder (created if missing)")
    p.set_defaults(func=run)


def _make_overlay_dir(path: Path) -> None:
    """Create the ``--overlay-dir`` folder (and its parents); a clean error if it cannot be."""
    if path.exists() and not path.is_dir():
        raise ParameterError(f"{path} exists and is not a folder", field="--overlay-dir")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"cannot create {path}: {exc.strerror or exc}", field="--overlay-dir") from None


def run(args: argparse.Namespace) -> int:
    if args.overlay_dir is not None:
        _make_overlay_dir(args.overlay_dir)
    camera = CameraIntrinsics(fx_px=args.fx, fy_px=args.fy, cx_px=args.cx, cy_px=args.cy)
    kwargs: dict[str, Any] = {"camera": camera, "face_selection": args.face, "intra_op_threads": args.threads}
    if args.models_dir is not None:
        kwargs["models_dir"] = args.models_dir
    pipeline = FaceGazePipeline(VisionConfig(**kwargs))
    analyzer = GazeAnalyzer(GazeAnalyzerParams())
    for index, (t, frame) in enumerate(iter_media_frames(Path(args.path))):
        r = pipeline.process(frame, t)
        analyzer.update(t, r.gaze_angle_x, r.gaze_angle_y, r.confidence, r.face)
        line = {
            "t": round(t, 4),
            "face": r.face,
            "confidence": round(r.confidence, 4),
            "gaze_angle_x": round(r.gaze_angle_x, 4),
            "gaze_angle_y": round(r.gaze_angle_y, 4),
            "pose_Rx": round(r.pose_rx, 4),
            "pose_Ry": round(r.pose_ry, 4),
            "pose_Rz": round(r.pose_rz, 4),
            "direction": analyzer.direction,
        }
        sys.stdout.write(json.dumps(line) + "\n")
        if args.overlay_dir is not None:
            import cv2

            from helpcue.vision.overlay import draw_overlay

            out = args.overlay_dir / f"frame_{index:06d}.png"
            if not cv2.imwrite(str(out), draw_overlay(frame, r, analyzer.direction)):
                raise ParameterError(f"cannot write {out}", field="--overlay-dir")
    sys.stdout.flush()
    return 0
