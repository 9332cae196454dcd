"""The fusion models stage 2 can train, their calibration and their decision threshold.

* ``monotone_gbt`` (the default): gradient-boosted trees (scikit-learn's
  ``HistGradientBoostingClassifier``) constrained to be monotone increasing in every
  input — each of the 60 window values is evidence of need (mutual gaze, confirmatory
  gaze, language P(help)), so raising any of them can never lower P(need), and with no
  evidence P(need) is at its lowest. Binary target (levels 2–3).
* ``forest``: the paper's random forest, binary or on the five levels.

**Calibration.** The raw output is recalibrated with Platt scaling,
``p = sigmoid(a · logit(p_raw) + b)`` with ``a > 0`` (monotone, so the constraint
survives), fitted on out-of-fold predictions of participant-grouped cross-validation of
the training participants — predictions for people the model had not seen — of the
real-input participants when there are any (``helpcue_export.stage2``).

**Threshold.** The decision threshold is chosen for a false-alarm budget: among the
thresholds that flag at most ``budget`` of the calm ticks (labelled not needing help) of
the training participants' out-of-fold predictions, the one with the best F1 on the
calibration participants (:func:`threshold_under_budget`). A robot that interrupts its
user more than that is not one people keep using; every estimate carries the calibrated
P(need), so a robot can choose its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

__all__ = ["FusionSpec", "export_fusion", "fit_fusion", "fit_platt", "platt", "raw_p_need", "threshold_for_budget",
           "threshold_under_budget"]


@dataclass(frozen=True, kw_only=True)
class FusionSpec:
    """Which fusion model and its hyper-parameters (scikit-learn names)."""

    kind: Literal["monotone_gbt", "forest"] = "monotone_gbt"
    max_iter: int = 150
    learning_rate: float = 0.05
    max_leaf_nodes: int = 15
    min_samples_leaf: int = 40
    l2_regularization: float = 1.0


def fit_fusion(x: np.ndarray, y_help: np.ndarray, spec: FusionSpec, seed: int, *, forest: Any = None,
               levels: np.ndarray | None = None) -> Any:
    """A fitted model: monotone GBT on the binary target, or the paper's forest
    (``forest`` is its :class:`~helpcue_export.train_fusion.ForestSpec`; ``levels`` given:
    trained on the five levels)."""
    if spec.kind == "forest":
        from helpcue_export.train_fusion import fit_forest

        return fit_forest(x, levels if levels is not None else y_help, forest, seed)
    from sklearn.ensemble import HistGradientBoostingClassifier

    model = HistGradientBoostingClassifier(
        max_iter=spec.max_iter, learning_rate=spec.learning_rate, max_leaf_nodes=spec.max_leaf_nodes,
        min_samples_leaf=spec.min_samples_leaf, l2_regularization=spec.l2_regularization,
        monotonic_cst=[1] * x.shape[1], early_stopping=False, random_state=seed,
    )
    return model.fit(x, y_help)


def raw_p_need(model: Any, x: np.ndarray, target: str) -> np.ndarray:
    """P(needs help) before calibration, as scikit-learn computes it."""
    from helpcue_export.train_fusion import p_help_from_proba

    return p_help_from_proba(model.predict_proba(x), model.classes_.tolist(), target)


def _logit(p: np.ndarray) -> np.ndarray:
    q = np.clip(np.asarray(p, dtype=np.float64), 1e-6, 1.0 - 1e-6)
    out: np.ndarray = np.log(q / (1.0 - q))
    return out


def platt(p: np.ndarray, a: float, b: float) -> np.ndarray:
    """``sigmoid(a · logit(p) + b)``: the engine applies exactly this (helpcue.fusion)."""
    out: np.ndarray = 1.0 / (1.0 + np.exp(-(a * _logit(p) + b)))
    return out


def fit_platt(p_oof: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(a, b) of Platt scaling fitted on out-of-fold predictions; (1, 0) when the fit
    would not be increasing or the labels have one class."""
    from sklearn.linear_model import LogisticRegression

    if len(np.unique(y)) < 2:
        return 1.0, 0.0
    lr = LogisticRegression(C=1e4, max_iter=1000).fit(_logit(p_oof)[:, None], y.astype(int))
    a, b = float(lr.coef_[0, 0]), float(lr.intercept_[0])
    return (a, b) if a > 0 else (1.0, 0.0)


