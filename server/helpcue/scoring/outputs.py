"""What ``helpcue score`` writes: timelines, utterances, summaries and scores against labels.

Per recording, in ``OUT/<name>/``:

* ``timeline.csv`` — one row per estimate, every field flat (``attribution_*``,
  ``level_*`` when the bundle gives levels) plus ``label`` / ``label_needs_help`` when
  labels were given;
* ``timeline.jsonl`` — the same estimates as JSON lines, every :class:`~helpcue.inputs.NeedEstimate`
  field with ``attribution`` and ``levels`` as objects, and ``label`` /
  ``label_needs_help`` (null where unlabelled) when labels were given;
* ``utterances.csv`` — what the engine heard: ``start_s,end_s,text,p_help,source``;
* ``summary.json`` — counts, time in need, timings and speed, warnings, the replay check
  of an MCAP recording, and scores against labels;
* ``timeline.png`` — the plot (:mod:`helpcue.scoring.plot`).

``OUT/summary.json`` holds one entry per recording, the failed ones with their error, and
scores pooled over all labelled recordings.

Scores: each estimate is one decision at its tick time ``t``; the label is the level of
the span covering ``t`` (unlabelled ticks are not scored); the truth is "needs help" =
level 2 or 3, the prediction ``needs_help`` (``p_need >= threshold``).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from helpcue.fusion import LEVEL_NAMES, MODALITIES
from helpcue.recordings.labels import LEVELS, NEED_LEVELS, level_indices_at
from helpcue.scoring.metrics import bootstrap_f1_ci, labelled_report, prf_defined
from helpcue.scoring.runner import ScoreResult

__all__ = ["center_summary", "pooled_scores", "recording_scores", "score_text", "summary_of", "write_recording",
           "write_run_summary"]

#: Language alone says "needs help" at this P(help), as the paper reads a component model.
LANGUAGE_THRESHOLD = 0.5
_NEED_CODES = np.array([LEVELS.index(lv) for lv in sorted(NEED_LEVELS)], dtype=np.int8)


def score_text(value: float | None, digits: int = 3) -> str:
    """A score for people: ``digits`` decimals, ``n/a`` when undefined (None)."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def _labels_at(result: ScoreResult) -> np.ndarray:
    return level_indices_at(result.labels, [e.t_s for e in result.estimates])


def _labelled(result: ScoreResult) -> tuple[np.ndarray, ...]:
    codes = _labels_at(result)
    keep = codes >= 0
    ests = result.estimates
    y_true = np.isin(codes[keep], _NEED_CODES)
    decision = np.array([e.needs_help for e in ests], dtype=bool)[keep]
    p = np.array([e.p_need for e in ests], dtype=np.float64)[keep]
    lang = np.array([e.language for e in ests], dtype=np.float64)[keep]
    t = np.array([e.t_s for e in ests], dtype=np.float64)[keep]
    return codes, keep, y_true, decision, p, lang, t


def recording_scores(result: ScoreResult) -> dict[str, Any] | None:
    """Precision/recall/F1 of ``needs_help`` against the labels (None without labels),
    beside the baselines (:func:`~helpcue.scoring.metrics.labelled_report`: language alone
    at 0.5, always "needs help", false alarms on calm ticks, mean P(need) in need and calm
    time, delays). A score that is undefined (no positive label, or no positive
    prediction) is None."""
    if not result.labels:
        return None
    codes, keep, y_true, y_pred, p, lang, t = _labelled(result)
    out: dict[str, Any] = {**prf_defined(y_true, y_pred), "threshold": result.threshold,
                           "labelled_estimates": int(keep.sum()), "unlabelled_estimates": int((~keep).sum())}
    out["mean_p_need_by_level"] = {
        lv: (float(p[codes[keep] == i].mean()) if np.any(codes[keep] == i) else None) for i, lv in enumerate(LEVELS)
    }
    out["baselines"] = labelled_report(y_true, y_pred, p, lang >= LANGUAGE_THRESHOLD, t, np.zeros(t.size, int))
    return out


def pooled_scores(results: Sequence[ScoreResult], *, n_boot: int = 1000) -> dict[str, Any] | None:
    """Scores over every labelled estimate of all recordings, with a 95 % interval of F1
    from resampling whole recordings (when there are at least two and F1 is defined),
    the mean of the per-recording F1s that are defined, and the baselines pooled the same
    way. Undefined scores are ``None`` (:func:`~helpcue.scoring.metrics.prf_defined`)."""
    cols: list[tuple[np.ndarray, ...]] = []
    per: list[float | None] = []
    for r in results:
        if not r.labels:
            continue
        _codes, _keep, y, d, p, lang, t = _labelled(r)
        cols.append((y, d, p, lang, t, np.full(y.size, len(cols))))
        per.append(prf_defined(y, d)["f1"])
    if not cols:
        return None
    y, d, p, lang, t, g = (np.concatenate([c[i] for c in cols]) for i in range(6))
    defined = [f for f in per if f is not None]
    out: dict[str, Any] = {**prf_defined(y, d), "recordings": len(cols),
                           "mean_recording_f1": float(np.mean(defined)) if defined else None}
    if len(cols) >= 2 and y.size and out["f1"] is not None:
        lo, hi = bootstrap_f1_ci(y, d, g, n_boot=n_boot)
        out["f1_ci95"] = [lo, hi]
    out["baselines"] = labelled_report(y, d, p, lang >= LANGUAGE_THRESHOLD, t, g, n_boot=n_boot)
    return out


