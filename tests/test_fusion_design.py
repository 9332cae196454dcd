"""The fusion cannot be worse than its evidence: monotone, calibrated, thresholded for a
false-alarm budget, exported exactly, and refused when it does not beat its baselines."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from helpcue.engine import NeedEngine
from helpcue.fusion import FusionModel
from helpcue.fusion_input import FeatureLayout
from helpcue.params import FusionParams
from helpcue.recordings.folders import Recording, write_recording_dir
from helpcue.recordings.labels import LabelSpan
from helpcue.scoring.metrics import bootstrap_f1_difference_ci
from helpcue_export import fusion_models, stage2
from helpcue_export.build_bundle import BuildRefusedError, BuildSpec, build_bundle
from helpcue_export.fusion_models import FusionSpec
from helpcue_export.simulate import simulate_participants
from helpcue_export.text_models import TextModelSpec
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

#: The paper's layout of a 20-tick window (60 features), for the models built here.
_WINDOW = FeatureLayout(FusionParams(window_len=20), language_neutral=0.0)
#: Wider than any layout the default bundle may have (hypothesis draws this many values).
_MAX_FEATURES = 64


def test_default_bundle_is_monotone_gbt_calibrated(engine: NeedEngine) -> None:
    fusion = engine.ref.manifest["components"]["fusion"]
    assert fusion["model"] == "monotone_gbt" and fusion["calibration"]["kind"] == "platt"
    assert engine.fusion.calibration is not None and engine.fusion.calibration[0] > 0


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(window=arrays(np.float32, (_MAX_FEATURES,), elements=st.floats(0, 1, width=32)),
       bump=arrays(np.float32, (_MAX_FEATURES,), elements=st.floats(0, 1, width=32)),
       which=st.sampled_from(["all", "mutual", "confirmatory", "language", "one"]),
       index=st.integers(0, _MAX_FEATURES - 1))
def test_raising_any_evidence_never_lowers_p_need(engine: NeedEngine, window: np.ndarray, bump: np.ndarray,
                                                 which: str, index: int) -> None:
    """Random inputs: raise the gaze or language features (one, one modality, all) and
    P(need) through the deployed ONNX model, calibration included, never falls."""
    layout = engine.fusion.layout
    n = layout.n_features
    window, bump = window[:n], bump[:n]
    mask = np.zeros(n, dtype=bool)
    if which == "all":
        mask[:] = True
    elif which == "one":
        mask[index % n] = True
    else:
        mask[layout.modality_columns[["mutual", "confirmatory", "language"].index(which)]] = True
    higher = np.where(mask, np.minimum(1.0, window + bump), window).astype(np.float32)
    p = engine.fusion.predict(np.stack([window, higher])).p_need
    assert p[1] >= p[0] - 1e-12


def test_no_evidence_is_the_lowest_p_need(engine: NeedEngine) -> None:
    rng = np.random.default_rng(0)
    n = engine.fusion.n_features
    windows = rng.random((500, n), dtype=np.float32)
    p = engine.fusion.predict(np.vstack([np.zeros((1, n), np.float32), windows])).p_need
    assert p[0] <= p[1:].min() + 1e-12


def test_onnx_equals_scikit_learn_within_1e_5(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    x = rng.random((3000, 60)).astype(np.float32)
    y = (x[:, 59] + 0.4 * x[:, 0] + 0.3 * rng.random(3000) > 1.0).astype(int)
    model = fusion_models.fit_fusion(x, y, FusionSpec(max_iter=60), seed=0)
    fusion_models.export_fusion(model, 60, tmp_path / "fusion.onnx")
    a, b = 1.7, -0.4
    entry = {"file": "fusion.onnx", "target": "binary", "classes": [0, 1], "calibration": {"kind": "platt", "a": a,
                                                                                         "b": b}}
    onnx = FusionModel.load(tmp_path, entry, layout=_WINDOW)
    want = fusion_models.platt(fusion_models.raw_p_need(model, x, "binary"), a, b)
    assert np.max(np.abs(onnx.predict(x).p_need - want)) < 1e-5


def test_a_language_only_fusion_does_not_read_the_gaze(tmp_path: Path) -> None:
    """Trained with the gaze columns held at 0, no tree splits on them: the exported model's
    P(need) is the same whatever gaze it is given, and still rises with language."""
    rng = np.random.default_rng(3)
    x = rng.random((3000, 60)).astype(np.float32)
    y = (x[:, 59] + 0.6 * x[:, 0] + 0.3 * rng.random(3000) > 1.0).astype(int)  # gaze (column 0) informative
    model = fusion_models.fit_fusion(stage2.inputs_of(x, "language", _WINDOW), y, FusionSpec(max_iter=60), seed=0)
    fusion_models.export_fusion(model, 60, tmp_path / "fusion.onnx")
    entry = {"file": "fusion.onnx", "target": "binary", "classes": [0, 1], "calibration": {"kind": "platt", "a": 1.0,
                                                                                         "b": 0.0}}
    onnx = FusionModel.load(tmp_path, entry, layout=_WINDOW)
    other_gaze = x.copy()
    gaze = np.arange(60) % 3 != 2
    other_gaze[:, gaze] = rng.random((3000, int(gaze.sum())))
    assert np.array_equal(onnx.predict(x).p_need, onnx.predict(other_gaze).p_need)
    more_language = x.copy()
    more_language[:, 59] = np.minimum(1.0, x[:, 59] + 0.3)
    assert np.all(onnx.predict(more_language).p_need >= onnx.predict(x).p_need)
    both = fusion_models.fit_fusion(x, y, FusionSpec(max_iter=60), seed=0)  # the gaze inputs: read
    assert not np.array_equal(fusion_models.raw_p_need(both, x, "binary"),
                              fusion_models.raw_p_need(both, other_gaze, "binary"))
    with pytest.raises(ValueError, match="fusion inputs"):
        stage2.inputs_of(x, "gaze", _WINDOW)


def test_the_paired_f1_difference_interval() -> None:
    rng = np.random.default_rng(4)
    y = rng.random(2000) < 0.3
    groups = np.repeat(np.arange(10), 200)
    noisy = y ^ (rng.random(2000) < 0.2)
    assert bootstrap_f1_difference_ci(y, noisy, noisy, groups, n_boot=200) == (0.0, 0.0)
    lo, hi = bootstrap_f1_difference_ci(y, y, noisy, groups, n_boot=200)
    assert 0.0 < lo <= hi  # perfect beats noisy on every resample
    lo, hi = bootstrap_f1_difference_ci(y, noisy, y, groups, n_boot=200)
    assert lo <= hi < 0.0


def _held(fusion: float | None, language: float | None, ci: tuple[float, float] | None, *,
          false_alarms: float = 0.05, always: float | None = 0.25) -> dict[str, object]:
    rep: dict[str, object] = {"fusion": {"f1": fusion, "false_alarm_rate": false_alarms},
                              "language_alone": {"f1": language}, "always_help": {"f1": always}, "recordings": 10}
    if ci is not None:
        rep["fusion_minus_language_f1_ci95"] = list(ci)
    return rep


def test_guard_rails_refuse_a_fusion_worse_than_language_beyond_chance() -> None:
    rails = stage2.guard_rails({"real_input": _held(0.44, 0.59, (-0.25, -0.08))}, budget=0.1)
    assert not rails["passed"] and "worse than language alone" in rails["reasons"][0]
    rails = stage2.guard_rails({"real_input": _held(0.52, 0.59, (-0.23, 0.02))}, budget=0.1)
    assert rails["passed"] and "within chance over 10 held-out participants" in rails["warnings"][0]
    rails = stage2.guard_rails({"real_input": _held(0.52, 0.59, None)}, budget=0.1)  # no interval: strict
    assert not rails["passed"]
    rails = stage2.guard_rails({"real_input": _held(0.24, 0.20, (0.01, 0.08))}, budget=0.1)
    assert not rails["passed"] and "always 'needs help'" in rails["reasons"][0]


def test_guard_rails_judge_every_scenario_kind_and_its_false_alarms() -> None:
    """One kind over the false-alarm budget refuses the bundle, however good the others are;
    a kind with nothing to find (users who never ask) is judged on false alarms alone."""
    good = _held(0.70, 0.60, (0.02, 0.15))
    rails = stage2.guard_rails({"real_input/dense": good, "real_input/calm_only": _held(None, None, None, always=0.0,
                                                                                         false_alarms=0.04)},
                               budget=0.1)
    assert rails["passed"], rails
    rails = stage2.guard_rails({"real_input/dense": good, "real_input/calm_only": _held(None, None, None, always=0.0,
                                                                                         false_alarms=0.12)},
                               budget=0.1)
    assert not rails["passed"] and rails["reasons"] == [
        "real_input/calm_only: the threshold flags 12.0 % of calm ticks, over the 10 % budget"]
    rails = stage2.guard_rails({"real_input/dense": _held(0.70, 0.60, (0.02, 0.15), false_alarms=0.11)}, budget=0.1)
    assert not rails["passed"] and "over the 10 % budget" in rails["reasons"][0]


def test_a_kind_held_out_in_too_few_participants_warns_instead_of_refusing() -> None:
    """A lab's few held-out recordings: one participant's dense talk over the budget is a
    warning naming the count; the same figures from three participants refuse; a whole set
    is judged strictly whatever its size."""
    over = _held(0.70, 0.60, (0.02, 0.15), false_alarms=0.103)
    rails = stage2.guard_rails({"recordings/dense": {**over, "recordings": 1}}, budget=0.1)
    assert rails["passed"] and not rails["reasons"], rails
    assert rails["warnings"] == ["recordings/dense: the threshold flags 10.3 % of calm ticks, over the 10 % budget "
                                 "(a warning: this kind is held out in 1 participant, fewer than 3)"]
    rails = stage2.guard_rails({"recordings/dense": {**over, "recordings": stage2.MIN_KIND_PARTICIPANTS}},
                               budget=0.1)
    assert not rails["passed"]
    rails = stage2.guard_rails({"recordings": {**over, "recordings": 1}}, budget=0.1)
    assert not rails["passed"]


def test_threshold_meets_the_budget_on_its_training_data() -> None:
    rng = np.random.default_rng(2)
    for budget in (0.05, 0.10, 0.25):
        p = rng.random(5000)
        calm = rng.random(5000) < 0.7
        t = fusion_models.threshold_for_budget(p, calm, budget)
        flagged = (p[calm] >= t).mean()
        assert flagged <= budget
        assert (p[calm] >= t - 2e-3).mean() > budget - 0.01  # and not far below it: the lowest such threshold


def test_default_bundle_threshold_within_budget(engine: NeedEngine) -> None:
    m = engine.ref.manifest["metrics"]
    cv = m["fusion_cv"]
    assert cv["report"]["fusion"]["false_alarm_rate"] <= cv["budget"] == 0.10
    assert engine.params.fusion.threshold == pytest.approx(cv["threshold"])
    assert m["guard_rails"]["passed"] and not m["guard_rails"].get("forced")


def _mostly_need(rec: Recording, share: float) -> Recording:
    """The recording with labels saying "needs help" for all but the first ``1 - share``."""
    cut = rec.duration_s * (1.0 - share)
    labels = (LabelSpan(0.0, cut, "flow"), LabelSpan(cut, rec.duration_s, "3"))
    return Recording(rec.name, rec.gaze, rec.utterances, rec.robot_speech, labels, rec.duration_s, rec.metadata)


@pytest.mark.slow
def test_four_recordings_of_constant_need_are_refused(tmp_path: Path, default_bundle_dir: Path) -> None:
    """A lab's four recordings (3 train, 1 held out) whose labels say "needs help" almost
    throughout: too few to train a fusion (the default's is kept, only the threshold is
    re-chosen), and on the held-out one the result is no better than always-help, or never
    says "needs help" at all: refused, with the reasons; --force writes it and the manifest
    says so."""
    folders = []
    for rec in simulate_participants(4, seed=5, split="train"):
        write_recording_dir(_mostly_need(rec, 0.9), tmp_path / "rec" / rec.name)
        folders.append(tmp_path / "rec" / rec.name)
    spec = BuildSpec(name="lab", text=TextModelSpec(kind="naive_bayes"), recordings=tuple(folders),
                     base_bundle=str(default_bundle_dir), text_report=False)
    with pytest.raises(BuildRefusedError) as info:
        build_bundle(spec, tmp_path / "models")
    assert any(reason in str(info.value) for reason in (
        "no better than always", "worse than language alone", "the fusion's F1 is undefined"))
    assert not (tmp_path / "models" / "lab" / "1").exists()
    forced = build_bundle(dataclasses.replace(spec, force=True), tmp_path / "models")
    m = json.loads((forced / "manifest.json").read_text())
    assert m["metrics"]["guard_rails"]["forced"] and m["metrics"]["guard_rails"]["reasons"]
    assert m["components"]["fusion"]["kept_from"] == "default/1"
    assert any("too few to train a fusion model" in n for n in m["training"]["notes"])
    assert m["metrics"]["fusion_cv"]["kept_fusion"] == "default/1"


def test_the_threshold_keeps_every_scenario_kind_within_the_budget() -> None:
    """Calm ticks of one kind (dense talk) score higher than the rest: the pooled budget
    alone would let that kind be interrupted far more often; with the kinds as groups, each
    stays within it."""
    rng = np.random.default_rng(4)
    n = 6000
    dense = np.arange(n) < 1500
    need = rng.random(n) < 0.3
    p = np.where(need, rng.beta(5, 2, n), np.where(dense, rng.beta(3, 3, n), rng.beta(1, 6, n)))
    calm, everyone = ~need, np.ones(n, dtype=bool)
    pooled = fusion_models.threshold_under_budget(p, need, calm, 0.10, everyone)
    per_kind = fusion_models.threshold_under_budget(p, need, calm, 0.10, everyone, groups=[dense, ~dense])
    assert (p[calm & dense] >= pooled).mean() > 0.10  # the pooled budget lets dense talk over it
    for g in (dense, ~dense):
        assert (p[calm & g] >= per_kind).mean() <= 0.10
    assert per_kind > pooled
