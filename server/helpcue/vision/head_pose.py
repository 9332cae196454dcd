"""Head pose by ``cv2.solvePnP`` of the mesh against the canonical face.

The canonical face (``canonical_face.npz``, built by the export step) is in millimetres
in a head frame with OpenCV camera axes (x image-right, y down, z away from the camera),
so a face looking straight into the camera has rotation identity. Only the rigid upper
face (points above the mouth) enters the fit, so talking and laughing move the pose
little. Angles follow OpenFace: ``R = Rx(pitch) · Ry(yaw) · Rz(roll)``, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from helpcue.errors import BundleError

__all__ = ["HeadPose", "HeadPoseSolver", "euler_from_matrix", "load_canonical_face"]

#: Canonical points with y (mm, down) above this enter the fit: forehead, eyes, nose.
RIGID_MAX_Y_MM = 30.0


def load_canonical_face(path: Path) -> np.ndarray:
    """The canonical face ``(468, 3)`` in mm; a :class:`BundleError` when missing or malformed."""
    try:
        with np.load(path) as data:
            pts = np.asarray(data["points_mm"], dtype=np.float64)
    except (OSError, KeyError, ValueError) as exc:
        raise BundleError(f"cannot read canonical face {path}: {exc}", field="vision.models_dir") from exc
    if pts.shape != (468, 3) or not np.isfinite(pts).all():
        raise BundleError(f"canonical face {path} has shape {pts.shape}, expected (468, 3)", field="vision.models_dir")
    return pts


def euler_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """(pitch, yaw, roll) of ``R = Rx(pitch) · Ry(yaw) · Rz(roll)``."""
    yaw = math.asin(max(-1.0, min(1.0, float(r[0, 2]))))
    pitch = math.atan2(-float(r[1, 2]), float(r[2, 2]))
    roll = math.atan2(-float(r[0, 1]), float(r[0, 0]))
    return pitch, yaw, roll


@dataclass(frozen=True, slots=True)
class HeadPose:
    """Rotation head → camera ``(3, 3)``, translation in mm ``(3,)``, Euler angles (rad)."""

    rotation: np.ndarray
    translation_mm: np.ndarray
    pitch_rad: float
    yaw_rad: float
    roll_rad: float


class HeadPoseSolver:
    """Fits the canonical face to 2-D mesh points; reuses the last pose as a start."""

    def __init__(self, canonical_mm: np.ndarray) -> None:
        self.canonical_mm = canonical_mm
        self._rigid = np.nonzero(canonical_mm[:, 1] < RIGID_MAX_Y_MM)[0]
        self._object = np.ascontiguousarray(canonical_mm[self._rigid])
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        self._last = None

    def solve(self, points_px: np.ndarray, camera_matrix: np.ndarray) -> HeadPose:
        img = np.ascontiguousarray(points_px[self._rigid, :2], dtype=np.float64)
        if self._last is None:
            ok, rvec, tvec = cv2.solvePnP(self._object, img, camera_matrix, None, flags=cv2.SOLVEPNP_SQPNP)
        else:
            rvec, tvec = self._last[0].copy(), self._last[1].copy()
            ok, rvec, tvec = cv2.solvePnP(self._object, img, camera_matrix, None, rvec, tvec,
                                          useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok or tvec[2, 0] <= 0:
            ok, rvec, tvec = cv2.solvePnP(self._object, img, camera_matrix, None, flags=cv2.SOLVEPNP_SQPNP)
        self._last = (rvec, tvec)
        rot, _ = cv2.Rodrigues(rvec)
        pitch, yaw, roll = euler_from_matrix(rot)
        return HeadPose(rot, tvec.reshape(3), pitch, yaw, roll)
