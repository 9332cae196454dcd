"""MediaPipe's custom operators as ONNX subgraphs against numpy references of their C++.

The attention mesh (``face_landmark_with_attention``) uses ``Landmarks2TransformMatrix``,
``TransformTensorBilinear`` and ``TransformLandmarks`` (v2), which no stock TFLite
interpreter runs. Each converted subgraph is checked here on the real tensors that flow
into it when the converted model runs on real face crops: the converter exposes the
operators' inputs and outputs as extra graph outputs, and the numpy functions below
re-implement the C++ kernels (``mediapipe/util/tflite/operations/*.cc``) loop for loop.
The whole model is checked against mediapipe's own runtime in ``test_vision_attention.py``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import tflite
from flatbuffers import flexbuffers  # type: ignore[import-untyped]
from helpcue.vision import FaceGazePipeline
from helpcue.vision.mesh import INPUT_PX, face_roi_from_mesh
from helpcue.vision.refinement import EYE_LEFT_IMAGE, EYE_RIGHT_IMAGE, LIPS
from helpcue.vision.runtime import perception_session
from helpcue_export.mediapipe_models import ensure_perception_models, extract_tflite
from helpcue_export.tflite_to_onnx import convert_tflite_to_onnx
from tflite.BuiltinOperator import BuiltinOperator

DATA = Path(__file__).parent / "data" / "vision"
NAME = "face_landmark_with_attention"


def _custom_ops(data: bytes) -> list[dict[str, Any]]:
    """Every custom operator of the model: name, version, input/output tensor names, options."""
    model = tflite.Model.GetRootAsModel(data, 0)
    g = model.Subgraphs(0)
    ops = []
    for i in range(g.OperatorsLength()):
        op = g.Operators(i)
        code = model.OperatorCodes(op.OpcodeIndex())
        if max(code.BuiltinCode(), code.DeprecatedBuiltinCode()) != BuiltinOperator.CUSTOM:
            continue
        raw = bytes(op.CustomOptionsAsNumpy()) if op.CustomOptionsLength() else b""
        ops.append({
            "name": code.CustomCode().decode(), "version": code.Version(),
            "inputs": [g.Tensors(op.Inputs(k)).Name().decode() for k in range(op.InputsLength())],
            "output": g.Tensors(op.Outputs(0)).Name().decode(),
            "options": flexbuffers.Loads(raw) if raw else {},
        })
    return ops


# ----------------------------------------------------------------- references of the C++
def ref_landmarks_to_transform_matrix(landmarks: np.ndarray, opt: dict[str, Any]) -> np.ndarray:
    """``LandmarksToTransformMatrixV2`` for one ``(N, 3)`` landmark array."""
    left, right = landmarks[opt["left_rotation_idx"]], landmarks[opt["right_rotation_idx"]]
    r = opt["target_rotation_radians"] - math.atan2(right[1] - left[1], right[0] - left[0])
    idx = list(opt["subset_idxs"])
    pairs = [(idx[2 * i], idx[2 * i + 1]) for i in range(len(idx) // 2)]
    if len(idx) % 2:
        pairs.append((idx[-1], idx[-1]))
    rot = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    rot_inv = np.array([[math.cos(-r), -math.sin(-r), 0], [math.sin(-r), math.cos(-r), 0], [0, 0, 1]])
    pts = [rot @ np.array([landmarks[j][0], landmarks[j][1], 1.0]) for p in pairs for j in p]
    hi, lo = np.max(pts, axis=0), np.min(pts, axis=0)
    width, height = hi[0] - lo[0], hi[1] - lo[1]
    centre = rot_inv @ np.array([(hi[0] + lo[0]) / 2, (hi[1] + lo[1]) / 2, 1.0])

    def m4(a: list[list[float]]) -> np.ndarray:
        return np.array(a, np.float64)

    c, s = math.cos(-r), math.sin(-r)
    sx = opt["scale_x"] * width / opt["output_width"]
    sy = opt["scale_y"] * height / opt["output_height"]
    t = m4([[1, 0, 0, centre[0]], [0, 1, 0, centre[1]], [0, 0, 1, 0], [0, 0, 0, 1]])
    t = t @ m4([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    t = t @ m4([[sx, 0, 0, 0], [0, sy, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    return np.asarray(t @ m4([[1, 0, 0, -opt["output_width"] / 2], [0, 1, 0, -opt["output_height"] / 2], [0, 0, 1, 0],
                   [0, 0, 0, 1]]))


def ref_transform_tensor_bilinear(x: np.ndarray, m: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """``TransformTensorBilinearV2`` for one ``(H, W, C)`` tensor, pixel by pixel as in the C++."""
    h, w, ch = x.shape
    xt, yt = m[0].astype(np.float64).copy(), m[1].astype(np.float64).copy()
    xt[3] += xt[0] * 0.5 + xt[1] * 0.5 - 0.5
    yt[3] += yt[0] * 0.5 + yt[1] * 0.5 - 0.5
    out = np.zeros((out_h, out_w, ch))

    def read(r: int, c: int) -> np.ndarray:
        return np.zeros(ch) if r < 0 or c < 0 or r >= h or c >= w else x[r, c].astype(np.float64)

    for oy in range(out_h):
        for ox in range(out_w):
            coord = np.array([ox, oy, 0.0, 1.0])
            tx, ty = float(xt @ coord), float(yt @ coord)
            if tx < 0 or tx > w - 1 or ty < 0 or ty > h - 1:
                continue
            fx, fy = math.floor(tx), math.floor(ty)
            q11, q21, q12, q22 = read(fy, fx), read(fy, fx + 1), read(fy + 1, fx), read(fy + 1, fx + 1)
            rc, lc = tx - fx, ty - fy
            upper = (1 - rc) * q11 + rc * q21
            lower = (1 - rc) * q12 + rc * q22
            out[oy, ox] = lc * lower + (1 - lc) * upper
    return out


def ref_transform_landmarks(lm: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``TransformLandmarksV2`` for one ``(N, D)`` array (D = 2 or 3; z copied)."""
    out = lm.astype(np.float64).copy()
    for k in range(lm.shape[0]):
        v = np.array([lm[k, 0], lm[k, 1], 0.0, 1.0])
        out[k, 0], out[k, 1] = m[0] @ v, m[1] @ v
    return out


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def tflite_bytes() -> bytes:
    return extract_tflite()[NAME].read_bytes()


