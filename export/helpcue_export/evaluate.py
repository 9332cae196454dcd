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
from helpcue.recordings.folders import Recording
from helpcue.recordings.labels import LEVELS, NEED_LEVELS, level_indices_at
from helpcue.scoring.metrics import flip_bounds, labelled_report

from helpcue_export.evaluate_scenarios import ScenarioSession, render_scenarios, scenario_report
from helpcue_export.metrics import bootstrap_f1_ci, prf
from helpcue_export.scenarios import scenario_of

__all__ = ["PAPER_TABLE", "baseline_table", "evaluate_engine", "heldout_report", "missing_part_warning", "paper_table",
           "real_input_report", "render_markdown", "run_recording"]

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


def evaluate_engine(engine: NeedEngine, recordings: Sequence[Recording], *, seed: int = 0,
                    runs: Sequence[dict[str, np.ndarray]] | None = None) -> dict[str, Any]:
    """Every labelled tick of ``recordings`` through the deployed engine, scored.

    ``table``: precision/recall/F1 (95 % interval over recordings) and false-alarm rate of
    each component model read the paper's way (> 0.5), the fusion's decision, and the
    always-"needs help" baseline; each model's ``kernel_bounds``
    (:func:`helpcue.scoring.metrics.flip_bounds`) say how far its F1 and false alarms can
    move on a machine whose kernels give scores within ``KERNEL_DRIFT`` of these. The rest
    is :func:`helpcue.scoring.metrics.labelled_report`:
    the fusion beside language alone and always-help, false alarms on calm ticks, mean
    P(need) in need and calm time, and the delay from a need's start to its first flag.
    ``runs``: the recordings' :func:`run_recording` results, when they are at hand.
    """
    cols: dict[str, list[np.ndarray]] = {}
    groups = []
    for gi, rec in enumerate(recordings):
        r = runs[gi] if runs is not None else run_recording(engine, rec)
        keep = r["level"] >= 0
        for k, v in r.items():
            cols.setdefault(k, []).append(v[keep])
        groups.append(np.full(int(keep.sum()), gi))
    data = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
    g = np.concatenate(groups) if groups else np.zeros(0, int)
    y = np.isin(data.get("level", np.zeros(0)), _HELP)
    preds = {
        "mutual_gaze": data["mutual_gaze"] > 0.5,
        "confirmatory_gaze": data["confirmatory_gaze"] > 0.5,
        "language": data["language"] > 0.5,
        "fusion": data["needs_help"].astype(bool),
        # The trivial baseline: "always needs help". Any model worth having beats it.
        "always_help": np.ones_like(y),
    }
    # What each decision is made from, for the bounds a machine with other kernels stays within.
    scores = {name: (data[name], 0.5, True) for name in ("mutual_gaze", "confirmatory_gaze", "language")}
    scores["fusion"] = (data["p_need"], engine.params.fusion.threshold, False)
    table: dict[str, dict[str, Any]] = {}
    for name, pred in preds.items():
        lo, hi = bootstrap_f1_ci(y, pred, g, n_boot=500, seed=seed) if y.size else (0.0, 0.0)
        fa = float(pred[~y].mean()) if (~y).any() else None
        table[name] = {**prf(y, pred), "f1_ci95": [lo, hi], "false_alarm_rate": fa}
        if name in scores and y.size:
            score, threshold, strict = scores[name]
            table[name]["kernel_bounds"] = flip_bounds(y, score, threshold, strict=strict)
    report = labelled_report(y, preds["fusion"], data["p_need"], data["language"] >= 0.5, data["t_s"], g)
    if y.size:
        report["fusion"]["kernel_bounds"] = table["fusion"]["kernel_bounds"]
        report["language_alone"]["kernel_bounds"] = flip_bounds(y, data["language"], 0.5)
    return {
        **report,
        "recordings": len(recordings),
        "share_needs_help": float(y.mean()) if y.size else 0.0,
        "threshold": engine.params.fusion.threshold,
        "table": table,
    }


_NAMES = {
    "mutual_gaze": "Mutual gaze",
    "confirmatory_gaze": "Confirmatory gaze",
    "language": "Language",
    "fusion": "Multimodal fusion",
    "always_help": 'Baseline: always "needs help"',
}


def heldout_report(engine: NeedEngine, recordings: Sequence[Recording], *, seed: int = 0) -> dict[str, Any]:
    """:func:`evaluate_engine` of a held-out set, and, when its sessions name their
    scenarios (simulated and real-input ones do), the per-scenario report under
    ``scenarios`` (:func:`helpcue_export.evaluate_scenarios.scenario_report`)."""
    runs = [run_recording(engine, r) for r in recordings]
    report = evaluate_engine(engine, recordings, seed=seed, runs=runs)
    if recordings and all(scenario_of(r.metadata) != "unknown" for r in recordings):
        sessions = [ScenarioSession(r, x) for r, x in zip(recordings, runs, strict=True)]
        report["scenarios"] = scenario_report(sessions, threshold=engine.params.fusion.threshold)
    return report


