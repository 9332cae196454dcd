"""The 468-point face mesh on a rotated face crop, plain or with attention refinement.

``face_landmark.onnx`` takes a 192×192 RGB crop scaled to [0, 1] and returns 468 points
(x, y in crop pixels, z depth scaled like x, smaller = nearer the camera) and a
face-presence logit. ``face_landmark_with_attention.onnx`` (:class:`AttentionFaceMesh`)
takes the same crop and also returns refined lips, eyes and the two irises, merged into
478 points by :func:`helpcue.vision.refinement.refine_landmarks`. :func:`face_roi_from_detection`
and :func:`face_roi_from_mesh` build the crop as MediaPipe does: square, rotated so the
eyes are level, 1.5× the face.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from helpcue.vision.detector import Detection
from helpcue.vision.refinement import refine_landmarks
from helpcue.vision.roi import Roi, bgr_to_rgb_float, roi_from_points
from helpcue.vision.runtime import BoundRun, perception_session

__all__ = ["AttentionFaceMesh", "FaceMesh", "MeshResult", "face_roi_from_detection", "face_roi_from_mesh"]

INPUT_PX = 192
ROI_SCALE = 1.5
#: Outer eye corners (image-left eye, image-right eye) used to level the crop.
RIGHT_EYE_OUTER, LEFT_EYE_OUTER = 33, 263


@dataclass(frozen=True, slots=True)
class MeshResult:
    """Mesh points in image pixels ``(468, 3)`` (z scaled like x) and presence score 0..1.

    ``iris`` (attention mesh only): the ten iris points 468–477 ``(10, 3)`` in image
    pixels, centre first for each eye, the image-left eye first; ``None`` for the plain mesh.
    """

    points: np.ndarray
    presence: float
    roi: Roi
    iris: np.ndarray | None = None


def face_roi_from_detection(det: Detection) -> Roi:
    """Crop for the mesh from a detection: eyes level, square, 1.5× the box."""
    (x0, y0, x1, y1), kp = det.box, det.keypoints
    d = kp[1] - kp[0]
    angle = math.atan2(float(d[1]), float(d[0]))
    size = max(x1 - x0, y1 - y0) * ROI_SCALE
    return Roi((x0 + x1) / 2.0, (y0 + y1) / 2.0, size, size, angle)


def face_roi_from_mesh(points: np.ndarray) -> Roi:
    """Crop for the next frame from this frame's mesh (tracking)."""
    return roi_from_points(points[:, :2], RIGHT_EYE_OUTER, LEFT_EYE_OUTER, ROI_SCALE)


class FaceMesh:
    """Runs the mesh model on a face ROI."""

    def __init__(self, model_path: Path, *, intra_op_threads: int = 1, inter_op_threads: int = 1) -> None:
        self._open(model_path, intra_op_threads, inter_op_threads)
        self._bound = BoundRun(self._session, self._x, model_path.name)

    def _open(self, model_path: Path, intra_op_threads: int, inter_op_threads: int) -> None:
        self._session: Any = perception_session(model_path, intra_op_threads=intra_op_threads,
                                                inter_op_threads=inter_op_threads)
        self._input = self._session.get_inputs()[0].name
        # Per-instance buffers reused every frame (a FaceMesh serves one stream at a time).
        self._crop = np.empty((INPUT_PX, INPUT_PX, 3), np.uint8)
        self._x = np.empty((1, INPUT_PX, INPUT_PX, 3), np.float32)

    def run_crop(self, crop_bgr: np.ndarray) -> tuple[np.ndarray, float]:
        """Raw model output for one 192×192 BGR crop: points in crop pixels and presence."""
        bgr_to_rgb_float(crop_bgr, self._x[0], scale=255.0)
        pts, flag = self._bound.run()
        presence = 1.0 / (1.0 + math.exp(-float(np.clip(flag.reshape(-1)[0], -100.0, 100.0))))
        return pts.reshape(468, 3).astype(np.float64), presence

    def run(self, frame_bgr: np.ndarray, roi: Roi) -> MeshResult:
        pts, presence = self.run_crop(roi.crop(frame_bgr, INPUT_PX, out=self._crop))
        return MeshResult(roi.crop_to_image(pts, INPUT_PX), presence, roi)


class AttentionFaceMesh(FaceMesh):
    """Runs the attention mesh on a face ROI: 468 refined points plus the 10 iris points."""

    def __init__(self, model_path: Path, *, intra_op_threads: int = 1, inter_op_threads: int = 1) -> None:
        self._open(model_path, intra_op_threads, inter_op_threads)
        names = [o.name for o in self._session.get_outputs()]
        self._outputs = ["output_mesh_identity", "output_lips", "output_left_eye", "output_right_eye",
                         "output_left_iris", "output_right_iris", "conv_faceflag"]
        if sorted(names) != sorted(self._outputs):
            from helpcue.errors import BundleError

            raise BundleError(f"{model_path.name}: not the attention mesh (outputs {names})",
                              field="vision.models_dir")

    def run_crop(self, crop_bgr: np.ndarray) -> tuple[np.ndarray, float]:
        """Refined points ``(478, 3)`` in crop pixels and presence for one 192×192 BGR crop."""
        x = bgr_to_rgb_float(crop_bgr, self._x[0], scale=255.0)[None]
        *parts, flag = self._session.run(self._outputs, {self._input: x})
        presence = 1.0 / (1.0 + math.exp(-float(np.clip(flag.reshape(-1)[0], -100.0, 100.0))))
        return refine_landmarks(*parts), presence

    def run(self, frame_bgr: np.ndarray, roi: Roi) -> MeshResult:
        pts, presence = self.run_crop(roi.crop(frame_bgr, INPUT_PX, out=self._crop))
        img = roi.crop_to_image(pts, INPUT_PX)
        return MeshResult(img[:468], presence, roi, iris=img[468:])
