"""The attention-mesh variant (``landmark_model="attention"``) of the vision pipeline.

- The converted model against mediapipe's own runtime on identical crops: mediapipe's
  ``InferenceCalculator`` (TFLite with its custom operators) + its
  ``TensorsToFaceLandmarksWithAttention`` subgraph run in the benchmark-only venv
  (``.cache/venv-mediapipe``, which ``scripts/setup`` makes) on the very crops our model gets.
- The pipeline with it: fixture directions, mirror symmetry, roll, tracking.

Measured on the vendored clip: the
attention model's iris points are less mirror-consistent than the dedicated iris model
run on a mirrored eye crop (gaze_angle_x plain vs. mirrored correlation 0.78 vs. 0.97);
mediapipe's own refined output shows the same asymmetry.

Regression goldens, from the code they check: the correlation thresholds below (0.93,
0.7) sit just under what this variant measured when it was converted (0.955, 0.78); they
catch a change, they do not show the variant is right (the default variant is held to
0.95 in ``test_vision_video.py``). ``FIXTURES`` are the directions read off the
pipeline's own overlay of each frame (``tests/data/vision/expected_directions.json``),
so they are goldens of the pipeline too. The independent checks are the point-by-point
match with mediapipe's runtime on the same crops (below), the mirrored frames (a
reversal of the horizontal direction, which no golden fixes) and
``test_vision_directions_mediapipe.py`` (mediapipe's own iris positions on the fixture
frames).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpcue.errors import ParameterError
from helpcue.gaze_analyzer import classify_direction
from helpcue.params import GazeAnalyzerParams
from helpcue.vision import FaceGazePipeline, FrameGaze, VisionConfig
from helpcue.vision.media import iter_media_frames
from helpcue.vision.mesh import INPUT_PX, AttentionFaceMesh, face_roi_from_mesh
from helpcue.vision.refinement import IRIS_CENTRES
from helpcue_export.mediapipe_models import ensure_perception_models

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data" / "vision"
VIDEO = DATA / "pyfeat_WolfgangLanger_Pexels.mp4"
MP_PYTHON = REPO / ".cache" / "venv-mediapipe" / "bin" / "python"

#: Runs mediapipe's attention-mesh inference + landmark refinement on 192×192 RGB crops.
MP_CROP_SCRIPT = r'''
import os, sys, numpy as np, mediapipe as mp
from google.protobuf import text_format
from mediapipe.calculators.tflite import tflite_custom_op_resolver_calculator_pb2  # noqa: F401
from mediapipe.framework import calculator_pb2
from mediapipe.python import packet_creator, packet_getter
MODEL = os.path.join(os.path.dirname(mp.__file__), "modules/face_landmark/face_landmark_with_attention.tflite")
GRAPH = """
input_stream: "image"
output_stream: "landmarks"
node { calculator: "ImageToTensorCalculator" input_stream: "IMAGE:image" output_stream: "TENSORS:input"
  options { [mediapipe.ImageToTensorCalculatorOptions.ext] { output_tensor_width: 192 output_tensor_height: 192
    keep_aspect_ratio: false output_tensor_float_range { min: 0.0 max: 1.0 } } } }
node { calculator: "TfLiteCustomOpResolverCalculator" output_side_packet: "OP_RESOLVER:op_resolver"
  options { [mediapipe.TfLiteCustomOpResolverCalculatorOptions.ext] { use_gpu: false } } }
node { calculator: "InferenceCalculator" input_side_packet: "OP_RESOLVER:op_resolver"
  input_stream: "TENSORS:input" output_stream: "TENSORS:output"
  options { [mediapipe.InferenceCalculatorOptions.ext] { model_path: "MODEL" delegate { xnnpack {} } } } }
node { calculator: "SplitTensorVectorCalculator" input_stream: "output" output_stream: "landmark_tensors"
  output_stream: "flag_tensor"
  options { [mediapipe.SplitVectorCalculatorOptions.ext] { ranges { begin: 0 end: 6 } ranges { begin: 6 end: 7 } } } }
node { calculator: "TensorsToFaceLandmarksWithAttention" input_stream: "TENSORS:landmark_tensors"
  output_stream: "LANDMARKS:landmarks" }
