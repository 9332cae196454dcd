"""The real-input generator's conversation scenarios, on the script level (no espeak-ng:
lengths estimated from the word count) and on the frozen sets in data/real_input."""

from __future__ import annotations

import collections
import csv
import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest
from helpcue.recordings.labels import LabelSpan
from helpcue_export.real_input import VOICES, session_specs
from helpcue_export.real_input_scripts import (
    DENSE_PAUSE_S,
    MIN_PAUSE_S,
    NEED_HORIZON_S,
    PLANS,
    RETRACT_AFTER_S,
    SILENCE_AFTER_REQUEST_S,
    THANKS_AFTER_S,
    Said,
    estimated_say_s,
    labels_of,
    plan_script,
    utterance_pools,
)
from helpcue_export.scenarios import CONVERSATION_SCENARIOS, REAL_INPUT_SCENARIOS, load_closers, scenario_of
from helpcue_export.training_sets import REAL_INPUT

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "real_input"


def _texts(split: str) -> set[str]:
    with (REPO / "data" / "text" / "utterances.csv").open(newline="", encoding="utf-8") as f:
        rows = {r["text"] for r in csv.DictReader(f) if r["split"] == split}
    return rows | {t for texts in load_closers(split).values() for t in texts}


def _scripts(which: str) -> list[tuple[str, list[Said], float]]:
    params = REAL_INPUT[which]
    pools = utterance_pools(params["split"])
    out = []
    for spec in session_specs(split=params["split"], tracks=params["tracks"], per_track=params["per_track"],
                              seed=params["seed"]):
        said = plan_script(spec.scenario, spec.duration_s, pools, estimated_say_s(spec.rate_wpm), spec.rng())
        out.append((spec.scenario, said, spec.duration_s))
    return out


@pytest.mark.parametrize("which", ["train", "heldout"])
def test_every_set_has_every_scenario_with_voice_and_rate_variety(which: str) -> None:
    params = REAL_INPUT[which]
    specs = session_specs(split=params["split"], tracks=params["tracks"], per_track=params["per_track"],
                          seed=params["seed"])
    assert PLANS == REAL_INPUT_SCENARIOS and set(CONVERSATION_SCENARIOS) <= set(PLANS)
    by = collections.defaultdict(list)
    for spec in specs:
        by[spec.scenario].append(spec)
    assert set(by) == set(PLANS)
    for scenario, group in by.items():
        assert len(group) >= 4, scenario
        assert len({s.voice for s in group}) >= 2 and len({s.rate_wpm for s in group}) >= 2, scenario
    assert len({s.voice for s in specs}) >= 8 and {s.voice for s in specs} <= set(VOICES)
    assert max(s.rate_wpm for s in specs) - min(s.rate_wpm for s in specs) >= 40
    assert len({s.seed for s in specs}) == len(specs)  # each session its own seed, so its own voice and rate


@pytest.mark.parametrize("which", ["train", "heldout"])
def test_scripts_say_only_their_splits_texts(which: str) -> None:
    split = REAL_INPUT[which]["split"]
    other = "heldout" if split == "train" else "train"
    said = {s.text for _k, script, _d in _scripts(which) for s in script}
    assert said <= _texts(split)
    assert not said & (_texts(other) - _texts(split))
    assert said & {t for texts in load_closers(split).values() for t in texts}


