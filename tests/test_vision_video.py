"""The whole vision pipeline on the vendored video: mirror symmetry, roll, directions.

The mirror and roll checks hold the pipeline to geometry (a mirrored frame negates
horizontal gaze and yaw, a rotated one shows in roll) with no measured value behind them.
The fixture directions (``tests/data/vision/expected_directions.json``) are regression
goldens: they were read off the pipeline's own overlay of each frame. Their mirrored
counterparts are not (a mirrored frame must give the mirrored direction), and
``test_vision_directions_mediapipe.py`` checks the frames' horizontal gaze against
mediapipe's own iris positions.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpcue.gaze_analyzer import classify_direction
from helpcue.params import GazeAnalyzerParams
from helpcue.vision import FaceGazePipeline, FrameGaze
from helpcue.vision.media import iter_media_frames
from helpcue_export.mediapipe_models import ensure_perception_models

DATA = Path(__file__).parent / "data" / "vision"
VIDEO = DATA / "pyfeat_WolfgangLanger_Pexels.mp4"


@pytest.fixture(scope="module")
def pipeline() -> FaceGazePipeline:
    ensure_perception_models()
    return FaceGazePipeline()


@pytest.fixture(scope="module")
def frames() -> list[tuple[float, np.ndarray]]:
    return list(iter_media_frames(VIDEO))


def _run(pipe: FaceGazePipeline, frames: list[tuple[float, np.ndarray]]) -> list[FrameGaze]:
    pipe.reset()
    return [pipe.process(f, t) for t, f in frames]


@pytest.mark.slow
def test_horizontal_flip_negates_gaze_x_and_yaw(pipeline: FaceGazePipeline,
                                                frames: list[tuple[float, np.ndarray]]) -> None:
    plain = _run(pipeline, frames)
    flipped = _run(pipeline, [(t, np.ascontiguousarray(f[:, ::-1])) for t, f in frames])
    both = [(a, b) for a, b in zip(plain, flipped, strict=True) if a.face and b.face]
    assert len(both) >= 0.9 * len(frames)
    gx = np.array([[a.gaze_angle_x, -b.gaze_angle_x] for a, b in both])
    yaw = np.array([[a.pose_ry, -b.pose_ry] for a, b in both])
    pitch = np.array([[a.pose_rx, b.pose_rx] for a, b in both])
    assert np.corrcoef(gx.T)[0, 1] >= 0.95
    assert np.corrcoef(yaw.T)[0, 1] >= 0.95
    # Mirroring keeps pitch and vertical gaze.
    assert np.corrcoef(pitch.T)[0, 1] >= 0.85  # pitch varies little in this clip
    assert np.median(np.abs(gx[:, 0] - gx[:, 1])) < np.radians(4.0), np.corrcoef(gx.T)[0, 1]


@pytest.mark.slow
def test_in_plane_rotation_shows_in_roll(pipeline: FaceGazePipeline, frames: list[tuple[float, np.ndarray]]) -> None:
    sub = frames[::4]
    base = _run(pipeline, sub)
    for deg in (-20.0, 20.0):
        rotated = []
        for t, f in sub:
            h, w = f.shape[:2]
            m = cv2.getRotationMatrix2D((w / 2, h / 2), deg, 1.0)  # deg > 0: counter-clockwise on screen
            rotated.append((t, cv2.warpAffine(f, m, (w, h))))
        rot = _run(pipeline, rotated)
        d = [r.pose_rz - b.pose_rz for b, r in zip(base, rot, strict=True) if b.face and r.face]
        assert len(d) >= 0.8 * len(sub)
        # A counter-clockwise image rotation is a negative roll in this frame (y down).
        assert abs(float(np.median(d)) - np.radians(-deg)) < np.radians(4.0), np.degrees(np.median(d))


FIXTURES = json.loads((DATA / "expected_directions.json").read_text())["frames"]
MIRROR = {"Right": "Left", "UpRight": "UpLeft", "DownRight": "DownLeft", "Up": "Up", "Down": "Down",
          "Center": "Center", "Left": "Right", "UpLeft": "UpRight", "DownLeft": "DownRight"}


@pytest.mark.parametrize("fixture", FIXTURES, ids=[f["file"] for f in FIXTURES])
def test_fixture_frames_get_their_directions(pipeline: FaceGazePipeline, fixture: dict[str, object]) -> None:
    img = cv2.imread(str(DATA / str(fixture["file"])))
    assert img is not None
    params = GazeAnalyzerParams()
    for image, expected in ((img, fixture["direction"]), (img[:, ::-1].copy(), MIRROR[str(fixture["direction"])])):
        pipeline.reset()
        r = pipeline.process(image, float(fixture["t_s"]))  # type: ignore[arg-type]
        assert r.face and r.confidence > 0.9
        assert classify_direction(r.gaze_angle_x, r.gaze_angle_y, params) == expected
        sample = r.to_sample()
        assert sample.face and sample.gaze_angle_x == r.gaze_angle_x


def test_video_frames_are_tracked_not_redetected(pipeline: FaceGazePipeline,
                                                 frames: list[tuple[float, np.ndarray]]) -> None:
    results = _run(pipeline, frames[:48])
    assert all(r.face for r in results)
    assert results[0].detected
    assert sum(r.detected for r in results) <= 2
    assert all(0.0 < r.eye_openness < 0.6 for r in results)


def test_several_faces_follow_the_largest(pipeline: FaceGazePipeline) -> None:
    img = cv2.imread(str(DATA / "pyfeat_multi_face.jpg"))
    assert img is not None
    dets = pipeline.tracker.detector.detect(img)
    assert len(dets) >= 3
    pipeline.reset()
    r = pipeline.process(img, 0.0)
    assert r.face and r.landmarks_px is not None
    largest = max(dets, key=lambda d: d.area)
    cx, cy = r.landmarks_px[:, 0].mean(), r.landmarks_px[:, 1].mean()
    assert largest.box[0] <= cx <= largest.box[2] and largest.box[1] <= cy <= largest.box[3]
