"""``helpcue score --labels`` reports every F1 beside its baselines, per recording and
pooled, and the numbers equal a recomputation from the timeline it wrote."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpcue.cli import main
from helpcue_export.training_sets import real_input_sessions


def _f1(y: np.ndarray, pred: np.ndarray) -> float | None:
    tp, fp, fn = int(np.sum(y & pred)), int(np.sum(~y & pred)), int(np.sum(y & ~pred))
    if not pred.any() or not y.any():
        return None
    p, r = tp / (tp + fp), tp / (tp + fn)
    return 2 * p * r / (p + r) if p + r else 0.0


@pytest.fixture(scope="module")
def scored(tmp_path_factory: pytest.TempPathFactory, default_bundle_dir: Path) -> Path:
    """Two real-input sessions (real gaze, synthetic speech) scored from their folders."""
    tmp = tmp_path_factory.mktemp("baselines")
    folders = []
    for f in real_input_sessions("heldout", ["pexels_woman"])[:2]:
        shutil.copytree(f, tmp / f.name)
        folders.append(str(tmp / f.name))
    assert main(["score", *folders, "--out", str(tmp / "out"), "--no-plot", "--no-progress",
                 "--folder-speech", "transcript"]) == 0
    return tmp / "out"


def test_baselines_equal_a_recomputation_from_timeline_csv(scored: Path) -> None:
    run = json.loads((scored / "summary.json").read_text())
    pooled_y, pooled_d, pooled_l = [], [], []
    for rec in run["recordings"]:
        with (scored / rec["name"] / "timeline.csv").open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if r["label_needs_help"] != ""]
        y = np.array([r["label_needs_help"] == "1" for r in rows])
        d = np.array([r["needs_help"] == "1" for r in rows])
        lang = np.array([float(r["language"]) >= 0.5 for r in rows])
        p = np.array([float(r["p_need"]) for r in rows])
        b = json.loads((scored / rec["name"] / "summary.json").read_text())["scores"]["baselines"]
        assert b["fusion"]["f1"] == pytest.approx(_f1(y, d))
        assert b["language_alone"]["f1"] == pytest.approx(_f1(y, lang))
        assert b["always_help"]["f1"] == pytest.approx(_f1(y, np.ones_like(y)))
        assert b["fusion"]["false_alarm_rate"] == pytest.approx(d[~y].mean())
        assert b["language_alone"]["false_alarm_rate"] == pytest.approx(lang[~y].mean())
        assert b["mean_p_need"]["need"] == pytest.approx(p[y].mean())
        assert b["mean_p_need"]["calm"] == pytest.approx(p[~y].mean())
        assert b["delay"]["fusion"]["episodes"] >= 1
        pooled_y.append(y)
        pooled_d.append(d)
        pooled_l.append(lang)
    pb = run["pooled_scores"]["baselines"]
    y, d, lang = np.concatenate(pooled_y), np.concatenate(pooled_d), np.concatenate(pooled_l)
    assert pb["fusion"]["f1"] == pytest.approx(_f1(y, d))
    assert pb["language_alone"]["f1"] == pytest.approx(_f1(y, lang))
    assert pb["always_help"]["f1"] == pytest.approx(_f1(y, np.ones_like(y)))
    assert pb["fusion"]["false_alarm_rate"] == pytest.approx(d[~y].mean())
    assert pb["recordings"] == 2
