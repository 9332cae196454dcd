"""Convert the float TFLite models of MediaPipe's face stack to ONNX.

The converter reads the TFLite flatbuffer with the PyPI ``tflite`` package and writes an
ONNX graph with ``onnx.helper``. It handles exactly the operators the face detector
(``face_detection_short_range``), the 468-point mesh (``face_landmark``) and the iris
model (``iris_landmark``) use:

``CONV_2D, DEPTHWISE_CONV_2D, ADD, MUL, PRELU, RELU, MAX_POOL_2D, PAD, RESHAPE,
CONCATENATION, STRIDED_SLICE, DEQUANTIZE`` (fp16 constants)

and, for the attention mesh (``face_landmark_with_attention``), MediaPipe's custom
operators ``Landmarks2TransformMatrix``, ``TransformTensorBilinear`` and
``TransformLandmarks`` (version 2), each written as a subgraph of standard ONNX
operators by :mod:`helpcue_export.tflite_custom_ops`. Any other operator raises
:class:`UnsupportedModelError` naming it.

Layout: the ONNX model keeps TFLite's NHWC float32 input and output shapes, so callers
feed the same arrays to either runtime. Inside, every 4-D activation is NCHW (one
Transpose after the input), which is what onnxruntime's CPU kernels want; a Transpose
back to NHWC is inserted only where an operator needs NHWC semantics (RESHAPE, graph
outputs). fp16 weights (``DEQUANTIZE`` of a constant, e.g. the mesh's PReLU slopes) are
widened to float32 at conversion time, so the ONNX graph is float32 throughout.

Speed (``fast_layout``, the default): the graph is written so that onnxruntime keeps it
in its NCHWc (blocked-channel) layout from the first convolution to the outputs. PReLU
becomes ``Relu``, per-channel 1x1 convolutions and ``Add`` (see
:mod:`helpcue_export.onnx_fast_layout`; onnxruntime's own ``PRelu`` kernel made the mesh
and iris models 2-3x slower on one core), and a residual ``Add`` of a channel-padded
input becomes a split convolution and a ``Concat``.

The batch dimension is symbolic (``batch``): both iris crops can run in one call.

Why this file is long: one converter: each TFLite operator is a method that writes into
the graph under construction (its nodes, initialisers and each value's layout). What
stands alone already lives apart: MediaPipe's custom operators (tflite_custom_ops) and the
fast-layout rewrites (onnx_fast_layout).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import tflite
from flatbuffers import flexbuffers  # type: ignore[import-untyped]
from onnx import TensorProto, helper, numpy_helper
from tflite.ActivationFunctionType import ActivationFunctionType
from tflite.BuiltinOperator import BuiltinOperator
from tflite.Padding import Padding
from tflite.TensorType import TensorType

from helpcue_export import tflite_custom_ops
from helpcue_export.onnx_fast_layout import FastLayoutMixin

__all__ = ["UnsupportedModelError", "convert_file", "convert_tflite_to_onnx"]

log = logging.getLogger(__name__)

OPSET = 17

_OP_NAMES: dict[int, str] = {v: k for k, v in vars(BuiltinOperator).items() if not k.startswith("_")}
_NP_TYPES: dict[int, Any] = {
    TensorType.FLOAT32: np.float32,
    TensorType.FLOAT16: np.float16,
    TensorType.INT32: np.int32,
    TensorType.INT64: np.int64,
    TensorType.INT8: np.int8,
    TensorType.UINT8: np.uint8,
}
_TO_NCHW = [0, 3, 1, 2]
_TO_NHWC = [0, 2, 3, 1]


class UnsupportedModelError(ValueError):
    """The TFLite model uses an operator, type or option this converter does not handle."""


@dataclass
class _Value:
    """An ONNX value standing for one TFLite tensor, and its layout (NCHW or as in TFLite)."""

    name: str
    nchw: bool


class _Converter(FastLayoutMixin):
    def __init__(self, data: bytes, model_name: str, *, fast_layout: bool = True,
                 extra_outputs: tuple[str, ...] = (), outputs: tuple[str, ...] | None = None) -> None:
        self.fast_layout = fast_layout
        self.extra_outputs = extra_outputs
        self.outputs = outputs
        self.model = tflite.Model.GetRootAsModel(data, 0)
        if self.model.SubgraphsLength() != 1:
            raise UnsupportedModelError(f"{model_name}: expected 1 subgraph, got {self.model.SubgraphsLength()}")
        self.graph = self.model.Subgraphs(0)
        self.model_name = model_name
        self.nodes: list[onnx.NodeProto] = []
        self.producers: dict[str, onnx.NodeProto] = {}
        self.arrays: dict[str, np.ndarray] = {}
        #: How many operators read each TFLite tensor (a value read once can be rewritten).
        self.uses: dict[int, int] = {}
        for i in range(self.graph.OperatorsLength()):
            op = self.graph.Operators(i)
            for k in range(op.InputsLength()):
                self.uses[op.Inputs(k)] = self.uses.get(op.Inputs(k), 0) + 1
        self.inits: list[onnx.TensorProto] = []
        self.values: dict[int, _Value] = {}
        self.consts: dict[int, np.ndarray] = {}
        self._uid = 0

    # ----------------------------------------------------------------- helpers
    def _fresh(self, base: str) -> str:
        self._uid += 1
        return f"{base}__{self._uid}"

    def _tensor(self, idx: int) -> Any:
        return self.graph.Tensors(idx)

    def _shape(self, idx: int) -> list[int]:
        return [int(s) for s in self._tensor(idx).ShapeAsNumpy()]

    def _const(self, idx: int) -> np.ndarray | None:
        """The constant value of tensor ``idx`` (from its buffer or a folded DEQUANTIZE)."""
        if idx in self.consts:
            return self.consts[idx]
        t = self._tensor(idx)
        buf = self.model.Buffers(t.Buffer())
        if buf is None or buf.DataLength() == 0:
            return None
        if t.Type() not in _NP_TYPES:
            raise UnsupportedModelError(f"{self.model_name}: tensor type {t.Type()} not supported")
        arr = buf.DataAsNumpy().view(_NP_TYPES[t.Type()]).reshape(self._shape(idx))
        q = t.Quantization()
        if q is not None and q.ScaleLength() > 0 and t.Type() in (TensorType.INT8, TensorType.UINT8):
            raise UnsupportedModelError(f"{self.model_name}: quantized weights are not supported")
        self.consts[idx] = arr
        return np.asarray(arr)

    def initializer(self, arr: np.ndarray, base: str) -> str:
        """Add ``arr`` as an initializer and return its name."""
        name = self._fresh(base)
        self.arrays[name] = arr = np.ascontiguousarray(arr)
        self.inits.append(numpy_helper.from_array(arr, name))
        return name

    def node(self, op: str, inputs: list[str], base: str, **attrs: Any) -> str:
        """Append a node ``op(inputs)`` and return the name of its one output."""
        out = self._fresh(base)
        node = helper.make_node(op, inputs, [out], name=out, **attrs)
        self.nodes.append(node)
        self.producers[out] = node
        return out

    def _input(self, idx: int, want_nchw: bool | None) -> str:
        """ONNX name of activation ``idx`` in the requested layout (None: whatever it is)."""
        v = self.values[idx]
        if want_nchw is None or v.nchw == want_nchw:
            return v.name
        perm = _TO_NCHW if want_nchw else _TO_NHWC
        return self.node("Transpose", [v.name], v.name + "_t", perm=perm)

    def _activation(self, name: str, fused: int) -> str:
        if fused == ActivationFunctionType.NONE:
            return name
        if fused == ActivationFunctionType.RELU:
            return self.node("Relu", [name], name + "_relu")
        if fused == ActivationFunctionType.RELU6:
            lo = self.initializer(np.array(0, np.float32), "zero")
            hi = self.initializer(np.array(6, np.float32), "six")
            return self.node("Clip", [name, lo, hi], name + "_relu6")
        raise UnsupportedModelError(f"{self.model_name}: fused activation {fused} not supported")

    def _same_pads(self, in_hw: list[int], k_hw: list[int], stride: list[int], dil: list[int]) -> list[int]:
        begin, end = [], []
        for n, k, s, d in zip(in_hw, k_hw, stride, dil, strict=True):
            out = -(-n // s)
            total = max((out - 1) * s + (k - 1) * d + 1 - n, 0)
            begin.append(total // 2)
            end.append(total - total // 2)
        return begin + end

    def _set(self, idx: int, name: str, nchw: bool) -> None:
        self.values[idx] = _Value(name, nchw)

    def _live(self, outputs: list[str]) -> tuple[list[onnx.NodeProto], list[onnx.TensorProto]]:
        """The nodes (in order) and weights that ``outputs`` depend on."""
        needed = set(outputs)
        keep: list[onnx.NodeProto] = []
        for node in reversed(self.nodes):
            if needed.intersection(node.output):
                keep.append(node)
                needed.update(i for i in node.input if i)
        return keep[::-1], [t for t in self.inits if t.name in needed]

    # ------------------------------------------------------------------ ops
    def _conv(self, op: Any, depthwise: bool) -> None:
        ins = [op.Inputs(i) for i in range(op.InputsLength())]
        opts_cls = tflite.DepthwiseConv2DOptions if depthwise else tflite.Conv2DOptions
        opts = opts_cls()
        table = op.BuiltinOptions()
        opts.Init(table.Bytes, table.Pos)
        w = self._const(ins[1])
        if w is None:
            raise UnsupportedModelError(f"{self.model_name}: convolution with non-constant weights")
        w = w.astype(np.float32)
        in_shape = self._shape(ins[0])
        c_in = in_shape[3]
        if depthwise:
            kernel = w.transpose(3, 0, 1, 2)  # [1,KH,KW,O] -> [O,1,KH,KW]
            group = c_in
        else:
            kernel = w.transpose(0, 3, 1, 2)  # [O,KH,KW,I] -> [O,I,KH,KW]
            group = 1
        stride = [opts.StrideH(), opts.StrideW()]
        dil = [opts.DilationHFactor() or 1, opts.DilationWFactor() or 1]
        k_hw = list(kernel.shape[2:])
        pads = self._same_pads(in_shape[1:3], k_hw, stride, dil) if opts.Padding() == Padding.SAME else [0, 0, 0, 0]
        inputs = [self._input(ins[0], True), self.initializer(kernel, "w")]
        if len(ins) > 2 and ins[2] >= 0:
            b = self._const(ins[2])
            if b is None:
                raise UnsupportedModelError(f"{self.model_name}: convolution with non-constant bias")
            inputs.append(self.initializer(b.astype(np.float32), "b"))
        out = self.node("Conv", inputs, "conv", kernel_shape=k_hw, strides=stride, dilations=dil, pads=pads,
                         group=group)
        self._set(op.Outputs(0), self._activation(out, opts.FusedActivationFunction()), True)

    def _add(self, op: Any, onnx_op: str = "Add") -> None:
        """Elementwise ``ADD`` / ``MUL`` (``onnx_op``) of activations and constants, fused activation."""
        a, b = op.Inputs(0), op.Inputs(1)
        opts = tflite.AddOptions() if onnx_op == "Add" else tflite.MulOptions()
        table = op.BuiltinOptions()
        opts.Init(table.Bytes, table.Pos)
        single = a in self.values and b in self.values and self.uses.get(a) == self.uses.get(b) == 1
        if self.fast_layout and onnx_op == "Add" and single and self.values[a].nchw and self.values[b].nchw:
            x, y = self.values[a].name, self.values[b].name
            fused = self._split_padded_residual(x, y) or self._split_padded_residual(y, x)
            if fused is not None:
                self._set(op.Outputs(0), self._activation(fused, opts.FusedActivationFunction()), True)
                return
        names = []
        nchw = any(i in self.values and self.values[i].nchw for i in (a, b))
        for i in (a, b):
            c = self._const(i)
            if c is None:
                names.append(self._input(i, nchw))
            else:
                c = c.astype(np.float32)
                if nchw and c.ndim == 4:
                    c = c.transpose(_TO_NCHW)
                elif nchw and c.ndim >= 1 and c.size > 1:
                    c = c.reshape(-1, 1, 1)
                names.append(self.initializer(c, onnx_op.lower() + "c"))
        out = self.node(onnx_op, names, onnx_op.lower())
        self._set(op.Outputs(0), self._activation(out, opts.FusedActivationFunction()), nchw)

    def _prelu(self, op: Any) -> None:
        alpha = self._const(op.Inputs(1))
        if alpha is None:
            raise UnsupportedModelError(f"{self.model_name}: PRELU with non-constant slope")
        x = self.values[op.Inputs(0)]
        alpha = alpha.astype(np.float32)
        shape = self._shape(op.Inputs(0))
        if self.fast_layout and x.nchw and len(shape) == 4:
            self._set(op.Outputs(0), self._prelu_as_conv(x.name, alpha, shape[3]), True)
            return
        if x.nchw:
            alpha = alpha.reshape(-1, 1, 1) if alpha.size > 1 else alpha.reshape(1)
        out = self.node("PRelu", [x.name, self.initializer(alpha, "slope")], "prelu")
        self._set(op.Outputs(0), out, x.nchw)

    def _maxpool(self, op: Any) -> None:
        opts = tflite.Pool2DOptions()
        table = op.BuiltinOptions()
        opts.Init(table.Bytes, table.Pos)
        k = [opts.FilterHeight(), opts.FilterWidth()]
        s = [opts.StrideH(), opts.StrideW()]
        in_shape = self._shape(op.Inputs(0))
        pads = self._same_pads(in_shape[1:3], k, s, [1, 1]) if opts.Padding() == Padding.SAME else [0, 0, 0, 0]
        if any(pads):
            raise UnsupportedModelError(f"{self.model_name}: padded MAX_POOL_2D not supported")
        out = self.node("MaxPool", [self._input(op.Inputs(0), True)], "maxpool", kernel_shape=k, strides=s)
        self._set(op.Outputs(0), self._activation(out, opts.FusedActivationFunction()), True)

    def _pad(self, op: Any) -> None:
        p = self._const(op.Inputs(1))
        if p is None:
            raise UnsupportedModelError(f"{self.model_name}: PAD with non-constant paddings")
        p = p.astype(np.int64)
        x = self.values[op.Inputs(0)]
        if x.nchw:
            p = p[_TO_NCHW]
        pads = np.concatenate([p[:, 0], p[:, 1]]).astype(np.int64)
        out = self.node("Pad", [x.name, self.initializer(pads, "pads")], "pad", mode="constant")
        self._set(op.Outputs(0), out, x.nchw)

    def _reshape(self, op: Any) -> None:
        new_shape = [int(s) for s in self._tensor(op.Outputs(0)).ShapeAsNumpy()]
        if new_shape and new_shape[0] == 1:
            new_shape[0] = 0  # keep the (symbolic) batch dimension
        out = self.node("Reshape", [self._input(op.Inputs(0), False),
                                     self.initializer(np.array(new_shape, np.int64), "shape")], "reshape")
        self._set(op.Outputs(0), out, False)

    def _concat(self, op: Any) -> None:
        opts = tflite.ConcatenationOptions()
        table = op.BuiltinOptions()
        opts.Init(table.Bytes, table.Pos)
        ins = [op.Inputs(i) for i in range(op.InputsLength())]
        nchw = all(self.values[i].nchw for i in ins)
        ndim = len(self._shape(ins[0]))
        axis = opts.Axis() % ndim
        if nchw:
            axis = _TO_NCHW.index(axis)  # NHWC axis -> NCHW axis
        out = self.node("Concat", [self._input(i, nchw) for i in ins], "concat", axis=axis)
        self._set(op.Outputs(0), self._activation(out, opts.FusedActivationFunction()), nchw)

    def _strided_slice(self, op: Any) -> None:
        opts = tflite.StridedSliceOptions()
        table = op.BuiltinOptions()
        opts.Init(table.Bytes, table.Pos)
        if opts.EllipsisMask() or opts.NewAxisMask() or opts.ShrinkAxisMask():
            raise UnsupportedModelError(f"{self.model_name}: STRIDED_SLICE with ellipsis/new-axis/shrink masks")
        consts = [self._const(op.Inputs(i)) for i in (1, 2, 3)]
        if any(c is None for c in consts):
            raise UnsupportedModelError(f"{self.model_name}: STRIDED_SLICE with non-constant bounds")
        shape = self._shape(op.Inputs(0))
        begin, end, steps = ([int(v) for v in np.asarray(c).reshape(-1)] for c in consts)
        for k in range(len(shape)):
            if opts.BeginMask() >> k & 1:
                begin[k] = 0 if steps[k] > 0 else shape[k] - 1
            if opts.EndMask() >> k & 1:
                end[k] = shape[k] if steps[k] > 0 else -(2**62)
        if begin == [0] * len(shape) and end == shape and steps == [1] * len(shape):
            self.values[op.Outputs(0)] = self.values[op.Inputs(0)]  # the whole tensor: no node
            return
        # Axis 0 (the symbolic batch) is always taken whole.
        axes = list(range(1, len(shape)))
        ins = [self._input(op.Inputs(0), False), self.initializer(np.array(begin[1:], np.int64), "begin"),
               self.initializer(np.array(end[1:], np.int64), "end"), self.initializer(np.array(axes, np.int64), "axes"),
               self.initializer(np.array(steps[1:], np.int64), "steps")]
        self._set(op.Outputs(0), self.node("Slice", ins, "slice"), False)

    def _custom(self, op: Any, code: Any) -> None:
        """One of MediaPipe's custom operators (version 2), as an ONNX subgraph."""
        name, version = code.CustomCode().decode(), code.Version()
        if version != 2 or name not in ("Landmarks2TransformMatrix", "TransformTensorBilinear",
                                        "TransformLandmarks"):
            raise UnsupportedModelError(f"{self.model_name}: custom operator {name} v{version} is not supported")
        raw = bytes(op.CustomOptionsAsNumpy()) if op.CustomOptionsLength() else b""
        opts: dict[str, Any] = flexbuffers.Loads(raw) if raw else {}
        ins = [op.Inputs(i) for i in range(op.InputsLength())]
        out_shape = self._shape(op.Outputs(0))
        if name == "Landmarks2TransformMatrix":
            out = tflite_custom_ops.landmarks_to_transform_matrix(self, self._input(ins[0], False), opts)
            self._set(op.Outputs(0), out, False)
        elif name == "TransformTensorBilinear":
            in_shape = self._shape(ins[0])
            out = tflite_custom_ops.transform_tensor_bilinear(
                self, self._input(ins[0], False), self._input(ins[1], False), in_hw=(in_shape[1], in_shape[2]),
                out_hw=(int(opts["output_height"]), int(opts["output_width"])))
            self._set(op.Outputs(0), out, True)
        else:
            if len(out_shape) != 3:
                raise UnsupportedModelError(f"{self.model_name}: TransformLandmarks v2 on shape {out_shape}")
            out = tflite_custom_ops.transform_landmarks(self, self._input(ins[0], False),
                                                        self._input(ins[1], False), dims=out_shape[2])
            self._set(op.Outputs(0), out, False)

    def _dequantize(self, op: Any) -> None:
        c = self._const(op.Inputs(0))
        if c is None:
            raise UnsupportedModelError(f"{self.model_name}: DEQUANTIZE of a non-constant tensor")
        if c.dtype != np.float16:
            raise UnsupportedModelError(f"{self.model_name}: DEQUANTIZE of {c.dtype} (only fp16) not supported")
        self.consts[op.Outputs(0)] = c.astype(np.float32)

    # ---------------------------------------------------------------- driver
    def convert(self) -> onnx.ModelProto:
        g = self.graph
        graph_inputs = []
        for k in range(g.InputsLength()):
            idx = g.Inputs(k)
            shape = self._shape(idx)
            name = self._tensor(idx).Name().decode()
            graph_inputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, ["batch", *shape[1:]]))
            self._set(idx, name, False)
        handlers = {
            "CONV_2D": lambda o: self._conv(o, False),
            "DEPTHWISE_CONV_2D": lambda o: self._conv(o, True),
            "ADD": self._add,
            "MUL": lambda o: self._add(o, "Mul"),
            "STRIDED_SLICE": self._strided_slice,
            "PRELU": self._prelu,
            "RELU": lambda o: self._set(o.Outputs(0), self.node("Relu", [self.values[o.Inputs(0)].name], "relu"),
                                        self.values[o.Inputs(0)].nchw),
            "MAX_POOL_2D": self._maxpool,
            "PAD": self._pad,
            "RESHAPE": self._reshape,
            "CONCATENATION": self._concat,
            "DEQUANTIZE": self._dequantize,
        }
        for i in range(g.OperatorsLength()):
            op = g.Operators(i)
            code = self.model.OperatorCodes(op.OpcodeIndex())
            name = _OP_NAMES.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "?")
            if name == "CUSTOM":
                self._custom(op, code)
                continue
            if name not in handlers:
                raise UnsupportedModelError(f"{self.model_name}: operator {name} is not supported")
            handlers[name](op)
        graph_outputs = []
        by_name = {self._tensor(i).Name().decode(): i for i in self.values}
        missing = [n for n in self.extra_outputs if n not in by_name]
        if missing:
            raise UnsupportedModelError(f"{self.model_name}: no activation named {missing}")
        tflite_outputs = [g.Outputs(k) for k in range(g.OutputsLength())]
        if self.outputs is not None:
            known = {self._tensor(i).Name().decode(): i for i in tflite_outputs}
            unknown = [n for n in self.outputs if n not in known]
            if unknown or not self.outputs:
                raise UnsupportedModelError(f"{self.model_name}: no graph output named {unknown} "
                                            f"(outputs are {sorted(known)})")
            tflite_outputs = [known[n] for n in self.outputs]
        for idx in tflite_outputs + [by_name[n] for n in self.extra_outputs]:
            shape = self._shape(idx)
            name = self._tensor(idx).Name().decode()
            self.nodes.append(helper.make_node("Identity", [self._input(idx, False)], [name], name=name))
            graph_outputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, ["batch", *shape[1:]]))
        nodes, inits = self._live([o.name for o in graph_outputs])
        graph = helper.make_graph(nodes, self.model_name, graph_inputs, graph_outputs, inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                                  producer_name="helpcue_export.tflite_to_onnx")
        model.ir_version = 8
        onnx.checker.check_model(model)
        return model


