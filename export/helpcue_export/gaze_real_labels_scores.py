"""The scores of :mod:`helpcue_export.gaze_real_labels`: one participant's labelled ticks
driven by gaze alone, the gaze-only and time-only models trained leave-one-participant-out,
AUC (plain and time-matched) and the circular label shift of the shuffled-label control.
The module docstring there says what each is and why."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from helpcue.engine import NeedEngine
from helpcue.gaze_analyzer import NO_FACE
from helpcue.inputs import NeedEstimate
from helpcue.recordings.folders import Recording
from helpcue.recordings.labels import LEVELS, NEED_LEVELS, level_indices_at
from scipy.stats import rankdata

__all__ = ["AFTER_S", "GAZE_FEATURES", "GAZE_SCORES", "MIN_SHIFT_TICKS", "SCORES", "TIME_BANDWIDTH_S",
           "BoolArray", "FloatArray", "ParticipantTicks", "auc", "circular_shift", "gaze_only_estimates",
           "gaze_only_ticks", "lopo_gaze_scores", "lopo_time_scores", "matched_auc", "scores_of", "window_features"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: The first seconds of a session, left out of the "after" figures (the window's length at 1 Hz).
AFTER_S = 20.0
#: A shift moves each participant's labels by at least this many ticks (either way).
MIN_SHIFT_TICKS = 5
#: Half-width of the time model's window of elapsed time (s), fixed before any result.
TIME_BANDWIDTH_S = 2.0
#: What the gaze-only model reads at each tick, over the last window_len ticks that exist.
GAZE_FEATURES: tuple[str, ...] = ("mutual_mean", "confirmatory_mean", "mutual_now", "confirmatory_now",
                                  "center_share", "task_share", "away_share", "no_face_share", "change_rate")
#: The scores ranked against the labels, gaze first, then the time controls.
SCORES: tuple[str, ...] = ("bundle_p_need", "mutual_gaze", "confirmatory_gaze", "gaze_model", "elapsed_time",
                           "time_model")
GAZE_SCORES: tuple[str, ...] = SCORES[:4]
_NEED = np.array([LEVELS.index(lv) for lv in sorted(NEED_LEVELS)])


@dataclass(frozen=True)
class ParticipantTicks:
    """One participant's labelled fusion ticks, gaze alone through the bundle."""

    name: str
    elapsed_s: FloatArray  # seconds since the session started
    need: BoolArray
    p_need: FloatArray
    needs_help: BoolArray
    mutual: FloatArray
    confirmatory: FloatArray
    directions: tuple[str, ...]
    #: When automatic calibration first found Center (session seconds), None if never.
    center_found_s: float | None

    @property
    def after(self) -> BoolArray:
        return self.elapsed_s >= AFTER_S


def gaze_only_estimates(engine: NeedEngine, rec: Recording) -> list[NeedEstimate]:
    """Every tick of ``rec`` from its gaze alone: its utterances and robot speech are not
    given (as :func:`helpcue_export.evaluate.run_recording` drives a recording, less speech)."""
    ga = engine.params.gaze_analyzer
    session = engine.new_session(**rec.center.session_kwargs(ga.robot_x_rad, ga.robot_y_rad))
    for g in rec.gaze:
        session.push_gaze(g)
    return session.advance(rec.duration_s)


def gaze_only_ticks(engine: NeedEngine, rec: Recording) -> ParticipantTicks:
    """The labelled ticks of ``rec`` (see :func:`gaze_only_estimates`)."""
    ests = gaze_only_estimates(engine, rec)
    t = np.array([e.t_s for e in ests], dtype=np.float64)
    level = level_indices_at(rec.labels, t)
    keep = level >= 0
    found = next((e.t_s for e in ests if e.center_source == "auto"), None)

    def col(values: Sequence[float | bool], dtype: type) -> Any:
        return np.asarray(values, dtype=dtype)[keep]

    return ParticipantTicks(
        name=rec.name,
        elapsed_s=t[keep] - (ests[0].t_s if ests else 0.0),
        need=np.isin(level[keep], _NEED),
        p_need=col([e.p_need for e in ests], np.float64),
        needs_help=col([e.needs_help for e in ests], np.bool_),
        mutual=col([e.mutual_gaze for e in ests], np.float64),
        confirmatory=col([e.confirmatory_gaze for e in ests], np.float64),
        directions=tuple(d for d, k in zip((e.gaze_direction for e in ests), keep.tolist(), strict=True) if k),
        center_found_s=found,
    )


