"""Video files for perception: their frames with times, at most so many per second, and
the vision settings of a session's camera (as the server's frame stage builds them)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from helpcue.vision.config import CameraIntrinsics, VisionConfig

__all__ = ["FrameRateLimit", "video_frames", "vision_config"]


class FrameRateLimit:
    """The client's frame-rate rule: with ``max_fps`` > 0, a frame is kept when its time
    reaches the previous kept frame's time + 1 / max_fps (call with each frame's time)."""

    def __init__(self, max_fps: float) -> None:
        self.step_s = 1.0 / max_fps if max_fps > 0 else 0.0
        self.next_t = 0.0

    def __call__(self, t: float) -> bool:
        if t + 1e-9 < self.next_t:
            return False
        self.next_t = t + self.step_s
        return True


def video_frames(path: Path, max_fps: float, notes: list[str] | None = None) -> Iterator[tuple[float, np.ndarray]]:
    """Frames of a video with their times; ``max_fps`` > 0 keeps at most that many per
    second (:class:`FrameRateLimit`).

    When the file ends before the frame count its container declares (a truncated or
    damaged file), a note saying how much was decoded is appended to ``notes``.
    """
    from helpcue.vision.media import iter_media_frames

    keep = FrameRateLimit(max_fps)
    decoded = 0
    last_t = 0.0
    for t, frame in iter_media_frames(path):
        decoded += 1
        last_t = t
        if keep(t):
            yield t, frame
    if notes is not None:
        note = _truncation_note(path, decoded, last_t)
        if note:
            notes.append(note)


def _truncation_note(path: Path, decoded: int, last_t: float) -> str | None:
    """A note when fewer frames decoded than the container declares and they end early.

    Both must fall short (tolerance: 2 frames or 2 %): Matroska and WebM only estimate
    their frame count (duration × average rate), so a complete variable-rate file can
    decode fewer frames than declared, but its frames still reach its end."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        declared = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    finally:
        cap.release()
    if declared <= 0 or fps <= 0 or declared - decoded <= max(2, 0.02 * declared):
        return None
    covered_s, duration_s = last_t + 1.0 / fps, declared / fps
    if covered_s >= duration_s - max(2.0 / fps, 0.02 * duration_s):
        return None
    return (f"{path.name}: video decoded only in part: {decoded} of {declared} frames, "
            f"{covered_s:.1f} s of {duration_s:.1f} s (truncated or damaged file?)")


def vision_config(camera: tuple[float | None, float | None, float | None, float | None],
                  models_dir: Path | None) -> VisionConfig:
    """The vision options the server's frame stage uses for a session with ``camera``."""
    kwargs: dict[str, Any] = {"camera": CameraIntrinsics(fx_px=camera[0], fy_px=camera[1], cx_px=camera[2],
                                                         cy_px=camera[3])}
    if models_dir is not None:
        kwargs["models_dir"] = models_dir
    return VisionConfig(**kwargs)
