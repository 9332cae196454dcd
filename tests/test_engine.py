"""The engine end to end on the default bundle: determinism, snapshots, bad input."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from helpcue.bundle import read_manifest
from helpcue.engine import NeedEngine
from helpcue.errors import BundleError, InputError, OrderError, ParameterError
from helpcue.inputs import GazeSample, NeedEstimate, RobotSpeech, Utterance
from helpcue.recordings.folders import Recording
from helpcue_export.simulate import simulate_participants


@pytest.fixture(scope="module")
def recording() -> Recording:
    rec = simulate_participants(3, seed=7, split="heldout")
    return max(rec, key=lambda r: len(r.utterances))


def drive(engine: NeedEngine, rec: Recording, *, split_at: float | None = None) -> list[NeedEstimate]:
    """Feed a recording in time order as a robot would, advancing every second.

    With ``split_at``, snapshot there and continue in a restored session.
    """
    session = engine.new_session()
    out: list[NeedEstimate] = []
    utts = list(rec.utterances)
    next_adv = 1.0
    for g in rec.gaze:
        while utts and utts[0].end_s <= g.t_s:
            session.push_utterance(utts.pop(0))
        for r in rec.robot_speech:
            if r.end_s <= g.t_s < r.end_s + 1 / 30:
                session.push_robot_speech(r)
        session.push_gaze(g)
        if g.t_s >= next_adv:
            out += session.advance(g.t_s)
            next_adv += 1.0
            if split_at is not None and g.t_s >= split_at:
                session = engine.restore_session(session.snapshot())
                split_at = None
    for u in utts:
        session.push_utterance(u)
    out += session.advance(rec.duration_s)
    return out


def as_bytes(estimates: list[NeedEstimate]) -> bytes:
    return json.dumps([asdict(e) for e in estimates], sort_keys=True).encode()


def test_same_inputs_give_byte_identical_estimates(engine: NeedEngine, recording: Recording) -> None:
    a = drive(engine, recording)
    b = drive(engine, recording)
    assert len(a) > 100
    assert as_bytes(a) == as_bytes(b)


def test_snapshot_and_restore_continue_identically(engine: NeedEngine, recording: Recording) -> None:
    whole = drive(engine, recording)
    split = drive(engine, recording, split_at=recording.duration_s / 2)
    assert as_bytes(whole) == as_bytes(split)


def test_snapshot_is_json_and_names_its_bundle(engine: NeedEngine) -> None:
    s = engine.new_session()
    s.push_gaze(GazeSample(t_s=0.0, gaze_angle_y=0.4))
    state = json.loads(s.snapshot())
    assert state["extra"] == {"bundle": engine.name, "bundle_version": engine.version}
    with pytest.raises(InputError, match="snapshot"):
        engine.restore_session(b"not json")
    state["extra"]["bundle_version"] = 999
    with pytest.raises(InputError, match="version 999") as exc:
        engine.restore_session(json.dumps(state).encode())
    assert exc.value.field == "snapshot.bundle"


def test_estimates_carry_their_reasons(engine: NeedEngine, recording: Recording) -> None:
    ests = drive(engine, recording)
    e = ests[-1]
    assert set(e.attribution) == {"mutual_gaze", "confirmatory_gaze", "language"}
    assert e.bundle == engine.name and e.bundle_version == engine.version
    assert all(0.0 <= x.p_need <= 1.0 for x in ests)
    assert all(x.needs_help == (x.p_need >= engine.params.fusion.threshold) for x in ests)
    if engine.fusion.target == "levels":
        assert all(math.isclose(sum(x.levels.values()), 1.0, abs_tol=1e-5) for x in ests)
        assert all(math.isclose(x.levels["2"] + x.levels["3"], x.p_need, abs_tol=1e-6) for x in ests)
    spoken = [x for x in ests if x.last_utterance]
    assert spoken, "the recording has utterances"
    ticks = np.array([x.t_s for x in ests])
    assert np.allclose(np.diff(ticks), 1 / engine.params.fusion.rate_hz)


def test_attribution_is_the_drop_when_a_modality_is_neutral(engine: NeedEngine, recording: Recording) -> None:
    session = engine.new_session()
    session.push_utterances(list(recording.utterances))
    for g in recording.gaze:
        session.push_gaze(g)
    ticks = session.state.collect(recording.duration_s)
    windows = np.stack([t.window for t in ticks])
    out = engine.fusion.predict(windows)
    layout = engine.fusion.layout
    for m, cols in enumerate(layout.modality_columns):
        w = windows.copy()
        w[:, cols] = layout.neutral_row[cols]  # the modality's features at their neutral values
        p_neutral = engine.fusion.predict(w).p_need
        np.testing.assert_allclose(out.p_need - p_neutral, out.attribution[:, m], atol=1e-6)


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: GazeSample(t_s=1.0, gaze_angle_x=float("nan")), "gaze.gaze_angle_x"),
        (lambda: GazeSample(t_s=float("inf")), "gaze.t_s"),
        (lambda: GazeSample(t_s=-1.0), "gaze.t_s"),
        (lambda: GazeSample(t_s=1.0, confidence=2.0), "gaze.confidence"),
        (lambda: GazeSample(t_s=1.0, pose_ry=7.0), "gaze.pose_ry"),
        (lambda: Utterance(1.0, 2.0, "   "), "utterance.text"),
        (lambda: Utterance(2.0, 1.0, "hello"), "utterance.end_s"),
        (lambda: Utterance(1.0, 2.0, "x" * 5000), "utterance.text"),
        (lambda: RobotSpeech(3.0, 2.0), "robot_speech.end_s"),
    ],
)
def test_bad_inputs_name_their_field(make: object, field: str) -> None:
    with pytest.raises(InputError) as exc:
        make()  # type: ignore[operator]
    assert exc.value.field == field


def test_a_lost_face_may_carry_nan_angles() -> None:
    assert GazeSample(t_s=1.0, gaze_angle_x=float("nan"), face=False).face is False


def test_time_going_backwards_is_an_order_error_and_the_session_goes_on(engine: NeedEngine) -> None:
    s = engine.new_session()
    s.push_gaze(GazeSample(t_s=2.0))
    with pytest.raises(OrderError) as exc:
        s.push_gaze(GazeSample(t_s=1.0))
    assert exc.value.field == "gaze.t_s"
    s.push_gaze(GazeSample(t_s=2.5))
    ticks = [e.t_s for e in s.advance()]
    period = 1 / engine.params.fusion.rate_hz
    assert ticks == pytest.approx([k * period for k in range(len(ticks))])
    assert ticks[-1] <= 2.5 < ticks[-1] + period


def test_inputs_before_the_session_start_are_rejected(engine: NeedEngine) -> None:
    s = engine.new_session(start_s=10.0)
    with pytest.raises(InputError) as exc:
        s.push_gaze(GazeSample(t_s=9.0))
    assert exc.value.field == "gaze.t_s"
    s.push_gaze(GazeSample(t_s=10.05))
    assert [e.t_s for e in s.advance()] == [10.0]


def test_bulk_gaze_arrays_are_validated(engine: NeedEngine) -> None:
    s = engine.new_session()
    t = np.array([0.0, 0.1, 0.2])
    ok = np.zeros(3)
    with pytest.raises(InputError) as exc:
        s.push_gaze_arrays(t, np.array([0.0, np.nan, 0.0]), ok, np.ones(3), np.ones(3, bool))
    assert exc.value.field == "gaze.gaze_angle_x"
    with pytest.raises(OrderError):
        s.push_gaze_arrays(t[::-1], ok, ok, np.ones(3), np.ones(3, bool))
    with pytest.raises(InputError) as exc:
        s.push_gaze_arrays(t, ok, ok[:2], np.ones(3), np.ones(3, bool))
    assert exc.value.field == "gaze.gaze_angle_y"


def test_late_utterances_are_counted_and_used_from_then_on(engine: NeedEngine) -> None:
    s = engine.new_session()
    period = 1 / engine.params.fusion.rate_hz
    for i in range(31):
        s.push_gaze(GazeSample(t_s=i * period / 10, gaze_angle_y=0.45))
    assert len(s.advance()) == 4  # ticks at 0, 1, 2, 3 periods
    s.push_utterance(Utterance(period, 2 * period, "can you help me"))
    assert s.state.late_utterances == 1
    s.push_gaze(GazeSample(t_s=4 * period, gaze_angle_y=0.45))
    (e,) = s.advance()
    assert e.last_utterance == "can you help me"


def copy_bundle(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("ds1"))
    return dst


def edit_manifest(folder: Path, edit: object) -> None:
    m = json.loads((folder / "manifest.json").read_text())
    edit(m)  # type: ignore[operator]
    (folder / "manifest.json").write_text(json.dumps(m))


def test_bundle_defects_are_precise_errors(default_bundle_dir: Path, tmp_path: Path) -> None:
    b = copy_bundle(default_bundle_dir, tmp_path / "unknown")
    edit_manifest(b, lambda m: m["engine"]["fusion"].update(window=3))
    with pytest.raises(ParameterError) as exc:
        NeedEngine.load(b)
    assert exc.value.field == "engine.fusion.window"

    b = copy_bundle(default_bundle_dir, tmp_path / "range")
    edit_manifest(b, lambda m: m["engine"]["gaze_models"].update(brief_s=-1))
    with pytest.raises(ParameterError, match="positive") as exc:
        NeedEngine.load(b)
    assert exc.value.field == "engine.gaze_models.brief_s"

    b = copy_bundle(default_bundle_dir, tmp_path / "checksum")
    with (b / "fusion.onnx").open("ab") as f:
        f.write(b"\0")
    with pytest.raises(BundleError, match=r"checksum mismatch for fusion\.onnx"):
        NeedEngine.load(b)

    b = copy_bundle(default_bundle_dir, tmp_path / "missing")
    (b / "text.onnx").unlink() if (b / "text.onnx").exists() else None
    with pytest.raises(BundleError, match="missing file"):
        NeedEngine.load(b)

    b = copy_bundle(default_bundle_dir, tmp_path / "window")
    edit_manifest(b, lambda m: m["engine"]["fusion"].update(window_len=7))
    with pytest.raises(BundleError, match="does not match window_len=7"):
        NeedEngine.load(b)


def test_golden_pair_in_the_manifest_reproduces(engine: NeedEngine) -> None:
    golden = read_manifest(engine.ref.path).manifest["golden"]
    p = engine.fusion.predict(np.array(golden["fusion_windows"], dtype=np.float32)).p_need
    np.testing.assert_allclose(p, golden["fusion_p_need"], atol=golden["tolerance"])
    np.testing.assert_allclose(engine.score_texts(golden["texts"]), golden["text_p_help"], atol=golden["tolerance"])
