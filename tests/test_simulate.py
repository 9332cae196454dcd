"""The session simulator: determinism, the paper's totals, split hygiene, labels, timing."""

from __future__ import annotations

import collections
import csv
import dataclasses
import functools
import io
import itertools
import json
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from helpcue.errors import InputError, ParameterError
from helpcue.recordings.folders import Recording, read_recording_dir
from helpcue.recordings.labels import LEVELS, level_indices_at
from helpcue_export.scenarios import SIMULATED_SCENARIOS, load_closers
from helpcue_export.simulate import DEFAULT_UTTERANCES_CSV, SimulatorParams, main, simulate_participants, summarize
from helpcue_export.simulate_params import SPEAKING_SCENARIOS

FIXTURE = Path(__file__).parent / "data" / "sim_utterances.csv"


def _texts(path: Path, split: str) -> set[str]:
    with path.open(newline="") as f:
        return {" ".join(r["text"].split()) for r in csv.DictReader(f) if r["split"] == split}


@functools.cache
def _cohort(seed: int, split: str = "train", path: Path = FIXTURE) -> tuple[Recording, ...]:
    return tuple(simulate_participants(21, seed=seed, split=split, utterances_csv=path))


def test_same_seed_same_sessions() -> None:
    a = simulate_participants(3, seed=11, utterances_csv=FIXTURE)
    b = simulate_participants(3, seed=11, utterances_csv=FIXTURE)
    assert a == b
    c = simulate_participants(3, seed=12, utterances_csv=FIXTURE)
    assert [r.labels for r in a] != [r.labels for r in c]
    assert a[0].gaze != c[0].gaze


@pytest.mark.parametrize("seed", [1, 2])
def test_cohort_matches_the_papers_totals(seed: int) -> None:
    """One cohort of 21: 7 +- 4.2 min (146.2 min), 74.3 min with need, 4 never spoke, avg help 0.32.

    Tolerances allow for the spread of a 21-person sample (about 3 standard deviations).
    """
    s = summarize(_cohort(seed))
    assert s["participants"] == 21
    assert s["mean_min"] == pytest.approx(7.0, abs=0.7)
    assert s["sd_min"] == pytest.approx(4.2, abs=1.2)
    assert s["total_min"] == pytest.approx(146.2, rel=0.1)
    assert s["some_need_min"] / s["total_min"] == pytest.approx(74.3 / 146.2, abs=0.11)
    assert s["never_spoke"] == 4
    assert s["avg_help_mean"] == pytest.approx(0.32, abs=0.3)
    assert 0.3 < s["avg_help_sd"] < 0.9


def test_expected_totals_over_many_cohorts() -> None:
    """Pooled over 8 cohorts of 21 the model's expectations sit close to the paper's numbers.

    Gaze is rendered at 2 Hz here: it does not enter these totals, and it keeps the test fast.
    """
    coarse = SimulatorParams(camera_rate_hz=2.0)
    stats = [
        summarize(simulate_participants(21, seed=100 + k, params=coarse, utterances_csv=FIXTURE)) for k in range(8)
    ]
    need_share = sum(s["some_need_min"] for s in stats) / sum(s["total_min"] for s in stats)
    assert need_share == pytest.approx(74.3 / 146.2, abs=0.04)
    assert np.mean([s["mean_min"] for s in stats]) == pytest.approx(7.0, abs=0.3)
    assert np.mean([s["sd_min"] for s in stats]) == pytest.approx(4.2, abs=0.6)
    assert np.mean([s["avg_help_mean"] for s in stats]) == pytest.approx(0.32, abs=0.12)
    assert np.mean([s["avg_help_sd"] for s in stats]) == pytest.approx(0.55, abs=0.15)
    assert all(s["never_spoke"] == 4 for s in stats)


def test_labels_cover_every_second_in_whole_seconds() -> None:
    for rec in _cohort(1):
        spans = rec.labels
        assert spans[0].start_s == 0.0 and spans[-1].end_s == rec.duration_s
        assert all(a.end_s == b.start_s and a.level != b.level for a, b in itertools.pairwise(spans))
        assert all(s.start_s.is_integer() and s.end_s.is_integer() for s in spans)
        codes = level_indices_at(spans, np.arange(int(rec.duration_s)) + 0.5)
        assert (codes >= 0).all()


def test_speakers_ask_and_silent_participants_never_reach_level_3() -> None:
    for rec in _cohort(1):
        threes = [s for s in rec.labels if s.level == "3"]
        kinds = rec.metadata["utterance_kinds"]
        if not rec.metadata["effects"]["speaks"]:
            assert rec.utterances == () and threes == []
            continue
        if rec.metadata["scenario"] == "calm_only":  # they never make the request level 3 is
            assert threes == [] and rec.utterances
            assert set(kinds) <= {"acknowledgement", "statement"}
            continue
        assert threes, rec.name
        starts = sorted(zip((u.start_s for u in rec.utterances), kinds, strict=True))
        for span in threes:  # level 3 = a verbal request to the robot, which answers
            asks = [t for t, k in starts if span.start_s <= t < span.end_s and k in ("help_request", "clarification")]
            assert asks, (rec.name, span)
        assert rec.robot_speech