def threshold_for_budget(p: np.ndarray, calm: np.ndarray, budget: float) -> float:
    """The lowest threshold (to 1e-4) flagging at most ``budget`` of the ``calm`` ticks."""
    pc = np.sort(np.asarray(p, dtype=np.float64)[np.asarray(calm, dtype=bool)])
    if pc.size == 0:
        return 0.5
    allowed = int(np.floor(budget * pc.size))
    # Flag p >= t: at most `allowed` calm values may be >= t.
    t = pc[pc.size - allowed - 1] + 1e-4 if allowed < pc.size else 0.0
    return float(min(1.0, np.ceil(t * 1e4) / 1e4))


#: A group needs at least this many calm ticks for its own false-alarm budget to bind.
MIN_CALM_TICKS_PER_GROUP = 60


def threshold_under_budget(p: np.ndarray, need: np.ndarray, calm: np.ndarray, budget: float,
                           choose_on: np.ndarray, *, groups: Sequence[np.ndarray] = ()) -> float:
    """The threshold with the best F1 on the ``choose_on`` rows among those flagging at
    most ``budget`` of the ``calm`` rows, and of the calm rows of each of ``groups`` (row
    masks, e.g. the participants of one conversation scenario; a group with fewer than
    :data:`MIN_CALM_TICKS_PER_GROUP` calm ticks sets no bound of its own) (ties: the higher
    threshold); never below the budget's own :func:`threshold_for_budget`."""
    from helpcue.scoring.metrics import prf

    floor = threshold_for_budget(p, calm, budget)
    for g in groups:
        if int((calm & g).sum()) >= MIN_CALM_TICKS_PER_GROUP:
            floor = max(floor, threshold_for_budget(p, calm & g, budget))
    grid = np.unique(np.concatenate([[floor], np.round(np.arange(0.01, 1.0, 0.005), 4)]))
    grid = grid[grid >= floor]
    best, best_f1 = floor, -1.0
    for t in grid.tolist():
        f1 = prf(need[choose_on], p[choose_on] >= t)["f1"]
        if f1 >= best_f1 - 1e-12:
            best, best_f1 = t, max(best_f1, f1)
    return float(best)


def _patch_skl2onnx() -> None:
    """skl2onnx 1.20.0 passes Python ``False`` as ``nodes_missing_value_tracks_true`` of a
    leaf of a histogram GBT, which onnx refuses ("Expected an int, got a boolean"): cast it."""
    from skl2onnx.common import tree_ensemble

    add = tree_ensemble.add_node
    if getattr(add, "_helpcue_int_missing", False):
        return

    def add_node(*args: Any, **kwargs: Any) -> Any:
        if "nodes_missing_value_tracks_true" in kwargs:
            kwargs["nodes_missing_value_tracks_true"] = int(kwargs["nodes_missing_value_tracks_true"])
        return add(*args, **kwargs)

    add_node._helpcue_int_missing = True  # type: ignore[attr-defined]
    tree_ensemble.add_node = add_node


def export_fusion(model: Any, n_features: int, path: Path) -> None:
    """Write the model as ONNX with a ``probabilities`` output (no ZipMap)."""
    from skl2onnx import to_onnx

    _patch_skl2onnx()
    onx = to_onnx(model, np.zeros((1, n_features), dtype=np.float32), options={id(model): {"zipmap": False}},
                  target_opset={"": 17, "ai.onnx.ml": 3})
    path.write_bytes(onx.SerializeToString())