def _f(v: Any, digits: int = 2) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def baseline_table(rep: dict[str, Any]) -> list[str]:
    """Fusion beside language alone and always-help, with false alarms, P(need) and delays."""
    lines = ["| model | precision | recall | F1 (95 % CI) | false alarms (share of calm ticks) |",
             "|---|---|---|---|---|"]
    ci = rep.get("fusion_f1_ci95")
    for key, label in (("fusion", "Multimodal fusion"), ("language_alone", "Language alone (P(help) ≥ 0.5)"),
                       ("always_help", 'Baseline: always "needs help"')):
        m = rep[key]
        f1 = _f(m["f1"]) + (f" ({ci[0]:.2f}–{ci[1]:.2f})" if key == "fusion" and ci else "")
        lines.append(f"| {label} | {_f(m['precision'])} | {_f(m['recall'])} | {f1} | {_f(m['false_alarm_rate'])} |")
    mp, d = rep["mean_p_need"], rep["delay"]
    lines += ["", f"Mean P(need): {_f(mp['need'])} in need, {_f(mp['calm'])} in calm time (apart by "
              f"{_f(mp['separation'])}). From a need's start to its first \"needs help\": median "
              f"{_f(d['fusion']['median_s'], 1)} s for the fusion ({d['fusion']['missed']} of "
              f"{d['fusion']['episodes']} needs never flagged), {_f(d['language_alone']['median_s'], 1)} s for "
              f"language alone ({d['language_alone']['missed']} missed)."]
    return lines


def paper_table(held: dict[str, Any], rate_hz: Any) -> list[str]:
    lines = [f"{held.get('recordings', '?')} recordings, {held.get('ticks', '?')} ticks at {rate_hz} Hz, "
             f"{100 * held.get('share_needs_help', 0):.0f} % labelled needs help; fusion threshold "
             f"{held.get('threshold', '?')}.", "",
             "| model | precision | recall | F1 (95 % CI) | paper P / R / F1 |", "|---|---|---|---|---|"]
    for key, label in _NAMES.items():
        m = held.get("table", {}).get(key)
        if m is None:
            continue
        pp = PAPER_TABLE.get(key)
        lo, hi = m["f1_ci95"]
        paper = f"{pp[0]:.2f} / {pp[1]:.2f} / {pp[2]:.2f}" if pp else "—"
        lines.append(f"| {label} | {m['precision']:.2f} | {m['recall']:.2f} | {m['f1']:.2f} ({lo:.2f}–{hi:.2f}) "
                     f"| {paper} |")
    return lines


def render_markdown(report: dict[str, Any]) -> str:
    """The report as markdown: its warnings (``report["warnings"]``: part of a set
    missing), the real-input table (the headline) and its table per scenario, then the
    simulated sessions with the paper's table beside them and their table per scenario,
    then a lab's recordings.

    Every table shows the fusion beside its baselines: language alone and always "needs
    help" (the paper's table adds each component model).
    """
    lines: list[str] = [f"**Warning:** {w}\n" for w in report.get("warnings", [])]
    real = report.get("real_input")
    if real:
        lines += ["## Real-input sessions: real gaze, synthetic speech", "",
                  f"{real['all']['recordings']} sessions, {real['all']['ticks']} ticks "
                  f"({100 * real['all']['share_needs_help']:.0f} % labelled needs help): real gaze tracks of "
                  f"{', '.join(real['tracks'])}; held-out utterances spoken by espeak-ng and heard through the "
                  f"server's speech recognition. Center found automatically on {real['center']['found']} of "
                  f"{real['center']['tracks']} real tracks.", ""]
        lines += baseline_table(real["all"])
        by = real.get("by_track", {})
        if by:
            lines += ["", "| gaze track | sessions | fusion F1 | language alone F1 | always-help F1 | false alarms |",
                      "|---|---|---|---|---|---|"]
            for name, rep in by.items():
                lines.append(f"| {name} | {rep['recordings']} | {_f(rep['fusion']['f1'])} | "
                             f"{_f(rep['language_alone']['f1'])} | {_f(rep['always_help']['f1'])} | "
                             f"{_f(rep['fusion']['false_alarm_rate'])} |")
        if "scenarios" in real:
            lines += ["", "### Real-input sessions by scenario", "", *render_scenarios(real["scenarios"])]
        lines.append("")
    sim = report.get("heldout", {}).get("simulated")
    if sim:
        lines += ["## Simulated sessions (held-out simulated participants; mechanics, not usefulness)", ""]
        lines += [*paper_table(sim, report.get("rate_hz", "?")), "", *baseline_table(sim), ""]
        if "scenarios" in sim:
            lines += ["### Simulated sessions by scenario", "", *render_scenarios(sim["scenarios"]), ""]
    rec = report.get("recordings") or report.get("heldout", {}).get("recordings")
    if rec:
        lines += ["## Recordings", "", *baseline_table(rec), ""]
    text = report.get("text")
    if text and "markdown" in text:
        lines += ["### Text model (stage 1)", "", text["markdown"]]
    return "\n".join(lines).rstrip("\n") + "\n"