def _closers(split: str) -> set[str]:
    return {t for texts in load_closers(split).values() for t in texts}


def test_heldout_participants_only_say_heldout_sentences() -> None:
    train, held = _texts(FIXTURE, "train") | _closers("train"), _texts(FIXTURE, "heldout") | _closers("heldout")
    said_train = {u.text for r in _cohort(1, "train") for u in r.utterances}
    said_held = {u.text for r in _cohort(1, "heldout") for u in r.utterances}
    assert said_train and said_held
    assert said_train <= train and said_held <= held
    assert not said_held & said_train
    assert said_held & _closers("heldout")  # the conversation scenarios' closers are said, of the split's own


def test_default_utterance_set_split_hygiene() -> None:
    held = simulate_participants(8, seed=5, split="heldout")
    train_texts = _texts(DEFAULT_UTTERANCES_CSV, "train") | _closers("train")
    said = [u.text for r in held for u in r.utterances]
    assert said
    assert set(said) <= _texts(DEFAULT_UTTERANCES_CSV, "heldout") | _closers("heldout")
    assert not set(said) & train_texts


def test_every_scenario_in_a_cohort() -> None:
    """A cohort of 21: the paper's 4 silent participants, the 17 speakers spread over the
    six speaking scenarios in exact counts (equal shares: 3 each, one of them 2)."""
    for seed in (1, 2):
        counts = collections.Counter(r.metadata["scenario"] for r in _cohort(seed))
        assert counts["never_speaks"] == 4 and set(counts) == set(SIMULATED_SCENARIOS)
        assert sorted(counts[s] for s in SPEAKING_SCENARIOS) == [2, 3, 3, 3, 3, 3]
        for rec in _cohort(seed):
            assert (rec.metadata["scenario"] == "never_speaks") == (not rec.metadata["effects"]["speaks"])
    only_sparse = SimulatorParams(scenario_share=(1.0, 0.0, 0.0, 0.0, 0.0, 0.0), camera_rate_hz=2.0)
    assert {r.metadata["scenario"] for r in simulate_participants(21, seed=1, params=only_sparse,
                                                                   utterances_csv=FIXTURE)} == {"sparse",
                                                                                                "never_speaks"}


def _of(scenario: str, seeds: tuple[int, ...] = (1, 2, 3)) -> list[Recording]:
    return [r for seed in seeds for r in _cohort(seed) if r.metadata["scenario"] == scenario]


def _need_ends(rec: Recording) -> list[float]:
    """Times at which a need (levels 2-3) turns into calm time (not at the session's end)."""
    need = [s.level in ("2", "3") for s in rec.labels]
    pairs = zip(rec.labels[:-1], need[:-1], need[1:], strict=True)
    return [a.end_s for a, na, nb in pairs if na and not nb]


def test_dense_talk_and_calm_runs_follow_the_labels() -> None:
    """Dense talk: pauses of 2-5 s from one utterance's end to the next's start (unless the
    robot speaks between, or a need starts or ends); help kinds only in need time, calm
    kinds in calm time, and a closer said as each need ends."""
    p = SimulatorParams()
    for scenario in ("dense", "calm_runs"):
        recs = _of(scenario)
        assert len(recs) >= 6
        pauses = []
        for rec in recs:
            kinds = rec.metadata["utterance_kinds"]
            us = list(zip(rec.utterances, kinds, strict=True))
            codes = level_indices_at(rec.labels, np.array([u.start_s for u in rec.utterances]))
            for (u, kind), code in zip(us, codes, strict=True):
                if kind in ("clarification", "uncertainty", "help_request"):
                    assert LEVELS[code] in ("2", "3"), (rec.name, u)
                elif kind in ("acknowledgement", "statement"):
                    assert LEVELS[code] in ("flow", "0", "1"), (rec.name, u)
            for end in _need_ends(rec):
                after = [(u.start_s, k) for u, k in us if end <= u.start_s]
                robot_busy = any(r.start_s < end + 0.5 and r.end_s > end for r in rec.robot_speech)
                if after and not robot_busy:
                    assert after[0][0] == pytest.approx(end, abs=1e-3) and after[0][1] in ("thanks", "retract")
            pauses += [b.start_s - a.end_s for a, b in itertools.pairwise(rec.utterances)
                       if not any(a.end_s <= r.start_s < b.start_s for r in rec.robot_speech)]
        inside = np.mean([p.dense_pause_s[0] - 1e-3 <= x <= p.dense_pause_s[1] + 1e-3 for x in pauses])
        assert inside > (0.75 if scenario == "dense" else 0.6), (scenario, inside)


