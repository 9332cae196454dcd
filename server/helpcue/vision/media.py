"""Frames with their times from an image or video file."""

from __future__ import annotations

import logging
import math
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from helpcue.errors import InputError
from helpcue.vision.decode import decode_image_bytes

__all__ = ["IMAGE_SUFFIXES", "iter_media_frames"]

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png"})

#: A presentation time this close to ``index / fps`` is taken as ``index / fps``: container
#: time bases round (Matroska's to 1 ms), and a constant-rate video keeps its exact frame grid.
_GRID_TOLERANCE_S = 1e-3


class _FrameClock:
    """The time of each decoded frame, in decoding order.

    A frame's time is its presentation time (OpenCV's ``CAP_PROP_POS_MSEC`` after the
    read) when that is finite, not negative and later than the previous frame's time.
    Otherwise (the container has no times, or this one is broken) it is the last usable
    time plus the frames since then over ``fps``, which is ``index / fps`` for a file
    without any times. Times therefore always increase when ``fps`` is known.
    """

    def __init__(self, fps: float) -> None:
        self.fps = fps
        self.index = 0
        self.last_t: float | None = None
        self._anchor = (0, 0.0)  # (index, time) of the last frame with a usable time
        self.fallbacks = 0

    def next(self, pts_s: float) -> float:
        i = self.index
        self.index += 1
        last = self.last_t
        if math.isfinite(pts_s) and pts_s >= 0.0 and (last is None or pts_s > last):
            t = pts_s
            if self.fps > 0:
                grid = i / self.fps
                if abs(grid - pts_s) <= _GRID_TOLERANCE_S and (last is None or grid > last):
                    t = grid
            self._anchor = (i, t)
        else:
            self.fallbacks += 1
            a_index, a_t = self._anchor
            # without a frame rate either, the frame repeats the last time
            t = a_t + (i - a_index) / self.fps if self.fps > 0 else (last or 0.0)
        self.last_t = t
        return t


def _stream_kinds(path: Path) -> set[str] | None:
    """The stream types (``video``, ``audio``, ...) ffprobe finds in ``path``; ``None``
    when ffprobe is not installed or cannot read the file."""
    exe = shutil.which("ffprobe")
    if exe is None:
        return None
    cmd = [exe, "-v", "error", "-show_entries", "stream=codec_type", "-of", "csv=p=0", str(path)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if proc.returncode != 0:
        return None
    return {line.strip() for line in proc.stdout.splitlines() if line.strip()}


def iter_media_frames(path: Path) -> Iterator[tuple[float, np.ndarray]]:
    """``(t_s, frame_bgr)`` for each frame: one at t = 0 for an image, else video frames.

    Video times are the container's presentation times (so variable-frame-rate videos
    get their real times), counted from the video stream's start; a frame without a
    usable time (none, not finite, or not after the previous one) gets the previous
    usable time plus the frames since over the frame rate, i.e. ``index / fps`` for a
    container without times. A missing, unreadable or empty file, a directory, or a
    file without a video stream is an :class:`InputError` (field ``path``).
    """
    if path.is_dir():
        raise InputError(f"{path} is a directory, expected a video or image file", field="path")
    if not path.is_file():
        raise InputError(f"no such file: {path}", field="path")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        yield 0.0, decode_image_bytes(path.read_bytes(), field="path")
        return
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            kinds = _stream_kinds(path)  # only on this error path: ffprobe is a process start
            if kinds and "video" not in kinds:
                raise InputError(f"{path.name} has no video stream (only {', '.join(sorted(kinds))})",
                                 field="path")
            raise InputError(f"cannot open {path.name} as a video or image", field="path")
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        clock = _FrameClock(fps if math.isfinite(fps) and fps > 0 else 0.0)
        while True:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            yield clock.next(float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0), frame
        if clock.index == 0:
            raise InputError(f"{path.name} has no decodable video frames", field="path")
        if clock.fallbacks:
            logger.warning("%s: %d of %d frames had no usable presentation time; timed from the frame rate "
                           "(%.3f fps)", path.name, clock.fallbacks, clock.index, clock.fps)
    finally:
        cap.release()
