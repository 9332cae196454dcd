"""Precision, recall and F1 of binary decisions, with grouped bootstrap intervals.

Runtime code (the batch scorer uses it; training re-exports it from
``helpcue_export.metrics``): numpy only.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["ATTRIBUTION_S", "CHANGE_COLLAR_S", "KERNEL_DRIFT", "LabelChange", "best_threshold", "bootstrap_f1_ci",
           "bootstrap_f1_difference_ci", "change_delays", "change_follow_times", "changes_without_a_tick",
           "collar_mask", "delay_summary",
           "flip_bounds", "label_changes",
           "labelled_report", "need_episode_delays", "prf", "prf_defined"]

#: How far a score may drift between machines whose numeric kernels differ (AVX2,
#: AVX-512, ...): the same inputs give the same bundle's P within this. It is the golden
#: tolerance a built bundle states for its own outputs (``manifest.golden.tolerance``),
#: which ``helpcue models validate`` holds every machine to; measured, the default
#: bundle's text and fusion outputs are bit-identical under an emulated AVX2-only CPU and
#: natively with AVX-512 (``tests/test_default_bundle.py``).
KERNEL_DRIFT = 1e-5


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


def flip_bounds(y_true: npt.ArrayLike, score: npt.ArrayLike, threshold: float, *, strict: bool = False,
                drift: float = KERNEL_DRIFT) -> dict[str, Any]:
    """How far F1 and the false-alarm rate of ``score >= threshold`` (``>`` when ``strict``)
    can move when every score within ``drift`` of the threshold falls on the other side:
    ``{"borderline": n, "f1": [lo, hi], "false_alarm_rate": [lo, hi]}`` (exact bounds: F1
    rises with true positives and falls with false ones). A figure measured on another
    machine lies within these when the scores agree within ``drift``."""
    y = np.asarray(y_true, dtype=bool)
    s = np.asarray(score, dtype=np.float64)
    pred = s > threshold if strict else s >= threshold
    near = np.abs(s - threshold) <= drift

    def f1_fa(p: npt.NDArray[np.bool_]) -> tuple[float, float | None]:
        fa = float(p[~y].mean()) if (~y).any() else None
        return prf(y, p)["f1"], fa

    best = np.where(near, y, pred)       # borderline positives flagged, borderline calm ticks not
    worst = np.where(near, ~y, pred)
    (f_hi, fa_lo), (f_lo, fa_hi) = f1_fa(best), f1_fa(worst)
    return {"borderline": int(near.sum()), "drift": drift, "f1": [f_lo, f_hi],
            "false_alarm_rate": None if fa_lo is None or fa_hi is None else [fa_lo, fa_hi]}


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


def _group_resamples(groups: npt.ArrayLike, n_boot: int, seed: int) -> Iterator[np.ndarray]:
    """Row indices of ``n_boot`` resamples of whole groups (participants) with replacement."""
    g = np.asarray(groups)
    rng = np.random.default_rng(seed)
    ids = np.unique(g)
    index = {k: np.flatnonzero(g == k) for k in ids.tolist()}
    for _ in range(n_boot):
        pick = rng.choice(ids, size=len(ids), replace=True)
        yield np.concatenate([index[k] for k in pick.tolist()])


def bootstrap_f1_ci(
    y_true: npt.ArrayLike, y_pred: npt.ArrayLike, groups: npt.ArrayLike, *, n_boot: int = 1000, seed: int = 0
) -> tuple[float, float]:
    """95 % interval of F1, resampling whole groups (participants) with replacement."""
    t = np.asarray(y_true, dtype=bool)
    p = np.asarray(y_pred, dtype=bool)
    f1s = [prf(t[rows], p[rows])["f1"] for rows in _group_resamples(groups, n_boot, seed)]
    lo, hi = np.percentile(f1s, [2.5, 97.5])
    return float(lo), float(hi)


def bootstrap_f1_difference_ci(
    y_true: npt.ArrayLike, pred_a: npt.ArrayLike, pred_b: npt.ArrayLike, groups: npt.ArrayLike, *,
    n_boot: int = 1000, seed: int = 0,
) -> tuple[float, float]:
    """95 % interval of F1(``pred_a``) − F1(``pred_b``) on the same ticks, resampling whole
    groups (participants) with replacement: paired, so what the two share cancels."""
    t = np.asarray(y_true, dtype=bool)
    a = np.asarray(pred_a, dtype=bool)
    b = np.asarray(pred_b, dtype=bool)
    diffs = [prf(t[rows], a[rows])["f1"] - prf(t[rows], b[rows])["f1"]
             for rows in _group_resamples(groups, n_boot, seed)]
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return float(lo), float(hi)


def need_episode_delays(need: npt.ArrayLike, decision: npt.ArrayLike, t_s: npt.ArrayLike,
                        groups: npt.ArrayLike) -> dict[str, float | int | None]:
    """How long after a need begins the decision first says "needs help".

    An episode is a run of consecutive ticks labelled need within one recording; its delay
    is the time from its first tick to its first tick with a positive decision (episodes
    never flagged are ``missed``). Median and mean are over the detected episodes.
    """
    n = np.asarray(need, dtype=bool)
    d = np.asarray(decision, dtype=bool)
    t = np.asarray(t_s, dtype=np.float64)
    g = np.asarray(groups)
    delays: list[float] = []
    episodes = 0
    i = 0
    while i < n.size:
        if not n[i]:
            i += 1
            continue
        j = i
        while j + 1 < n.size and n[j + 1] and g[j + 1] == g[i]:
            j += 1
        episodes += 1
        hit = np.flatnonzero(d[i:j + 1])
        if hit.size:
            delays.append(float(t[i + hit[0]] - t[i]))
        i = j + 1
    return {"episodes": episodes, "detected": len(delays), "missed": episodes - len(delays),
            "median_s": float(np.median(delays)) if delays else None,
            "mean_s": float(np.mean(delays)) if delays else None}


def labelled_report(need: npt.ArrayLike, decision: npt.ArrayLike, p_need: npt.ArrayLike,
                    language_decision: npt.ArrayLike, t_s: npt.ArrayLike, groups: npt.ArrayLike,
                    *, n_boot: int = 1000) -> dict[str, Any]:
    """Scores of need decisions over labelled ticks, beside the baselines they must beat.

    ``need``: the truth per tick (levels 2–3); ``decision``: the engine's ``needs_help``;
    ``p_need``: its P(need); ``language_decision``: the language component alone at 0.5;
    ``t_s`` and ``groups`` (recording of each tick, ticks in time order within one) give
    the delays and the interval. Returns ``fusion``, ``language_alone`` and
    ``always_help`` (precision, recall, F1 and ``false_alarm_rate``: the share of calm
    ticks flagged), ``mean_p_need`` in need and calm time and their ``separation``,
    ``delay`` (:func:`need_episode_delays`) for fusion and language alone, and, when there
    are two or more recordings, 95 % intervals over recordings of the fusion F1 and of its
    difference from language alone's (paired: :func:`bootstrap_f1_difference_ci`).
    """
    y = np.asarray(need, dtype=bool)
    calm = ~y
    p = np.asarray(p_need, dtype=np.float64)
    g = np.asarray(groups)

    def scored(pred: npt.ArrayLike) -> dict[str, float | int | None]:
        q = np.asarray(pred, dtype=bool)
        out: dict[str, float | int | None] = dict(prf_defined(y, q))
        out["false_alarm_rate"] = float(q[calm].mean()) if calm.any() else None
        return out

    dec = np.asarray(decision, dtype=bool)
    lang = np.asarray(language_decision, dtype=bool)
    need_p = float(p[y].mean()) if y.any() else None
    calm_p = float(p[calm].mean()) if calm.any() else None
    report: dict[str, Any] = {
        "ticks": int(y.size), "need_ticks": int(y.sum()), "calm_ticks": int(calm.sum()),
        "recordings": int(np.unique(g).size),
        "fusion": scored(dec),
        "language_alone": scored(lang),
        "always_help": scored(np.ones_like(y)),
        "mean_p_need": {"need": need_p, "calm": calm_p,
                        "separation": None if need_p is None or calm_p is None else need_p - calm_p},
        "delay": {"fusion": need_episode_delays(y, dec, t_s, g),
                  "language_alone": need_episode_delays(y, lang, t_s, g)},
    }
    if n_boot and np.unique(g).size >= 2 and y.any() and dec.any():
        lo, hi = bootstrap_f1_ci(y, dec, g, n_boot=n_boot)
        report["fusion_f1_ci95"] = [lo, hi]
        lo, hi = bootstrap_f1_difference_ci(y, dec, lang, g, n_boot=n_boot)
        report["fusion_minus_language_f1_ci95"] = [lo, hi]
    return report


# ----------------------------------------------------------------------------- label changes
#: Ticks from the start of an utterance that changes the label until this long (s) after
#: its end are not scored: no causal system can know the change sooner.
CHANGE_COLLAR_S = 1.5
#: A label change is made by an utterance that starts within this window (s) around it: up
#: to 0.5 s before (a transcript's start leads the speech by the voice detector's padding)
#: and 1.5 s after (a simulated need stay starts a moment before its request, in whole
#: seconds; a real-input label changes at the utterance's start).
ATTRIBUTION_S = (0.5, 1.5)


@dataclass(frozen=True)
class LabelChange:
    """A change of the need label within one recording.

    ``t_s``: when it changes; ``to_need``: calm → need (True) or need → calm (False);
    ``said``: (start_s, end_s) of the utterance that makes it, its end as heard (the
    transcript's end), or None when no utterance does (a need that times out, a silent
    one); ``until_s``: the end of the window in which the decision must follow it — the
    next utterance's start, the next change or the recording's end, whichever is first.
    """

    t_s: float
    to_need: bool
    said: tuple[float, float] | None
    until_s: float


def label_changes(need_spans: Sequence[tuple[float, float, bool]], said: Sequence[tuple[float, float]], *,
                  end_s: float, attribution_s: tuple[float, float] = ATTRIBUTION_S,
                  said_help: Sequence[bool | None] | None = None) -> list[LabelChange]:
    """The changes of the need label in ``need_spans`` ((start_s, end_s, need), in time
    order), each with the utterance of ``said`` ((start_s, end_s), as heard, in time
    order) that makes it: of those that start from ``attribution_s[0]`` before it to
    ``attribution_s[1]`` after it, the one that starts closest to it. With ``said_help``
    (per utterance: a help request, a calm remark, or None if not known), a need starts
    only by a request and ends only by a calm remark. A change is a boundary between
    adjacent spans whose need differs (gaps and the recording's start and end are not
    changes)."""
    before, after = attribution_s
    kinds = list(said_help) if said_help is not None else [None] * len(said)
    if len(kinds) != len(said):
        raise ValueError(f"said_help has {len(kinds)} entries for {len(said)} utterances")
    found = [(b0, n1) for (_a0, b0, n0), (a1, _b1, n1) in itertools.pairwise(need_spans)
             if n0 != n1 and abs(b0 - a1) < 1e-9]
    out: list[LabelChange] = []
    for k, (c, up) in enumerate(found):
        near = [u for u, h in zip(said, kinds, strict=True)
                if c - before <= u[0] <= c + after and (h is None or h == up)]
        who = min(near, key=lambda u: abs(u[0] - c)) if near else None
        since = who[0] if who else c
        nxt_said = min((a for a, _ in said if a > since + 1e-9), default=end_s)
        nxt_change = found[k + 1][0] if k + 1 < len(found) else end_s
        out.append(LabelChange(c, up, (who[0], who[1]) if who else None, min(nxt_said, nxt_change, end_s)))
    return out


def collar_mask(t_s: npt.ArrayLike, changes: Sequence[LabelChange], *,
                collar_s: float = CHANGE_COLLAR_S) -> npt.NDArray[np.bool_]:
    """True for the ticks to score: all but those from the start of an utterance that
    changes the label (or the change, if earlier) until ``collar_s`` after its end. A
    change no utterance makes has no collar: its ticks are scored (a need that ends by a
    horizon with no new speech is the system's to know)."""
    t = np.asarray(t_s, dtype=np.float64)
    keep = np.ones(t.shape, dtype=bool)
    for ch in changes:
        if ch.said is not None:
            keep &= ~((t >= min(ch.t_s, ch.said[0])) & (t < ch.said[1] + collar_s))
    return keep


def change_follow_times(decision: npt.ArrayLike, t_s: npt.ArrayLike, changes: Sequence[LabelChange], *,
                        to_need: bool) -> list[float | None]:
    """For each change of ``changes`` made by an utterance in the direction ``to_need``
    (True: a request after calm time; False: a calm remark after a need), the time from
    the utterance's end (as heard) to the first tick at or after it whose decision is
    ``to_need`` ("needs help" for a request, "no help" for a calm remark), or None when
    its window (:attr:`LabelChange.until_s`: before the next utterance or change) holds no
    such tick. A change whose window holds no tick at all (the next utterance comes
    sooner than the next tick) is left out: nothing could follow it
    (:func:`changes_without_a_tick` counts them). ``decision`` and ``t_s`` are one
    recording's ticks, in time order."""
    d = np.asarray(decision, dtype=bool)
    t = np.asarray(t_s, dtype=np.float64)
    out: list[float | None] = []
    for ch in changes:
        if ch.to_need != to_need or ch.said is None:
            continue
        window = (t >= ch.said[1]) & (t < ch.until_s)
        if not window.any():
            continue
        hit = np.flatnonzero(window & (d == to_need))
        out.append(float(t[hit[0]] - ch.said[1]) if hit.size else None)
    return out


def changes_without_a_tick(t_s: npt.ArrayLike, changes: Sequence[LabelChange]) -> int:
    """How many spoken changes have no tick between their utterance's end and the end of
    their window (:func:`change_follow_times` leaves them out)."""
    t = np.asarray(t_s, dtype=np.float64)
    return sum(1 for ch in changes
               if ch.said is not None and not ((t >= ch.said[1]) & (t < ch.until_s)).any())


def delay_summary(times: Sequence[float | None]) -> dict[str, float | int | None]:
    """``events``, ``followed``, ``missed`` (None) and the median and mean of the others."""
    got = [x for x in times if x is not None]
    return {"events": len(times), "followed": len(got), "missed": len(times) - len(got),
            "median_s": float(np.median(got)) if got else None, "mean_s": float(np.mean(got)) if got else None}


def change_delays(decision: npt.ArrayLike, t_s: npt.ArrayLike, changes: Sequence[LabelChange], *,
                  to_need: bool) -> dict[str, float | int | None]:
    """:func:`delay_summary` of :func:`change_follow_times`: how soon the decision follows
    one recording's spoken changes of one direction, and how many it never followed
    before the next utterance (``missed``)."""
    return delay_summary(change_follow_times(decision, t_s, changes, to_need=to_need))
