"""Iris landmarks for both eyes in one batched model call.

``iris_landmark.onnx`` takes 64×64 RGB eye crops scaled to [0, 1] (batch of any size)
and returns 5 iris points (centre first) per crop, in crop pixels (the export drops
MediaPipe's 71-point eye contour head, which helpcue does not use: lids come from the
mesh). The model is trained on one eye side; the other eye's crop is mirrored
and its points mirrored back (as MediaPipe does). Eye crops are squares 2.3× the
corner-to-corner distance, rotated so the corners are level.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from helpcue.errors import BundleError
from helpcue.vision.roi import Roi, bgr_to_rgb_float, roi_from_points
from helpcue.vision.runtime import BoundRun, perception_session

__all__ = ["EYE_CORNERS", "EyeResult", "IrisModel", "crop_eyes", "eye_rois"]

INPUT_PX = 64
#: The iris model's one output (as named in MediaPipe's TFLite file).
OUTPUT = "output_iris"
ROI_SCALE = 2.3
#: Mesh indices of the eye corners, (image-left corner, image-right corner), for the eye
#: on the image's left (the subject's right eye) and the eye on the image's right.
EYE_CORNERS: tuple[tuple[int, int], tuple[int, int]] = ((33, 133), (362, 263))
#: Whether each eye's crop is mirrored before inference.
_FLIP = (False, True)


@dataclass(frozen=True, slots=True)
class EyeResult:
    """Iris centre ``(2,)`` and iris radius in image pixels."""

    iris_centre: np.ndarray
    iris_radius_px: float


def eye_rois(mesh_points: np.ndarray) -> list[Roi]:
    """The two eye crops (image-left eye first) from the mesh's eye corners."""
    return [roi_from_points(mesh_points[[a, b], :2], 0, 1, ROI_SCALE) for a, b in EYE_CORNERS]


class IrisModel:
    """Runs the iris model on both eyes of one face in one call."""

    def __init__(self, model_path: Path, *, intra_op_threads: int = 1, inter_op_threads: int = 1) -> None:
        self._session: Any = perception_session(model_path, intra_op_threads=intra_op_threads,
                                                inter_op_threads=inter_op_threads)
        self._input = self._session.get_inputs()[0].name
        outputs = [o.name for o in self._session.get_outputs()]
        if outputs != [OUTPUT]:
            raise BundleError(f"{model_path.name}: expected the single output {OUTPUT!r}, got {outputs}; "
                              "re-run the export step (scripts/setup)", field="vision.models_dir")
        # Per-instance buffers for the two eyes, reused every frame (crop_buffer: the eye crops
        # of crop_eyes, for a caller that keeps none of its own).
        self.crop_buffer = np.empty((len(_FLIP), INPUT_PX, INPUT_PX, 3), np.uint8)
        self._x = np.empty((len(_FLIP), INPUT_PX, INPUT_PX, 3), np.float32)
        self._bound = BoundRun(self._session, self._x, model_path.name)

    def run_crops(self, crops_bgr: np.ndarray) -> np.ndarray:
        """Raw iris points ``(N, 5, 3)`` (crop pixels) for crops ``(N, 64, 64, 3)`` BGR.

        All crops go through the model in one batched call.
        """
        n = crops_bgr.shape[0]
        bound = n == self._x.shape[0]
        x = self._x if bound else np.empty((n, INPUT_PX, INPUT_PX, 3), np.float32)
        for k in range(n):
            bgr_to_rgb_float(crops_bgr[k], x[k], scale=255.0)
        (iris,) = self._bound.run() if bound else self._session.run(None, {self._input: x})
        return np.asarray(iris.reshape(n, 5, 3), dtype=np.float64)

    def run(self, frame_bgr: np.ndarray, mesh_points: np.ndarray) -> list[EyeResult]:
        rois = crop_eyes(frame_bgr, mesh_points, self.crop_buffer)
        iris = self.run_crops(self.crop_buffer)
        out = []
        for k, (roi, flip) in enumerate(zip(rois, _FLIP, strict=True)):
            img = roi.crop_to_image(iris[k, :, :2], INPUT_PX, flip=flip)
            d = img[1:] - img[0]
            radius = float(np.sqrt((d * d).sum(axis=1)).mean())
            out.append(EyeResult(img[0], radius))
        return out

    def centres(self, crops_bgr: np.ndarray, rois: list[Roi]) -> np.ndarray:
        """Iris centres ``(2, 2)`` in image pixels from the crops and ROIs of
        :func:`crop_eyes` (the centres :meth:`run` gives, without the radii)."""
        iris = self.run_crops(crops_bgr)
        return np.stack([roi.crop_to_image(iris[k, :, :2], INPUT_PX, flip=flip)[0]
                         for k, (roi, flip) in enumerate(zip(rois, _FLIP, strict=True))])


def crop_eyes(frame_bgr: np.ndarray, mesh_points: np.ndarray, out: np.ndarray) -> list[Roi]:
    """The two eye crops of :func:`eye_rois` written into ``out`` ``(2, 64, 64, 3)`` uint8
    (the second mirrored, as the model wants); returns the ROIs."""
    rois = eye_rois(mesh_points)
    for k, (roi, flip) in enumerate(zip(rois, _FLIP, strict=True)):
        roi.crop(frame_bgr, INPUT_PX, flip=flip, out=out[k])
    return rois
