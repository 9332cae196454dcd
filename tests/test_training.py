"""Stage 2 of training: DS1 round trip, windows equal the engine's, ONNX equals sklearn."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpcue.engine import NeedEngine
from helpcue.fusion import FusionModel
from helpcue.fusion_input import FeatureLayout
from helpcue.onnx_runtime import create_session
from helpcue.session import SessionState
from helpcue_export import train_fusion
from helpcue_export.metrics import best_threshold, bootstrap_f1_ci, prf
from helpcue_export.simulate import simulate_participants


@pytest.fixture(scope="module")
def ds1_train(default_bundle_dir: Path) -> list[train_fusion.DS1]:
    files = sorted((default_bundle_dir / "ds1" / "train").glob("*.csv"))
    assert len(files) == 61  # 21 simulated and 40 real-input training participants
    return [train_fusion.read_ds1(p) for p in files]


def test_ds1_round_trips_through_its_csv(engine: NeedEngine, tmp_path: Path) -> None:
    rec = simulate_participants(1, seed=3, split="heldout")[0]
    d = train_fusion.compute_ds1(rec, engine.params, engine.text)
    train_fusion.write_ds1(d, tmp_path / "r.csv")
    back = train_fusion.read_ds1(tmp_path / "r.csv")
    np.testing.assert_array_equal(back.t_s, d.t_s)
    np.testing.assert_array_equal(back.components, d.components)
    np.testing.assert_array_equal(back.level, d.level)
    assert back.direction == d.direction
    assert d.labelled.mean() > 0.99  # every tick but one at the very end of the last span


def test_training_windows_are_the_engines_windows(engine: NeedEngine) -> None:
    rec = simulate_participants(1, seed=5, split="heldout")[0]
    d = train_fusion.compute_ds1(rec, engine.params, engine.text)
    state = SessionState(engine.params)
    state.push_gaze_arrays(
        np.array([g.t_s for g in rec.gaze]),
        np.array([g.gaze_angle_x for g in rec.gaze]),
        np.array([g.gaze_angle_y for g in rec.gaze]),
        np.array([g.confidence for g in rec.gaze]),
        np.array([g.face for g in rec.gaze]),
    )
    for u, p in zip(rec.utterances, engine.text.predict([u.text for u in rec.utterances]).tolist(), strict=True):
        state.push_language(u, p)
    online = np.stack([t.window for t in state.collect(rec.duration_s)])
    offline = FeatureLayout.of(engine.params).rows(d.components)
    np.testing.assert_array_equal(online, offline)


def test_fusion_onnx_equals_sklearn(ds1_train: list[train_fusion.DS1], engine: NeedEngine, tmp_path: Path) -> None:
    layout = FeatureLayout.of(engine.params)
    x, levels, _ = train_fusion.stack(ds1_train[:15], layout)
    xt, _, _ = train_fusion.stack(ds1_train[15:], layout)
    for target in ("binary", "levels"):
        y = levels if target == "levels" else train_fusion.help_target(levels)
        rf = train_fusion.fit_forest(x, y, train_fusion.ForestSpec(n_estimators=20), seed=0)
        path = tmp_path / f"{target}.onnx"
        train_fusion.export_forest(rf, layout.n_features, path)
        model = FusionModel(create_session(path, field="fusion"), target=target, classes=rf.classes_.tolist(),
                            layout=layout)
        expected = train_fusion.p_help_from_proba(rf.predict_proba(xt), rf.classes_.tolist(), target)
        got = model.predict(xt).p_need
        assert np.max(np.abs(got - expected)) < 1e-5, target


def test_metrics_on_known_cases() -> None:
    t = np.array([1, 1, 0, 0, 1], bool)
    p = np.array([1, 0, 1, 0, 1], bool)
    m = prf(t, p)
    assert m["precision"] == pytest.approx(2 / 3)
    assert m["recall"] == pytest.approx(2 / 3)
    assert prf(t, np.zeros(5, bool))["f1"] == 0.0
    assert best_threshold(np.array([0, 0, 1, 1]), np.array([0.1, 0.3, 0.6, 0.9])) == pytest.approx(0.5, abs=0.11)
    lo, hi = bootstrap_f1_ci(t, p, np.array([0, 0, 1, 1, 2]), n_boot=200)
    assert 0.0 <= lo <= m["f1"] <= hi <= 1.0
