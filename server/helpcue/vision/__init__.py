"""Vision stage: camera frames → face, 468-point mesh, iris → head pose and gaze angles.

Models are MediaPipe's face detector, face mesh and iris networks converted to ONNX by
the export step (``helpcue_export.mediapipe_models``) and run by onnxruntime.
"""

from __future__ import annotations

from helpcue.vision.config import CameraIntrinsics, VisionConfig
from helpcue.vision.decode import decode_image_bytes, decode_raw_frame
from helpcue.vision.pipeline import FaceGazePipeline, FrameGaze

__all__ = [
    "CameraIntrinsics",
    "FaceGazePipeline",
    "FrameGaze",
    "VisionConfig",
    "decode_image_bytes",
    "decode_raw_frame",
]
