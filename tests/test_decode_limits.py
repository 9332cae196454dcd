"""Encoded frames: where a JPEG ends, and sizes judged from the header before decoding."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpcue.errors import InputError
from helpcue.vision.decode import MAX_SIDE_PX, decode_image_bytes
from helpcue_client import messages as m
from helpcue_export.mediapipe_models import ensure_perception_models
from server_testing import RunningServer, run_session

DATA = Path(__file__).parent / "data" / "vision"
BASELINE = (DATA / "pyfeat_single_face.jpg").read_bytes()  # baseline, with restart markers (DRI)
PROGRESSIVE = (DATA / "pyfeat_multi_face.jpg").read_bytes()  # progressive: several scans


def _png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def _gray_png(width: int, height: int, idat: bytes | None = None) -> bytes:
    """An 8-bit gray PNG of zeros (real, streamed through zlib), or with ``idat`` as its data."""
    if idat is None:
        z = zlib.compressobj(1)
        rows = bytes(1 + width) * 500  # filter byte 0, then the row
        parts = [z.compress(rows) for _ in range(height // 500)]
        parts.append(z.compress(bytes(1 + width) * (height % 500)))
        idat = b"".join(parts) + z.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", idat) + _png_chunk(b"IEND", b"")


def _sos_offsets(jpeg: bytes) -> list[int]:
    """Offsets of the start-of-scan markers of a JPEG (walking its segments)."""
    pos, out = 2, []
    while jpeg[pos + 1] != 0xD9:
        length = int.from_bytes(jpeg[pos + 2:pos + 4], "big")
        if jpeg[pos + 1] == 0xDA:
            out.append(pos)
            nxt = pos + 2 + length
            while not (jpeg[nxt] == 0xFF and jpeg[nxt + 1] not in (0x00, *range(0xD0, 0xD8))):
                nxt += 1
            pos = nxt
        else:
            pos += 2 + length
    return out


def _with_exif_thumbnail(jpeg: bytes, thumbnail: bytes) -> bytes:
    """``jpeg`` with an APP1 EXIF segment (IFD0 empty, IFD1 pointing at ``thumbnail``) after SOI."""
    # TIFF, little-endian: header, IFD0 (0 entries) -> IFD1 (2 entries: thumbnail offset, length)
    ifd1 = 8 + 2 + 4
    thumb_at = ifd1 + 2 + 2 * 12 + 4
    tiff = b"II*\x00" + struct.pack("<I", 8) + struct.pack("<HI", 0, ifd1)
    tiff += struct.pack("<H", 2) + struct.pack("<HHII", 0x0201, 4, 1, thumb_at)
    tiff += struct.pack("<HHII", 0x0202, 4, 1, len(thumbnail)) + struct.pack("<I", 0) + thumbnail
    payload = b"Exif\x00\x00" + tiff
    return jpeg[:2] + b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload + jpeg[2:]


@pytest.mark.parametrize("jpeg", [BASELINE, PROGRESSIVE], ids=["baseline", "progressive"])
@pytest.mark.parametrize("tail", [bytes(200), b"\xff" * 3 + b"trailer \xff\xda\x00\x0c", np.random.default_rng(0)
                                  .integers(0, 256, 5000, dtype=np.uint8).tobytes()], ids=["zeros", "ff", "random"])
def test_bytes_after_the_end_of_image_are_ignored(jpeg: bytes, tail: bytes) -> None:
    assert np.array_equal(decode_image_bytes(jpeg + tail), decode_image_bytes(jpeg))


def test_a_jpeg_ends_only_after_its_last_scan() -> None:
    scans = _sos_offsets(PROGRESSIVE)
    assert len(scans) > 2
    # cut before a later scan: every byte so far is well formed, but the image is not complete
    for cut in (scans[1], scans[-1], len(PROGRESSIVE) - 2):
        with pytest.raises(InputError, match="truncated JPEG") as info:
            decode_image_bytes(PROGRESSIVE[:cut] + bytes(100))
        assert info.value.field == "frame.data"


def test_an_exif_thumbnail_does_not_complete_a_truncated_jpeg() -> None:
    small = cv2.imencode(".jpg", cv2.resize(decode_image_bytes(BASELINE), (64, 64)))[1].tobytes()
    with_thumb = _with_exif_thumbnail(BASELINE, small)
    assert small.endswith(b"\xff\xd9") and with_thumb.find(b"\xff\xd9") < _sos_offsets(with_thumb)[0]
    assert np.array_equal(decode_image_bytes(with_thumb), decode_image_bytes(BASELINE))
    with pytest.raises(InputError, match="truncated JPEG"):
        decode_image_bytes(with_thumb[: len(with_thumb) // 2])
    with pytest.raises(InputError, match="truncated JPEG"):
        decode_image_bytes(with_thumb[: len(with_thumb) // 2] + bytes(200))


def test_png_size_is_judged_from_its_header() -> None:
    # IHDR says 16000x16000 and there are no pixels: decoding would fail, the size check comes first
    with pytest.raises(InputError, match=f"expected sides of at most {MAX_SIDE_PX} px, got 16000x16000") as info:
        decode_image_bytes(_gray_png(16000, 16000, idat=zlib.compress(b"")), field="path")
    assert info.value.field == "path"
    with pytest.raises(InputError, match="got 9000x16"):
        decode_image_bytes(_gray_png(9000, 16, idat=zlib.compress(b"")))
    # the limit itself is allowed
    assert decode_image_bytes(_gray_png(MAX_SIDE_PX, 16)).shape == (16, MAX_SIDE_PX, 3)


def test_a_real_png_bomb_is_rejected_before_decoding() -> None:
    bomb = _gray_png(16000, 16000)  # a valid PNG: 256 MB of pixels (768 MB as BGR) in a few hundred KB
    assert len(bomb) < 2_000_000
    with pytest.raises(InputError, match="got 16000x16000"):
        decode_image_bytes(bomb)


def test_jpeg_size_is_judged_from_its_start_of_frame() -> None:
    # SOI, SOF0 declaring 16000x16000 with 3 components, EOI: no pixel data at all
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 17, 8, 16000, 16000, 3) + b"\x01\x22\x00\x02\x11\x01\x03\x11\x01"
    with pytest.raises(InputError, match="got 16000x16000"):
        decode_image_bytes(b"\xff\xd8" + sof + b"\xff\xd9")
    wide = cv2.imencode(".jpg", np.zeros((8, 9000, 3), np.uint8))[1].tobytes()
    with pytest.raises(InputError, match="got 9000x8"):
        decode_image_bytes(wide)
    # a start-of-frame inside an EXIF thumbnail is not the image's
    big_thumb = cv2.imencode(".jpg", np.zeros((8, 9000, 3), np.uint8))[1].tobytes()
    assert decode_image_bytes(_with_exif_thumbnail(BASELINE, big_thumb)).shape == (562, 572, 3)


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    ensure_perception_models()
    with RunningServer() as s:
        yield s


def test_server_frames_use_the_same_rules(server: RunningServer) -> None:
    frames = [
        m.video_frame(0.0, BASELINE + bytes(200)),
        m.video_frame(0.1, _gray_png(16000, 16000), encoding="png"),
        m.video_frame(0.2, BASELINE[: len(BASELINE) // 2] + bytes(200)),
        m.video_frame(0.3, PROGRESSIVE + bytes(50)),
    ]
    with server.client() as c:
        out = run_session(c, m.session_config(lateness_budget_s=0.0, backpressure=True), frames)
    rejected = [r.input_rejected for r in out if r.HasField("input_rejected")]
    assert [(r.field, r.status_code) for r in rejected] == [("video_frame.data", 3)] * 2
    assert "expected sides of at most 8192 px, got 16000x16000" in rejected[0].message
    assert "truncated JPEG" in rejected[1].message
    assert out[-1].ended.inputs_rejected == 2 and out[-1].ended.frames_dropped == 0


def test_a_png_with_bytes_after_its_end_is_read_and_a_cut_one_is_not() -> None:
    ok, buf = cv2.imencode(".png", np.full((40, 60, 3), 90, np.uint8))
    assert ok
    png = bytes(buf.tobytes())
    for tail in (b"\0" * 200, b"IEND" * 3, bytes(range(256))):
        assert decode_image_bytes(png + tail).shape == (40, 60, 3)
    for cut in (len(png) - 1, len(png) - 12, 40):
        with pytest.raises(InputError, match="truncated PNG"):
            decode_image_bytes(png[:cut])
