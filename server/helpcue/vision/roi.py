"""Rotated square regions of interest and the crops they define.

A :class:`Roi` is a rectangle of ``width × height`` pixels centred at ``(cx, cy)`` whose
x axis points along ``angle_rad`` in image coordinates (y down; a positive angle turns
the x axis toward image down, i.e. clockwise on screen). Crops are taken with one
``cv2.warpAffine``; points found in a crop map back with :meth:`Roi.crop_to_image`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Roi", "bgr_to_rgb_float", "roi_from_points"]


@dataclass(frozen=True, slots=True)
class Roi:
    cx: float
    cy: float
    width: float
    height: float
    angle_rad: float

    def crop_matrix(self, size_px: int) -> np.ndarray:
        """2×3 affine matrix from continuous crop coordinates to image pixel coordinates.

        Crop coordinates are continuous (the crop spans [0, size_px], pixel ``u`` covers
        [u, u+1], as the models' outputs are); image coordinates are OpenCV's (pixel
        ``i`` is centred on ``i``).
        """
        return np.array(self._affine(size_px, flip=False, centre_offset=0.0))

    def _affine(self, size_px: int, *, flip: bool, centre_offset: float) -> list[list[float]]:
        """:meth:`crop_matrix` as nested floats, optionally mirrored and shifted by ``centre_offset``.

        With ``flip`` the crop x is mirrored first (x → size_px - x); ``centre_offset``
        is added to both crop coordinates before the map (0.5 samples pixel centres).
        Plain float arithmetic: this runs several times per frame on 2×3 matrices.
        """
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        sx, sy = self.width / size_px, self.height / size_px
        a00, a01, a10, a11 = c * sx, -s * sy, s * sx, c * sy
        half = size_px / 2.0
        t0 = self.cx - (a00 * half + a01 * half)
        t1 = self.cy - (a10 * half + a11 * half)
        if flip:  # compose with u -> size_px - u
            t0, t1 = t0 + a00 * size_px, t1 + a10 * size_px
            a00, a10 = -a00, -a10
        t0 += (a00 + a01) * centre_offset
        t1 += (a10 + a11) * centre_offset
        return [[a00, a01, t0], [a10, a11, t1]]

    def crop(self, image: np.ndarray, size_px: int, *, flip: bool = False, out: np.ndarray | None = None) -> np.ndarray:
        """The ROI resampled to ``size_px × size_px`` (bilinear, black outside the image).

        With ``flip`` the crop is mirrored left-right (continuous x → size_px - x).
        ``out`` (``(size_px, size_px, 3)`` uint8, C-contiguous) receives the crop
        in place of a new array.
        """
        # Crop pixel u is sampled at its centre, continuous u + 0.5.
        m = np.array(self._affine(size_px, flip=flip, centre_offset=0.5))
        return cv2.warpAffine(image, m, (size_px, size_px), dst=out,
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))

    def crop_to_image(self, pts: np.ndarray, size_px: int, *, flip: bool = False) -> np.ndarray:
        """Map crop points ``(N, >=2)`` to image pixels; a z column is scaled like x."""
        out = np.array(pts, dtype=np.float64, copy=True)
        xy = out[:, :2].copy()
        if flip:
            xy[:, 0] = size_px - xy[:, 0]
        m = self.crop_matrix(size_px)
        out[:, :2] = xy @ m[:, :2].T + m[:, 2]
        if out.shape[1] > 2:
            out[:, 2] *= self.width / size_px
        return out


def bgr_to_rgb_float(src_bgr: np.ndarray, out: np.ndarray, *, scale: float, offset: float = 0.0) -> np.ndarray:
    """Write ``rgb(src_bgr) / scale + offset`` as float32 into ``out`` (same shape) and return it.

    Bit-identical to ``src[..., ::-1].astype(np.float32) / scale + offset``, but an order
    of magnitude faster: a reversed-stride ``astype`` of a 192×192 crop alone took 0.6 ms.
    """
    rgb = cv2.cvtColor(src_bgr, cv2.COLOR_BGR2RGB)
    np.divide(rgb, np.float32(scale), out=out)
    if offset:
        np.add(out, np.float32(offset), out=out)
    return out


def roi_from_points(pts_xy: np.ndarray, start: int, end: int, scale: float) -> Roi:
    """Square ROI around ``pts_xy`` rotated so that point ``start`` → ``end`` is horizontal.

    The box is the points' bounding box in the rotated frame, made square on its long
    side and enlarged by ``scale``.
    """
    x, y = pts_xy[:, 0], pts_xy[:, 1]
    angle = math.atan2(float(y[end] - y[start]), float(x[end] - x[start]))
    c, s = math.cos(angle), math.sin(angle)
    u = c * x + s * y  # the points in the rotated frame
    v = c * y - s * x
    u0, u1, v0, v1 = float(u.min()), float(u.max()), float(v.min()), float(v.max())
    mu, mv = (u0 + u1) / 2.0, (v0 + v1) / 2.0
    size = max(u1 - u0, v1 - v0) * scale
    return Roi(c * mu - s * mv, s * mu + c * mv, size, size, angle)
