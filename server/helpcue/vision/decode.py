"""Camera frames from bytes: encoded JPEG/PNG, or raw pixels with their size.

Every malformed input is an :class:`~helpcue.errors.InputError` naming the field
(``frame.data``, ``frame.width``, ``frame.height``, ``frame.pixel_format``) and what was
expected; nothing here lets OpenCV print a warning and return half an image.
"""

from __future__ import annotations

import re
from typing import Literal

import cv2
import numpy as np

from helpcue.errors import InputError

__all__ = ["MAX_FRAME_PIXELS", "MAX_SIDE_PX", "PixelFormat", "decode_image_bytes", "decode_raw_frame"]

#: Largest accepted frame side in pixels.
MAX_SIDE_PX = 8192
#: Most pixels of one frame (a 4K UHD frame, 3840 x 2160): a decoded frame is at most
#: 25 MB of BGR, and the decoder's own buffer (up to 8 bytes a pixel, a 16-bit RGBA PNG)
#: at most 66 MB; a small file that declares more is refused from its header.
MAX_FRAME_PIXELS = 3840 * 2160
PixelFormat = Literal["bgr", "rgb", "gray", "i420", "nv12"]

_JPEG_SOI = b"\xff\xd8\xff"
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
#: Where entropy-coded JPEG data ends: an FF that is neither byte stuffing (FF 00) nor a
#: restart marker (FF D0..D7).
_JPEG_SCAN_END = re.compile(rb"\xff[^\x00\xd0-\xd7]")
#: Start-of-frame markers (SOF0..SOF15 except DHT C4, JPG C8, DAC CC): they carry the size.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def decode_image_bytes(data: bytes, *, field: str = "frame.data") -> np.ndarray:
    """Decode a JPEG or PNG to a BGR uint8 array ``(H, W, 3)``.

    Truncated files (no JPEG end-of-image marker after the last scan, no PNG ``IEND``
    chunk), other formats and undecodable bytes are rejected; so are images with a side
    over :data:`MAX_SIDE_PX` or more than :data:`MAX_FRAME_PIXELS` pixels, from the size
    in their header before any pixel is decoded (a small file can declare a huge
    picture). Bytes after a JPEG's end-of-image marker are ignored.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InputError(f"expected bytes, got {type(data).__name__}", field=field)
    raw = bytes(data)
    if not raw:
        raise InputError("expected an encoded image, got 0 bytes", field=field)
    if raw.startswith(_JPEG_SOI):
        kind = "JPEG"
        _check_jpeg(raw, field)
    elif raw.startswith(_PNG_SIG):
        kind = "PNG"
        _check_png(raw, field)
    else:
        raise InputError(f"expected JPEG or PNG bytes, got a header of {raw[:8]!r}", field=field)
    img = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.size == 0:
        raise InputError(f"corrupt {kind}: cannot decode {len(raw)} bytes", field=field)
    h, w = img.shape[:2]
    _check_size(w, h, field)
    return np.ascontiguousarray(img)


def _check_size(w: int, h: int, field: str) -> None:
    if h > MAX_SIDE_PX or w > MAX_SIDE_PX:
        raise InputError(f"expected sides of at most {MAX_SIDE_PX} px, got {w}x{h}", field=field)
    if w * h > MAX_FRAME_PIXELS:
        raise InputError(f"expected at most {MAX_FRAME_PIXELS} pixels (3840x2160), got {w}x{h} = {w * h}",
                         field=field)


def _check_jpeg(raw: bytes, field: str) -> None:
    """Walk the JPEG's marker segments up to its end-of-image marker.

    Segments are skipped by their length (so an EXIF thumbnail inside APP1, with its own
    markers, is never looked into), each scan's entropy-coded data up to the next marker
    that is neither byte stuffing nor a restart. The image is complete when an
    end-of-image marker follows the last scan; anything after it is ignored. A file whose
    last two bytes are that marker is complete once its header segments are (the scans are
    not walked: the usual case, and the cheap one). Each
    start-of-frame segment's size is checked against :data:`MAX_SIDE_PX` on the way.
    """
    n = len(raw)

    def truncated(where: str) -> InputError:
        return InputError(f"truncated JPEG: no end-of-image marker ({n} bytes, ends {where})", field=field)

    pos = 2
    while True:
        if pos >= n:
            raise truncated("between segments")
        if raw[pos] != 0xFF:
            raise InputError(f"corrupt JPEG: expected a marker at byte {pos}, got 0x{raw[pos]:02x}", field=field)
        while pos < n and raw[pos] == 0xFF:  # fill bytes
            pos += 1
        if pos >= n:
            raise truncated("in a marker")
        code = raw[pos]
        pos += 1
        if code == 0xD9:
            return
        if 0xD0 <= code <= 0xD7 or code == 0x01:  # markers without a segment
            continue
        if code in (0x00, 0xD8):
            raise InputError(f"corrupt JPEG: unexpected marker 0xff{code:02x} at byte {pos - 2}", field=field)
        if pos + 2 > n:
            raise truncated("in a segment length")
        end = pos + int.from_bytes(raw[pos:pos + 2], "big")
        if end < pos + 2:
            raise InputError(f"corrupt JPEG: segment 0xff{code:02x} at byte {pos - 2} is shorter than its "
                             "length field", field=field)
        if end > n:
            raise truncated(f"inside segment 0xff{code:02x}")
        if code in _JPEG_SOF and end >= pos + 7:
            h, w = int.from_bytes(raw[pos + 3:pos + 5], "big"), int.from_bytes(raw[pos + 5:pos + 7], "big")
            _check_size(w, h, field)
        pos = end
        if code == 0xDA:  # start of scan: entropy-coded data follows the header
            if raw.endswith(b"\xff\xd9"):
                # The usual case, without scanning the data: FF D9 cannot occur inside
                # entropy-coded data, so a file that ends with it ends with its end marker.
                return
            m = _JPEG_SCAN_END.search(raw, pos)
            if m is None:
                raise truncated("in scan data")
            pos = m.start()


def _check_png(raw: bytes, field: str) -> None:
    """The PNG's size from its IHDR chunk (always first), and its IEND chunk at the end."""
    if len(raw) < 24 or raw[12:16] != b"IHDR":
        raise InputError(f"corrupt PNG: no IHDR chunk after the signature ({len(raw)} bytes)", field=field)
    w, h = int.from_bytes(raw[16:20], "big"), int.from_bytes(raw[20:24], "big")
    if w == 0 or h == 0:
        raise InputError(f"corrupt PNG: IHDR gives a {w}x{h} image", field=field)
    _check_size(w, h, field)
    # Walk the chunks (length, type, data, CRC) to IEND; bytes after it are ignored.
    pos = 8
    while pos + 12 <= len(raw):
        end = pos + 12 + int.from_bytes(raw[pos:pos + 4], "big")
        if end > len(raw):
            break
        if raw[pos + 4:pos + 8] == b"IEND":
            return
        pos = end
    raise InputError(f"truncated PNG: no IEND chunk ({len(raw)} bytes)", field=field)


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
    if w * h > MAX_FRAME_PIXELS:
        raise InputError(f"expected at most {MAX_FRAME_PIXELS} pixels (3840x2160), got {w}x{h} = {w * h}",
                         field="frame.width")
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
