"""The evaluation: its tables show every F1 beside its baselines, the README quotes the
saved result of ``helpcue evaluate`` (reports/evaluation.json) exactly, and that saved
result is what the current default bundle gives."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from helpcue.bundle import bundle_digest
from helpcue.engine import NeedEngine
from helpcue_export.evaluate import baseline_table, evaluate_engine, paper_table, render_markdown
from helpcue_export.evaluate_scenarios import render_scenarios
from helpcue_export.real_input import load_track
from helpcue_export.training_sets import heldout_sets

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
SAVED = REPO / "reports" / "evaluation.json"
BASELINE = 'Baseline: always "needs help"'


def _rows(markdown: str) -> dict[str, list[str]]:
    """Table rows by their first cell (header and rule lines dropped)."""
    rows: dict[str, list[str]] = {}
    for line in markdown.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and cells[0] not in ("model", "gaze track") and not cells[0].startswith("---"):
            rows[cells[0]] = cells[1:]
    return rows


def _readme_evaluation() -> str:
    return README.read_text(encoding="utf-8").split("## Evaluation", 1)[1].split("\n## ", 1)[0]


@pytest.fixture(scope="module")
def saved() -> dict[str, Any]:
    report: dict[str, Any] = json.loads(SAVED.read_text(encoding="utf-8"))
    return report


def test_every_table_has_its_baselines(saved: dict[str, Any]) -> None:
    md = render_markdown(saved)
    real = md.split("## Simulated sessions")[0]
    assert list(_rows(real))[:3] == ["Multimodal fusion", "Language alone (P(help) ≥ 0.5)", BASELINE]
    sim = md.split("## Simulated sessions")[1]
    assert {"Mutual gaze", "Confirmatory gaze", "Language", "Multimodal fusion", BASELINE} <= set(_rows(sim))
    line = next(ln for ln in sim.splitlines() if ln.startswith(f"| {BASELINE} |") and ln.endswith("| — |"))
    assert line  # the paper has no baseline figure
    assert "0.77 / 0.81 / 0.79" in sim  # the paper's fusion row beside ours


def test_readme_quotes_the_saved_evaluation(saved: dict[str, Any]) -> None:
    """Every measured number in the README's evaluation tables is in reports/evaluation.json."""
    section = _readme_evaluation()
    readme_real = _rows(section.split("### Simulated sessions")[0])
    saved_real = _rows("\n".join(baseline_table(saved["real_input"]["all"])))
    for name, cells in saved_real.items():
        assert readme_real[name] == cells, name
    readme_sim = _rows(section.split("### Simulated sessions")[1].split("What this says")[0])
    saved_sim = _rows("\n".join(paper_table(saved["heldout"]["simulated"], saved["rate_hz"])))
    for name in ("Mutual gaze", "Confirmatory gaze", "Language", "Multimodal fusion", BASELINE):
        assert readme_sim[name] == saved_sim[name], name


@pytest.mark.parametrize(("heading", "where"), [("### Real-input sessions by scenario", ("real_input",)),
                                                 ("### Simulated sessions by scenario", ("heldout", "simulated"))])
def test_readme_quotes_every_scenario_kind(saved: dict[str, Any], heading: str, where: tuple[str, ...]) -> None:
    """The README's per-scenario tables are the saved evaluation's, row for row, every kind
    and the pooled rows with and without the collar."""
    rep: dict[str, Any] = saved
    for key in where:
        rep = rep[key]
    want = _rows("\n".join(render_scenarios(rep["scenarios"])))
    section = _readme_evaluation().split(heading, 1)[1].split("\n#", 1)[0]
    got = _rows(section)
    assert set(rep["scenarios"]["kinds"]) <= set(got)
    for name, cells in want.items():
        assert got.get(name) == cells, name


def _within_kernel_bounds(now: dict[str, Any], saved: dict[str, Any], key: str, where: str) -> None:
    """``saved[key]`` equals ``now[key]``, or lies within what flipping ``now``'s borderline
    ticks could give (``kernel_bounds``: every tick whose score is within KERNEL_DRIFT of
    its threshold, the drift inference may show on a machine with other kernels)."""
    bounds = now.get("kernel_bounds")
    if bounds is None or bounds[key] is None:
        assert saved[key] == pytest.approx(now[key], abs=1e-12), where
        return
    lo, hi = bounds[key]
    assert lo - 1e-12 <= saved[key] <= hi + 1e-12, (
        f"{where}: saved {key} {saved[key]} outside [{lo}, {hi}] ({bounds['borderline']} borderline ticks)")


def test_the_saved_evaluation_is_the_current_default_bundle(saved: dict[str, Any], engine: NeedEngine) -> None:
    """Re-run the simulated held-out set now: the saved figures are this bundle's, up to
    the ticks whose score is within the kernel drift of its threshold."""
    assert (saved["bundle"], saved["version"]) == (engine.name, engine.version)
    assert saved["bundle_digest"] == bundle_digest(engine.ref.manifest)
    sets = heldout_sets(dict(engine.ref.manifest))
    now = evaluate_engine(engine, sets["simulated"], seed=0)
    for model in ("mutual_gaze", "confirmatory_gaze", "language", "fusion", "always_help"):
        for key in ("f1", "false_alarm_rate"):
            _within_kernel_bounds(now["table"][model], saved["heldout"]["simulated"]["table"][model], key, model)


@pytest.mark.slow
@pytest.mark.skipif(load_track("facsvatar_p0") is None, reason="the FACSvatar track (LGPL, not vendored) lives in "
                    "../shared/data only; without it the real-input set is not the saved one")
def test_the_saved_real_input_figures_are_reproduced(saved: dict[str, Any], engine: NeedEngine) -> None:
    from helpcue_export.evaluate import real_input_report

    now = real_input_report(engine)
    assert now is not None
    for model in ("fusion", "language_alone", "always_help"):
        for key in ("f1", "false_alarm_rate"):
            _within_kernel_bounds(now["all"][model], saved["real_input"]["all"][model], key, model)
    assert now["center"]["found"] == saved["real_input"]["center"]["found"]


def test_the_text_report_shows_its_baseline(engine: NeedEngine) -> None:
    """The bundle's text-model table has the always-help row every F1 in it is read against."""
    text = engine.ref.manifest["metrics"]["text"]
    assert "| baseline: always help |" in text["markdown"]
    held = text["report"]["baselines"]["always_help"]["heldout"]
    share = held["n_pos"] / held["n"]
    assert held["recall"] == 1.0 and held["f1"] == pytest.approx(2 * share / (1 + share))


def test_readme_quotes_the_gaze_check_with_its_controls() -> None:
    """The README's table of gaze on real need labels is the saved report's, its controls
    (time-only, shuffled labels) beside every gaze score."""
    from helpcue_export.gaze_real_labels_report import render_markdown as render_gaze

    report = json.loads((REPO / "reports" / "gaze_real_labels.json").read_text(encoding="utf-8"))
    pooled = render_gaze(report).split("## Pooled AUC", 1)[1].split("\n## ", 1)[0]
    first_table = pooled.split("\n|", 1)[1].split("\n\n", 1)[0]  # the AUC table, not the later ones
    want = _rows("|" + first_table)
    section = _readme_evaluation().split("### Gaze on real need labels", 1)[1].split("\n#", 1)[0]
    got = _rows(section)
    assert {"control: elapsed time", "control: time-only model (LOPO)", "bundle P(need), gaze alone"} <= set(got)
    for name, cells in want.items():
        if name != "score":
            assert got.get(name) == cells, name
