"""What `helpcue models list` and `models validate` show of the default bundle's evidence
per scenario kind: every kind its held-out set has, with its baselines."""

from __future__ import annotations

from pathlib import Path

from helpcue.commands.models import scenario_table
from helpcue.engine import NeedEngine
from helpcue.server.models.validation import load_version
from helpcue.server.transport.admin import MAX_METRICS, flat_metrics


def test_list_shows_a_row_per_scenario_kind(engine: NeedEngine) -> None:
    scenarios = engine.ref.manifest["metrics"]["scenarios"]
    assert set(scenarios) >= {"real_input", "simulated"}
    flat = flat_metrics(engine.ref.manifest["metrics"])
    assert len(flat) <= MAX_METRICS and "headline.fusion_f1" in flat  # the cap keeps the headline and the kinds
    lines = scenario_table(flat)
    assert lines[0].split()[:3] == ["set", "scenario", "fusion"]
    for name, kinds in scenarios.items():
        for kind, row in kinds.items():
            line = next(ln for ln in lines[1:] if ln.split()[:2] == [name, kind])
            if "fusion_f1" in row:
                assert f"{row['fusion_f1']:.2f}" in line and f"{row['language_f1']:.2f}" in line
            assert f"{100 * row['false_alarm_rate']:.1f} %" in line


def test_validate_shows_every_kind(default_bundle_dir: Path) -> None:
    loaded = load_version(default_bundle_dir, warm=False)
    evidence = next(c.detail for c in loaded.checks if c.name == "evidence")
    for name, kinds in loaded.engine.ref.manifest["metrics"]["scenarios"].items():
        for kind in kinds:
            assert f"{name}/{kind}: fusion F1 " in evidence
