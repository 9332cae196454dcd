"""What a built bundle records of its own evidence: the held-out reports its guard rails
judge (every set but the simulated one, whole and per scenario kind), the per-kind summary
that ``helpcue models list`` and ``validate`` show, the headline, and the golden inputs and
outputs a loader replays (``helpcue.server.models.validation``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from helpcue.engine import NeedEngine

__all__ = ["gated_reports", "golden", "headline", "scenario_summary"]


def gated_reports(held: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The held-out reports the guard rails judge: every set but the simulated one (unless
    it is all there is), each as a whole (with the collar around label changes, where its
    sessions name their scenarios) and each of its scenario kinds apart (``set/kind``)."""
    sets = {k: v for k, v in held.items() if k != "simulated"} or held
    out: dict[str, dict[str, Any]] = {}
    for name, rep in sets.items():
        scen = rep.get("scenarios")
        out[name] = scen["pooled"]["collar"] if scen else rep
        for kind, kind_rep in (scen or {}).get("kinds", {}).items():
            out[f"{name}/{kind}"] = kind_rep
    return out


def scenario_summary(held: dict[str, dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per held-out set and scenario kind, the figures ``helpcue models list`` and
    ``validate`` show (numbers only; absent where undefined): fusion, language-alone and
    always-help F1, false alarms on calm ticks, median delay to flag and to clear (s)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for name, rep in held.items():
        scen = rep.get("scenarios")
        if not scen:
            continue
        rows = {**scen["kinds"], "pooled": scen["pooled"]["collar"]}
        for kind, r in rows.items():
            cells = {"fusion_f1": r["fusion"]["f1"], "language_f1": r["language_alone"]["f1"],
                     "always_help_f1": r["always_help"]["f1"], "false_alarm_rate": r["fusion"]["false_alarm_rate"],
                     "language_false_alarm_rate": r["language_alone"]["false_alarm_rate"],
                     "flag_median_s": r["flag"]["fusion"].get("median_s"), "flag_events": r["flag"]["fusion"]["events"],
                     "flag_missed": r["flag"]["fusion"]["missed"],
                     "clear_median_s": r["clear"]["fusion"].get("median_s"),
                     "clear_events": r["clear"]["fusion"]["events"], "clear_missed": r["clear"]["fusion"]["missed"]}
            out.setdefault(name, {})[kind] = {k: float(v) for k, v in cells.items() if v is not None}
    return out


def headline(held: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The held-out figures a listing shows: the real-input set when there is one, scored
    with the collar around label changes where its sessions name their scenarios."""
    for name in ("real_input", "recordings", "simulated"):
        rep = held.get(name)
        if rep:
            scored = rep["scenarios"]["pooled"]["collar"] if rep.get("scenarios") else rep
            return {"set": name, "scored": "collar" if rep.get("scenarios") else "every tick",
                    "fusion_f1": scored["fusion"]["f1"], "language_f1": scored["language_alone"]["f1"],
                    "always_help_f1": scored["always_help"]["f1"],
                    "false_alarm_rate": scored["fusion"]["false_alarm_rate"],
                    "separation": rep["mean_p_need"]["separation"]}
    return {}


_GOLDEN_TEXTS = ("can you help me", "okay", "where does this piece go", "got it this goes here")


def golden(engine: NeedEngine, windows: np.ndarray) -> dict[str, Any]:
    rows = windows[np.linspace(0, len(windows) - 1, 8).astype(int)] if len(windows) else windows
    out = engine.fusion.predict(rows)
    return {
        "texts": list(_GOLDEN_TEXTS),
        "text_p_help": engine.text.predict(list(_GOLDEN_TEXTS)).tolist(),
        "fusion_windows": rows.astype(float).tolist(),
        "fusion_p_need": out.p_need.tolist(),
        "tolerance": 1e-5,
    }
