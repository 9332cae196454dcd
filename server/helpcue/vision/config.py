"""Options of the vision stage: camera intrinsics, model folder, thresholds, threads.

Everything is a frozen keyword-only dataclass built once by the caller and passed down.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from helpcue.errors import InputError, ParameterError

__all__ = ["MAX_FOCAL_PER_SIDE", "MAX_FOCAL_PX", "MAX_PRINCIPAL_PX", "CameraIntrinsics", "VisionConfig",
           "default_models_dir"]

#: Largest focal length accepted (px); the smallest is 1 px.
MAX_FOCAL_PX = 100_000.0
#: Largest principal point coordinate (px): the largest frame side (helpcue.vision.decode).
MAX_PRINCIPAL_PX = 8192.0
#: Largest focal length per pixel of a frame's longer side (a field of view of 3.6°):
#: longer ones leave the face's points too close together for the pose solver.
MAX_FOCAL_PER_SIDE = 16.0

_REPO_ROOT = Path(__file__).resolve().parents[3]


def default_models_dir() -> Path:
    """``models/perception/`` at the repository root, where the export step writes."""
    return _REPO_ROOT / "models" / "perception"


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels of the frames as they are passed in.

    ``None`` fields take the documented default for a frame of width ``W`` and height
    ``H``: focal length ``fx = fy = W`` (a ~53° horizontal field of view, typical of a
    webcam or a robot's head camera) and the principal point at the image centre
    ``(W / 2, H / 2)``. Lens distortion is taken as zero.
    """

    fx_px: float | None = None
    fy_px: float | None = None
    cx_px: float | None = None
    cy_px: float | None = None

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px", "cx_px", "cy_px"):
            v = getattr(self, name)
            focal = name[0] == "f"
            hi = MAX_FOCAL_PX if focal else MAX_PRINCIPAL_PX
            if v is None:
                continue
            low_ok = isinstance(v, (int, float)) and (v >= 1.0 if focal else v > 0.0)
            if isinstance(v, bool) or not low_ok or not v <= hi:
                where = f"[1, {hi:g}]" if focal else f"(0, {hi:g}]"
                raise ParameterError(f"expected pixels in {where}, got {v!r}", field=f"camera.{name}")

    def check_frame(self, width_px: int, height_px: int) -> None:
        """InputError (``camera.fx_px`` / ``camera.fy_px``) when a focal length is more than
        :data:`MAX_FOCAL_PER_SIDE` times the frame's longer side."""
        side = max(width_px, height_px)
        for name in ("fx_px", "fy_px"):
            v = getattr(self, name)
            if v is not None and v > MAX_FOCAL_PER_SIDE * side:
                raise InputError(f"a focal length of {v:g} px is more than {MAX_FOCAL_PER_SIDE:g} times the "
                                 f"frame's longer side ({side} px): intrinsics of another camera or frame size?",
                                 field=f"camera.{name}")

    def matrix(self, width_px: int, height_px: int) -> np.ndarray:
        """The 3×3 camera matrix for a frame of the given size."""
        fx = float(self.fx_px) if self.fx_px is not None else float(width_px)
        fy = float(self.fy_px) if self.fy_px is not None else fx
        cx = float(self.cx_px) if self.cx_px is not None else width_px / 2.0
        cy = float(self.cy_px) if self.cy_px is not None else height_px / 2.0
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


@dataclass(frozen=True, slots=True, kw_only=True)
class VisionConfig:
    """Options of :class:`helpcue.vision.pipeline.FaceGazePipeline`.

    - ``models_dir``: folder with the exported ONNX models and ``canonical_face.npz``.
    - ``intra_op_threads`` / ``inter_op_threads``: onnxruntime threads per session.
    - ``min_detection_score``: face detector score threshold (0..1).
    - ``min_presence_score``: mesh face-presence score below which tracking is lost and
      the next frame re-detects (0..1).
    - ``face_selection``: ``"largest"`` face, or the face ``"nearest"`` to
      ``target_xy_norm`` (normalised image coordinates, 0..1) when several are present.
    - ``eyeball_radius_mm``: radius of the eyeball sphere; ``eyeball_depth_mm``: how far
      behind the midpoint of the eye corners its centre sits, in the head frame.
    - ``landmark_model``: ``"attention"`` runs MediaPipe's attention mesh
      (``face_landmark_with_attention.onnx``: mesh with refined lips, eyes and irises in
      one model, MediaPipe's ``refine_landmarks=True``) and takes the iris centres from
      its points 468 and 473; ``"mesh+iris"`` runs the plain mesh and then the iris model
      on two eye crops.
    """

    models_dir: Path = field(default_factory=default_models_dir)
    camera: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    intra_op_threads: int = 1
    inter_op_threads: int = 1
    min_detection_score: float = 0.5
    min_presence_score: float = 0.5
    face_selection: Literal["largest", "nearest"] = "largest"
    target_xy_norm: tuple[float, float] = (0.5, 0.5)
    eyeball_radius_mm: float = 12.0
    eyeball_depth_mm: float = 9.0
    landmark_model: Literal["attention", "mesh+iris"] = "mesh+iris"

    def __post_init__(self) -> None:
        for name in ("intra_op_threads", "inter_op_threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ParameterError(f"expected an integer >= 1, got {v!r}", field=f"vision.{name}")
        for name in ("min_detection_score", "min_presence_score"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise ParameterError(f"expected a score in [0, 1], got {v!r}", field=f"vision.{name}")
        if self.face_selection not in ("largest", "nearest"):
            raise ParameterError(
                f"expected 'largest' or 'nearest', got {self.face_selection!r}", field="vision.face_selection"
            )
        if len(self.target_xy_norm) != 2 or not all(0.0 <= float(v) <= 1.0 for v in self.target_xy_norm):
            raise ParameterError(
                f"expected two numbers in [0, 1], got {self.target_xy_norm!r}", field="vision.target_xy_norm"
            )
        if self.landmark_model not in ("attention", "mesh+iris"):
            raise ParameterError(
                f"expected 'attention' or 'mesh+iris', got {self.landmark_model!r}", field="vision.landmark_model"
            )
        for name in ("eyeball_radius_mm", "eyeball_depth_mm"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not 0.0 < v < 50.0:
                raise ParameterError(f"expected millimetres in (0, 50), got {v!r}", field=f"vision.{name}")
