"""Frames in, gaze out: detector/tracker → mesh → iris → head pose → gaze angles.

The mesh and iris step is either the attention mesh alone (iris points from the same
model) or the plain mesh followed by the iris model (``VisionConfig.landmark_model``).

:class:`FaceGazePipeline` holds the onnxruntime sessions and the per-stream tracking
state; use one pipeline per camera stream (it is not thread-safe).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from helpcue.errors import InputError
from helpcue.inputs import GazeSample, check_time
from helpcue.vision.config import VisionConfig
from helpcue.vision.detector import FaceDetector
from helpcue.vision.gaze import EyeModel, eye_openness, gaze_angles
from helpcue.vision.head_pose import HeadPose, HeadPoseSolver, load_canonical_face
from helpcue.vision.iris import IrisModel, crop_eyes
from helpcue.vision.mesh import AttentionFaceMesh, FaceMesh, MeshResult
from helpcue.vision.roi import Roi
from helpcue.vision.runtime import load_manifest
from helpcue.vision.tracker import FaceTracker

__all__ = ["FaceGazePipeline", "FrameGaze", "TrackedFace"]


@dataclass(frozen=True, slots=True)
class FrameGaze:
    """What the vision stage saw in one frame.

    Angles are radians (OpenFace convention, see :mod:`helpcue.vision.gaze`);
    ``pose_rx/ry/rz`` are pitch, yaw, roll; ``pose_t_mm`` the head's position in the
    camera frame. ``confidence`` is the mesh's face-presence score (0 without a face).
    ``eye_openness`` is the mean lid gap over eye width of both eyes. Without a face
    every geometric field is 0 / empty. ``landmarks_px`` are the 468 mesh points (refined
    by the attention mesh when it runs); ``iris_px`` the two iris centres (image-left eye
    first); ``iris_landmarks_px`` the ten iris points 468–477 of the attention mesh
    (``None`` with the mesh + iris models).
    """

    t_s: float
    face: bool
    confidence: float
    gaze_angle_x: float = 0.0
    gaze_angle_y: float = 0.0
    gaze_vector: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pose_rx: float = 0.0
    pose_ry: float = 0.0
    pose_rz: float = 0.0
    pose_t_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    eye_openness: float = 0.0
    landmarks_px: np.ndarray | None = None
    iris_px: np.ndarray | None = None
    detected: bool = False
    iris_landmarks_px: np.ndarray | None = None

    def to_sample(self) -> GazeSample:
        """The engine's input type for this frame."""
        return GazeSample(
            t_s=self.t_s,
            gaze_angle_x=self.gaze_angle_x,
            gaze_angle_y=self.gaze_angle_y,
            pose_rx=self.pose_rx,
            pose_ry=self.pose_ry,
            pose_rz=self.pose_rz,
            confidence=min(1.0, max(0.0, self.confidence)),
            face=self.face,
        )


@dataclass(frozen=True, slots=True)
class TrackedFace:
    """A frame's face as :meth:`FaceGazePipeline.track` left it for
    :meth:`~FaceGazePipeline.eye_gaze`: the mesh, whether the detector ran, the camera
    matrix, the head pose, the mean eye openness, and (mesh + iris models) the two eye
    crops with their ROIs."""

    t_s: float
    mesh: MeshResult
    detected: bool
    camera_matrix: np.ndarray
    pose: HeadPose
    eye_openness: float
    eye_crops: np.ndarray | None = None
    eye_rois: list[Roi] | None = None


def _check_frame(frame: object) -> np.ndarray:
    if not isinstance(frame, np.ndarray):
        raise InputError(f"expected a numpy array, got {type(frame).__name__}", field="frame")
    if frame.dtype != np.uint8:
        raise InputError(f"expected dtype uint8, got {frame.dtype}", field="frame")
    if frame.ndim == 2:
        frame = np.repeat(frame[:, :, None], 3, axis=2)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise InputError(f"expected shape (H, W, 3) BGR or (H, W) gray, got {frame.shape}", field="frame")
    if frame.shape[0] == 0 or frame.shape[1] == 0:
        raise InputError(f"expected a non-empty frame, got {frame.shape[1]}x{frame.shape[0]}", field="frame")
    return frame


