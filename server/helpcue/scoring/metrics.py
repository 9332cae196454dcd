"""Precision, recall and F1 of binary decisions, with grouped bootstrap intervals.

Runtime code (the batch scorer uses it; training re-exports it from
``helpcue_export.metrics``): numpy only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

__all__ = ["best_threshold", "bootstrap_f1_ci", "prf", "prf_defined"]


def prf(y_true: npt.ArrayLike, y_pred: npt.ArrayLike) -> dict[str, float]:
    """Precision, recall, F1 and support of boolean predictions (0 where undefined)."""
    t = np.asarray(y_true, dtype=bool)
    p = np.asarray(y_pred, dtype=bool)
    tp = int(np.sum(t & p))
    fp = int(np.sum(~t & p))
    fn = int(np.sum(t & ~p))
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "f1": f1, "positives": int(t.sum()), "n": int(t.size)}


def prf_defined(y_true: npt.ArrayLike, y_pred: npt.ArrayLike) -> dict[str, float | None]:
    """Like :func:`prf`, but ``None`` where a score is undefined, for reports.

    Precision is undefined when nothing is predicted positive, recall when there is no
    positive label, and F1 (their harmonic mean) when either is undefined. (F1 is 0 when
    both are defined and 0.)
    """
    out: dict[str, float | None] = dict(prf(y_true, y_pred))
    t = np.asarray(y_true, dtype=bool)
    p = np.asarray(y_pred, dtype=bool)
    if not p.any():
        out["precision"] = None
    if not t.any():
        out["recall"] = None
    if out["precision"] is None or out["recall"] is None:
        out["f1"] = None
    return out


def best_threshold(y_true: npt.ArrayLike, p: npt.ArrayLike, grid: Sequence[float] | None = None) -> float:
    """The threshold on ``p`` that maximises F1 (ties → the one closest to 0.5)."""
    pa = np.asarray(p, dtype=np.float64)
    thresholds = np.asarray(grid if grid is not None else np.round(np.arange(0.2, 0.81, 0.02), 2))
    scores = [prf(y_true, pa >= th)["f1"] for th in thresholds]
    best = max(scores)
    candidates = [float(th) for th, s in zip(thresholds, scores, strict=True) if s >= best - 1e-12]
    return min(candidates, key=lambda th: abs(th - 0.5))


def bootstrap_f1_ci(
    y_true: npt.ArrayLike, y_pred: npt.ArrayLike, groups: npt.ArrayLike, *, n_boot: int = 1000, seed: int = 0
) -> tuple[float, float]:
    """95 % interval of F1, resampling whole groups (participants) with replacement."""
    t = np.asarray(y_true, dtype=bool)
    p = np.asarray(y_pred, dtype=bool)
    g = np.asarray(groups)
    rng = np.random.default_rng(seed)
    ids = np.unique(g)
    index = {k: np.flatnonzero(g == k) for k in ids.tolist()}
    f1s = []
    for _ in range(n_boot):
        pick = rng.choice(ids, size=len(ids), replace=True)
        rows = np.concatenate([index[k] for k in pick.tolist()])
        f1s.append(prf(t[rows], p[rows])["f1"])
    lo, hi = np.percentile(f1s, [2.5, 97.5])
    return float(lo), float(hi)
