"""The converted ONNX face models against the original TFLite models on real images.

Needs the test-only extra ``tflite-check`` (ai-edge-litert) for the reference runs. The
attention mesh uses MediaPipe custom operators a stock interpreter cannot run; it is
checked in ``test_vision_custom_ops.py`` and ``test_vision_attention.py`` instead.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

# The TFLite reference: the 'tflite-check' extra (ai-edge-litert), which scripts/setup installs.
import ai_edge_litert.interpreter as litert
import cv2
import numpy as np
import pytest
from helpcue.vision.detector import INPUT_PX as DET_PX
from helpcue.vision.iris import INPUT_PX as IRIS_PX
from helpcue.vision.iris import eye_rois
from helpcue.vision.pipeline import FaceGazePipeline
from helpcue.vision.runtime import perception_session
from helpcue_export.mediapipe_models import (
    CUSTOM_OP_MODELS,
    KEPT_OUTPUTS,
    MODELS,
    ensure_perception_models,
    extract_tflite,
)

DATA = Path(__file__).parent / "data" / "vision"
TOL = 1e-3


@pytest.fixture(scope="module")
def models_dir() -> Path:
    return ensure_perception_models()


@pytest.fixture(scope="module")
def tflite_paths() -> dict[str, Path]:
    return extract_tflite()


@pytest.fixture(scope="module")
def real_inputs(models_dir: Path) -> dict[str, np.ndarray]:
    """Real detector, mesh and iris inputs from two photographs and a video frame."""
    pipe = FaceGazePipeline()
    det, mesh, iris = [], [], []
    for name in ("pyfeat_single_face.jpg", "pexels_frame144.png", "pyfeat_multi_face.jpg"):
        img = cv2.imread(str(DATA / name))
        assert img is not None
        scale = DET_PX / max(img.shape[:2])
        small = cv2.resize(img, None, fx=scale, fy=scale)
        canvas = np.zeros((DET_PX, DET_PX, 3), np.uint8)
        canvas[: small.shape[0], : small.shape[1]] = small
        det.append(canvas[:, :, ::-1].astype(np.float32) / 127.5 - 1.0)
        pipe.reset()
        r = pipe.process(img, 0.0)
        assert r.face and r.landmarks_px is not None
        from helpcue.vision.mesh import INPUT_PX, face_roi_from_mesh

        crop = face_roi_from_mesh(r.landmarks_px).crop(img, INPUT_PX)
        mesh.append(crop[:, :, ::-1].astype(np.float32) / 255.0)
        for roi in eye_rois(r.landmarks_px):
            iris.append(roi.crop(img, IRIS_PX)[:, :, ::-1].astype(np.float32) / 255.0)
    return {"face_detection_short_range": np.stack(det), "face_landmark": np.stack(mesh),
            "iris_landmark": np.stack(iris)}


def _tflite_run(path: Path, x: np.ndarray) -> dict[str, np.ndarray]:
    interp: Any = litert.Interpreter(model_path=str(path), num_threads=1)
    interp.allocate_tensors()
    inp = interp.get_input_details()[0]
    interp.set_tensor(inp["index"], x[None])
    interp.invoke()
    return {d["name"]: interp.get_tensor(d["index"]).copy() for d in interp.get_output_details()}


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return np.asarray(1.0 / (1.0 + np.exp(-np.clip(x.astype(np.float64), -100, 100))))


def _max_difference(name: str, got: dict[str, np.ndarray], ref: dict[str, np.ndarray]) -> float:
    """Largest difference in the units the pipeline uses.

    Mesh and iris outputs are crop pixels and compare directly. The detector's raw
    regressions of anchors with no face reach 10^4 (where float32 rounding alone is
    ~10^-3), so it compares scores after the sigmoid, and box/keypoint offsets (pixels
    of the 128 input) only of anchors whose reference score is at least 10^-3.
    """
    if name != "face_detection_short_range":
        return max(float(np.abs(got[n] - ref[n]).max()) for n in ref)
    p_got, p_ref = _sigmoid(got["classificators"][:, 0]), _sigmoid(ref["classificators"][:, 0])
    live = p_ref >= 1e-3
    assert live.any(), "expected at least one anchor on a face"
    box = float(np.abs(got["regressors"][live] - ref["regressors"][live]).max())
    return max(float(np.abs(p_got - p_ref).max()), box)


@pytest.mark.parametrize("name", sorted(set(MODELS) - CUSTOM_OP_MODELS))
def test_onnx_matches_tflite_on_real_images(name: str, models_dir: Path, tflite_paths: dict[str, Path],
                                            real_inputs: dict[str, np.ndarray]) -> None:
    sess = perception_session(models_dir / f"{name}.onnx", intra_op_threads=1, inter_op_threads=1)
    inputs = real_inputs[name]
    # Batched ONNX run (the batch axis is symbolic) against one TFLite run per image.
    onnx_out = dict(zip([o.name for o in sess.get_outputs()],
                        sess.run(None, {sess.get_inputs()[0].name: inputs}), strict=True))
    worst = 0.0
    # The export keeps only the outputs helpcue reads (KEPT_OUTPUTS); those must match.
    assert list(onnx_out) == list(KEPT_OUTPUTS.get(name, onnx_out))
    for k in range(inputs.shape[0]):
        ref = _tflite_run(tflite_paths[name], inputs[k])
        assert set(onnx_out) <= set(ref)
        ref = {n: ref[n] for n in onnx_out}
        for out_name, value in ref.items():
            assert onnx_out[out_name][k].shape == value[0].shape
        got = {n: v[k] for n, v in onnx_out.items()}
        worst = max(worst, _max_difference(name, got, {n: v[0] for n, v in ref.items()}))
    assert worst < TOL, f"{name}: max |ONNX - TFLite| = {worst:.2e}"


def test_mesh_presence_is_high_on_faces_and_low_on_background(models_dir: Path,
                                                             real_inputs: dict[str, np.ndarray]) -> None:
    sess = perception_session(models_dir / "face_landmark.onnx", intra_op_threads=1, inter_op_threads=1)
    bg = cv2.imread(str(DATA / "pexels_background_noface.png"))
    assert bg is not None
    bg_in = cv2.resize(bg, (192, 192))[None, :, :, ::-1].astype(np.float32) / 255.0
    _, flag_face = sess.run(None, {sess.get_inputs()[0].name: real_inputs["face_landmark"]})
    _, flag_bg = sess.run(None, {sess.get_inputs()[0].name: bg_in})
    assert (flag_face.reshape(-1) > 2.0).all()
    assert flag_bg.reshape(-1)[0] < 0.0
