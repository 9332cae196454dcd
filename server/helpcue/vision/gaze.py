"""Gaze from the iris centre and an eyeball sphere fixed in the head frame.

Each eyeball is a sphere of radius ``eyeball_radius_mm`` whose centre sits
``eyeball_depth_mm`` behind the midpoint of the eye's corners on the canonical face.
With the head pose it is placed in the camera frame; the camera ray through the iris
centre's pixel hits the sphere's near side at the 3-D iris; the gaze is the unit vector
from the eyeball centre through it. The two eyes' vectors are averaged (then
normalised), and the angles follow OpenFace 2.0::

    gaze_angle_x = atan2(g.x, -g.z)   > 0 toward the image's right
    gaze_angle_y = atan2(g.y, -g.z)   > 0 down

A face looking into the camera with the iris centred has ``g ≈ (0, 0, -1)``.
"""

from __future__ import annotations

import math

import numpy as np

from helpcue.vision.head_pose import HeadPose
from helpcue.vision.iris import EYE_CORNERS

__all__ = ["EyeModel", "eye_openness", "gaze_angles"]

#: Upper and lower lid mesh points of each eye (same order as ``EYE_CORNERS``).
_LIDS: tuple[tuple[int, int], tuple[int, int]] = ((159, 145), (386, 374))


class EyeModel:
    """Eyeball centres in the head frame, and the ray–sphere gaze for one face."""

    def __init__(self, canonical_mm: np.ndarray, *, radius_mm: float, depth_mm: float) -> None:
        self.radius_mm = radius_mm
        centres = np.array(
            [(canonical_mm[a] + canonical_mm[b]) / 2.0 + np.array([0.0, 0.0, depth_mm]) for a, b in EYE_CORNERS]
        )
        # Mirror-symmetric about the face's midline (x = 0), so a mirrored face gives a mirrored gaze.
        mirror = np.array([-1.0, 1.0, 1.0])
        sym = (centres[0] + centres[1] * mirror) / 2.0
        self.centres_head_mm = np.stack([sym, sym * mirror])

    def gaze_vectors(self, pose: HeadPose, iris_px: np.ndarray, camera_matrix: np.ndarray) -> np.ndarray:
        """Unit gaze vectors ``(2, 3)`` in the camera frame for iris centres ``(2, 2)``.

        Both eyes at once; the camera ray of pixel (u, v) is ``K⁻¹ (u, v, 1)``, written out
        for the upper-triangular pinhole matrix (fx, skew, cx / fy, cy).
        """
        k = camera_matrix
        centres = self.centres_head_mm @ pose.rotation.T + pose.translation_mm
        y = (iris_px[:, 1] - k[1, 2]) / k[1, 1]
        x = (iris_px[:, 0] - k[0, 2] - k[0, 1] * y) / k[0, 0]
        rays = np.stack([x, y, np.ones_like(x)], axis=1)
        rays /= np.sqrt((rays * rays).sum(axis=1))[:, None]
        b = (rays * centres).sum(axis=1)
        disc = b * b - ((centres * centres).sum(axis=1) - self.radius_mm**2)
        # A ray that misses (noise at extreme angles) takes the sphere's nearest point.
        dist = np.where(disc > 0.0, b - np.sqrt(np.maximum(disc, 0.0)), b)
        v = dist[:, None] * rays - centres
        return np.asarray(v / np.maximum(np.sqrt((v * v).sum(axis=1)), 1e-9)[:, None])


def gaze_angles(vectors: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Mean unit gaze vector of both eyes and its OpenFace angles (x, y), radians."""
    g = vectors.mean(axis=0)
    g /= max(float(np.linalg.norm(g)), 1e-9)
    return g, math.atan2(float(g[0]), float(-g[2])), math.atan2(float(g[1]), float(-g[2]))


def eye_openness(points_px: np.ndarray) -> tuple[float, float]:
    """Lid gap over corner distance per eye (about 0.3 open, under 0.1 closed)."""
    out = []
    p = points_px
    for (a, b), (up, low) in zip(EYE_CORNERS, _LIDS, strict=True):
        width = math.hypot(float(p[a, 0] - p[b, 0]), float(p[a, 1] - p[b, 1]))
        gap = math.hypot(float(p[up, 0] - p[low, 0]), float(p[up, 1] - p[low, 1]))
        out.append(gap / width if width > 1e-6 else 0.0)
    return out[0], out[1]
