"""The speed-motivated paths of the vision stage give the same numbers as the plain ones.

- The converter writes PReLU as ``Relu`` + per-channel 1x1 convolutions; on real face and
  eye crops it must match the plain ``PRelu`` graph (itself checked against TFLite in
  ``test_vision_convert.py``).
- The iris export keeps only the iris output: the pruned graph must give exactly the full
  graph's iris points with fewer operators and weights.
- The mesh and iris models run on bound, reused buffers (:class:`BoundRun`): each run
  must equal a plain ``session.run`` on the same input.
- Crops are taken with a closed-form affine map into reused buffers, and converted to
  the models' float RGB input with ``cvtColor`` + ``divide``; both must equal the
  straightforward matrix products and the ``[..., ::-1].astype(float32) / s`` form.
- Reused buffers must not leak one frame's values into another frame's results.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from helpcue.vision import FaceGazePipeline
from helpcue.vision.iris import INPUT_PX as IRIS_PX
from helpcue.vision.iris import eye_rois
from helpcue.vision.mesh import INPUT_PX as MESH_PX
from helpcue.vision.mesh import face_roi_from_mesh
from helpcue.vision.roi import Roi, bgr_to_rgb_float
from helpcue.vision.runtime import BoundRun, perception_session
from helpcue_export.mediapipe_models import ensure_perception_models, extract_tflite
from helpcue_export.tflite_to_onnx import UnsupportedModelError, convert_tflite_to_onnx

DATA = Path(__file__).parent / "data" / "vision"
IMAGES = ("pyfeat_single_face.jpg", "pexels_frame144.png", "pexels_frame024.png")


@pytest.fixture(scope="module")
def pipeline() -> FaceGazePipeline:
    ensure_perception_models()
    return FaceGazePipeline()


@pytest.fixture(scope="module")
def crops(pipeline: FaceGazePipeline) -> dict[str, np.ndarray]:
    """Real mesh and eye crops (float RGB model inputs) from vendored photographs."""
    mesh, iris = [], []
    for name in IMAGES:
        img = cv2.imread(str(DATA / name))
        assert img is not None
        pipeline.reset()
        r = pipeline.process(img, 0.0)
        assert r.face and r.landmarks_px is not None
        mesh.append(face_roi_from_mesh(r.landmarks_px).crop(img, MESH_PX)[:, :, ::-1].astype(np.float32) / 255.0)
        for roi, flip in zip(eye_rois(r.landmarks_px), (False, True), strict=True):
            iris.append(roi.crop(img, IRIS_PX, flip=flip)[:, :, ::-1].astype(np.float32) / 255.0)
    return {"face_landmark": np.stack(mesh), "iris_landmark": np.stack(iris)}


def _run(model: onnx.ModelProto, path: Path, x: np.ndarray) -> list[np.ndarray]:
    onnx.save(model, str(path))
    sess = perception_session(path, intra_op_threads=1, inter_op_threads=1)
    return [np.asarray(v) for v in sess.run(None, {sess.get_inputs()[0].name: x})]


@pytest.mark.parametrize("name", ["face_landmark", "iris_landmark"])
def test_fast_layout_matches_the_literal_translation(name: str, crops: dict[str, np.ndarray], tmp_path: Path) -> None:
    data = extract_tflite()[name].read_bytes()
    fast = convert_tflite_to_onnx(data, name)
    plain = convert_tflite_to_onnx(data, name, fast_layout=False)
    fast_ops = {n.op_type for n in fast.graph.node}
    plain_ops = [n.op_type for n in plain.graph.node]
    assert "PRelu" not in fast_ops
    n_prelu = plain_ops.count("PRelu")
    assert n_prelu > 10
    # Every channel-padded residual became a split convolution and a Concat ...
    n_pad = plain_ops.count("Pad")
    assert n_pad > 0 and "Pad" not in fast_ops
    assert sum(n.name.startswith("residual_concat__") for n in fast.graph.node) == n_pad
    # ... so every PReLU input is in onnxruntime's blocked layout and each PReLU became
    # x + (1-a)*relu(-x): one Relu, two 1x1 depthwise convolutions and an Add.
    assert sum(n.op_type == "Relu" for n in fast.graph.node) == plain_ops.count("Relu") + n_prelu
    assert sum(n.op_type == "Conv" and n.name.startswith("prelu_neg__") for n in fast.graph.node) == n_prelu
    got = _run(fast, tmp_path / "fast.onnx", crops[name])
    ref = _run(plain, tmp_path / "plain.onnx", crops[name])
    for g, r in zip(got, ref, strict=True):
        assert g.shape == r.shape
        assert float(np.abs(g - r).max()) < 1e-4  # crop pixels (and the presence logit)


def test_pruned_iris_graph_equals_the_full_one(crops: dict[str, np.ndarray], tmp_path: Path) -> None:
    data = extract_tflite()["iris_landmark"].read_bytes()
    full = convert_tflite_to_onnx(data, "iris_landmark")
    pruned = convert_tflite_to_onnx(data, "iris_landmark", outputs=("output_iris",))
    assert [o.name for o in full.graph.output] == ["output_eyes_contours_and_brows", "output_iris"]
    assert [o.name for o in pruned.graph.output] == ["output_iris"]
    assert len(pruned.graph.node) < len(full.graph.node)
    assert len(pruned.graph.initializer) < len(full.graph.initializer)
    (iris_full,) = _run(full, tmp_path / "full.onnx", crops["iris_landmark"])[1:]
    (iris_pruned,) = _run(pruned, tmp_path / "pruned.onnx", crops["iris_landmark"])
    np.testing.assert_array_equal(iris_pruned, iris_full)
    with pytest.raises(UnsupportedModelError, match="no graph output named"):
        convert_tflite_to_onnx(data, "iris_landmark", outputs=("output_iris_typo",))


@pytest.mark.parametrize("name", ["face_landmark", "iris_landmark"])
def test_bound_run_equals_plain_run(name: str, crops: dict[str, np.ndarray]) -> None:
    sess = perception_session(ensure_perception_models() / f"{name}.onnx", intra_op_threads=1, inter_op_threads=1)
    data = crops[name]
    batch = 2 if name == "iris_landmark" else 1
    buf = np.empty((batch, *data.shape[1:]), np.float32)
    bound = BoundRun(sess, buf, name)
    for k in range(0, data.shape[0] - batch + 1, batch):
        buf[...] = data[k : k + batch]  # filled in place, as the pipeline does
        got = [o.copy() for o in bound.run()]
        ref = sess.run(None, {sess.get_inputs()[0].name: data[k : k + batch]})
        assert len(got) == len(ref)
        for g, r in zip(got, ref, strict=True):
            np.testing.assert_array_equal(g, r)
    with pytest.raises(ValueError, match="float32"):
        BoundRun(sess, buf.astype(np.float64), name)


def test_exported_models_are_the_fast_form() -> None:
    d = ensure_perception_models()
    for name in ("face_landmark", "iris_landmark"):
        ops = {n.op_type for n in onnx.load(str(d / f"{name}.onnx")).graph.node}
        assert "PRelu" not in ops and "Conv" in ops, name


@pytest.mark.parametrize(("scale", "offset"), [(255.0, 0.0), (127.5, -1.0)])
def test_bgr_to_rgb_float_is_bit_identical(scale: float, offset: float) -> None:
    img = cv2.imread(str(DATA / "pyfeat_single_face.jpg"))
    assert img is not None
    src = np.ascontiguousarray(img[100:292, 150:342])
    out = np.full(src.shape, np.nan, np.float32)
    got = bgr_to_rgb_float(src, out, scale=scale, offset=offset)
    assert got is out
    ref = src[:, :, ::-1].astype(np.float32) / scale + offset if offset else src[:, :, ::-1].astype(np.float32) / scale
    assert ref.dtype == np.float32
    assert np.array_equal(got, ref)


def _reference_crop_matrix(roi: Roi, size: int, flip: bool, centres: bool = True) -> np.ndarray:
    """Crop → image map as the product of its parts (rotation·scale, mirror, pixel centres)."""
    c, s = math.cos(roi.angle_rad), math.sin(roi.angle_rad)
    a = np.array([[c * roi.width / size, -s * roi.height / size], [s * roi.width / size, c * roi.height / size]])
    t = np.array([roi.cx, roi.cy]) - a @ np.array([size / 2.0, size / 2.0])
    m = np.vstack([np.hstack([a, t[:, None]]), [0.0, 0.0, 1.0]])
    if flip:
        m = m @ np.array([[-1.0, 0.0, size], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    if centres:
        m = m @ np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
    return m[:2]


@pytest.mark.parametrize("flip", [False, True])
@pytest.mark.parametrize("angle", [0.0, 0.37, -2.5])
def test_crop_equals_matrix_product_and_fills_out(flip: bool, angle: float) -> None:
    img = cv2.imread(str(DATA / "pexels_frame144.png"))
    assert img is not None
    roi = Roi(img.shape[1] * 0.45, img.shape[0] * 0.4, 83.0, 61.0, angle)
    size = 64
    ref = cv2.warpAffine(img, _reference_crop_matrix(roi, size, flip), (size, size),
                         flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(0, 0, 0))
    out = np.zeros((size, size, 3), np.uint8)
    got = roi.crop(img, size, flip=flip, out=out)
    assert got is out
    assert int(np.abs(got.astype(int) - ref.astype(int)).max()) <= 1  # float rounding of the map only
    assert np.array_equal(roi.crop(img, size, flip=flip), got)
    np.testing.assert_allclose(roi.crop_matrix(size), _reference_crop_matrix(roi, size, False, centres=False),
                               rtol=0, atol=1e-9)


def test_reused_buffers_do_not_leak_between_frames(pipeline: FaceGazePipeline) -> None:
    a = cv2.imread(str(DATA / "pexels_frame024.png"))
    b = cv2.imread(str(DATA / "pexels_frame312.png"))
    assert a is not None and b is not None
    pipeline.reset()
    first = pipeline.process(a, 0.0)
    assert first.face and first.landmarks_px is not None and first.iris_px is not None
    kept = (first.landmarks_px.copy(), first.iris_px.copy())
    pipeline.reset()
    second = pipeline.process(b, 0.1)
    assert second.face and second.landmarks_px is not None
    assert not np.allclose(second.landmarks_px, kept[0])
    np.testing.assert_array_equal(first.landmarks_px, kept[0])
    np.testing.assert_array_equal(first.iris_px, kept[1])
    pipeline.reset()
    again = pipeline.process(a, 0.2)
    assert again.landmarks_px is not None and again.iris_px is not None
    np.testing.assert_array_equal(again.landmarks_px, kept[0])
    np.testing.assert_array_equal(again.iris_px, kept[1])
    assert again.gaze_angle_x == first.gaze_angle_x and again.pose_ry == first.pose_ry


def _reference_gaze(centres_head: np.ndarray, radius: float, rot: np.ndarray, t: np.ndarray, iris_px: np.ndarray,
                    k: np.ndarray) -> np.ndarray:
    """Ray-sphere gaze one eye at a time with a general ``inv(K)``."""
    out = []
    for i in range(2):
        c = rot @ centres_head[i] + t
        ray = np.linalg.inv(k) @ np.array([iris_px[i, 0], iris_px[i, 1], 1.0])
        ray /= np.linalg.norm(ray)
        b = float(ray @ c)
        disc = b * b - (float(c @ c) - radius**2)
        s = b - math.sqrt(disc) if disc > 0 else b
        v = s * ray - c
        out.append(v / np.linalg.norm(v))
    return np.array(out)


def test_gaze_vectors_match_per_eye_reference(pipeline: FaceGazePipeline) -> None:
    img = cv2.imread(str(DATA / "pexels_frame312.png"))
    assert img is not None
    pipeline.reset()
    r = pipeline.process(img, 0.0)
    assert r.face and r.landmarks_px is not None and r.iris_px is not None
    k = pipeline.config.camera.matrix(img.shape[1], img.shape[0])
    k_skew = k.copy()
    k_skew[0, 1] = 3.5  # a skewed camera matrix goes through the same formula
    pose = pipeline.head_pose.solve(r.landmarks_px, k)
    eyes = pipeline.eyes
    # Real iris centres (rays hit the sphere) and points far outside the eye (rays miss).
    far = r.iris_px + np.array([[-400.0, 0.0], [400.0, 300.0]])
    for iris, cam in ((r.iris_px, k), (r.iris_px, k_skew), (far, k)):
        got = eyes.gaze_vectors(pose, iris, cam)
        ref = _reference_gaze(eyes.centres_head_mm, eyes.radius_mm, pose.rotation, pose.translation_mm, iris, cam)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
