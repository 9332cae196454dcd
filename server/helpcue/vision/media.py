"""Frames with their times from an image or video file."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from helpcue.errors import InputError
from helpcue.vision.decode import decode_image_bytes

__all__ = ["IMAGE_SUFFIXES", "iter_media_frames"]

IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png"})


def iter_media_frames(path: Path) -> Iterator[tuple[float, np.ndarray]]:
    """``(t_s, frame_bgr)`` for each frame: one at t = 0 for an image, else video frames.

    Video times are the container's presentation times when it has them, else
    ``index / fps``. A missing, unreadable or empty file is an :class:`InputError`.
    """
    if not path.is_file():
        raise InputError(f"no such file: {path}", field="path")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        yield 0.0, decode_image_bytes(path.read_bytes(), field="path")
        return
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputError(f"cannot open {path.name} as a video or image", field="path")
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 0.0
        index = 0
        while True:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            pos_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            t = index / fps if fps > 0 else pos_ms / 1000.0
            yield max(0.0, t), frame
            index += 1
        if index == 0:
            raise InputError(f"{path.name} has no decodable video frames", field="path")
    finally:
        cap.release()
