"""The evaluation table: rendered from the default bundle's measured figures, and the
README's copy of it kept equal to what ``helpcue evaluate`` prints."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from helpcue.engine import NeedEngine
from helpcue_export.evaluate import PAPER_TABLE, render_markdown

README = Path(__file__).resolve().parents[1] / "README.md"
BASELINE = 'Baseline: always "needs help"'


def _report(engine: NeedEngine) -> dict[str, Any]:
    """The report ``helpcue evaluate`` writes, from the held-out figures measured at build time."""
    metrics = engine.ref.manifest["metrics"]
    return {
        "rate_hz": engine.params.fusion.rate_hz,
        "heldout": metrics["heldout"],
        "fusion_cv": metrics.get("fusion_cv", {}),
        "paper": PAPER_TABLE,
    }


def _table_rows(markdown: str) -> dict[str, list[str]]:
    """The need-detection table's rows by model: precision, recall, F1 (CI) (paper column dropped)."""
    rows: dict[str, list[str]] = {}
    for line in markdown.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0] != "model" and not cells[0].startswith("---"):
            rows[cells[0]] = cells[1:4]
    return rows


def test_table_has_the_always_help_baseline(engine: NeedEngine) -> None:
    report = _report(engine)
    base = report["heldout"]["table"]["always_help"]
    rows = _table_rows(render_markdown(report).split("###")[0])
    assert list(rows) == ["Mutual gaze", "Confirmatory gaze", "Language", "Multimodal fusion", BASELINE]
    lo, hi = base["f1_ci95"]
    assert rows[BASELINE] == [f"{base['precision']:.2f}", "1.00", f"{base['f1']:.2f} ({lo:.2f}–{hi:.2f})"]
    line = next(ln for ln in render_markdown(report).splitlines() if ln.startswith(f"| {BASELINE} |"))
    assert line.endswith("| — |")  # the paper has no baseline figure


def test_readme_table_equals_the_printed_table(engine: NeedEngine) -> None:
    """Every measured number in README's evaluation table is what the bundle's evaluation prints."""
    printed = _table_rows(render_markdown(_report(engine)).split("###")[0])
    section = README.read_text(encoding="utf-8").split("## Evaluation", 1)[1].split("\n## ", 1)[0]
    readme = _table_rows(section.split("What this says", 1)[0])
    assert readme == printed
