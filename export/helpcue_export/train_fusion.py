"""Stage 2 of training: component outputs (DS1) → sliding windows → random forest.

The paper's procedure, with our names:

1. *DS1*: run the architecture (the engine's component stage, with the stage-1 text
   model in onnxruntime) over each labelled recording; every fusion tick gives
   ``t_s``, the five channels of :data:`helpcue.fusion_input.CHANNELS` (mutual and
   confirmatory gaze, the language value, the P(help) in force and its recency),
   ``gaze_direction`` and the label level at ``t_s``. :func:`write_ds1` saves one CSV per
   recording (documented in ``docs/training.md``).
2. Fusion inputs: :meth:`helpcue.fusion_input.FeatureLayout.rows` turns a recording's
   channels into the rows the model reads, padded with neutral values at the start —
   exactly what the engine feeds the model online (a test checks they are equal).
3. The model: binary (levels 2–3 = needs help) or on the five levels; folds are split
   by recording (participant), never by row.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from helpcue.fusion_input import CHANNELS, FeatureLayout
from helpcue.params import EngineParams
from helpcue.recordings.folders import Recording
from helpcue.recordings.labels import LEVELS, NEED_LEVELS, level_indices_at
from helpcue.session import SessionState
from helpcue.text import TextClassifier

__all__ = [
    "DS1",
    "ForestSpec",
    "compute_ds1",
    "fit_forest",
    "read_ds1",
    "write_ds1",
]

DS1_COLUMNS = ("t_s", *CHANNELS, "gaze_direction", "level")
_HELP_CODES = np.array([LEVELS.index(lv) for lv in sorted(NEED_LEVELS)])


@dataclass(frozen=True)
class DS1:
    """Component outputs of one recording at the fusion rate, with labels."""

    name: str
    t_s: np.ndarray
    components: np.ndarray  # (n, 5): the channels of helpcue.fusion_input.CHANNELS
    direction: tuple[str, ...]
    level: np.ndarray  # (n,) int8 index into LEVELS, -1 = unlabelled

    @property
    def needs_help(self) -> np.ndarray:
        return np.isin(self.level, _HELP_CODES)

    @property
    def labelled(self) -> np.ndarray:
        return self.level >= 0


def compute_ds1(rec: Recording, params: EngineParams, text: TextClassifier) -> DS1:
    """Run the component stage over a whole recording (the paper's DS1)."""
    ga = params.gaze_analyzer
    state = SessionState(params, **rec.center.session_kwargs(ga.robot_x_rad, ga.robot_y_rad))
    for r in rec.robot_speech:
        state.push_robot_speech(r)
    if rec.utterances:
        ps = text.predict([u.text for u in rec.utterances]).tolist()
        for u, p in zip(rec.utterances, ps, strict=True):
            state.push_language(u, p)
    for g in rec.gaze:
        state.push_gaze(g)
    ticks = state.collect(rec.duration_s)
    t = np.array([k.t_s for k in ticks])
    comps = np.array([(k.mutual_gaze, k.confirmatory_gaze, k.language, k.language_p, k.language_recency)
                      for k in ticks], dtype=np.float64)
    return DS1(
        name=rec.name,
        t_s=t,
        components=comps.reshape(-1, len(CHANNELS)),
        direction=tuple(k.gaze_direction for k in ticks),
        level=level_indices_at(rec.labels, t),
    )


def write_ds1(ds1: DS1, path: Path) -> None:
    """One CSV per recording: ``t_s``, the channels (:data:`DS1_COLUMNS`), ``gaze_direction``,
    ``level`` (empty where unlabelled); floats written with full precision (repr)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(DS1_COLUMNS)
        for i in range(len(ds1.t_s)):
            lv = int(ds1.level[i])
            w.writerow([repr(float(ds1.t_s[i])), *(repr(v) for v in ds1.components[i].tolist()), ds1.direction[i],
                        LEVELS[lv] if lv >= 0 else ""])


def read_ds1(path: Path) -> DS1:
    """A DS1 file; one written before the language state was kept (no ``language_p`` and
    ``language_recency`` columns) reads with ``language_p`` = ``language`` and recency 0,
    which only the ``window`` layout (that ignores both) may train on."""
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["t_s"]) for r in rows])
    old = {"language_p": "language", "language_recency": None}
    comps = np.array([[float(r[c] if c in r else (r[str(old[c])] if old[c] else 0.0))
                       for c in CHANNELS] for r in rows])
    level = np.array([LEVELS.index(r["level"]) if r["level"] else -1 for r in rows], dtype=np.int8)
    return DS1(path.stem, t, comps.reshape(-1, len(CHANNELS)), tuple(r["gaze_direction"] for r in rows), level)


@dataclass(frozen=True, kw_only=True)
class ForestSpec:
    """Random-forest hyper-parameters (scikit-learn names)."""

    n_estimators: int = 100
    min_samples_leaf: int = 20
    max_depth: int | None = 16
    max_features: str = "sqrt"
    n_jobs: int = 2


def fit_forest(x: np.ndarray, y: np.ndarray, spec: ForestSpec, seed: int) -> Any:
    """A fitted ``RandomForestClassifier`` (binary 0/1 or level indices 0..4)."""
    from sklearn.ensemble import RandomForestClassifier

    rf = RandomForestClassifier(
        n_estimators=spec.n_estimators,
        min_samples_leaf=spec.min_samples_leaf,
        max_depth=spec.max_depth,
        max_features=spec.max_features,
        n_jobs=spec.n_jobs,
        random_state=seed,
    )
    rf.fit(x, y)
    return rf


def stack(ds1s: Sequence[DS1], layout: FeatureLayout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fusion inputs (``layout``'s rows), level indices and group (recording index) of the
    labelled ticks of ``ds1s``."""
    xs, levels, groups = [np.zeros((0, layout.n_features), np.float32)], [], []
    for gi, d in enumerate(ds1s):
        w = layout.rows(d.components)
        keep = d.labelled
        xs.append(w[keep])
        levels.append(d.level[keep])
        groups.append(np.full(int(keep.sum()), gi))
    return (np.vstack(xs), np.concatenate(levels or [np.zeros(0)]).astype(np.int64),
            np.concatenate(groups or [np.zeros(0, int)]))


def help_target(levels: np.ndarray) -> np.ndarray:
    return np.isin(levels, _HELP_CODES).astype(np.int64)


def p_help_from_proba(proba: np.ndarray, classes: Sequence[int], target: str) -> np.ndarray:
    """P(needs help) from ``predict_proba`` of a binary or a levels forest."""
    cls = list(classes)
    if target == "binary":
        cols = [cls.index(1)] if 1 in cls else []
    else:
        cols = [cls.index(c) for c in _HELP_CODES.tolist() if c in cls]
    p: np.ndarray = proba[:, cols].sum(axis=1)
    return p


def export_forest(rf: Any, n_features: int, path: Path) -> None:
    """Write the forest as ONNX (``probabilities`` output, no ZipMap)."""
    from skl2onnx import to_onnx

    onx = to_onnx(
        rf,
        np.zeros((1, n_features), dtype=np.float32),
        options={id(rf): {"zipmap": False}},
        target_opset={"": 17, "ai.onnx.ml": 3},
    )
    path.write_bytes(onx.SerializeToString())
