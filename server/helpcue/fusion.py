"""Fusion: the component outputs' features → the fusion model (ONNX) → P(needs help).

What the model reads is the bundle's :class:`~helpcue.fusion_input.FeatureLayout`: the
paper's window of the last ``window_len`` ticks of (mutual, confirmatory, language), or
the ``conversation`` layout (the gaze window and the language evidence now). The
model (monotone gradient-boosted trees, or the paper's random forest) is either *binary*
(classes 0 = no help, 1 = needs help) or trained on the paper's five *levels* (Flow, 0,
1, 2, 3); with levels, P(needs help) = P(2) + P(3). A bundle may calibrate the model's
output: ``components.fusion.calibration = {"kind": "platt", "a": a, "b": b}`` gives
``P = sigmoid(a * logit(p) + b)`` (``a > 0``, so the order of P is kept).

Attribution: for each modality, the same input with that modality's columns set to their
neutral values (0 for the gaze models, the language neutral and recency 0 for language)
is scored in the same onnxruntime call; the attribution is the drop in P(needs help).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from helpcue.errors import BundleError
from helpcue.fusion_input import FeatureLayout
from helpcue.onnx_runtime import create_session

__all__ = ["LEVEL_NAMES", "MODALITIES", "NEED_LEVELS", "FusionModel", "FusionOutput"]

MODALITIES: tuple[str, ...] = ("mutual_gaze", "confirmatory_gaze", "language")
#: The paper's five need levels, in increasing need (the one definition).
LEVEL_NAMES: tuple[str, ...] = ("flow", "0", "1", "2", "3")
#: Levels that count as "needs the robot's help" (the binary target; P(need) of a levels
#: model is their summed probability).
NEED_LEVELS: frozenset[str] = frozenset({"2", "3"})


@dataclass(frozen=True, slots=True)
class FusionOutput:
    p_need: np.ndarray  # (n,)
    attribution: np.ndarray  # (n, 3): drop in p_need per modality
    levels: np.ndarray | None  # (n, 5) or None


class FusionModel:
    """The fusion forest of a bundle, run with onnxruntime on batches of windows."""

    def __init__(self, session: Any, *, target: str, classes: Sequence[Any], layout: FeatureLayout,
                 calibration: tuple[float, float] | None = None):
        self._session = session
        #: The onnxruntime session (its declared inputs and outputs are checked at load).
        self.onnx_session = session
        #: Platt scaling (a, b) applied to the model's P(needs help), or None.
        self.calibration = calibration
        self.target = target
        self.layout = layout
        self.window_len = layout.window_len
        self.n_features = layout.n_features
        self._input = session.get_inputs()[0].name
        outs = [o.name for o in session.get_outputs()]
        self._prob_output = "probabilities" if "probabilities" in outs else outs[-1]
        shape = session.get_inputs()[0].shape
        if len(shape) != 2 or (isinstance(shape[1], int) and shape[1] != self.n_features):
            raise BundleError(
                f"fusion model input shape {shape} does not match window_len={layout.window_len} "
                f"(the {layout.kind} layout: expected [N, {self.n_features}])",
                field="components.fusion",
            )
        cls = [str(c) for c in classes]
        if target == "binary":
            if cls != ["0", "1"]:
                raise BundleError(
                    f"binary fusion model needs classes [0, 1], got {cls}", field="components.fusion.classes"
                )
            self._help_cols = [1]
        elif target == "levels":
            if cls != [str(i) for i in range(5)]:
                raise BundleError(
                    f"levels fusion model needs classes 0..4 (flow, 0, 1, 2, 3), got {cls}",
                    field="components.fusion.classes",
                )
            self._help_cols = [LEVEL_NAMES.index(lv) for lv in sorted(NEED_LEVELS)]
        else:
            raise BundleError(f"expected target 'binary' or 'levels', got {target!r}", field="components.fusion.target")
    @classmethod
    def load(cls, bundle_dir: Path, entry: Mapping[str, Any], *, layout: FeatureLayout) -> FusionModel:
        try:
            file = entry["file"]
            target = entry["target"]
            classes = entry["classes"]
        except KeyError as exc:
            raise BundleError(f"missing key {exc.args[0]!r}", field="components.fusion") from None
        session = create_session(bundle_dir / str(file), field="components.fusion.file")
        return cls(session, target=str(target), classes=classes, layout=layout,
                   calibration=_calibration(entry.get("calibration")))

    def predict(self, windows: np.ndarray) -> FusionOutput:
        """Score ``windows`` (n, n_features: rows of the layout) with attributions, in one ONNX call."""
        x = np.ascontiguousarray(windows, dtype=np.float32)
        n = x.shape[0]
        if x.ndim != 2 or x.shape[1] != self.n_features:
            raise ValueError(f"expected windows of shape (n, {self.n_features}), got {x.shape}")
        if n == 0:
            return FusionOutput(np.zeros(0), np.zeros((0, 3)), None if self.target == "binary" else np.zeros((0, 5)))
        batch = np.empty((4, n, self.n_features), dtype=np.float32)
        batch[:] = x
        neutral = self.layout.neutral_row
        for m, cols in enumerate(self.layout.modality_columns):
            batch[m + 1][:, cols] = neutral[cols]
        probs = self._session.run([self._prob_output], {self._input: batch.reshape(4 * n, self.n_features)})[0]
        probs = np.asarray(probs, dtype=np.float64).reshape(4, n, -1)
        p_help = probs[:, :, self._help_cols].sum(axis=2)
        if self.calibration is not None:
            a, b = self.calibration
            q = np.clip(p_help, 1e-6, 1.0 - 1e-6)
            p_help = 1.0 / (1.0 + np.exp(-(a * np.log(q / (1.0 - q)) + b)))
        p = p_help[0]
        attribution = (p[None, :] - p_help[1:]).T
        levels = probs[0] if self.target == "levels" else None
        return FusionOutput(p, attribution, levels)


def _calibration(entry: Any) -> tuple[float, float] | None:
    """``components.fusion.calibration`` of a manifest (absent: none)."""
    if entry is None:
        return None
    field = "components.fusion.calibration"
    if not isinstance(entry, Mapping) or entry.get("kind") != "platt":
        raise BundleError('expected {"kind": "platt", "a": ..., "b": ...}', field=field)
    a, b = entry.get("a"), entry.get("b")
    for name, v in (("a", a), ("b", b)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or abs(v) > 1e3:
            raise BundleError(f"expected a finite number of magnitude at most 1000, got {v!r}", field=f"{field}.{name}")
    assert isinstance(a, (int, float)) and isinstance(b, (int, float))
    if a <= 0:
        raise BundleError(f"expected a > 0 (an increasing calibration), got {a}", field=f"{field}.a")
    return float(a), float(b)
