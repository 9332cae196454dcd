"""Graph rewrites that keep onnxruntime's CPU graph in its NCHWc (blocked-channel) layout.

onnxruntime runs convolutions, max pools, ``Relu`` and ``Add`` of same-shaped tensors in
a blocked-channel layout (NCHWc, 16 channels a block with AVX-512), fusing a ``Relu`` into
the convolution before it and an ``Add`` into the convolution that feeds it. Any other
operator (``PRelu``, ``Pad``) leaves that layout: a reorder before it, a slower generic
kernel, a reorder after. The TFLite face models have a ``PRelu`` after nearly every
convolution and a channel ``Pad`` in every stride-2 residual, so written literally they
spend much of their time outside the layout. These rewrites give the same function
(exact in real arithmetic, a few float32 rounding steps apart) with operators that stay
in it. :class:`FastLayoutMixin` is mixed into the TFLite converter
(:mod:`helpcue_export.tflite_to_onnx`), whose ``fast_layout=False`` writes the literal
graph that ``tests/test_vision_fastpaths.py`` compares these against.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import onnx
from onnx import helper

__all__ = ["FastLayoutMixin"]


class FastLayoutMixin(ABC):
    """The rewrites, on the converter's graph under construction.

    The converter provides :attr:`producers` (ONNX value name → the node that makes it),
    :attr:`arrays` (initializer name → its array), :meth:`node` and :meth:`initializer`.
    """

    producers: dict[str, onnx.NodeProto]
    arrays: dict[str, np.ndarray]

    @abstractmethod
    def node(self, op: str, inputs: list[str], base: str, **attrs: Any) -> str:
        """Append a node ``op(inputs)`` and return the name of its one output."""

    @abstractmethod
    def initializer(self, arr: np.ndarray, base: str) -> str:
        """Add ``arr`` as an initializer and return its name."""

    def _blocked(self, name: str) -> bool:
        """Whether onnxruntime keeps value ``name`` in its NCHWc (blocked-channel) layout.

        Convolutions and max pools produce NCHWc; ``Relu`` and ``Add`` keep it when all
        their activation inputs have it; anything else (``Pad``, ``Transpose``, graph
        inputs) does not.
        """
        node = self.producers.get(name)
        if node is None:
            return False
        if node.op_type in ("Conv", "MaxPool") or node.name.startswith("residual_concat__"):
            # the Concat of a split residual: channel counts are multiples of the block
            return True
        if node.op_type in ("Relu", "Add"):
            return all(self._blocked(i) for i in node.input if i in self.producers)
        return False

    def _split_padded_residual(self, pad_out: str, conv_out: str) -> str | None:
        """``Pad(x) + Conv(z)`` with ``x`` zero-padded on channels, as ``Concat(Conv1(z) + x, Conv2(z))``.

        ``pad_out`` and ``conv_out`` are the two inputs of the ``Add``, each read by it alone.
        ``Conv1`` and ``Conv2`` are the convolution's first ``C`` output channels (``x``'s)
        and the rest: the same multiply-adds, but onnxruntime keeps the residual in its
        NCHWc layout (the ``Add`` fuses into ``Conv1``) instead of reordering around the
        ``Pad``. Returns None (no rewrite) unless the two are such a ``Pad`` and ``Conv`` and
        the channel counts are multiples of 16 (onnxruntime's block size).
        """
        pad, conv = self.producers.get(pad_out), self.producers.get(conv_out)
        if pad is None or conv is None or pad.op_type != "Pad" or conv.op_type != "Conv":
            return None
        if len(pad.input) > 2 or not self._blocked(pad.input[0]):
            return None
        pads = self.arrays[pad.input[1]].tolist()
        w = self.arrays[conv.input[1]]
        attrs = {at.name: helper.get_attribute_value(at) for at in conv.attribute}
        # Only zeros appended on the channel axis: NCHW pads [0, 0, 0, 0, 0, extra, 0, 0].
        if len(pads) != 8 or any(pads[:5]) or any(pads[6:]) or attrs.get("group", 1) != 1:
            return None
        extra = pads[5]
        c = w.shape[0] - extra
        if c <= 0 or c % 16 or extra % 16:
            return None
        bias = self.arrays[conv.input[2]] if len(conv.input) > 2 else np.zeros(w.shape[0], np.float32)
        halves = []
        for part, sl in (("residual_conv", slice(0, c)), ("residual_conv_pad", slice(c, None))):
            weights = [self.initializer(w[sl], "w"), self.initializer(bias[sl], "b")]
            halves.append(self.node("Conv", [conv.input[0], *weights], part, **attrs))
        summed = self.node("Add", [halves[0], pad.input[0]], "residual_add")
        return self.node("Concat", [summed, halves[1]], "residual_concat", axis=1)

    def _prelu_as_conv(self, x: str, alpha: np.ndarray, channels: int) -> str:
        """PReLU on NCHW ``x`` from ``Relu``, per-channel 1x1 convolutions and ``Add``.

        onnxruntime's CPU ``PRelu`` is a generic broadcasting kernel that also breaks its
        NCHWc (blocked-channel) layout, so each one costs a slow pass plus two layout
        reorders, whereas ``Relu``, depthwise ``Conv`` and ``Add`` all stay in NCHWc, a
        ``Relu`` fuses into the convolution before it and an ``Add`` into the one that
        feeds it. When ``x`` itself is NCHWc this is ``x + (1-a)*relu(-x)``: two passes
        over the tensor (negate with the ``Relu`` fused, then scale with the ``Add``
        fused). Otherwise (``x`` from a channel ``Pad``) onnxruntime would not fuse that
        ``Add``, and it is ``a*x + (1-a)*relu(x)``, whose ``Add`` takes two convolution
        outputs: three passes. Both are exact in real arithmetic; in float32 they differ
        from ``PRelu`` by a few rounding steps.
        """
        a = np.broadcast_to(alpha.reshape(-1), (channels,)).astype(np.float32)
        kw = {"kernel_shape": [1, 1], "group": channels}
        one_minus = self.initializer((1.0 - a).reshape(channels, 1, 1, 1), "one_minus_slope")
        if self._blocked(x):
            minus_one = self.initializer(np.full((channels, 1, 1, 1), -1.0, np.float32), "minus_one")
            neg = self.node("Relu", [self.node("Conv", [x, minus_one], "prelu_neg", **kw)], "prelu_neg_relu")
            return self.node("Add", [self.node("Conv", [neg, one_minus], "prelu_rest", **kw), x], "prelu")
        relu = self.node("Relu", [x], "prelu_pos")
        ax = self.node("Conv", [x, self.initializer(a.reshape(channels, 1, 1, 1), "slope")], "prelu_ax", **kw)
        rest = self.node("Conv", [relu, one_minus], "prelu_rest", **kw)
        return self.node("Add", [rest, ax], "prelu")
