"""BlazeFace short-range face detector: letterbox, SSD anchors, box decoding, weighted NMS.

The model (``face_detection_short_range.onnx``) takes one 128×128 RGB image scaled to
[-1, 1] and returns 896 anchors × (box + 6 keypoints) regressions and a score logit.
Anchors and decoding follow MediaPipe's ``face_detection_short_range`` graph: strides
8, 16, 16, 16; two anchors per cell on the 16×16 grid and six on the 8×8 grid; unit
anchor size; offsets divided by 128. Overlapping boxes are merged by score-weighted
averaging (MediaPipe's ``WEIGHTED`` suppression, IoU 0.3).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from helpcue.vision.roi import bgr_to_rgb_float
from helpcue.vision.runtime import perception_session

__all__ = ["Detection", "FaceDetector", "ssd_anchors"]

INPUT_PX = 128
NMS_IOU = 0.3


def ssd_anchors() -> np.ndarray:
    """The 896 anchor centres (x, y), normalised to [0, 1]."""
    out = []
    for grid, per_cell in ((16, 2), (8, 6)):
        ys, xs = np.mgrid[0:grid, 0:grid]
        centres = np.stack([(xs + 0.5) / grid, (ys + 0.5) / grid], axis=-1).reshape(-1, 1, 2)
        out.append(np.repeat(centres, per_cell, axis=1).reshape(-1, 2))
    return np.concatenate(out).astype(np.float32)


@dataclass(frozen=True, slots=True)
class Detection:
    """One face in image pixels: box (x0, y0, x1, y1), six keypoints (6, 2), score 0..1.

    Keypoints: right eye, left eye, nose tip, mouth centre, right ear, left ear (the
    subject's right is the image's left).
    """

    box: tuple[float, float, float, float]
    keypoints: np.ndarray
    score: float

    @property
    def area(self) -> float:
        return max(0.0, self.box[2] - self.box[0]) * max(0.0, self.box[3] - self.box[1])


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    x0 = np.maximum(box[0], boxes[:, 0])
    y0 = np.maximum(box[1], boxes[:, 1])
    x1 = np.minimum(box[2], boxes[:, 2])
    y1 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return np.asarray(inter / np.maximum(area + areas - inter, 1e-9))


def weighted_nms(boxes: np.ndarray, kps: np.ndarray, scores: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Merge overlapping candidates: each cluster becomes its score-weighted mean."""
    order = np.argsort(-scores)
    boxes, kps, scores = boxes[order], kps[order], scores[order]
    alive = np.ones(len(scores), dtype=bool)
    out = []
    for i in range(len(scores)):
        if not alive[i]:
            continue
        members = alive & (_iou(boxes[i], boxes) > NMS_IOU)
        members[i] = True
        w = scores[members][:, None]
        box = (boxes[members] * w).sum(axis=0) / w.sum()
        kp = (kps[members] * w[:, :, None]).sum(axis=0) / w.sum()
        out.append((box, kp, float(scores[i])))
        alive &= ~members
    return out


class FaceDetector:
    """Finds faces in a whole BGR frame."""

    def __init__(self, model_path: Path, *, intra_op_threads: int = 1, inter_op_threads: int = 1,
                 min_score: float = 0.5) -> None:
        self._session: Any = perception_session(model_path, intra_op_threads=intra_op_threads,
                                                inter_op_threads=inter_op_threads)
        self._input = self._session.get_inputs()[0].name
        self._anchors = ssd_anchors()
        self.min_score = min_score
        self._img = np.empty((INPUT_PX, INPUT_PX, 3), np.uint8)
        self._x = np.empty((1, INPUT_PX, INPUT_PX, 3), np.float32)

    def detect(self, frame_bgr: np.ndarray) -> list[Detection]:
        """All faces above ``min_score``, best first."""
        h, w = frame_bgr.shape[:2]
        scale = INPUT_PX / max(h, w)
        pad_x, pad_y = (INPUT_PX - w * scale) / 2.0, (INPUT_PX - h * scale) / 2.0
        # Continuous coordinates (pixel i spans [i, i+1]) on both sides, OpenCV indices at the ends.
        half = 0.5 * scale - 0.5
        m = np.array([[scale, 0.0, pad_x + half], [0.0, scale, pad_y + half]])
        img = cv2.warpAffine(frame_bgr, m, (INPUT_PX, INPUT_PX), dst=self._img, flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        x = bgr_to_rgb_float(img, self._x[0], scale=127.5, offset=-1.0)[None]
        raw, logits = self._session.run(None, {self._input: x})
        scores = 1.0 / (1.0 + np.exp(-np.clip(logits[0, :, 0].astype(np.float64), -100.0, 100.0)))
        keep = np.nonzero(scores >= self.min_score)[0]
        if keep.size == 0:
            return []
        r = raw[0, keep].astype(np.float64) / INPUT_PX
        a = self._anchors[keep].astype(np.float64)
        cx, cy = r[:, 0] + a[:, 0], r[:, 1] + a[:, 1]
        bw, bh = r[:, 2], r[:, 3]
        boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
        kps = r[:, 4:16].reshape(-1, 6, 2) + a[:, None, :]
        dets = []
        for box, kp, score in weighted_nms(boxes, kps, scores[keep].astype(np.float64)):
            bx = (box * INPUT_PX - np.array([pad_x, pad_y, pad_x, pad_y])) / scale - 0.5
            kpx = (kp * INPUT_PX - np.array([pad_x, pad_y])) / scale - 0.5
            dets.append(Detection((float(bx[0]), float(bx[1]), float(bx[2]), float(bx[3])), kpx, score))
        return dets
