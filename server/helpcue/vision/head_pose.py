"""Head pose: the canonical face fitted to the mesh by reprojection error.

The first frame of a track (and any frame whose fit fails) is solved from scratch with
``cv2.solvePnP`` (SQPnP, global). Every later frame starts from the previous pose and
takes :data:`GN_STEPS` Gauss–Newton steps on the reprojection error
(:func:`refine_pose`). On the sample video that stays within 0.2° (mean under 0.02°)
of the fit converged from the same start, and takes 0.3 ms where OpenCV's iterative
solver took 0.66 ms.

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

__all__ = ["HeadPose", "HeadPoseSolver", "euler_from_matrix", "load_canonical_face", "refine_pose"]

#: Canonical points with y (mm, down) above this enter the fit: forehead, eyes, nose.
RIGID_MAX_Y_MM = 30.0
#: Gauss–Newton steps per frame from the previous frame's pose.
GN_STEPS = 3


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


def _rotation(w: np.ndarray) -> np.ndarray:
    """The rotation matrix of the axis-angle vector ``w`` (Rodrigues' formula)."""
    th = math.sqrt(float(w @ w))
    x, y, z = (float(v) for v in w)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    if th < 1e-12:
        return np.asarray(np.eye(3) + k)
    k /= th
    return np.asarray(np.eye(3) + math.sin(th) * k + (1.0 - math.cos(th)) * (k @ k))


def refine_pose(object_mm: np.ndarray, image_px: np.ndarray, camera_matrix: np.ndarray, rotation: np.ndarray,
                translation_mm: np.ndarray, steps: int = GN_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` Gauss–Newton steps on the reprojection error from ``(rotation, translation_mm)``.

    Points ``object_mm (N, 3)`` project by the pinhole ``camera_matrix`` (fx, skew, cx /
    fy, cy; no distortion) onto ``image_px (N, 2)``. The rotation is updated on the left,
    ``R ← exp([δω]×) R``, so each step solves one 6×6 system. Returns the new rotation
    and translation; the caller checks that the face stays in front of the camera.
    """
    fx, sk, cx = float(camera_matrix[0, 0]), float(camera_matrix[0, 1]), float(camera_matrix[0, 2])
    fy, cy = float(camera_matrix[1, 1]), float(camera_matrix[1, 2])
    n = object_mm.shape[0]
    jac = np.zeros((2 * n, 6))  # rows: u residuals, then v residuals
    ju, jv = jac[:n], jac[n:]
    res = np.empty(2 * n)
    obj_t = np.ascontiguousarray(object_mm.T)
    r, t = rotation, translation_mm
    for _ in range(steps):
        px, py, pz = r @ obj_t  # rotated points; camera-frame points are these + t
        iz = 1.0 / (pz + t[2])
        xn, yn = (px + t[0]) * iz, (py + t[1]) * iz
        np.subtract(fx * xn + sk * yn + cx, image_px[:, 0], out=res[:n])
        np.subtract(fy * yn + cy, image_px[:, 1], out=res[n:])
        # d(u, v)/dY, then dY/dω_j = e_j × p and dY/dt = I.
        a0, a1, a2 = fx * iz, sk * iz, -(fx * xn + sk * yn) * iz
        b1, b2 = fy * iz, -fy * yn * iz
        ju[:, 0], ju[:, 1], ju[:, 2] = a2 * py - a1 * pz, a0 * pz - a2 * px, a1 * px - a0 * py
        ju[:, 3], ju[:, 4], ju[:, 5] = a0, a1, a2
        jv[:, 0], jv[:, 1], jv[:, 2] = b2 * py - b1 * pz, -b2 * px, b1 * px
        jv[:, 4], jv[:, 5] = b1, b2
        step = np.linalg.solve(jac.T @ jac, -(jac.T @ res))
        r = _rotation(step[:3]) @ r
        t = t + step[3:]
    return r, t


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

    def _global(self, img: np.ndarray, camera_matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, rvec, tvec = cv2.solvePnP(self._object, img, camera_matrix, None, flags=cv2.SOLVEPNP_SQPNP)
        rot, _ = cv2.Rodrigues(rvec)
        return rot, tvec.reshape(3)

    def solve(self, points_px: np.ndarray, camera_matrix: np.ndarray) -> HeadPose:
        img = np.ascontiguousarray(points_px[self._rigid, :2], dtype=np.float64)
        if self._last is None:
            rot, t = self._global(img, camera_matrix)
        else:
            rot, t = refine_pose(self._object, img, camera_matrix, *self._last)
            if not (t[2] > 0.0 and np.isfinite(rot).all() and np.isfinite(t).all()):
                rot, t = self._global(img, camera_matrix)
        self._last = (rot, t)
        pitch, yaw, roll = euler_from_matrix(rot)
        return HeadPose(rot, t, pitch, yaw, roll)