def summary_of(result: ScoreResult) -> dict[str, Any]:
    """The per-recording ``summary.json`` content."""
    ests = result.estimates
    rate_s = (ests[1].t_s - ests[0].t_s) if len(ests) > 1 else 1.0
    total = result.timings_s.get("total", 0.0)
    return {
        "name": result.name,
        "kind": result.kind,
        "inputs": result.paths,
        "bundle": result.bundle,
        "bundle_version": result.bundle_version,
        "bundle_source": result.bundle_source,
        "threshold": result.threshold,
        "duration_s": result.duration_s,
        "estimates": len(ests),
        "needs_help_estimates": sum(e.needs_help for e in ests),
        "needs_help_s": sum(e.needs_help for e in ests) * rate_s,
        "mean_p_need": float(np.mean([e.p_need for e in ests])) if ests else None,
        "max_p_need": max((e.p_need for e in ests), default=None),
        "utterances": len(result.utterances),
        "counts": result.counts,
        "timings_s": {k: round(v, 6) for k, v in result.timings_s.items()},
        "speed_x_real_time": (result.duration_s / total) if total > 0 else None,
        "warnings": result.warnings,
        "replay": result.replay,
        "center": center_summary(ests),
        "scores": recording_scores(result),
    }


_CENTER_METHODS = {"auto": "found from the gaze: the upper fixation cluster in the robot region",
                   "searching": "automatic, never found: no Center, mutual gaze 0",
                   "fixed": "the bundle's robot position plus the given offset"}


def center_summary(ests: Sequence[Any]) -> dict[str, Any]:
    """Which Center the recording's estimates used and how it was found: ``source``
    (``auto``: found from the gaze, ``fixed``, ``searching``: never found), where it ended
    up, and when it was first found."""
    last = ests[-1] if ests else None
    first_auto = next((e.t_s for e in ests if e.center_source == "auto"), None)
    return {
        "source": last.center_source if last is not None else None,
        "x_rad": last.center_x_rad if last is not None else None,
        "y_rad": last.center_y_rad if last is not None else None,
        "found_at_s": first_auto,
        "method": _CENTER_METHODS.get(last.center_source) if last is not None else None,
    }


def _flat(e: Any, label: str | None) -> dict[str, Any]:
    row: dict[str, Any] = {
        "t_s": e.t_s, "p_need": e.p_need, "needs_help": int(e.needs_help), "mutual_gaze": e.mutual_gaze,
        "confirmatory_gaze": e.confirmatory_gaze, "language": e.language, "gaze_direction": e.gaze_direction,
        "last_utterance": e.last_utterance, "center_source": e.center_source,
        "center_x_rad": "" if e.center_x_rad is None else e.center_x_rad,
        "center_y_rad": "" if e.center_y_rad is None else e.center_y_rad,
    }
    for m in MODALITIES:
        row[f"attribution_{m}"] = e.attribution.get(m, "")
    if e.levels:
        for lv in LEVEL_NAMES:
            row[f"level_{lv}"] = e.levels.get(lv, "")
    row["bundle"], row["bundle_version"] = e.bundle, e.bundle_version
    if label is not None:
        row["label"] = label
        row["label_needs_help"] = "" if label == "" else int(label in NEED_LEVELS)
    return row


def _json_default(o: object) -> object:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean(v: Any) -> Any:
    """NaN/inf (never produced by the engine, but defensive) as null for strict JSON."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


def write_recording(result: ScoreResult, folder: Path, *, plot: bool = True) -> dict[str, Any]:
    """Write the per-recording files (module docstring) into ``folder``; return the summary."""
    folder.mkdir(parents=True, exist_ok=True)
    labels: list[str | None] = [None] * len(result.estimates)
    if result.labels:
        labels = [LEVELS[c] if c >= 0 else "" for c in _labels_at(result).tolist()]
    rows = [_flat(e, lab) for e, lab in zip(result.estimates, labels, strict=True)]
    with (folder / "timeline.csv").open("w", encoding="utf-8", newline="") as f:
        if rows:
            w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
    with (folder / "timeline.jsonl").open("w", encoding="utf-8") as f:
        for e, lab in zip(result.estimates, labels, strict=True):
            d = dataclasses.asdict(e)
            if lab is not None:
                d["label"] = lab or None
                d["label_needs_help"] = (lab in NEED_LEVELS) if lab else None
            f.write(json.dumps(_clean(d), default=_json_default, allow_nan=False) + "\n")
    with (folder / "utterances.csv").open("w", encoding="utf-8", newline="") as f:
        uw = csv.writer(f, lineterminator="\n")
        uw.writerow(("start_s", "end_s", "text", "p_help", "source"))
        uw.writerows((u.start_s, u.end_s, u.text, u.p_help, u.source) for u in result.utterances)
    summary = summary_of(result)
    if plot:
        from helpcue.scoring.plot import plot_timeline

        scores = summary["scores"]
        caption = "" if scores is None else (
            f"vs labels: precision {score_text(scores['precision'], 2)}, recall {score_text(scores['recall'], 2)}, "
            f"F1 {score_text(scores['f1'], 2)}")
        plot_timeline(result, folder / "timeline.png", caption=caption)
    (folder / "summary.json").write_text(
        json.dumps(_clean(summary), indent=2, default=_json_default, allow_nan=False) + "\n", encoding="utf-8")
    return summary


def write_run_summary(out: Path, summaries: Sequence[dict[str, Any]], failures: Sequence[dict[str, Any]],
                      results: Sequence[ScoreResult]) -> dict[str, Any]:
    """``OUT/summary.json``: every recording's summary, the failures, pooled scores."""
    doc = {
        "recordings": list(summaries),
        "failed": list(failures),
        "pooled_scores": pooled_scores(results),
        "total_duration_s": sum(s["duration_s"] for s in summaries),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(
        json.dumps(_clean(doc), indent=2, default=_json_default, allow_nan=False) + "\n", encoding="utf-8")
    return doc
