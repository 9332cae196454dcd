"""Head pose: the warm-started Gauss–Newton fit against OpenCV's solvers.

- On exact projections of the canonical face, :func:`refine_pose` recovers the true pose
  from a start several degrees and millimetres off, with a skewed camera too.
- On the sample video, the per-frame pose of :class:`HeadPoseSolver` stays within 0.2° of
  a fully converged fit (``cv2.solvePnPRefineLM``) from the same start.
- A warm start the fit cannot recover from (behind the camera) falls back to SQPnP.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpcue.vision import FaceGazePipeline, VisionConfig
from helpcue.vision.head_pose import RIGID_MAX_Y_MM, HeadPoseSolver, euler_from_matrix, load_canonical_face, refine_pose
from helpcue_export.mediapipe_models import ensure_perception_models

DATA = Path(__file__).parent / "data" / "vision"


@pytest.fixture(scope="module")
def canonical() -> np.ndarray:
    return load_canonical_face(ensure_perception_models() / "canonical_face.npz")


def _rot(pitch: float, yaw: float, roll: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = (math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw), math.cos(roll),
                              math.sin(roll))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return np.asarray(rx @ ry @ rz)


def _project(obj: np.ndarray, r: np.ndarray, t: np.ndarray, k: np.ndarray) -> np.ndarray:
    y = obj @ r.T + t
    uvw = y @ k.T
    return np.asarray(uvw[:, :2] / uvw[:, 2:3])


@pytest.mark.parametrize("skew", [0.0, 4.0])
def test_refine_recovers_an_exact_pose_from_a_rough_start(canonical: np.ndarray, skew: float) -> None:
    k = np.array([[600.0, skew, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])
    r_true, t_true = _rot(0.2, -0.35, 0.1), np.array([15.0, -20.0, 550.0])
    img = _project(canonical, r_true, t_true, k)
    r0, t0 = _rot(0.25, -0.25, 0.05), t_true + np.array([8.0, -6.0, 40.0])
    r, t = refine_pose(canonical, img, k, r0, t0, steps=8)
    np.testing.assert_allclose(r, r_true, atol=1e-7)
    np.testing.assert_allclose(t, t_true, atol=1e-4)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_video_pose_is_within_a_fifth_of_a_degree_of_the_converged_fit(canonical: np.ndarray) -> None:
    pipe = FaceGazePipeline(VisionConfig())
    cap = cv2.VideoCapture(str(DATA / "pyfeat_WolfgangLanger_Pexels.mp4"))
    solver = HeadPoseSolver(canonical)
    rigid = np.nonzero(canonical[:, 1] < RIGID_MAX_Y_MM)[0]
    diffs: list[float] = []
    k_frame = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        r = pipe.process(frame, k_frame / 30.0)
        k_frame += 1
        if not r.face or r.landmarks_px is None:
            solver.reset()
            continue
        k = pipe.config.camera.matrix(frame.shape[1], frame.shape[0])
        start = solver._last
        pose = solver.solve(r.landmarks_px, k)
        if start is None:
            continue
        # The converged fit from the same warm start (the error has more than one minimum).
        img = np.ascontiguousarray(r.landmarks_px[rigid, :2])
        rvec, _ = cv2.solvePnPRefineLM(canonical[rigid], img, k, None, cv2.Rodrigues(start[0])[0],
                                          start[1].reshape(3, 1).copy(),
                                          (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-12))
        ref = euler_from_matrix(cv2.Rodrigues(rvec)[0])
        got = (pose.pitch_rad, pose.yaw_rad, pose.roll_rad)
        diffs.append(max(abs(math.degrees(a - b)) for a, b in zip(got, ref, strict=True)))
    assert len(diffs) > 400
    assert max(diffs) < 0.2, f"worst angle difference {max(diffs):.3f}°"
    assert float(np.mean(diffs)) < 0.02


def test_a_start_behind_the_camera_falls_back_to_sqpnp(canonical: np.ndarray) -> None:
    k = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
    r_true, t_true = _rot(-0.1, 0.3, 0.0), np.array([0.0, 10.0, 500.0])
    img = _project(canonical, r_true, t_true, k)
    solver = HeadPoseSolver(canonical)
    fresh = solver.solve(img[:, :2], k)
    solver._last = (np.eye(3), np.array([0.0, 0.0, -500.0]))  # a corrupt warm start
    again = solver.solve(img[:, :2], k)
    assert again.translation_mm[2] > 0
    np.testing.assert_allclose(again.rotation, fresh.rotation, atol=1e-9)
    np.testing.assert_allclose(again.rotation, r_true, atol=1e-6)