class FaceGazePipeline:
    """One camera stream's face → gaze pipeline (sessions + tracking state)."""

    def __init__(self, config: VisionConfig | None = None) -> None:
        self.config = config = config or VisionConfig()
        d = config.models_dir
        self.manifest = load_manifest(d)
        threads = {"intra_op_threads": config.intra_op_threads, "inter_op_threads": config.inter_op_threads}
        detector = FaceDetector(d / "face_detection_short_range.onnx", min_score=config.min_detection_score,
                                **threads)
        self.iris: IrisModel | None = None
        mesh: FaceMesh
        if config.landmark_model == "attention":
            mesh = AttentionFaceMesh(d / "face_landmark_with_attention.onnx", **threads)
        else:
            mesh = FaceMesh(d / "face_landmark.onnx", **threads)
            self.iris = IrisModel(d / "iris_landmark.onnx", **threads)
        self.tracker = FaceTracker(detector, mesh, config)
        canonical = load_canonical_face(d / "canonical_face.npz")
        self.head_pose = HeadPoseSolver(canonical)
        self.eyes = EyeModel(canonical, radius_mm=config.eyeball_radius_mm, depth_mm=config.eyeball_depth_mm)

    def reset(self) -> None:
        """Start over as on a new stream (the next frame runs the detector)."""
        self.tracker.reset()
        self.head_pose.reset()

    def process(self, frame_bgr: np.ndarray, t_s: float) -> FrameGaze:
        """Gaze for one BGR (or gray) uint8 frame captured at ``t_s`` seconds."""
        face = self.track(frame_bgr, t_s)
        if isinstance(face, FrameGaze):
            return face
        return self.settle(face, self.eye_gaze(face))

    # The frame path in two halves, so that a scorer can run the second on another
    # thread while the first goes on to the next frame (helpcue.scoring.vision_overlap):
    # track() holds all the state (the tracker, the last head pose); eye_gaze() is a pure
    # function of what track() returned; settle() applies the one rule that feeds back,
    # a non-finite gaze resetting the state. process() is the three in a row.

    def track(self, frame_bgr: np.ndarray, t_s: float, *, eye_crops: np.ndarray | None = None
              ) -> FrameGaze | TrackedFace:
        """The stateful half: the face followed, its head pose, the eye crops for the iris
        model. A frame without a usable face is finished here (a :class:`FrameGaze`);
        otherwise :meth:`eye_gaze` and :meth:`settle` finish it. ``eye_crops``
        (``(2, 64, 64, 3)`` uint8) receives the crops (default: a buffer of the pipeline's,
        overwritten by the next call)."""
        t = check_time(t_s, "frame.t_s")
        frame = _check_frame(frame_bgr)
        tr = self.tracker.update(frame)
        mesh = tr.mesh
        if mesh is None or mesh.presence < self.config.min_presence_score:
            self.head_pose.reset()
            conf = 0.0 if mesh is None else mesh.presence
            return FrameGaze(t_s=t, face=False, confidence=conf, detected=tr.detected)
        h, w = frame.shape[:2]
        k = self.config.camera.matrix(w, h)
        try:
            pose = self.head_pose.solve(mesh.points, k)
        except cv2.error:  # the solver asserts on degenerate points (a face a few pixels wide)
            self.reset()
            return FrameGaze(t_s=t, face=False, confidence=0.0, detected=tr.detected)
        if not all(math.isfinite(v) for v in (pose.pitch_rad, pose.yaw_rad, pose.roll_rad)):
            self.reset()
            return FrameGaze(t_s=t, face=False, confidence=0.0, detected=tr.detected)
        rois = None
        if mesh.iris is None:
            assert self.iris is not None  # mesh + iris models
            eye_crops = self.iris.crop_buffer if eye_crops is None else eye_crops
            rois = crop_eyes(frame, mesh.points, eye_crops)
        o_a, o_b = eye_openness(mesh.points)
        return TrackedFace(t, mesh, tr.detected, k, pose, (o_a + o_b) / 2.0, eye_crops, rois)

    def eye_gaze(self, face: TrackedFace) -> tuple[np.ndarray, np.ndarray, float, float]:
        """The pure half: iris centres ``(2, 2)`` (px), the unit gaze vector and its angles
        (rad) for a face :meth:`track` followed. Uses only the iris model's own buffers, so
        it may run on another thread than :meth:`track`, one call at a time."""
        if face.mesh.iris is not None:
            iris_px = face.mesh.iris[[0, 5], :2]
        else:
            assert self.iris is not None and face.eye_crops is not None and face.eye_rois is not None
            iris_px = self.iris.centres(face.eye_crops, face.eye_rois)
        g, ax, ay = gaze_angles(self.eyes.gaze_vectors(face.pose, iris_px, face.camera_matrix))
        return iris_px, g, ax, ay

    def settle(self, face: TrackedFace, gaze: tuple[np.ndarray, np.ndarray, float, float]) -> FrameGaze:
        """The frame's :class:`FrameGaze` from both halves. A gaze that is not finite gives
        no face and resets the state, as a failed head pose does in :meth:`track`."""
        iris_px, g, ax, ay = gaze
        mesh, pose, t = face.mesh, face.pose, face.t_s
        if not (math.isfinite(ax) and math.isfinite(ay)):
            self.reset()
            return FrameGaze(t_s=t, face=False, confidence=0.0, detected=face.detected)
        return FrameGaze(
            t_s=t,
            face=True,
            confidence=mesh.presence,
            gaze_angle_x=ax,
            gaze_angle_y=ay,
            gaze_vector=(float(g[0]), float(g[1]), float(g[2])),
            pose_rx=pose.pitch_rad,
            pose_ry=pose.yaw_rad,
            pose_rz=pose.roll_rad,
            pose_t_mm=(float(pose.translation_mm[0]), float(pose.translation_mm[1]), float(pose.translation_mm[2])),
            eye_openness=face.eye_openness,
            landmarks_px=mesh.points,
            iris_px=iris_px,
            detected=face.detected,
            iris_landmarks_px=mesh.iris,
        )