def convert_tflite_to_onnx(data: bytes, model_name: str, *, fast_layout: bool = True,
                           extra_outputs: tuple[str, ...] = (),
                           outputs: tuple[str, ...] | None = None) -> onnx.ModelProto:
    """Convert the TFLite flatbuffer ``data`` to a checked ONNX model named ``model_name``.

    ``fast_layout`` (default) writes 4-D PReLUs with ``Relu``, per-channel 1x1
    convolutions and ``Add`` (2-3x faster in onnxruntime) and splits channel-padded
    residuals (see the module docstring); ``False`` translates operator by operator
    (plain ``PRelu``, ``Pad`` + ``Add``).
    ``outputs`` keeps only the named TFLite graph outputs (in that order) and drops every
    operator and weight that only the others need; None keeps them all.
    ``extra_outputs`` names TFLite activations to expose as further graph outputs (in
    TFLite's layout), e.g. to check intermediate tensors.
    """
    return _Converter(data, model_name, fast_layout=fast_layout, extra_outputs=extra_outputs,
                      outputs=outputs).convert()


def convert_file(src: Path, dst: Path, *, outputs: tuple[str, ...] | None = None) -> None:
    """Convert ``src`` (.tflite) to ``dst`` (.onnx), writing atomically.

    ``outputs`` is as in :func:`convert_tflite_to_onnx`.
    """
    model = convert_tflite_to_onnx(src.read_bytes(), src.stem, outputs=outputs)
    tmp = dst.with_suffix(".onnx.tmp")
    onnx.save(model, str(tmp))
    tmp.replace(dst)
    log.info("converted %s -> %s (%d nodes)", src.name, dst, len(model.graph.node))
