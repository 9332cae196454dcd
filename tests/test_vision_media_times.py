"""Video frame times are the container's presentation times (variable frame rate included)."""

from __future__ import annotations

import json
import subprocess
import sys
from itertools import pairwise
from pathlib import Path

import cv2
import pytest
from helpcue.vision.media import iter_media_frames
from helpcue_export.mediapipe_models import ensure_perception_models

DATA = Path(__file__).parent / "data" / "vision"
VFR = DATA / "pyfeat_vfr_320x180.mp4"
CFR = DATA / "pyfeat_WolfgangLanger_Pexels.mp4"


def _ffprobe_times(path: Path) -> list[float]:
    """Each video frame's ``pts_time`` as ffprobe reads it, in presentation order."""
    out = subprocess.run(["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries", "frame=pts_time",
                          "-of", "csv=p=0", str(path)], capture_output=True, text=True, check=True).stdout
    return [float(line.split(",")[0]) for line in out.splitlines() if line.split(",")[0].strip()]


def _opencv_fps(path: Path) -> float:
    cap = cv2.VideoCapture(str(path))
    try:
        return float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()


def test_variable_frame_rate_times_are_the_presentation_times() -> None:
    probe = _ffprobe_times(VFR)
    gaps = [b - a for a, b in pairwise(probe)]
    assert max(gaps) > 3 * min(gaps)  # the fixture really is variable-rate
    times = [t for t, _ in iter_media_frames(VFR)]
    assert len(times) == len(probe)
    assert max(abs(a - b) for a, b in zip(times, probe, strict=True)) < 1e-4
    # index / (average fps) would be far off in the sparse second half
    fps = _opencv_fps(VFR)
    assert max(abs(t - i / fps) for i, t in enumerate(times)) > 0.5


def test_constant_frame_rate_times_stay_on_the_frame_grid() -> None:
    fps = _opencv_fps(CFR)
    times = [t for t, _ in iter_media_frames(CFR)]
    assert times == [i / fps for i in range(len(times))]
    probe = _ffprobe_times(CFR)
    assert len(probe) == len(times)
    assert max(abs(a - b) for a, b in zip(times, probe, strict=True)) < 1e-3


def test_matroska_millisecond_times_snap_to_the_frame_grid(tmp_path: Path) -> None:
    mkv = tmp_path / "clip.mkv"  # Matroska rounds every time to 1 ms
    subprocess.run(["ffmpeg", "-nostdin", "-loglevel", "error", "-i", str(CFR), "-t", "2", "-an", "-c:v", "mjpeg",
                    "-q:v", "20", str(mkv)], check=True)
    fps = _opencv_fps(mkv)
    times = [t for t, _ in iter_media_frames(mkv)]
    assert len(times) > 40
    assert times == [i / fps for i in range(len(times))]
    assert max(abs(a - b) for a, b in zip(times, _ffprobe_times(mkv), strict=True)) <= 5e-4 + 1e-9


def test_a_stream_without_times_falls_back_to_index_over_fps(tmp_path: Path) -> None:
    raw = tmp_path / "clip.h264"  # an Annex B elementary stream carries no presentation times
    subprocess.run(["ffmpeg", "-nostdin", "-loglevel", "error", "-i", str(VFR), "-an", "-c:v", "copy",
                    "-bsf:v", "h264_mp4toannexb", "-f", "h264", str(raw)], check=True)
    fps = _opencv_fps(raw)
    assert fps > 0
    times = [t for t, _ in iter_media_frames(raw)]
    assert len(times) == len(_ffprobe_times(VFR))
    assert times == pytest.approx([i / fps for i in range(len(times))], abs=1e-9)


def test_gaze_command_prints_the_presentation_times() -> None:
    ensure_perception_models()
    r = subprocess.run([sys.executable, "-m", "helpcue.cli", "gaze", str(VFR)], capture_output=True, text=True,
                       timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    printed = [json.loads(line)["t"] for line in r.stdout.splitlines()]
    assert printed == [round(t, 4) for t in _ffprobe_times(VFR)]
