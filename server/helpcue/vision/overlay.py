"""Draw what the vision stage saw onto a frame, for inspection by eye."""

from __future__ import annotations

import cv2
import numpy as np

from helpcue.vision.pipeline import FrameGaze

__all__ = ["draw_overlay"]


def draw_overlay(frame_bgr: np.ndarray, result: FrameGaze, label: str = "", *, arrow_px: float = 120.0) -> np.ndarray:
    """A copy of the frame with mesh points, iris centres, the gaze arrow and the angles."""
    out = frame_bgr.copy()
    if result.face and result.landmarks_px is not None and result.iris_px is not None:
        for x, y in result.landmarks_px[:, :2]:
            cv2.circle(out, (int(x), int(y)), 1, (0, 200, 0), -1)
        g = np.array(result.gaze_vector)
        for cx, cy in result.iris_px:
            start = (int(cx), int(cy))
            end = (int(cx + arrow_px * g[0]), int(cy + arrow_px * g[1]))
            cv2.circle(out, start, 3, (0, 0, 255), -1)
            cv2.arrowedLine(out, start, end, (0, 0, 255), 2, tipLength=0.2)
        text = (f"gx {np.degrees(result.gaze_angle_x):+.0f} gy {np.degrees(result.gaze_angle_y):+.0f} "
                f"yaw {np.degrees(result.pose_ry):+.0f} pitch {np.degrees(result.pose_rx):+.0f} "
                f"roll {np.degrees(result.pose_rz):+.0f}")
    else:
        text = "no face"
    for i, line in enumerate([f"t={result.t_s:.2f}s {label}", text]):
        cv2.putText(out, line, (8, 20 + 20 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, line, (8, 20 + 20 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return out
