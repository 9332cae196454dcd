"""The evaluation report: the paper's table on held-out participants, run through the
deployed engine (ONNX models, the same code path as the server and the batch scorer).

For each held-out recording the engine is driven exactly as online — gaze samples and
utterances with originating times — and every fusion tick is scored against the label
at that time (binary target: levels 2 and 3). The component models are scored as the
paper reads them: a value > 0.5 means "needs help".
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from helpcue.engine import NeedEngine
from helpcue.recording import LEVELS, NEED_LEVELS, Recording, level_indices_at

from helpcue_export.metrics import bootstrap_f1_ci, prf

__all__ = ["PAPER_TABLE", "evaluate_engine", "render_markdown", "run_recording"]

#: The paper's Table 1 (precision, recall, F1), for side-by-side reporting.
PAPER_TABLE: dict[str, tuple[float, float, float]] = {
    "mutual_gaze": (0.37, 0.07, 0.12),
    "confirmatory_gaze": (0.65, 0.04, 0.08),
    "language": (0.61, 0.76, 0.68),
    "fusion": (0.77, 0.81, 0.79),
}
_HELP = np.array([LEVELS.index(lv) for lv in sorted(NEED_LEVELS)])


def run_recording(engine: NeedEngine, rec: Recording) -> dict[str, np.ndarray]:
    """Drive one session through the engine; arrays per tick (t, components, p, level)."""
    ga = engine.params.gaze_analyzer
    session = engine.new_session(**rec.center.session_kwargs(ga.robot_x_rad, ga.robot_y_rad))
    for r in rec.robot_speech:
        session.push_robot_speech(r)
    if rec.utterances:
        session.push_utterances(list(rec.utterances))
    for g in rec.gaze:
        session.push_gaze(g)
    ests = session.advance(rec.duration_s)
    t = np.array([e.t_s for e in ests])
    return {
        "t_s": t,
        "mutual_gaze": np.array([e.mutual_gaze for e in ests]),
        "confirmatory_gaze": np.array([e.confirmatory_gaze for e in ests]),
        "language": np.array([e.language for e in ests]),
        "p_need": np.array([e.p_need for e in ests]),
        "needs_help": np.array([e.needs_help for e in ests]),
        "level": level_indices_at(rec.labels, t),
    }


def evaluate_engine(engine: NeedEngine, recordings: Sequence[Recording], *, seed: int = 0) -> dict[str, Any]:
    """Precision/recall/F1 of the four models over all labelled ticks of ``recordings``."""
    cols: dict[str, list[np.ndarray]] = {}
    groups = []
    for gi, rec in enumerate(recordings):
        r = run_recording(engine, rec)
        keep = r["level"] >= 0
        for k, v in r.items():
            cols.setdefault(k, []).append(v[keep])
        groups.append(np.full(int(keep.sum()), gi))
    data = {k: np.concatenate(v) for k, v in cols.items()}
    g = np.concatenate(groups)
    y = np.isin(data["level"], _HELP)
    preds = {
        "mutual_gaze": data["mutual_gaze"] > 0.5,
        "confirmatory_gaze": data["confirmatory_gaze"] > 0.5,
        "language": data["language"] > 0.5,
        "fusion": data["needs_help"],
        # The trivial baseline: "always needs help". Any model worth having beats it.
        "always_help": np.ones_like(y),
    }
    table = {}
    for name, pred in preds.items():
        lo, hi = bootstrap_f1_ci(y, pred, g, n_boot=500, seed=seed)
        table[name] = {**prf(y, pred), "f1_ci95": [lo, hi]}
    return {
        "recordings": len(recordings),
        "ticks": int(y.size),
        "share_needs_help": float(y.mean()) if y.size else 0.0,
        "threshold": engine.params.fusion.threshold,
        "table": table,
    }


def render_markdown(report: dict[str, Any]) -> str:
    """The report as markdown: the paper's table side by side, then the comparisons.

    The table has a row per component model, the fusion, and the trivial "always needs
    help" baseline (no paper figure), so the fusion's F1 can be read against it.
    """
    lines = []
    held = report.get("heldout", {})
    lines.append(f"## Need detection on held-out participants ({held.get('source', 'simulated sessions')})")
    lines.append("")
    lines.append(
        f"{held.get('recordings', '?')} recordings, {held.get('ticks', '?')} ticks at "
        f"{report.get('rate_hz', '?')} Hz, {100 * held.get('share_needs_help', 0):.0f} % labelled needs help; "
        f"fusion threshold {held.get('threshold', '?')}."
    )
    lines.append("")
    lines.append("| model | precision | recall | F1 (95 % CI) | paper P / R / F1 |")
    lines.append("|---|---|---|---|---|")
    names = {
        "mutual_gaze": "Mutual gaze",
        "confirmatory_gaze": "Confirmatory gaze",
        "language": "Language",
        "fusion": "Multimodal fusion",
        "always_help": 'Baseline: always "needs help"',
    }
    for key, label in names.items():
        m = held.get("table", {}).get(key)
        if m is None:
            continue
        pp = PAPER_TABLE.get(key)
        lo, hi = m["f1_ci95"]
        paper = f"{pp[0]:.2f} / {pp[1]:.2f} / {pp[2]:.2f}" if pp else "—"
        lines.append(
            f"| {label} | {m['precision']:.2f} | {m['recall']:.2f} | {m['f1']:.2f} ({lo:.2f}–{hi:.2f}) | {paper} |"
        )
    cv = report.get("fusion_cv")
    if cv:
        lines += [
            "",
            "### Fusion: binary vs five-level forest",
            "",
            "| forest | grouped 10-fold CV F1 | held-out P | held-out R | held-out F1 | level accuracy |",
            "|---|---|---|---|---|---|",
        ]
        for target, m in cv.items():
            h = m.get("heldout", {})
            acc = m.get("heldout_level_accuracy")
            lines.append(
                f"| {target}{' (bundle)' if m.get('chosen') else ''} | {m['cv_f1_mean']:.2f} ± {m['cv_f1_sd']:.2f} "
                f"| {h.get('precision', 0):.2f} | {h.get('recall', 0):.2f} | {h.get('f1', 0):.2f} "
                f"| {'' if acc is None else f'{acc:.2f}'} |"
            )
    text = report.get("text")
    if text and "markdown" in text:
        lines += ["", "### Text model (stage 1)", "", text["markdown"]]
    return "\n".join(lines) + "\n"


def write_report(report: dict[str, Any], out_dir: Path) -> tuple[Path, Path]:
    import json

    out_dir.mkdir(parents=True, exist_ok=True)
    jpath = out_dir / "evaluation.json"
    mpath = out_dir / "evaluation.md"
    jpath.write_text(json.dumps(report, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    mpath.write_text(render_markdown(report), encoding="utf-8")
    return jpath, mpath