def write_report(report: dict[str, Any], out_dir: Path) -> tuple[Path, Path]:
    import json

    out_dir.mkdir(parents=True, exist_ok=True)
    jpath = out_dir / "evaluation.json"
    mpath = out_dir / "evaluation.md"
    jpath.write_text(json.dumps(report, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    mpath.write_text(render_markdown(report), encoding="utf-8")
    return jpath, mpath


def center_found_on_tracks(engine: NeedEngine, tracks: Sequence[Any]) -> dict[str, Any]:
    """Whether automatic calibration finds a Center on each real gaze track (the raw track,
    no speech), and where."""
    per: dict[str, Any] = {}
    for track in tracks:
        session = engine.new_session()
        for g in track.samples:
            session.push_gaze(g)
        ests = session.finish()
        last = ests[-1] if ests else None
        found = next((e.t_s for e in ests if e.center_source == "auto"), None)
        per[track.name] = {"found": found is not None, "found_at_s": found, "duration_s": track.samples[-1].t_s,
                           "x_rad": last.center_x_rad if last else None, "y_rad": last.center_y_rad if last else None}
    return {"tracks": len(per), "found": sum(v["found"] for v in per.values()), "per_track": per}


def real_input_report(engine: NeedEngine, *, seed: int = 0) -> dict[str, Any] | None:
    """The real-input evaluation: every held-out real-input session on this machine
    (:mod:`helpcue_export.real_input`), pooled, per gaze track and per scenario
    (``scenarios``: :func:`helpcue_export.evaluate_scenarios.scenario_report`), and the
    calibration on the raw tracks. None when no session can be built here.

    The set is :data:`helpcue_export.training_sets.REAL_INPUT` ``["heldout"]``: so many
    sessions on each of its gaze tracks. A track whose file is not on this machine (the
    FACSvatar track lives in the shared data folder only) leaves its sessions out; then
    ``sessions_expected`` is more than ``sessions.sessions``, ``missing_tracks`` says
    which track is missing and why, and ``warnings`` says that the figures are of part of
    the set (:func:`missing_part_warning`)."""
    import json

    from helpcue.recordings.folders import read_recording_dir

    from helpcue_export.real_input import TRACKS, describe, load_track
    from helpcue_export.training_sets import REAL_INPUT, real_input_sessions

    folders = real_input_sessions("heldout")
    if not folders:
        return None
    recs = [read_recording_dir(f) for f in folders]
    runs = [run_recording(engine, r) for r in recs]
    tracks_of = [json.loads((f / "recording.json").read_text())["metadata"]["gaze_track"] for f in folders]
    by_track = {t: evaluate_engine(engine, [r for r, tt in zip(recs, tracks_of, strict=True) if tt == t], seed=seed,
                                   runs=[x for x, tt in zip(runs, tracks_of, strict=True) if tt == t])
                for t in sorted(set(tracks_of))}
    sessions = [ScenarioSession(r, x) for r, x in zip(recs, runs, strict=True)]
    loaded = {name: load_track(name) for name in TRACKS}
    tracks = [t for t in loaded.values() if t is not None]
    wanted = REAL_INPUT["heldout"]
    missing = {name: missing_track_reason(name) for name in wanted["tracks"] if loaded.get(name) is None}
    expected = int(wanted["per_track"]) * len(wanted["tracks"])
    report: dict[str, Any] = {
        "all": evaluate_engine(engine, recs, seed=seed, runs=runs), "by_track": by_track,
        "scenarios": scenario_report(sessions, threshold=engine.params.fusion.threshold),
        "sessions": describe(folders),
        "tracks": sorted(set(tracks_of)), "center": center_found_on_tracks(engine, tracks),
        "sessions_expected": expected, "missing_tracks": missing, "warnings": []}
    if missing or len(folders) < expected:
        report["warnings"].append(missing_part_warning(len(folders), expected, len(set(tracks_of)),
                                                       len(wanted["tracks"]), missing))
    return report


def missing_track_reason(name: str) -> str:
    """Why the gaze track ``name`` is not on this machine: the file it is read from."""
    from helpcue_export.real_input import TRACKS, shared_dir

    rel = TRACKS[name][0].split(":", 1)[1]
    return (f"{shared_dir() / rel} is not on this machine (the track is not vendored: it lives in the shared data "
            "folder only, which HELPCUE_SHARED_DIR names, else ../shared beside the repository)")


def missing_part_warning(sessions: int, expected: int, tracks: int, tracks_expected: int,
                         missing: dict[str, str]) -> str:
    """The warning of a real-input evaluation run on part of its set."""
    why = "".join(f"; missing gaze track {name}: {reason}" for name, reason in missing.items())
    return (f"the real-input set is incomplete: {sessions} of {expected} sessions, {tracks} of {tracks_expected} "
            f"gaze tracks{why}. Its figures are of that part only, not of the whole set the README and "
            "reports/evaluation.json quote")
