"""The engine's command-line tools, run as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpcue.engine import NeedEngine


def helpcue(*args: str, stdin: str = "") -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "helpcue.cli", *args], input=stdin, capture_output=True, text=True, timeout=600
    )


def test_classify_text_writes_one_json_object_per_line(engine: NeedEngine, default_bundle_dir: Path) -> None:
    lines = ["can you help me find the missing piece", "okay", "", "got it this goes here", "x" * 3000]
    out = helpcue("classify-text", stdin="\n".join(lines) + "\n")
    assert out.returncode == 0, out.stderr
    rows = [json.loads(line) for line in out.stdout.splitlines()]
    assert len(rows) == len(lines)
    assert rows[0]["text"] == lines[0]
    assert rows[0]["p_help"] == pytest.approx(float(engine.score_texts([lines[0]])[0]), abs=1e-6)
    assert rows[0]["p_help"] > 0.5 > rows[1]["p_help"]
    assert "error" in rows[2] and "error" in rows[4]
    assert 0.0 <= rows[3]["p_help"] <= 1.0


def test_a_missing_bundle_is_a_clear_error(tmp_path: Path) -> None:
    out = helpcue("classify-text", "--bundle-path", str(tmp_path / "nope"))
    assert out.returncode == 2
    assert "no manifest" in out.stderr


@pytest.mark.slow
def test_evaluate_prints_and_writes_the_paper_table(engine: NeedEngine, tmp_path: Path) -> None:
    out = helpcue("evaluate", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "| Multimodal fusion |" in out.stdout and "0.77 / 0.81 / 0.79" in out.stdout
    report = json.loads((tmp_path / "evaluation.json").read_text())
    assert report["bundle"] == engine.name
    table = report["heldout"]["simulated"]["table"]
    # the figures written equal those measured when the bundle was built
    built = engine.ref.manifest["metrics"]["heldout"]["simulated"]["table"]
    for model in ("mutual_gaze", "confirmatory_gaze", "language", "fusion"):
        assert table[model]["f1"] == pytest.approx(built[model]["f1"], abs=1e-12)
    real = report["real_input"]["all"]
    for key in ("fusion", "language_alone", "always_help"):
        assert real[key]["f1"] is not None and real[key]["false_alarm_rate"] is not None
    assert real["mean_p_need"]["separation"] is not None and real["delay"]["fusion"]["episodes"] > 0
    md = (tmp_path / "evaluation.md").read_text()
    if report.get("warnings"):  # without the shared data folder: the set is incomplete, and it says so first
        assert md.startswith("**Warning:** the real-input set is incomplete"), md[:200]
        md = "\n".join(line for line in md.splitlines() if not line.startswith("**Warning:**")).lstrip("\n")
    assert md.startswith("## Real-input sessions: real gaze, synthetic speech"), md[:200]
    assert "## Simulated sessions" in md
    assert '| Baseline: always "needs help" |' in md and md in out.stdout  # the console shows the same table
