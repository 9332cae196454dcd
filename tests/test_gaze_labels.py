"""Real gaze with real need labels: the loader (``helpcue_export.gaze_labels``) and the
analysis beside its controls (``helpcue_export.gaze_real_labels``), on the slice the tests
ship (``tests/data/gaze_labels/badrobots``, four badrobotsIRL participants, MIT), and the
saved report (``reports/gaze_real_labels.json``) against the vendored set."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpcue.engine import NeedEngine
from helpcue.gaze_analyzer import NO_FACE
from helpcue.recordings.folders import Recording
from helpcue_export.gaze_labels import (
    BADROBOTS,
    VENDORED_DIR,
    badrobots_dir,
    load_badrobots,
    read_gaze_label_folder,
    read_gaze_label_set,
)
from helpcue_export.gaze_real_labels import FALSE_ALARM_BUDGET, PARTS, analyse, main
from helpcue_export.gaze_real_labels_scores import (
    GAZE_FEATURES,
    MIN_SHIFT_TICKS,
    SCORES,
    ParticipantTicks,
    auc,
    circular_shift,
    gaze_only_ticks,
    matched_auc,
    window_features,
)
from helpcue_export.shared_data import shared_data_dir

REPO = Path(__file__).resolve().parents[1]
SLICE = Path(__file__).parent / "data" / "gaze_labels" / "badrobots"
SLICE_NAMES = ["p2nodbot", "p9nodbot", "p22nodbot", "p27nodbot"]
SAVED = REPO / "reports" / "gaze_real_labels.json"


@pytest.fixture(scope="module")
def recordings() -> list[Recording]:
    return read_gaze_label_set(SLICE)


@pytest.fixture(scope="module")
def report(engine: NeedEngine, recordings: list[Recording]) -> dict[str, Any]:
    return analyse(engine, recordings, n_shifts=40, seed=0)


# ----------------------------------------------------------------------------- the loader


def test_a_participant_is_its_gaze_and_labels_without_speech(recordings: list[Recording]) -> None:
    assert [r.name for r in recordings] == SLICE_NAMES  # participant order: p2 before p22
    for r in recordings:
        assert r.utterances == () and r.robot_speech == ()
        assert {s.level for s in r.labels} == {"0", "3"}
        assert r.labels[0].start_s == 0.0 and r.duration_s == r.labels[-1].end_s == r.gaze[-1].t_s
        rows = (SLICE / r.name / "gaze.csv").read_text().splitlines()[1:]
        assert len(r.gaze) == len(rows)
        lost = [row.split(",")[4] == "0" for row in rows]
        assert [not g.face for g in r.gaze] == lost
        assert r.center.mode == "auto"  # Center is found per session: OpenFace's bias
    p2 = recordings[0]
    assert read_gaze_label_folder(SLICE / "p2nodbot") == p2
    assert len(p2.gaze) == 1164 and p2.duration_s == pytest.approx(38.805)
    assert p2.gaze[1].t_s == pytest.approx(0.033) and p2.gaze[1].gaze_angle_y == pytest.approx(0.651)


def test_a_missing_set_is_an_empty_list_and_a_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="helpcue_export.gaze_labels"):
        assert read_gaze_label_set(tmp_path / "absent") == []
    assert "no gaze-label set" in caplog.text
    (tmp_path / "notes").mkdir()  # a folder without gaze.csv and labels.csv is no participant
    assert read_gaze_label_set(tmp_path) == []


def test_the_vendored_set_is_read_first_and_is_the_whole_set(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HELPCUE_SHARED_DIR", str(tmp_path))  # no shared data: the vendored copy still serves
    assert badrobots_dir() == VENDORED_DIR
    recs = load_badrobots()
    assert len(recs) == 12
    assert sum(r.duration_s for r in recs) == pytest.approx(481.2, abs=0.1)
    need = sum(s.end_s - s.start_s for r in recs for s in r.labels if s.needs_help)
    assert need / sum(r.duration_s for r in recs) == pytest.approx(0.33, abs=0.01)
    assert (VENDORED_DIR / "LICENSE").read_text().startswith("MIT License")
    assert "Do not fetch" in (VENDORED_DIR / "NOTICE.md").read_text()
    assert (SLICE / "LICENSE").read_bytes() == (VENDORED_DIR / "LICENSE").read_bytes()
    for name in SLICE_NAMES:  # the tests' slice is a copy of the vendored files
        for f in ("gaze.csv", "labels.csv"):
            assert (SLICE / name / f).read_bytes() == (VENDORED_DIR / name / f).read_bytes()


def test_without_the_vendored_copy_the_shared_one_is_read_else_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    shared = tmp_path / "shared"
    monkeypatch.setenv("HELPCUE_SHARED_DIR", str(shared))
    absent = tmp_path / "no_vendored_copy"
    with caplog.at_level(logging.WARNING, logger="helpcue_export.gaze_labels"):
        assert load_badrobots(vendored_dir=absent) == []
    assert "in neither" in caplog.text
    shutil.copytree(SLICE, shared / "data" / BADROBOTS)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="helpcue_export.gaze_labels"):
        assert [r.name for r in load_badrobots(vendored_dir=absent)] == SLICE_NAMES
    assert "is missing" in caplog.text


@pytest.mark.skipif(not (shared_data_dir() / BADROBOTS).is_dir(), reason="the shared data folder is absent")
def test_the_vendored_copy_equals_the_shared_data() -> None:
    shared = shared_data_dir() / BADROBOTS
    names = sorted(p.name for p in shared.iterdir() if p.is_dir())
    assert names == sorted(p.name for p in VENDORED_DIR.iterdir() if p.is_dir())
    for name in names:
        for f in ("gaze.csv", "labels.csv"):
            assert (shared / name / f).read_bytes() == (VENDORED_DIR / name / f).read_bytes(), (name, f)
    assert (shared / "LICENSE").read_bytes() == (VENDORED_DIR / "LICENSE").read_bytes()


# ----------------------------------------------------------------------------- the analysis


def test_every_score_and_control_is_ranked_on_the_same_ticks(report: dict[str, Any],
                                                            recordings: list[Recording]) -> None:
    ticks = sum(p["ticks"] for p in report["participants"])
    assert report["data"]["ticks"] == ticks == sum(int(r.duration_s) + 1 for r in recordings)
    after = sum(p["after_ticks"] for p in report["participants"])
    for part in PARTS:
        counts = {(r["ticks"], r["need_ticks"], r.get("pairs")) for r in report["pooled"][part].values()}
        assert len(counts) == 1, (part, counts)  # one set of ticks for gaze, time and shuffled alike
        n, need, _ = counts.pop()
        assert n == (after if part == "after" else ticks)
        assert need == sum(p["after_need_ticks" if part == "after" else "need_ticks"] for p in report["participants"])
    assert set(report["pooled"]["whole"]) == set(SCORES)
    for r in report["pooled"]["whole"].values():
        assert r["shuffled"]["n"] == 40


def test_the_time_confound_is_real(report: dict[str, Any]) -> None:
    """Elapsed time alone, learnt from the other participants, ranks these labels well:
    need comes in the middle of each session. Under shifted labels it falls to chance."""
    tm = report["pooled"]["whole"]["time_model"]
    assert tm["auc"] > 0.7
    assert np.mean([p["auc"]["time_model"]["whole"] for p in report["participants"]]) > 0.8
    assert abs(tm["shuffled"]["mean"] - 0.5) < 0.1
    # After the first 20 s, need comes before calm: elapsed time ranks the labels backwards.
    assert report["pooled"]["after"]["elapsed_time"]["auc"] < 0.3


def test_a_shuffled_control_of_a_real_signal_is_about_chance(report: dict[str, Any]) -> None:
    for s in ("bundle_p_need", "mutual_gaze", "confirmatory_gaze", "gaze_model"):
        sh = report["pooled"]["whole"][s]["shuffled"]
        assert abs(sh["mean"] - 0.5) < 0.1, (s, sh)
        # the default bundle's fusion reads language only: with gaze alone its P(need) is one
        # value, whose AUC is 0.5 under every shift
        assert (0.0 < sh["sd"] < 0.25) if s != "bundle_p_need" else sh["sd"] < 0.25
    # Matching ticks on elapsed time removes what time alone can rank.
    assert abs(report["pooled"]["time_matched"]["elapsed_time"]["auc"] - 0.5) < 0.05


def test_gaze_alone_keeps_the_false_alarm_budget(report: dict[str, Any]) -> None:
    dec = report["decision"]
    assert dec["bundle"]["false_alarm_rate_max"] <= FALSE_ALARM_BUDGET and dec["false_alarm_budget_met"]
    assert dec["always_help"]["false_alarm_rate"] == 1.0 and dec["always_help"]["f1"] > 0.3


def test_a_shift_keeps_each_participants_labels_and_moves_them(recordings: list[Recording],
                                                              engine: NeedEngine) -> None:
    labels = [gaze_only_ticks(engine, r).need for r in recordings]
    rng = np.random.default_rng(0)
    for _ in range(50):
        for y, z in zip(labels, circular_shift(labels, rng), strict=True):
            assert z.sum() == y.sum() and len(z) == len(y)
            offsets = [k for k in range(len(y)) if np.array_equal(np.roll(y, k), z)]
            assert any(MIN_SHIFT_TICKS <= k <= len(y) - MIN_SHIFT_TICKS for k in offsets)


def _steady(n: int, directions: tuple[str, ...]) -> ParticipantTicks:
    return ParticipantTicks("steady", np.arange(n, dtype=np.float64), np.arange(n) % 3 == 0, np.full(n, 0.1),
                            np.zeros(n, dtype=bool), np.full(n, 0.6), np.full(n, 0.2), directions, 0.0)


def test_no_window_feature_counts_from_the_start() -> None:
    """For gaze that does the same thing all session, the gaze model's features of the
    second tick are those of the fortieth: nothing in them grows with the session (the
    window is never padded; it holds the ticks there are)."""
    task = ("Down", "DownLeft", "DownRight")
    assert not any("time" in name or "elapsed" in name or "tick" in name for name in GAZE_FEATURES)
    f = window_features(_steady(40, ("Center",) * 40), 20, task)
    assert f.shape == (40, len(GAZE_FEATURES)) and np.allclose(f, f[0], rtol=0, atol=1e-12)
    assert f[0, GAZE_FEATURES.index("center_share")] == 1.0
    # Looking back and forth every tick: every window of an even number of ticks, the
    # second tick's as the fortieth's, holds the same shares and changes.
    f = window_features(_steady(40, ("Center", "Down") * 20), 20, task)
    assert np.allclose(f[1::2], f[-1], rtol=0, atol=1e-12)
    assert f[-1, GAZE_FEATURES.index("change_rate")] == 1.0 and f[:, GAZE_FEATURES.index("no_face_share")].max() == 0
    assert NO_FACE not in task


def test_auc_and_the_time_matched_auc() -> None:
    y = np.array([0, 0, 1, 1, 0, 1], dtype=bool)
    assert auc(y, [0.1, 0.2, 0.8, 0.9, 0.3, 0.7]) == 1.0
    assert auc(y, np.ones(6)) == 0.5
    assert auc(np.ones(3, dtype=bool), [1, 2, 3]) is None
    t = np.array([0.0, 10.0, 0.0, 10.0, 20.0, 20.0])
    # Pairs only at the same elapsed time: elapsed time itself ties on all of them.
    assert matched_auc(y, t, t, 0.0) == 0.5
    assert matched_auc(y, [0.1, 0.9, 0.8, 0.2, 0.3, 0.7], t, 0.0) == pytest.approx(2 / 3)
    assert matched_auc(y, t, t + np.array([0, 0, 100, 100, 0, 100]), 1.0) is None


def test_the_command_writes_the_report_and_its_table(tmp_path: Path, default_bundle_dir: Path) -> None:
    out = tmp_path / "gaze.json"
    assert main(["--out", str(out), "--data", str(SLICE), "--shifts", "5"]) == 0
    saved = json.loads(out.read_text())
    assert saved["data"]["participants"] == 4 and saved["machine"]["commit"] and saved["load_average_end"]
    md = out.with_suffix(".md").read_text()
    assert "| control: time-only model (LOPO) |" in md and "## Verdict" in md and "p27nodbot" in md
    assert main(["--out", str(out), "--data", str(tmp_path / "absent")]) == 1


# ----------------------------------------------------------------------------- the saved report


@pytest.fixture(scope="module")
def saved() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(SAVED.read_text(encoding="utf-8"))
    return data


def test_the_saved_report_is_of_the_current_default_bundle_on_the_vendored_set(saved: dict[str, Any],
                                                                               engine: NeedEngine) -> None:
    from helpcue.bundle import bundle_digest

    assert (saved["bundle"]["name"], saved["bundle"]["version"]) == (engine.name, engine.version)
    assert saved["bundle"]["digest"] == bundle_digest(engine.ref.manifest), (
        "reports/gaze_real_labels.json is of another bundle: run python -m helpcue_export.gaze_real_labels")
    assert saved["data"]["folder"] == "data/gaze_labels/badrobots" and saved["data"]["participants"] == 12


@pytest.mark.slow
def test_the_saved_figures_are_reproduced(saved: dict[str, Any], engine: NeedEngine) -> None:
    """The whole analysis again (about half a minute): every figure as saved, up to what
    another machine's kernels can move (a P within 1e-5 reorders a few near-tied pairs)."""
    st = saved["settings"]
    now = analyse(engine, load_badrobots(), n_shifts=st["n_shifts"], seed=st["seed"])
    for part in PARTS:
        for s in SCORES:
            a, b = now["pooled"][part][s], saved["pooled"][part][s]
            assert a["auc"] == pytest.approx(b["auc"], abs=0.01), (part, s)
            assert a["shuffled"]["mean"] == pytest.approx(b["shuffled"]["mean"], abs=0.01), (part, s)
    for key in ("f1", "flagged", "false_alarm_rate"):
        assert now["decision"]["bundle"][key] == pytest.approx(saved["decision"]["bundle"][key], abs=0.01)
    assert now["verdict"] == saved["verdict"]