@pytest.fixture(scope="module")
def crops() -> np.ndarray:
    """Real 192×192 face crops (float RGB model inputs) from three vendored images."""
    ensure_perception_models()
    pipe = FaceGazePipeline()
    out = []
    for name in ("pyfeat_single_face.jpg", "pexels_frame144.png", "pexels_frame312.png"):
        img = cv2.imread(str(DATA / name))
        assert img is not None
        pipe.reset()
        r = pipe.process(img, 0.0)
        assert r.face and r.landmarks_px is not None
        out.append(face_roi_from_mesh(r.landmarks_px).crop(img, INPUT_PX)[:, :, ::-1].astype(np.float32) / 255.0)
    return np.stack(out)


@pytest.fixture(scope="module")
def tensors(tflite_bytes: bytes, crops: np.ndarray, tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    """Every custom operator's inputs and output, from the converted model run on the crops."""
    names = sorted({n for op in _custom_ops(tflite_bytes) for n in [*op["inputs"], op["output"]]})
    model = convert_tflite_to_onnx(tflite_bytes, NAME, extra_outputs=tuple(names))
    path = tmp_path_factory.mktemp("custom") / "probe.onnx"
    import onnx

    onnx.save(model, str(path))
    sess = perception_session(path, intra_op_threads=1, inter_op_threads=1)
    outs = sess.run(names, {sess.get_inputs()[0].name: crops})
    return dict(zip(names, [np.asarray(v) for v in outs], strict=True))


# --------------------------------------------------------------------------------- tests
def test_the_model_uses_the_three_operators_version_2(tflite_bytes: bytes) -> None:
    ops = _custom_ops(tflite_bytes)
    counts = {n: sum(op["name"] == n for op in ops) for n in
              ("Landmarks2TransformMatrix", "TransformTensorBilinear", "TransformLandmarks")}
    assert counts == {"Landmarks2TransformMatrix": 3, "TransformTensorBilinear": 3, "TransformLandmarks": 5}
    assert {op["version"] for op in ops} == {2}


def test_landmarks_to_transform_matrix(tflite_bytes: bytes, tensors: dict[str, np.ndarray]) -> None:
    ops = [op for op in _custom_ops(tflite_bytes) if op["name"] == "Landmarks2TransformMatrix"]
    for op in ops:
        lm, got = tensors[op["inputs"][0]], tensors[op["output"]]
        assert got.shape == (lm.shape[0], 4, 4)
        for b in range(lm.shape[0]):
            ref = ref_landmarks_to_transform_matrix(lm[b], op["options"])
            assert np.abs(got[b] - ref).max() < 1e-4 * max(1.0, float(np.abs(ref).max())), op["output"]


def test_transform_tensor_bilinear(tflite_bytes: bytes, tensors: dict[str, np.ndarray]) -> None:
    ops = [op for op in _custom_ops(tflite_bytes) if op["name"] == "TransformTensorBilinear"]
    for op in ops:
        x, m, got = tensors[op["inputs"][0]], tensors[op["inputs"][1]], tensors[op["output"]]
        oh, ow = op["options"]["output_height"], op["options"]["output_width"]
        assert got.shape == (x.shape[0], oh, ow, x.shape[3])
        for b in range(x.shape[0]):
            ref = ref_transform_tensor_bilinear(x[b], m[b], oh, ow)
            assert np.abs(got[b] - ref).max() < 1e-4 * max(1.0, float(np.abs(ref).max())), op["output"]


def test_transform_tensor_bilinear_zeroes_samples_outside(tflite_bytes: bytes, tensors: dict[str, np.ndarray],
                                                        tmp_path: Path) -> None:
    """The real feature map under its real matrix shifted half out of the map: edge pixels go to 0."""
    import onnx
    from helpcue_export.tflite_custom_ops import transform_tensor_bilinear
    from onnx import TensorProto, helper, numpy_helper

    op = next(op for op in _custom_ops(tflite_bytes) if op["name"] == "TransformTensorBilinear")
    x, m = tensors[op["inputs"][0]][:1], tensors[op["inputs"][1]][:1].copy()
    m[0, 0, 3] += 0.5 * x.shape[2]  # sample points now run past the right edge
    m[0, 1, 3] -= 0.4 * x.shape[1]  # and above the top edge

    class Builder:
        def __init__(self) -> None:
            self.nodes: list[onnx.NodeProto] = []
            self.inits: list[onnx.TensorProto] = []

        def node(self, op: str, inputs: list[str], base: str, **attrs: Any) -> str:
            out = f"{base}_{len(self.nodes)}"
            self.nodes.append(helper.make_node(op, inputs, [out], **attrs))
            return out

        def initializer(self, arr: np.ndarray, base: str) -> str:
            name = f"{base}_c{len(self.inits)}"
            self.inits.append(numpy_helper.from_array(np.ascontiguousarray(arr), name))
            return name

    b = Builder()
    out = transform_tensor_bilinear(b, "x", "m", in_hw=(x.shape[1], x.shape[2]), out_hw=(16, 16))
    nhwc = b.node("Transpose", [out], "nhwc", perm=[0, 2, 3, 1])
    graph = helper.make_graph(
        b.nodes, "ttb", [helper.make_tensor_value_info("x", TensorProto.FLOAT, list(x.shape)),
                         helper.make_tensor_value_info("m", TensorProto.FLOAT, [1, 4, 4])],
        [helper.make_tensor_value_info(nhwc, TensorProto.FLOAT, None)], b.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(tmp_path / "ttb.onnx"))
    sess = perception_session(tmp_path / "ttb.onnx", intra_op_threads=1, inter_op_threads=1)
    got = np.asarray(sess.run(None, {"x": x, "m": m})[0])[0]
    ref = ref_transform_tensor_bilinear(x[0], m[0], 16, 16)
    zero_px = (np.abs(ref).max(axis=2) == 0).sum()
    assert 16 < zero_px < 16 * 16 - 16  # the shift put a real part of the grid outside
    assert np.abs(got - ref).max() < 1e-4 * max(1.0, float(np.abs(ref).max()))


def test_transform_landmarks(tflite_bytes: bytes, tensors: dict[str, np.ndarray]) -> None:
    ops = [op for op in _custom_ops(tflite_bytes) if op["name"] == "TransformLandmarks"]
    for op in ops:
        lm, m, got = tensors[op["inputs"][0]], tensors[op["inputs"][1]], tensors[op["output"]]
        assert got.shape == lm.shape
        for b in range(lm.shape[0]):
            ref = ref_transform_landmarks(lm[b], m[b])
            assert np.abs(got[b] - ref).max() < 1e-3, op["output"]  # crop pixels of the 192 input


def test_refinement_indices_are_the_operators_subsets(tflite_bytes: bytes) -> None:
    subsets = {(op["options"]["left_rotation_idx"], op["options"]["right_rotation_idx"]): op["options"]["subset_idxs"]
               for op in _custom_ops(tflite_bytes) if op["name"] == "Landmarks2TransformMatrix"}
    assert list(subsets[(61, 291)]) == list(LIPS)
    assert list(subsets[(33, 133)]) == list(EYE_LEFT_IMAGE)
    assert list(subsets[(362, 263)]) == list(EYE_RIGHT_IMAGE)


def test_conversion_is_deterministic(tflite_bytes: bytes) -> None:
    a = convert_tflite_to_onnx(tflite_bytes, NAME).SerializeToString()
    b = convert_tflite_to_onnx(tflite_bytes, NAME).SerializeToString()
    assert a == b