def test_each_scenario_talks_as_it_says() -> None:
    by = collections.defaultdict(list)
    for scenario, script, duration in _scripts("heldout"):
        by[scenario].append((script, duration))
    assert by["never_speaks"] and all(script == [] for script, _ in by["never_speaks"])
    assert all(s.label == 0 for script, _ in by["calm_only"] for s in script)
    for scenario in ("dense", "calm_runs"):
        pauses = [b.start_s - a.end_s for script, _ in by[scenario] for a, b in itertools.pairwise(script)]
        inside = np.mean([DENSE_PAUSE_S[0] - 1e-3 <= x <= DENSE_PAUSE_S[1] + 1e-3 for x in pauses])
        assert inside > (0.95 if scenario == "dense" else 0.7), scenario
    dense = [s for script, _ in by["dense"] for s in script]
    assert 0.3 < np.mean([s.label for s in dense]) < 0.6  # help and calm interleaved
    runs = [s.role for script, _ in by["calm_runs"] for s in script]
    assert runs.count("calm") > 4 * runs.count("help") > 0
    for script, _ in by["retracted"]:
        for a, b in itertools.pairwise(script):
            if a.role == "help":  # closed at once: "never mind" or, after a moment, a thank-you
                lag = b.start_s - a.end_s
                assert (b.role == "retract" and RETRACT_AFTER_S[0] - 1e-3 <= lag <= RETRACT_AFTER_S[1] + 1e-3) or (
                    b.role == "thanks" and THANKS_AFTER_S[0] - 1e-3 <= lag <= THANKS_AFTER_S[1] + 1e-3), (a, b)
    quiet = [b.start_s - a.end_s for script, _ in by["silence_after_request"]
             for a, b in itertools.pairwise(script) if a.role == "help"]
    assert quiet and min(quiet) >= SILENCE_AFTER_REQUEST_S[0] - 1e-3
    for scenario, script, duration in _scripts("heldout"):
        assert all(b.start_s - a.end_s >= MIN_PAUSE_S - 1e-3 for a, b in itertools.pairwise(script))
        assert all(s.end_s < duration - 1.0 for s in script), scenario


def test_the_label_rule() -> None:
    """A request is a need from its start until the next utterance starts or 20 s after it
    ends; a closer or a calm remark ends it; consecutive requests make one need."""
    said = [Said(5.0, 6.0, "help me", 1, "help"), Said(7.0, 8.0, "never mind", 0, "retract"),
            Said(20.0, 21.0, "where", 1, "help"), Said(25.0, 26.0, "which one", 1, "help"),
            Said(80.0, 81.0, "ok", 0, "calm")]
    assert labels_of(said, 100.0) == (
        LabelSpan(0.0, 5.0, "flow"), LabelSpan(5.0, 7.0, "3"), LabelSpan(7.0, 20.0, "flow"),
        LabelSpan(20.0, 26.0 + NEED_HORIZON_S, "3"), LabelSpan(46.0, 100.0, "flow"))


def _frozen(which: str) -> list[tuple[dict[str, object], Path]]:
    meta = json.loads((DATA / which / "sessions.json").read_text(encoding="utf-8"))
    folders = [DATA / which / n for n in meta["sessions"]]
    return [(json.loads((f / "recording.json").read_text(encoding="utf-8"))["metadata"], f) for f in folders]


@pytest.mark.parametrize("which", ["train", "heldout"])
def test_the_frozen_sets_name_every_scenario_and_say_their_splits_texts(which: str) -> None:
    sessions = _frozen(which)
    counts = collections.Counter(scenario_of(m) for m, _ in sessions)
    assert set(counts) == set(PLANS) and min(counts.values()) >= 4
    split = REAL_INPUT[which]["split"]
    texts = _texts(split)
    for meta, folder in sessions:
        assert meta["scenario"] == meta["plan"] and meta["split"] == split
        with (folder / "script.csv").open(newline="", encoding="utf-8") as f:
            script = list(csv.DictReader(f))
        assert {r["text"] for r in script} <= texts, folder.name
        if meta["scenario"] in ("never_speaks",):
            assert script == []
        if meta["scenario"] == "calm_only":
            assert all(r["label"] == "0" for r in script)


def test_the_closers_keep_the_splits_apart() -> None:
    """No held-out closer is a text the text model trains on (the train split, the written
    set), and no training closer is a held-out text."""
    train_closers = {t for texts in load_closers("train").values() for t in texts}
    held_closers = {t for texts in load_closers("heldout").values() for t in texts}
    assert train_closers and held_closers and not train_closers & held_closers
    with (REPO / "data" / "text" / "help_talk.csv").open(newline="", encoding="utf-8") as f:
        written = {" ".join(re.sub(r"[^\w\s']", " ", r["text"].lower()).split()) for r in csv.DictReader(f)}
    assert not held_closers & (_texts("train") - train_closers | written)
    assert not train_closers & (_texts("heldout") - held_closers)
