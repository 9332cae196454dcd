"""Bad input to the vision stage: precise errors or an honest face=False, never a crash."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from helpcue.errors import InputError, ParameterError
from helpcue.vision import CameraIntrinsics, FaceGazePipeline, VisionConfig, decode_image_bytes, decode_raw_frame
from helpcue.vision.media import iter_media_frames
from helpcue_export.mediapipe_models import ensure_perception_models

DATA = Path(__file__).parent / "data" / "vision"


@pytest.fixture(scope="module")
def pipeline() -> FaceGazePipeline:
    ensure_perception_models()
    return FaceGazePipeline()


def _jpeg() -> bytes:
    return (DATA / "pyfeat_single_face.jpg").read_bytes()


def _png() -> bytes:
    return (DATA / "pexels_background_noface.png").read_bytes()


def test_good_jpeg_and_png_decode() -> None:
    assert decode_image_bytes(_jpeg()).shape == (562, 572, 3)
    assert decode_image_bytes(_png()).shape == (300, 160, 3)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "0 bytes"),
        (b"GIF89a....", "expected JPEG or PNG"),
        (_jpeg()[: len(_jpeg()) // 2], "truncated JPEG"),
        (_png()[:200], "truncated PNG"),
        (_jpeg()[:20] + bytes(200) + b"\xff\xd9", "corrupt JPEG"),
        (_png()[:16] + bytes(64) + _png()[-12:], "corrupt PNG"),
    ],
)
def test_corrupt_image_bytes_name_the_field(data: bytes, message: str) -> None:
    with pytest.raises(InputError, match=message) as info:
        decode_image_bytes(data)
    assert info.value.field == "frame.data"


@pytest.mark.parametrize(
    ("args", "field", "message"),
    [
        ((b"", 0, 10, "bgr"), "frame.width", "1..8192"),
        ((b"", 10, 0, "bgr"), "frame.height", "1..8192"),
        ((bytes(299), 10, 10, "bgr"), "frame.data", "expected 300 bytes"),
        ((bytes(101), 10, 10, "gray"), "frame.data", "expected 100 bytes"),
        ((bytes(11 * 10 * 3 // 2), 11, 10, "i420"), "frame.width", "even width and height"),
        ((bytes(10 * 9 * 3 // 2), 10, 9, "nv12"), "frame.height", "even width and height"),
        ((bytes(300), 10, 10, "yuyv"), "frame.pixel_format", "expected one of"),
        ((bytes(300), 10.0, 10, "bgr"), "frame.width", "integer"),
    ],
)
def test_bad_raw_frames_name_the_field(args: tuple[bytes, int, int, str], field: str, message: str) -> None:
    with pytest.raises(InputError, match=message) as info:
        decode_raw_frame(*args)  # type: ignore[arg-type]
    assert info.value.field == field


def test_raw_formats_decode_to_the_same_picture() -> None:
    bgr = cv2.imread(str(DATA / "pexels_background_noface.png"))
    assert bgr is not None
    h, w = bgr.shape[:2]
    assert np.array_equal(decode_raw_frame(bgr.tobytes(), w, h, "bgr"), bgr)
    assert np.array_equal(decode_raw_frame(bgr[:, :, ::-1].tobytes(), w, h, "rgb"), bgr)
    i420 = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_I420)
    back = decode_raw_frame(i420.tobytes(), w, h, "i420")
    assert np.abs(back.astype(int) - bgr.astype(int)).mean() < 3.0


def test_frames_without_a_face_are_honest(pipeline: FaceGazePipeline) -> None:
    bg = cv2.imread(str(DATA / "pexels_background_noface.png"))
    assert bg is not None
    for frame in (bg, np.zeros((480, 640, 3), np.uint8), np.full((1, 1, 3), 255, np.uint8),
                  cv2.cvtColor(bg, cv2.COLOR_BGR2GRAY)):
        pipeline.reset()
        r = pipeline.process(frame, 1.0)
        assert not r.face and r.confidence < 0.5
        assert not r.to_sample().face


def test_pipeline_rejects_bad_arrays_and_times(pipeline: FaceGazePipeline) -> None:
    with pytest.raises(InputError, match="uint8"):
        pipeline.process(np.zeros((10, 10, 3), np.float32), 0.0)
    with pytest.raises(InputError, match="non-empty"):
        pipeline.process(np.zeros((0, 10, 3), np.uint8), 0.0)
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        pipeline.process(np.zeros((10, 10, 4), np.uint8), 0.0)
    with pytest.raises(InputError) as info:
        pipeline.process(np.zeros((10, 10, 3), np.uint8), float("nan"))
    assert info.value.field == "frame.t_s"


def test_media_files_that_are_not_media(tmp_path: Path) -> None:
    bad = tmp_path / "clip.mp4"
    bad.write_bytes(b"not a video at all" * 100)
    with pytest.raises(InputError) as info:
        list(iter_media_frames(bad))
    assert info.value.field == "path"
    with pytest.raises(InputError, match="no such file"):
        list(iter_media_frames(tmp_path / "missing.png"))
    truncated = tmp_path / "half.jpg"
    truncated.write_bytes(_jpeg()[:1000])
    with pytest.raises(InputError, match="truncated JPEG"):
        list(iter_media_frames(truncated))


def test_config_is_validated() -> None:
    with pytest.raises(ParameterError) as info:
        VisionConfig(intra_op_threads=0)
    assert info.value.field == "vision.intra_op_threads"
    with pytest.raises(ParameterError):
        CameraIntrinsics(fx_px=-1.0)
    k = CameraIntrinsics().matrix(640, 480)
    assert k[0, 0] == 640 and k[1, 1] == 640 and k[0, 2] == 320 and k[1, 2] == 240