def test_retracted_requests_end_the_need_and_silences_follow_requests() -> None:
    p = SimulatorParams()
    for rec in _of("retracted"):
        kinds = rec.metadata["utterance_kinds"]
        closers = [u for u, k in zip(rec.utterances, kinds, strict=True) if k in ("retract", "thanks")]
        for span in (s for s in rec.labels if s.level == "3"):
            # the stay ends in the second its closer starts; a request stands before it
            after = [u for u in closers if span.end_s <= u.start_s < span.end_s + 1.0]
            assert after or span.end_s == rec.duration_s, (rec.name, span)
    quiet = []
    for rec in _of("silence_after_request"):
        threes = [s for s in rec.labels if s.level == "3"]
        asks = [next(u for u in rec.utterances if u.start_s >= span.start_s) for span in threes]  # to the robot
        for ask in asks:
            nxt = [u for u in rec.utterances if u.start_s > ask.end_s]
            if nxt and nxt[0] not in asks:  # only a new request (a new need) breaks the silence
                quiet.append(nxt[0].start_s - ask.end_s)
    assert len(quiet) >= 3 and min(quiet) >= p.silence_after_request_s[0]


def test_speech_timing_and_no_overlaps() -> None:
    p = SimulatorParams()
    for rec in _cohort(1)[:8]:
        rate = rec.metadata["effects"]["speaking_rate_words_per_s"]
        for u in rec.utterances:
            expected = p.speech_onset_s + len(u.text.split()) / rate
            assert u.end_s - u.start_s == pytest.approx(expected, abs=2e-3)
        events = sorted(
            [(u.start_s, u.end_s) for u in rec.utterances] + [(r.start_s, r.end_s) for r in rec.robot_speech]
        )
        assert all(a[1] <= b[0] + 1e-3 for a, b in itertools.pairwise(events))
        assert all(e <= rec.duration_s for _, e in events)


def test_gaze_stream_at_camera_rate_with_dropouts() -> None:
    p = SimulatorParams()
    lost = total = 0
    near_robot = {lv: [0, 0] for lv in LEVELS}
    for rec in _cohort(1):
        t = np.array([g.t_s for g in rec.gaze])
        assert len(t) == round(rec.duration_s * p.camera_rate_hz)
        assert np.allclose(t, np.arange(len(t)) / p.camera_rate_hz, atol=1e-6)
        face = np.array([g.face for g in rec.gaze])
        lost += int((~face).sum())
        total += len(face)
        e = rec.metadata["effects"]
        x = np.array([g.gaze_angle_x for g in rec.gaze]) - e["bias_x_rad"]
        y = np.array([g.gaze_angle_y for g in rec.gaze]) - e["bias_y_rad"]
        at_robot = face & (np.hypot(x - p.robot_xy_rad[0], y - p.robot_xy_rad[1]) < 0.15)
        codes = level_indices_at(rec.labels, t)
        for k, lv in enumerate(LEVELS):
            near_robot[lv][0] += int(at_robot[codes == k].sum())
            near_robot[lv][1] += int((codes == k).sum())
    assert 0.005 < lost / total < 0.06  # blinks keep the face; dropouts lose it for a moment
    share = {lv: a / b for lv, (a, b) in near_robot.items()}
    assert share["3"] > 0.4  # asking the robot, listening to its answer
    assert all(share[lv] < 0.15 for lv in ("flow", "0", "1", "2"))


def test_cli_writes_folders_that_read_back_identical(tmp_path: Path) -> None:
    out = io.StringIO()
    with redirect_stdout(out):
        code = main(["--n", "2", "--seed", "3", "--out", str(tmp_path), "--utterances", str(FIXTURE)])
    assert code == 0
    assert json.loads(out.getvalue())["participants"] == 2
    expected = simulate_participants(2, seed=3, utterances_csv=FIXTURE)
    for rec in expected:
        assert read_recording_dir(tmp_path / rec.name) == rec


def test_bad_parameters_and_utterance_files(tmp_path: Path) -> None:
    with pytest.raises(ParameterError) as err:
        SimulatorParams(level_start=(0.5, 0.0, 0.0, 0.0, 0.0))
    assert err.value.field == "simulator.level_start"
    with pytest.raises(ParameterError) as err:
        SimulatorParams(blink_per_min=float("nan"))
    assert err.value.field == "simulator.blink_per_min"
    rows = list(SimulatorParams().level_jumps)
    rows[0] = (0.5, 0.25, 0.25, 0.0, 0.0)
    with pytest.raises(ParameterError, match="self-jumps"):
        dataclasses.replace(SimulatorParams(), level_jumps=tuple(rows))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="no utterances with split 'dev'"):
        simulate_participants(2, seed=1, split="dev", utterances_csv=FIXTURE)
    only_ack = tmp_path / "u.csv"
    only_ack.write_text("text,label,source,group,split,kind\nokay,0,t,g,train,acknowledgement\n")
    with pytest.raises(InputError, match="no utterance of kind"):
        simulate_participants(21, seed=1, utterances_csv=only_ack)
    with pytest.raises(InputError) as ierr:
        simulate_participants(21, seed=1, utterances_csv=tmp_path / "none.csv")
    assert ierr.value.field == str(tmp_path / "none.csv")
