"""What ``helpcue score`` writes: timelines, utterances, summaries and scores against labels.

Per recording, in ``OUT/<name>/``:

* ``timeline.csv`` — one row per estimate, every field flat (``attribution_*``,
  ``level_*`` when the bundle gives levels) plus ``label`` / ``label_needs_help`` when
  labels were given;
* ``timeline.jsonl`` — the same estimates as JSON lines, every :class:`NeedEstimate`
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
from helpcue.recording import LEVELS, NEED_LEVELS, level_indices_at
from helpcue.scoring.metrics import bootstrap_f1_ci, prf_defined
from helpcue.scoring.runner import ScoreResult

__all__ = ["pooled_scores", "recording_scores", "score_text", "summary_of", "write_recording", "write_run_summary"]

_NEED_CODES = np.array([LEVELS.index(lv) for lv in sorted(NEED_LEVELS)], dtype=np.int8)


def score_text(value: float | None, digits: int = 3) -> str:
    """A score for people: ``digits`` decimals, ``n/a`` when undefined (None)."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def _labels_at(result: ScoreResult) -> np.ndarray:
    return level_indices_at(result.labels, [e.t_s for e in result.estimates])


def recording_scores(result: ScoreResult) -> dict[str, Any] | None:
    """Precision/recall/F1 of ``needs_help`` against the labels (None without labels);
    a score that is undefined (no positive label, or no positive prediction) is None."""
    if not result.labels:
        return None
    codes = _labels_at(result)
    keep = codes >= 0
    y_true = np.isin(codes[keep], _NEED_CODES)
    y_pred = np.array([e.needs_help for e in result.estimates], dtype=bool)[keep]
    p = np.array([e.p_need for e in result.estimates])[keep]
    out: dict[str, Any] = {**prf_defined(y_true, y_pred), "threshold": result.threshold,
                           "labelled_estimates": int(keep.sum()), "unlabelled_estimates": int((~keep).sum())}
    out["mean_p_need_by_level"] = {
        lv: (float(p[codes[keep] == i].mean()) if np.any(codes[keep] == i) else None) for i, lv in enumerate(LEVELS)
    }
    return out


def pooled_scores(results: Sequence[ScoreResult], *, n_boot: int = 1000) -> dict[str, Any] | None:
    """Scores over every labelled estimate of all recordings, with a 95 % interval of F1
    from resampling whole recordings (when there are at least two and F1 is defined),
    and the mean of the per-recording F1s that are defined. Undefined scores are
    ``None`` (:func:`~helpcue.scoring.metrics.prf_defined`)."""
    truth: list[np.ndarray] = []
    pred: list[np.ndarray] = []
    groups: list[np.ndarray] = []
    per: list[float | None] = []
    for i, r in enumerate(results):
        if not r.labels:
            continue
        codes = _labels_at(r)
        keep = codes >= 0
        truth.append(np.isin(codes[keep], _NEED_CODES))
        pred.append(np.array([e.needs_help for e in r.estimates], dtype=bool)[keep])
        groups.append(np.full(int(keep.sum()), i))
        per.append(prf_defined(truth[-1], pred[-1])["f1"])
    if not truth:
        return None
    t, p, g = np.concatenate(truth), np.concatenate(pred), np.concatenate(groups)
    defined = [f for f in per if f is not None]
    out: dict[str, Any] = {**prf_defined(t, p), "recordings": len(truth),
                           "mean_recording_f1": float(np.mean(defined)) if defined else None}
    if len(truth) >= 2 and t.size and out["f1"] is not None:
        lo, hi = bootstrap_f1_ci(t, p, g, n_boot=n_boot)
        out["f1_ci95"] = [lo, hi]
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
        "scores": recording_scores(result),
    }


def _flat(e: Any, label: str | None) -> dict[str, Any]:
    row: dict[str, Any] = {
        "t_s": e.t_s, "p_need": e.p_need, "needs_help": int(e.needs_help), "mutual_gaze": e.mutual_gaze,
        "confirmatory_gaze": e.confirmatory_gaze, "language": e.language, "gaze_direction": e.gaze_direction,
        "last_utterance": e.last_utterance,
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

        plot_timeline(result, folder / "timeline.png")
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
