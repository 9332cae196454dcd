"""Building bundles: from a lab's own recording folders, deterministically."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpcue.engine import NeedEngine
from helpcue.recordings.folders import write_recording_dir
from helpcue_export.build_bundle import BuildSpec, build_bundle, heldout_recordings
from helpcue_export.fusion_models import FusionSpec
from helpcue_export.simulate import simulate_participants
from helpcue_export.text_models import TextModelSpec
from helpcue_export.train_fusion import ForestSpec


@pytest.mark.slow
def test_a_bundle_from_recording_folders_builds_deterministically(tmp_path: Path) -> None:
    recs = simulate_participants(12, seed=11, split="train")
    folders = []
    for r in recs:
        write_recording_dir(r, tmp_path / "recordings" / r.name)
        folders.append(tmp_path / "recordings" / r.name)
    spec = BuildSpec(
        name="lab",
        text=TextModelSpec(kind="naive_bayes"),
        forest=ForestSpec(n_estimators=10),
        fusion=FusionSpec(max_iter=30),
        recordings=tuple(folders),
        cv_folds=3,
        text_report=False,
        force=True,  # simulated sessions are no evidence: the guard rails may refuse them
    )
    first = build_bundle(spec, tmp_path / "models")
    second = build_bundle(spec, tmp_path / "models")
    assert (first.name, second.name) == ("1", "2")
    m1 = json.loads((first / "manifest.json").read_text())
    m2 = json.loads((second / "manifest.json").read_text())
    assert m1["files"] == m2["files"]  # same ONNX bytes
    assert m1["training"]["ds1_sha256"] == m2["training"]["ds1_sha256"]
    assert m1["training"]["sessions"]["kind"] == "recordings"
    assert len(m1["training"]["sessions"]["heldout"]) == 4  # 30 % of 12, by recording
    assert set(m1["training"]["sessions"]["heldout"]).isdisjoint(m1["training"]["sessions"]["train"])
    engine = NeedEngine.load(name="lab", models_dir=tmp_path / "models")
    assert engine.version == 2
    assert [r.name for r in heldout_recordings(dict(engine.ref.manifest))] == m1["training"]["sessions"]["heldout"]
    table = m1["metrics"]["heldout"]["recordings"]["table"]
    assert set(table) >= {"mutual_gaze", "confirmatory_gaze", "language", "fusion", "always_help"}
    assert m1["metrics"]["fusion_cv"]["folds"] == 3 and m1["metrics"]["fusion_cv"]["folds_note"] == "3 folds"
    assert "passed" in m1["metrics"]["guard_rails"] and m1["metrics"]["headline"]["set"] == "recordings"
    assert m1["engine"]["fusion"]["window_len"] == 20
    assert (first / "ds1" / "train").is_dir() and any((first / "ds1" / "heldout" / "recordings").iterdir())