""".replace("MODEL", MODEL)
crops = np.load(sys.argv[1])["crops"]
graph = mp.CalculatorGraph(graph_config=text_format.Parse(GRAPH, calculator_pb2.CalculatorGraphConfig()))
out = []
graph.observe_output_stream("landmarks", lambda s, p: out.append(
    [[q.x * 192, q.y * 192, q.z * 192] for q in packet_getter.get_proto(p).landmark]))
graph.start_run()
for k, c in enumerate(crops):
    frame = packet_creator.create_image_frame(image_format=mp.ImageFormat.SRGB, data=np.ascontiguousarray(c))
    graph.add_packet_to_input_stream("image", frame.at(k))
graph.close()
np.save(sys.argv[2], np.array(out))
'''


@pytest.fixture(scope="module")
def pipeline() -> FaceGazePipeline:
    ensure_perception_models()
    return FaceGazePipeline(VisionConfig(landmark_model="attention"))


@pytest.fixture(scope="module")
def frames() -> list[tuple[float, np.ndarray]]:
    return list(iter_media_frames(VIDEO))


def _run(pipe: FaceGazePipeline, frames: list[tuple[float, np.ndarray]]) -> list[FrameGaze]:
    pipe.reset()
    return [pipe.process(f, t) for t, f in frames]


def test_unknown_landmark_model_is_refused() -> None:
    with pytest.raises(ParameterError) as err:
        VisionConfig(landmark_model="iris-only")  # type: ignore[arg-type]
    assert err.value.field == "vision.landmark_model"


def test_478_points_match_mediapipe_on_the_same_crops(pipeline: FaceGazePipeline, tmp_path: Path) -> None:
    assert MP_PYTHON.exists(), f"{MP_PYTHON} missing: scripts/setup makes mediapipe's venv"
    mesh = pipeline.tracker.mesh
    assert isinstance(mesh, AttentionFaceMesh)
    crops = []
    for name in ("pyfeat_single_face.jpg", "pexels_frame024.png", "pexels_frame144.png", "pexels_frame312.png",
                 "pyfeat_multi_face.jpg"):
        img = cv2.imread(str(DATA / name))
        assert img is not None
        pipeline.reset()
        r = pipeline.process(img, 0.0)
        assert r.face and r.landmarks_px is not None
        crops.append(face_roi_from_mesh(r.landmarks_px).crop(img, INPUT_PX))
    np.savez(tmp_path / "crops.npz", crops=np.stack([c[:, :, ::-1] for c in crops]))
    env = dict(os.environ, GLOG_minloglevel="3", TF_CPP_MIN_LOG_LEVEL="3")
    subprocess.run([str(MP_PYTHON), "-c", MP_CROP_SCRIPT, str(tmp_path / "crops.npz"), str(tmp_path / "mp.npy")],
                   check=True, capture_output=True, env=env, timeout=300)
    ref = np.load(tmp_path / "mp.npy")
    assert ref.shape == (len(crops), 478, 3)
    for k, crop in enumerate(crops):
        pts, presence = mesh.run_crop(crop)
        assert presence > 0.9
        assert np.abs(pts[:, :2] - ref[k, :, :2]).max() < 5e-3  # crop pixels of the 192 input (measured 2e-4)
        assert np.abs(pts[:, 2] - ref[k, :, 2]).max() < 5e-3


FIXTURES = [("pexels_frame024.png", "DownRight"), ("pexels_frame144.png", "Right"), ("pexels_frame312.png", "Up")]


@pytest.mark.parametrize(("file", "direction"), FIXTURES)
def test_fixture_frames_get_their_directions(pipeline: FaceGazePipeline, file: str, direction: str) -> None:
    img = cv2.imread(str(DATA / file))
    assert img is not None
    pipeline.reset()
    r = pipeline.process(img, 0.0)
    assert r.face and r.confidence > 0.9
    assert r.iris_landmarks_px is not None and r.iris_px is not None
    assert r.iris_landmarks_px.shape == (10, 3)
    assert np.array_equal(r.iris_px, r.iris_landmarks_px[[0, 5], :2])
    assert IRIS_CENTRES == (468, 473)
    assert classify_direction(r.gaze_angle_x, r.gaze_angle_y, GazeAnalyzerParams()) == direction
    # The mirrored frame: horizontal gaze reverses, vertical stays (within 8 degrees).
    pipeline.reset()
    m = pipeline.process(img[:, ::-1].copy(), 0.0)
    assert m.face
    assert abs(m.gaze_angle_x + r.gaze_angle_x) < np.radians(8.0)
    assert abs(m.gaze_angle_y - r.gaze_angle_y) < np.radians(8.0)


@pytest.mark.slow
def test_horizontal_flip_negates_gaze_x_and_yaw(pipeline: FaceGazePipeline,
                                                frames: list[tuple[float, np.ndarray]]) -> None:
    plain = _run(pipeline, frames)
    flipped = _run(pipeline, [(t, np.ascontiguousarray(f[:, ::-1])) for t, f in frames])
    both = [(a, b) for a, b in zip(plain, flipped, strict=True) if a.face and b.face]
    assert len(both) >= 0.9 * len(frames)
    gx = np.array([[a.gaze_angle_x, -b.gaze_angle_x] for a, b in both])
    yaw = np.array([[a.pose_ry, -b.pose_ry] for a, b in both])
    assert np.corrcoef(yaw.T)[0, 1] >= 0.93  # measured 0.955
    assert np.corrcoef(gx.T)[0, 1] >= 0.7  # measured 0.78 (the model's iris points, see above)
    assert np.median(np.abs(gx[:, 0] - gx[:, 1])) < np.radians(4.0)


@pytest.mark.slow
def test_in_plane_rotation_shows_in_roll(pipeline: FaceGazePipeline, frames: list[tuple[float, np.ndarray]]) -> None:
    sub = frames[::4]
    base = _run(pipeline, sub)
    for deg in (-20.0, 20.0):
        rotated = []
        for t, f in sub:
            h, w = f.shape[:2]
            rotated.append((t, cv2.warpAffine(f, cv2.getRotationMatrix2D((w / 2, h / 2), deg, 1.0), (w, h))))
        rot = _run(pipeline, rotated)
        d = [r.pose_rz - b.pose_rz for b, r in zip(base, rot, strict=True) if b.face and r.face]
        assert len(d) >= 0.8 * len(sub)
        assert abs(float(np.median(d)) - np.radians(-deg)) < np.radians(4.0), np.degrees(np.median(d))


def test_video_frames_are_tracked_and_iris_inside_the_eyes(pipeline: FaceGazePipeline,
                                                           frames: list[tuple[float, np.ndarray]]) -> None:
    results = _run(pipeline, frames[:48])
    assert all(r.face for r in results)
    assert sum(r.detected for r in results) <= 2
    assert all(0.0 < r.eye_openness < 0.6 for r in results)
    for r in results:
        assert r.landmarks_px is not None and r.iris_px is not None
        for (a, b), c in zip(((33, 133), (362, 263)), r.iris_px, strict=True):
            lo, hi = sorted((r.landmarks_px[a, 0], r.landmarks_px[b, 0]))
            assert lo < c[0] < hi  # the iris centre lies between its eye's corners
