"""Camera frames from bytes: encoded JPEG/PNG, or raw pixels with their size.

Every malformed input is an :class:`~helpcue.errors.InputError` naming the field
(``frame.data``, ``frame.width``, ``frame.height``, ``frame.pixel_format``) and what was
expected; nothing here lets OpenCV print a warning and return half an image.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

from helpcue.errors import InputError

__all__ = ["MAX_SIDE_PX", "PixelFormat", "decode_image_bytes", "decode_raw_frame"]

#: Largest accepted frame side in pixels.
MAX_SIDE_PX = 8192
PixelFormat = Literal["bgr", "rgb", "gray", "i420", "nv12"]

_JPEG_SOI = b"\xff\xd8\xff"
_JPEG_EOI = b"\xff\xd9"
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"IEND\xaeB`\x82"


def decode_image_bytes(data: bytes, *, field: str = "frame.data") -> np.ndarray:
    """Decode a JPEG or PNG to a BGR uint8 array ``(H, W, 3)``.

    Truncated files (no JPEG end-of-image marker, no PNG ``IEND`` chunk), other formats
    and undecodable bytes are rejected.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InputError(f"expected bytes, got {type(data).__name__}", field=field)
    raw = bytes(data)
    if not raw:
        raise InputError("expected an encoded image, got 0 bytes", field=field)
    if raw.startswith(_JPEG_SOI):
        kind = "JPEG"
        if _JPEG_EOI not in raw[-64:]:
            raise InputError(f"truncated JPEG: no end-of-image marker ({len(raw)} bytes)", field=field)
    elif raw.startswith(_PNG_SIG):
        kind = "PNG"
        if _PNG_IEND not in raw[-32:]:
            raise InputError(f"truncated PNG: no IEND chunk ({len(raw)} bytes)", field=field)
    else:
        raise InputError(f"expected JPEG or PNG bytes, got a header of {raw[:8]!r}", field=field)
    img = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.size == 0:
        raise InputError(f"corrupt {kind}: cannot decode {len(raw)} bytes", field=field)
    h, w = img.shape[:2]
    if h > MAX_SIDE_PX or w > MAX_SIDE_PX:
        raise InputError(f"expected sides of at most {MAX_SIDE_PX} px, got {w}x{h}", field=field)
    return np.ascontiguousarray(img)


def _check_side(value: object, field: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(f"expected an integer number of pixels, got {type(value).__name__}", field=field)
    v = int(value)
    if v <= 0 or v > MAX_SIDE_PX:
        raise InputError(f"expected 1..{MAX_SIDE_PX} pixels, got {v}", field=field)
    return v


def decode_raw_frame(data: bytes, width: int, height: int, pixel_format: PixelFormat = "bgr") -> np.ndarray:
    """Raw pixels (rows top to bottom, no padding) to a BGR uint8 array ``(H, W, 3)``.

    ``bgr``/``rgb``: 3 bytes per pixel; ``gray``: 1; ``i420``/``nv12``: 4:2:0 YUV with
    ``W·H·3/2`` bytes, which needs even width and height.
    """
    w = _check_side(width, "frame.width")
    h = _check_side(height, "frame.height")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InputError(f"expected bytes, got {type(data).__name__}", field="frame.data")
    buf = np.frombuffer(bytes(data), dtype=np.uint8)
    if pixel_format in ("bgr", "rgb"):
        expected = w * h * 3
    elif pixel_format == "gray":
        expected = w * h
    elif pixel_format in ("i420", "nv12"):
        if w % 2 or h % 2:
            raise InputError(f"{pixel_format} needs even width and height, got {w}x{h}",
                             field="frame.width" if w % 2 else "frame.height")
        expected = w * h * 3 // 2
    else:
        raise InputError(f"expected one of bgr, rgb, gray, i420, nv12, got {pixel_format!r}",
                         field="frame.pixel_format")
    if buf.size != expected:
        raise InputError(
            f"expected {expected} bytes for a {w}x{h} {pixel_format} frame, got {buf.size}", field="frame.data"
        )
    if pixel_format == "bgr":
        return buf.reshape(h, w, 3).copy()
    if pixel_format == "rgb":
        return np.ascontiguousarray(buf.reshape(h, w, 3)[:, :, ::-1])
    if pixel_format == "gray":
        return cv2.cvtColor(buf.reshape(h, w), cv2.COLOR_GRAY2BGR)
    code = cv2.COLOR_YUV2BGR_I420 if pixel_format == "i420" else cv2.COLOR_YUV2BGR_NV12
    return cv2.cvtColor(buf.reshape(h * 3 // 2, w), code)