def window_features(p: ParticipantTicks, window_len: int, task_directions: Sequence[str]) -> FloatArray:
    """(n, len(GAZE_FEATURES)): at each tick, over the last ``window_len`` ticks that exist.

    Means and shares, never counts: a feature of the third tick is as large as one of the
    thirtieth for the same gaze, so none can tell how long the session has run."""
    n = len(p.need)
    d = np.asarray(p.directions, dtype=object)
    center, task = d == "Center", np.isin(d, list(task_directions))
    no_face = d == NO_FACE
    away = ~(center | task | no_face)
    changed = np.r_[False, d[1:] != d[:-1]]
    out = np.zeros((n, len(GAZE_FEATURES)))
    for i in range(n):
        a = max(0, i - window_len + 1)
        w = slice(a, i + 1)
        out[i] = (p.mutual[w].mean(), p.confirmatory[w].mean(), p.mutual[i], p.confirmatory[i],
                  center[w].mean(), task[w].mean(), away[w].mean(), no_face[w].mean(),
                  changed[a + 1:i + 1].mean() if i > a else 0.0)
    return out


def auc(need: npt.ArrayLike, score: npt.ArrayLike) -> float | None:
    """Area under the ROC curve of ``score`` for ``need`` (ties count half); None with one class."""
    y = np.asarray(need, dtype=bool)
    n1 = int(y.sum())
    n0 = y.size - n1
    if n1 == 0 or n0 == 0:
        return None
    ranks = rankdata(np.asarray(score, dtype=np.float64))
    return float((ranks[y].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def matched_auc(need: npt.ArrayLike, score: npt.ArrayLike, elapsed_s: npt.ArrayLike,
                bandwidth_s: float = TIME_BANDWIDTH_S) -> float | None:
    """AUC over the (need, calm) pairs of ticks at most ``bandwidth_s`` apart in elapsed time
    (ties count half): how well ``score`` ranks need against calm *at the same time of the
    session*, so time itself scores about 0.5 on it. None without such a pair."""
    y = np.asarray(need, dtype=bool)
    s = np.asarray(score, dtype=np.float64)
    t = np.asarray(elapsed_s, dtype=np.float64)
    near = np.abs(t[y][:, None] - t[~y][None, :]) <= bandwidth_s + 1e-9
    pairs = int(near.sum())
    if pairs == 0:
        return None
    a, b = s[y][:, None], s[~y][None, :]
    return float((((a > b) + 0.5 * (a == b)) * near).sum() / pairs)


def lopo_gaze_scores(features: Sequence[FloatArray], labels: Sequence[BoolArray]) -> list[FloatArray]:
    """Each participant's P(need) from a gaze-only logistic regression trained on the others."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    out = []
    for i in range(len(features)):
        x = np.vstack([f for j, f in enumerate(features) if j != i])
        y = np.concatenate([lb for j, lb in enumerate(labels) if j != i])
        model = make_pipeline(StandardScaler(), LogisticRegression(C=1.0, max_iter=1000))
        model.fit(x, y)
        out.append(np.asarray(model.predict_proba(features[i])[:, 1], dtype=np.float64))
    return out


def lopo_time_scores(elapsed: Sequence[FloatArray], labels: Sequence[BoolArray]) -> list[FloatArray]:
    """Each participant's score from elapsed time alone, learnt from the others: the need
    share of their ticks within :data:`TIME_BANDWIDTH_S` of the same elapsed time (of the
    nearest elapsed time they have, past the end of every other session)."""
    out = []
    for i in range(len(elapsed)):
        t = np.concatenate([e for j, e in enumerate(elapsed) if j != i])
        y = np.concatenate([lb for j, lb in enumerate(labels) if j != i]).astype(np.float64)
        scores = np.empty(len(elapsed[i]))
        for k, ti in enumerate(elapsed[i].tolist()):
            near = np.abs(t - min(ti, float(t.max()))) <= TIME_BANDWIDTH_S + 1e-9
            scores[k] = y[near].mean()
        out.append(scores)
    return out


def circular_shift(labels: Sequence[BoolArray], rng: np.random.Generator) -> list[BoolArray]:
    """Each participant's labels rolled by its own random offset, at least
    :data:`MIN_SHIFT_TICKS` ticks from the true alignment either way (one tick at least
    for a session too short for that)."""
    out = []
    for y in labels:
        n = len(y)
        lo = min(MIN_SHIFT_TICKS, max(1, (n - 1) // 2))
        out.append(np.roll(y, int(rng.integers(lo, n - lo + 1))) if n > 1 else y.copy())
    return out


# ----------------------------------------------------------------------------- scores


def scores_of(parts: Sequence[ParticipantTicks], features: Sequence[FloatArray],
            labels: Sequence[BoolArray]) -> dict[str, list[FloatArray]]:
    """Every score (:data:`SCORES`) of every participant, the trained ones trained on ``labels``."""
    elapsed = [p.elapsed_s for p in parts]
    return {
        "bundle_p_need": [p.p_need for p in parts],
        "mutual_gaze": [p.mutual for p in parts],
        "confirmatory_gaze": [p.confirmatory for p in parts],
        "gaze_model": lopo_gaze_scores(features, labels),
        "elapsed_time": elapsed,
        "time_model": lopo_time_scores(elapsed, labels),
    }
