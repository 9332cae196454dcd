"""Follow one face from frame to frame; detect only when the face is lost.

While the mesh's face-presence score stays at or above the threshold, the next frame's
crop comes from this frame's mesh (no detector call). When it drops, or on the first
frame, the detector runs on the whole frame and the configured face is chosen: the
largest, or the one nearest a target point.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from helpcue.vision.config import VisionConfig
from helpcue.vision.detector import Detection, FaceDetector
from helpcue.vision.mesh import FaceMesh, MeshResult, face_roi_from_detection, face_roi_from_mesh
from helpcue.vision.roi import Roi

__all__ = ["FaceTracker", "TrackResult", "select_face"]

log = logging.getLogger(__name__)

#: A tracked crop smaller than this (pixels) is dropped in favour of re-detection.
MIN_ROI_PX = 24.0


@dataclass(frozen=True, slots=True)
class TrackResult:
    """The mesh of the followed face (None when no face) and whether the detector ran."""

    mesh: MeshResult | None
    detected: bool
    n_faces: int


def select_face(dets: list[Detection], config: VisionConfig, width: int, height: int) -> Detection:
    """The face to follow among several detections."""
    if config.face_selection == "nearest":
        tx, ty = config.target_xy_norm[0] * width, config.target_xy_norm[1] * height

        def dist(d: Detection) -> float:
            cx, cy = (d.box[0] + d.box[2]) / 2.0, (d.box[1] + d.box[3]) / 2.0
            return float((cx - tx) ** 2 + (cy - ty) ** 2)

        return min(dets, key=dist)
    return max(dets, key=lambda d: d.area)


class FaceTracker:
    def __init__(self, detector: FaceDetector, mesh: FaceMesh, config: VisionConfig) -> None:
        self.detector = detector
        self.mesh = mesh
        self.config = config
        self._roi: Roi | None = None

    def reset(self) -> None:
        """Forget the followed face: the next frame runs the detector."""
        self._roi = None

    def _usable(self, roi: Roi, width: int, height: int) -> bool:
        inside = 0.0 <= roi.cx < width and 0.0 <= roi.cy < height
        return inside and roi.width >= MIN_ROI_PX and bool(np.isfinite([roi.cx, roi.cy, roi.width]).all())

    def update(self, frame_bgr: np.ndarray) -> TrackResult:
        h, w = frame_bgr.shape[:2]
        thr = self.config.min_presence_score
        if self._roi is not None:
            res = self.mesh.run(frame_bgr, self._roi)
            if res.presence >= thr:
                nxt = face_roi_from_mesh(res.points)
                self._roi = nxt if self._usable(nxt, w, h) else None
                return TrackResult(res, False, 1)
            log.debug("face lost (presence %.2f): re-detecting", res.presence)
            self._roi = None
        dets = self.detector.detect(frame_bgr)
        if not dets:
            return TrackResult(None, True, 0)
        det = select_face(dets, self.config, w, h)
        res = self.mesh.run(frame_bgr, face_roi_from_detection(det))
        if res.presence < thr:
            return TrackResult(res, True, len(dets))
        nxt = face_roi_from_mesh(res.points)
        self._roi = nxt if self._usable(nxt, w, h) else None
        return TrackResult(res, True, len(dets))
