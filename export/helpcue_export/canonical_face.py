"""The canonical face: 468 mesh points in millimetres in a head-fixed frame.

MediaPipe's wheel carries no canonical face geometry, so the export step measures one:
the converted mesh model is run on a frontal photograph (``tests/data/vision/
pyfeat_single_face.jpg``, MIT, py-feat) inside an eye-levelled crop, which fixes roll.
The points are then

1. centred on their mean;
2. made left-right symmetric: each point is averaged with the mirror image of its
   mirror partner (one-to-one assignment to the reflection), which removes yaw;
3. levelled in pitch so that forehead (10) and chin (152) have equal depth;
4. scaled so that the outer eye corners (33, 263) are 90 mm apart (adult biocular
   breadth).

Frame: x toward the image's right (the subject's left), y down, z away from the camera,
so a face looking straight into the camera has rotation identity (OpenCV camera axes).
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["REFERENCE_IMAGE", "build_canonical_face", "symmetrize"]

log = logging.getLogger(__name__)

REFERENCE_IMAGE = Path(__file__).resolve().parents[2] / "tests" / "data" / "vision" / "pyfeat_single_face.jpg"
EYE_CORNER_DISTANCE_MM = 90.0


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rotation R minimising |src @ R.T - dst| (both centred)."""
    u, _, vt = np.linalg.svd(dst.T @ src)
    d = np.sign(np.linalg.det(u @ vt))
    return np.asarray(u @ np.diag([1.0, 1.0, d]) @ vt)


def symmetrize(points: np.ndarray, iterations: int = 10) -> np.ndarray:
    """Rotate the face to its mirror-symmetric pose and average it with its mirror image.

    Each point's partner is its reflection's (x → -x) match in a one-to-one assignment; the face is
    rotated (Kabsch) onto its symmetrised self and re-paired until the pairing settles.
    """
    flip = np.array([-1.0, 1.0, 1.0])
    p = points - points.mean(axis=0)
    sym = p
    for _ in range(iterations):
        mirrored = p * flip
        d = np.linalg.norm(p[:, None, :] - mirrored[None, :, :], axis=2)
        # One-to-one pairing (the cost is symmetric, so the pairing is its own inverse).
        _, partner = linear_sum_assignment(d)
        sym = (p + mirrored[partner]) / 2.0
        sym -= sym.mean(axis=0)
        p = p @ _kabsch(p, sym).T
    return np.asarray(sym)


def _level_pitch(p: np.ndarray, top: int = 10, bottom: int = 152) -> np.ndarray:
    v = p[bottom] - p[top]
    angle = np.arctan2(v[2], v[1])  # rotate about x so that v has no z component
    c, s = np.cos(angle), np.sin(angle)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    return np.asarray(p @ rx.T)


def build_canonical_face(models_dir: Path, out_path: Path, image_path: Path = REFERENCE_IMAGE) -> np.ndarray:
    """Measure the canonical face with the converted models and save it to ``out_path`` (.npz)."""
    from helpcue.vision.detector import FaceDetector
    from helpcue.vision.mesh import INPUT_PX, FaceMesh, face_roi_from_detection, face_roi_from_mesh

    image = cv2.imread(str(image_path))
    if image is None:
        raise RuntimeError(f"cannot read the reference face image {image_path}")
    dets = FaceDetector(models_dir / "face_detection_short_range.onnx").detect(image)
    if not dets:
        raise RuntimeError(f"no face found in the reference image {image_path}")
    mesh = FaceMesh(models_dir / "face_landmark.onnx")
    roi = face_roi_from_detection(max(dets, key=lambda d: d.area))
    # Two passes: the second crop is levelled on the mesh's own eye corners.
    first = mesh.run(image, roi)
    roi = face_roi_from_mesh(first.points)
    pts, presence = mesh.run_crop(roi.crop(image, INPUT_PX))
    if presence < 0.9:
        raise RuntimeError(f"mesh presence {presence:.2f} on the reference image is too low")
    p = _level_pitch(symmetrize(pts))
    p *= EYE_CORNER_DISTANCE_MM / float(np.linalg.norm(p[263] - p[33]))
    p = p - p.mean(axis=0)
    tmp = out_path.with_suffix(".tmp.npz")
    np.savez(tmp, points_mm=p.astype(np.float64), source=np.array(image_path.name))
    tmp.replace(out_path)
    log.info("canonical face from %s: %d points, face height %.0f mm", image_path.name, len(p),
             float(np.linalg.norm(p[152] - p[10])))
    return np.asarray(p)
