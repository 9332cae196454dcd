"""MediaPipe's three custom TFLite operators as ONNX subgraphs.

``face_landmark_with_attention.tflite`` (the mesh with iris/lips/eye refinement) uses
three operators that MediaPipe registers itself (C++ sources under
``mediapipe/util/tflite/operations/`` of the MediaPipe repository, Apache-2.0). Their
semantics, version 2 (the only version this model uses), rewritten with standard ONNX
operators:

``Landmarks2TransformMatrix`` (landmarks ``(B, N, 3)`` → matrix ``(B, 4, 4)``)
    rotation ``r = target - atan2(y_right - y_left, x_right - x_left)`` from two landmarks;
    the landmark subset rotated by ``r``, its axis-aligned box (width ``w``, height ``h``,
    centre rotated back by ``-r`` to ``(cx, cy)``); the result maps output-grid pixels to
    input coordinates: ``shift(cx, cy) · rot(-r) · scale(scale_x·w/W_out, scale_y·h/H_out) ·
    shift(-W_out/2, -H_out/2)``, with z passed through. ONNX has no ``Atan2``; the angle
    is only ever used through its cosine and sine, which come from the unit vector
    between the two landmarks (``(1, 0)`` when they coincide, as ``atan2(0, 0) = 0``).

``TransformTensorBilinear`` (features NHWC ``(B, H, W, C)`` + matrix → ``(B, H_out, W_out, C)``)
    output pixel ``(x, y)`` samples the input at ``M · (x + ½, y + ½, 0, 1) - ½`` (pixel
    centres, the op's "align corners" correction) bilinearly; a sample point outside
    ``[0, W-1] × [0, H-1]`` gives 0 for the whole pixel. Written as four corner gathers
    (``GatherND``) weighted and summed, times an in-bounds mask.

``TransformLandmarks`` (landmarks ``(B, N, D)`` + matrix → ``(B, N, D)``)
    ``(x, y) → M[:2, :2] · (x, y) + M[:2, 3]`` (the z column is ignored), z copied when
    ``D = 3``. One ``MatMul`` on homogeneous points.

Each builder takes a :class:`GraphBuilder` (the converter's node/initialiser factory)
and ONNX value names, and returns the output's name. Features are NCHW inside the
converter; :func:`transform_tensor_bilinear` takes NHWC (its gathers want one row per
pixel) and returns NCHW.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

__all__ = ["GraphBuilder", "landmarks_to_transform_matrix", "transform_landmarks", "transform_tensor_bilinear"]


class GraphBuilder(Protocol):
    """What the builders need from the converter: new nodes and constant initialisers."""

    def node(self, op: str, inputs: list[str], base: str, **attrs: Any) -> str: ...

    def initializer(self, arr: np.ndarray, base: str) -> str: ...


def _i64(values: list[int]) -> np.ndarray:
    return np.array(values, np.int64)


def _f32(values: Any) -> np.ndarray:
    return np.array(values, np.float32)


def landmarks_to_transform_matrix(b: GraphBuilder, landmarks: str, options: dict[str, Any]) -> str:
    """``Landmarks2TransformMatrix`` v2 on ``landmarks`` ``(B, N, 3)``; returns ``(B, 4, 4)``."""
    left, right = int(options["left_rotation_idx"]), int(options["right_rotation_idx"])
    subset = sorted({int(i) for i in options["subset_idxs"]})  # pairs in the op; every index is used
    target = float(options.get("target_rotation_radians", 0.0))
    out_w, out_h = int(options["output_width"]), int(options["output_height"])
    scale_x, scale_y = float(options["scale_x"]), float(options["scale_y"])
    xy = b.node("Slice", [landmarks, b.initializer(_i64([0]), "st"), b.initializer(_i64([2]), "en"),
                           b.initializer(_i64([2]), "ax")], "l2t_xy")  # (B, N, 2)
    ends = b.node("Gather", [xy, b.initializer(_i64([left, right]), "lr")], "l2t_lr", axis=1)  # (B, 2, 2)
    # d = right - left, as (B, 1, 2): [[-1, 1]] @ ends.
    d = b.node("MatMul", [b.initializer(_f32([[-1.0, 1.0]]), "diff"), ends], "l2t_d")
    norm = b.node("Sqrt", [b.node("ReduceSum", [b.node("Mul", [d, d], "l2t_dd"),
                                                  b.initializer(_i64([2]), "ax")], "l2t_ss", keepdims=1)], "l2t_norm")
    safe = b.node("Max", [norm, b.initializer(_f32(1e-30), "tiny")], "l2t_safe")
    unit = b.node("Where", [b.node("Greater", [norm, b.initializer(_f32(0.0), "zero")], "l2t_ok"),
                             b.node("Div", [d, safe], "l2t_u"), b.initializer(_f32([[[1.0, 0.0]]]), "ux")],
                   "l2t_unit")  # (cos θ, sin θ)
    # (cos r, sin r) for r = target - θ: [cos t cos θ + sin t sin θ, sin t cos θ - cos t sin θ].
    ct, st = math.cos(target), math.sin(target)
    cs = b.node("MatMul", [unit, b.initializer(_f32([[ct, st], [st, -ct]]), "rot_t")], "l2t_cs")  # (B, 1, 2)
    # rt = [[c, s], [-s, c]]: row-vector points times rt are rotated by r; as a column
    # operator it is rot(-r).
    row1 = b.node("MatMul", [cs, b.initializer(_f32([[0.0, 1.0], [-1.0, 0.0]]), "perp")], "l2t_row1")
    rt = b.node("Concat", [cs, row1], "l2t_rt", axis=1)  # (B, 2, 2)
    pts = b.node("Gather", [xy, b.initializer(_i64(subset), "subset")], "l2t_pts", axis=1)  # (B, K, 2)
    rotated = b.node("MatMul", [pts, rt], "l2t_rot")
    # Opset 17: ReduceMax/ReduceMin take their axes as an attribute.
    hi = b.node("ReduceMax", [rotated], "l2t_max", axes=[1], keepdims=1)  # (B, 1, 2)
    lo = b.node("ReduceMin", [rotated], "l2t_min", axes=[1], keepdims=1)
    size = b.node("Sub", [hi, lo], "l2t_size")
    mid = b.node("Mul", [b.node("Add", [hi, lo], "l2t_sum"), b.initializer(_f32(0.5), "half")], "l2t_mid")
    # Box centre rotated back: rot(-r) @ mid = mid_row @ rt^T.
    centre = b.node("MatMul", [mid, b.node("Transpose", [rt], "l2t_rtT", perm=[0, 2, 1])], "l2t_centre")
    scale = b.node("Mul", [size, b.initializer(_f32([[[scale_x / out_w, scale_y / out_h]]]), "scale")], "l2t_scale")
    a = b.node("Mul", [rt, scale], "l2t_a")  # rot(-r) @ diag(sx, sy): column j scaled by s_j
    shift = b.node("MatMul", [a, b.initializer(_f32([[-out_w / 2.0], [-out_h / 2.0]]), "shift2")], "l2t_shift")
    t = b.node("Add", [b.node("Transpose", [centre], "l2t_cT", perm=[0, 2, 1]), shift], "l2t_t")  # (B, 2, 1)
    top = b.node("Concat", [a, t], "l2t_top3", axis=2)  # (B, 2, 3): [A | t]
    # [A | t] -> [A | 0 | t], then the rows (0, 0, 1, 0) and (0, 0, 0, 1).
    widen = _f32([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
    top4 = b.node("MatMul", [top, b.initializer(widen, "widen")], "l2t_top4")
    padded = b.node("Pad", [top4, b.initializer(_i64([0, 0, 0, 0, 2, 0]), "pads")], "l2t_pad", mode="constant")
    bottom = np.zeros((1, 4, 4), np.float32)
    bottom[0, 2, 2] = bottom[0, 3, 3] = 1.0
    return b.node("Add", [padded, b.initializer(bottom, "bottom")], "l2t_matrix")


def transform_tensor_bilinear(b: GraphBuilder, features_nhwc: str, matrix: str, *, in_hw: tuple[int, int],
                              out_hw: tuple[int, int]) -> str:
    """``TransformTensorBilinear`` v2 on NHWC ``features`` under ``matrix`` ``(B, 4, 4)``; returns NCHW.

    Bilinear sampling as four gathers of feature rows (``GatherND`` with one batch
    dimension) weighted and summed: onnxruntime's ``GridSample`` took ~0.2 ms for one
    16×16×32 output on one core, this ~0.03 ms. Sample points are clamped into the
    image before the corner lookup (a corner past the last row or column then has
    weight 0), and points outside ``[0, W-1] × [0, H-1]`` are zeroed by the mask.
    """
    (in_h, in_w), (out_h, out_w) = in_hw, out_hw
    n_out = out_h * out_w
    ys, xs = np.mgrid[0:out_h, 0:out_w]
    # Homogeneous output pixel centres (x + ½, y + ½, 0, 1) as columns: (4, P).
    grid = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5, np.zeros(n_out), np.ones(n_out)]).astype(np.float32)
    rows = b.node("Slice", [matrix, b.initializer(_i64([0]), "st"), b.initializer(_i64([2]), "en"),
                             b.initializer(_i64([1]), "ax")], "ttb_rows")  # (B, 2, 4)
    src = b.node("MatMul", [rows, b.initializer(grid, "grid")], "ttb_src")  # (B, 2, P)
    pix = b.node("Sub", [src, b.initializer(_f32(0.5), "half")], "ttb_pix")  # sample points (x, y), pixels
    lim = b.initializer(_f32([in_w - 1.0, in_h - 1.0]).reshape(1, 2, 1), "lim")
    zero = b.initializer(_f32(0.0), "zero")
    inside = b.node("And", [b.node("GreaterOrEqual", [pix, zero], "ttb_ge"),
                             b.node("LessOrEqual", [pix, lim], "ttb_le")], "ttb_in")
    mask = b.node("ReduceMin", [b.node("Cast", [inside], "ttb_inf", to=1)], "ttb_mask", axes=[1],
                   keepdims=1)  # (B, 1, P): 1 where both coordinates are inside
    p = b.node("Min", [b.node("Max", [pix, zero], "ttb_lo"), lim], "ttb_clamped")
    p0 = b.node("Floor", [p], "ttb_p0")
    frac = b.node("Sub", [p, p0], "ttb_frac")  # (B, 2, P): fx, fy
    p1 = b.node("Min", [b.node("Add", [p0, b.initializer(_f32(1.0), "one")], "ttb_p1u"), lim], "ttb_p1")
    corners = b.node("Concat", [p0, p1], "ttb_c", axis=1)  # (B, 4, P): x0, y0, x1, y1
    w = float(in_w)
    # Flat row index y·W + x of the corners (x0,y0), (x1,y0), (x0,y1), (x1,y1).
    pick = _f32([[1, w, 0, 0], [0, w, 1, 0], [1, 0, 0, w], [0, 0, 1, w]])
    flat = b.node("MatMul", [b.initializer(pick, "pick"), corners], "ttb_flat")  # (B, 4, P)
    idx = b.node("Reshape", [b.node("Cast", [flat], "ttb_idx64", to=7),
                             b.initializer(_i64([0, 4 * n_out, 1]), "shape")], "ttb_idx")
    table = b.node("Reshape", [features_nhwc, b.initializer(_i64([0, in_h * in_w, -1]), "shape")], "ttb_table")
    vals = b.node("GatherND", [table, idx], "ttb_vals", batch_dims=1)  # (B, 4P, C)
    vals4 = b.node("Reshape", [vals, b.initializer(_i64([0, 4, n_out, -1]), "shape")], "ttb_vals4")
    ab = b.node("Concat", [b.node("Sub", [b.initializer(_f32(1.0), "one"), frac], "ttb_1mf"), frac], "ttb_ab",
                 axis=1)  # (B, 4, P): 1-fx, 1-fy, fx, fy
    wx = b.node("Gather", [ab, b.initializer(_i64([0, 2, 0, 2]), "wx")], "ttb_wx", axis=1)
    wy = b.node("Gather", [ab, b.initializer(_i64([1, 1, 3, 3]), "wy")], "ttb_wy", axis=1)
    weights = b.node("Mul", [b.node("Mul", [wx, wy], "ttb_w"), mask], "ttb_wm")  # (B, 4, P)
    weighted = b.node("Mul", [vals4, b.node("Unsqueeze", [weights, b.initializer(_i64([3]), "ax")], "ttb_w4")],
                       "ttb_weighted")
    summed = b.node("ReduceSum", [weighted, b.initializer(_i64([1]), "ax")], "ttb_sum", keepdims=0)  # (B, P, C)
    nchw = b.node("Transpose", [summed], "ttb_T", perm=[0, 2, 1])  # (B, C, P)
    return b.node("Reshape", [nchw, b.initializer(_i64([0, -1, out_h, out_w]), "shape")], "ttb_out")


def transform_landmarks(b: GraphBuilder, landmarks: str, matrix: str, *, dims: int) -> str:
    """``TransformLandmarks`` v2 on ``landmarks`` ``(B, N, dims)`` (dims 2 or 3) under ``matrix``."""
    if dims not in (2, 3):
        raise ValueError(f"TransformLandmarks: dimensions must be 2 or 3, got {dims}")
    xy = landmarks
    if dims == 3:
        xy = b.node("Slice", [landmarks, b.initializer(_i64([0]), "st"), b.initializer(_i64([2]), "en"),
                               b.initializer(_i64([2]), "ax")], "tl_xy")
    homo = b.node("Pad", [xy, b.initializer(_i64([0, 0, 0, 0, 0, 1]), "pads"), b.initializer(_f32(1.0), "one")], "tl_h",
                   mode="constant")  # (B, N, 3): x, y, 1
    rows = b.node("Slice", [matrix, b.initializer(_i64([0]), "st"), b.initializer(_i64([2]), "en"),
                             b.initializer(_i64([1]), "ax")], "tl_rows")  # (B, 2, 4)
    affine = b.node("Gather", [rows, b.initializer(_i64([0, 1, 3]), "cols")], "tl_aff", axis=2)  # (B, 2, 3)
    out = b.node("MatMul", [homo, b.node("Transpose", [affine], "tl_affT", perm=[0, 2, 1])], "tl_out")
    if dims == 3:
        z = b.node("Slice", [landmarks, b.initializer(_i64([2]), "st"), b.initializer(_i64([3]), "en"),
                              b.initializer(_i64([2]), "ax")], "tl_z")
        out = b.node("Concat", [out, z], "tl_xyz", axis=2)
    return out
