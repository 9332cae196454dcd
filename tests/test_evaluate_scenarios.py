"""The per-scenario evaluation (``helpcue_export.evaluate_scenarios``): exact figures on a
hand-made session, and every simulated scenario reported with its baselines through the
deployed engine and in the markdown of ``helpcue evaluate``."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from helpcue.engine import NeedEngine
from helpcue.inputs import Utterance
from helpcue.recordings.folders import Recording
from helpcue.recordings.labels import LabelSpan, level_indices_at
from helpcue_export.evaluate import heldout_report, render_markdown
from helpcue_export.evaluate_scenarios import ScenarioSession, render_scenarios, scenario_report
from helpcue_export.scenarios import SIMULATED_SCENARIOS
from helpcue_export.simulate import SimulatorParams, simulate_participants

MODELS = ("fusion", "language_alone", "always_help")


def _session(scenario: str, duration_s: float, labels: list[LabelSpan], said: list[tuple[float, float]],
             flagged: list[int], language_high: list[int]) -> ScenarioSession:
    t = np.arange(duration_s)
    rec = Recording(name=scenario, gaze=(), robot_speech=(), utterances=tuple(Utterance(a, b, "x") for a, b in said),
                    labels=tuple(labels), duration_s=duration_s, metadata={"scenario": scenario})
    flag = np.isin(np.arange(len(t)), flagged)
    run = {"t_s": t, "level": level_indices_at(rec.labels, t), "p_need": np.where(flag, 0.9, 0.1),
           "needs_help": flag, "language": np.where(np.isin(np.arange(len(t)), language_high), 0.8, 0.2)}
    return ScenarioSession(rec, run)


@pytest.fixture(scope="module")
def hand_made() -> dict[str, Any]:
    # A request (10-11 s), a calm remark (14-15 s), a request (25-26 s) that times out at 46 s.
    dense = _session("dense", 60.0, [LabelSpan(0.0, 10.0, "flow"), LabelSpan(10.0, 14.0, "3"),
                                     LabelSpan(14.0, 25.0, "flow"), LabelSpan(25.0, 46.0, "3"),
                                     LabelSpan(46.0, 60.0, "flow")],
                     [(10.0, 11.0), (14.0, 15.0), (25.0, 26.0)],
                     flagged=[*range(12, 18), *range(27, 51)], language_high=[11, 12, 13, 26, 27, 28, 29, 30])
    silent = _session("never_speaks", 30.0, [LabelSpan(0.0, 30.0, "flow")], [], flagged=[], language_high=[])
    return scenario_report([dense, silent], threshold=0.5)


def test_exact_figures_with_the_collar(hand_made: dict[str, Any]) -> None:
    rep = hand_made
    assert rep["collar_s"] == 1.5
    kinds = rep["kinds"]
    assert list(kinds) == ["dense", "never_speaks"]
    d = kinds["dense"]
    # 60 ticks, 9 in the collars ([10, 12.5), [14, 16.5), [25, 27.5)); the 46 s timeout has none
    assert (d["ticks"], d["ticks_in_collar"], d["need_ticks"], d["calm_ticks"]) == (51, 9, 19, 32)
    assert d["label_changes"] == {"spoken": 3, "without_utterance": 1, "spoken_without_a_tick_to_follow": 0}
    assert d["fusion"]["precision"] == pytest.approx(19 / 25) and d["fusion"]["recall"] == 1.0
    assert d["fusion"]["f1"] == pytest.approx(2 * 0.76 / 1.76)
    assert d["fusion"]["false_alarm_rate"] == pytest.approx(6 / 32)
    assert d["language_alone"]["f1"] == pytest.approx(8 / 23) and d["language_alone"]["false_alarm_rate"] == 0.0
    assert d["always_help"]["f1"] == pytest.approx(19 / 35) and d["always_help"]["false_alarm_rate"] == 1.0
    for model in MODELS:  # no score near its threshold: the bounds are the figure
        bounds = d[model]["kernel_bounds"]
        assert bounds["borderline"] == 0 and bounds["f1"] == [pytest.approx(d[model]["f1"])] * 2
    assert d["flag"]["fusion"] == {"events": 2, "followed": 2, "missed": 0, "median_s": 1.0, "mean_s": 1.0}
    assert d["flag"]["language_alone"]["median_s"] == 0.0
    assert d["clear"]["fusion"] == {"events": 1, "followed": 1, "missed": 0, "median_s": 3.0, "mean_s": 3.0}
    assert d["clear"]["language_alone"]["median_s"] == 0.0
    silent = kinds["never_speaks"]
    assert silent["need_ticks"] == 0 and silent["fusion"]["f1"] is None and silent["always_help"]["f1"] is None
    assert silent["fusion"]["false_alarm_rate"] == 0.0 and silent["flag"]["fusion"]["events"] == 0


def test_pooled_with_and_without_the_collar(hand_made: dict[str, Any]) -> None:
    pooled = hand_made["pooled"]
    assert pooled["collar"]["fusion"]["false_alarm_rate"] == pytest.approx(6 / 62)
    every = pooled["every_tick"]
    assert (every["ticks"], every["need_ticks"], every["ticks_in_collar"]) == (90, 25, 0)
    assert every["fusion"]["f1"] == pytest.approx(42 / 55)  # P 21/30, R 21/25
    assert every["fusion"]["false_alarm_rate"] == pytest.approx(9 / 65)
    assert every["flag"] == pooled["collar"]["flag"]  # the delays do not depend on the collar
    assert "fusion_minus_language_f1_ci95" in pooled["collar"]
    lines = render_scenarios(hand_made)
    rows = [ln.split(" | ")[0].lstrip("| ") for ln in lines if ln.startswith("| ") and not ln.startswith("| scenario")]
    assert rows == ["dense", "never_speaks", "all, with the collar", "all, every tick"]
    assert "| 1.0 s (0 of 2 missed) |" in lines[4] and "| 3.0 s (0 of 1 missed) |" in lines[4]


def test_every_simulated_scenario_is_reported_with_its_baselines(engine: NeedEngine) -> None:
    params = SimulatorParams(duration_mean_s=150.0, duration_sd_s=60.0, camera_rate_hz=10.0)
    recs = simulate_participants(21, seed=1001, split="heldout", params=params)
    report = heldout_report(engine, recs)
    kinds = report["scenarios"]["kinds"]
    assert list(kinds) == list(SIMULATED_SCENARIOS)
    for name, rep in kinds.items():
        assert rep["sessions"] >= 2
        for model in MODELS:
            assert {"f1", "precision", "recall", "false_alarm_rate"} <= set(rep[model]), (name, model)
        assert all("kernel_bounds" in rep[model] for model in MODELS if rep["ticks"])
        assert set(rep["flag"]) == set(rep["clear"]) == {"fusion", "language_alone"}
    assert kinds["dense"]["clear"]["fusion"]["events"] > 0 and kinds["dense"]["flag"]["fusion"]["events"] > 0
    assert kinds["never_speaks"]["label_changes"]["spoken"] == 0
    assert report["table"]["fusion"]["f1"] == report["fusion"]["f1"]  # the set's own figures are as before
    md = render_markdown({"heldout": {"simulated": report}, "rate_hz": 1.0})
    section = md.split("### Simulated sessions by scenario", 1)[1]
    for name in (*SIMULATED_SCENARIOS, "all, with the collar", "all, every tick"):
        assert f"\n| {name} | " in section, name
