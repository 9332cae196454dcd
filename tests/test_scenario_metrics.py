"""The collar around spoken label changes and the delays to flag and to clear
(``helpcue.scoring.metrics``), on hand-made label, utterance and decision sequences whose
expected values are worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
from helpcue.scoring.metrics import (
    CHANGE_COLLAR_S,
    LabelChange,
    change_delays,
    change_follow_times,
    changes_without_a_tick,
    collar_mask,
    delay_summary,
    label_changes,
)

# A 60 s session at 1 Hz. A request (10-11 s) starts a need; a calm remark (14-15 s) ends
# it; a request (25-26 s) starts another, which times out 20 s after it ends (46 s) with
# no new speech.
SPANS = [(0.0, 10.0, False), (10.0, 14.0, True), (14.0, 25.0, False), (25.0, 46.0, True), (46.0, 60.0, False)]
SAID = [(10.0, 11.0), (14.0, 15.0), (25.0, 26.0)]
T = np.arange(60.0)


def _decision(*on: tuple[int, int]) -> np.ndarray:
    d = np.zeros(60, dtype=bool)
    for a, b in on:
        d[a:b + 1] = True
    return d


def test_changes_are_attributed_to_the_utterance_that_makes_them() -> None:
    changes = label_changes(SPANS, SAID, end_s=60.0)
    assert changes == [
        LabelChange(10.0, True, (10.0, 11.0), 14.0),    # until the calm remark starts
        LabelChange(14.0, False, (14.0, 15.0), 25.0),   # until the next request starts
        LabelChange(25.0, True, (25.0, 26.0), 46.0),    # until the need times out (no utterance before)
        LabelChange(46.0, False, None, 60.0),           # the timeout: no utterance makes it
    ]
    # An utterance 0.5 s before a change (a transcript's start leads the speech) or 1.5 s
    # after it still makes it; one 1.6 s after does not.
    early = label_changes([(0.0, 10.0, False), (10.0, 20.0, True)], [(9.5, 11.0)], end_s=20.0)
    assert early[0].said == (9.5, 11.0)
    late = label_changes([(0.0, 10.0, False), (10.0, 20.0, True)], [(11.6, 12.0)], end_s=20.0)
    assert late[0].said is None
    assert label_changes([(0.0, 10.0, True), (10.0, 20.0, True)], [(10.0, 11.0)], end_s=20.0) == []
    # Where each utterance's kind is known, a calm remark that happens to start as a need
    # begins in silence does not make it (nor a request the end of one).
    silent_need = [(0.0, 10.0, False), (10.0, 20.0, True), (20.0, 30.0, False)]
    talk = [(10.2, 11.0), (20.5, 21.0)]
    assert [c.said for c in label_changes(silent_need, talk, end_s=30.0)] == [(10.2, 11.0), (20.5, 21.0)]
    assert [c.said for c in label_changes(silent_need, talk, end_s=30.0, said_help=[False, True])] == [None, None]
    assert [c.said for c in label_changes(silent_need, talk, end_s=30.0, said_help=[True, False])] == talk


def test_the_collar_leaves_out_ticks_from_the_utterance_start_to_1_5_s_after_its_end() -> None:
    assert CHANGE_COLLAR_S == 1.5
    keep = collar_mask(T, label_changes(SPANS, SAID, end_s=60.0))
    assert np.flatnonzero(~keep).tolist() == [10, 11, 12, 14, 15, 16, 25, 26, 27]  # 12.5, 16.5, 27.5 s excluded
    assert keep[46]  # the timeout has no collar
    # A change that precedes its utterance (a simulated need stay starts before its request)
    # is left out from the change on.
    sim = label_changes([(0.0, 10.0, False), (10.0, 20.0, True)], [(10.8, 12.0)], end_s=20.0)
    assert np.flatnonzero(~collar_mask(np.arange(20.0), sim)).tolist() == [10, 11, 12, 13]


def test_delays_to_flag_and_to_clear() -> None:
    changes = label_changes(SPANS, SAID, end_s=60.0)
    follows = _decision((12, 17), (27, 50))  # flags 1 s after each request, clears 3 s after the remark
    assert change_follow_times(follows, T, changes, to_need=True) == [1.0, 1.0]
    assert change_follow_times(follows, T, changes, to_need=False) == [3.0]
    assert change_delays(follows, T, changes, to_need=True) == {
        "events": 2, "followed": 2, "missed": 0, "median_s": 1.0, "mean_s": 1.0}
    # Never clears before the next request (25 s): missed. The timeout is no calm remark.
    holds = _decision((12, 50))
    assert change_delays(holds, T, changes, to_need=False) == {
        "events": 1, "followed": 0, "missed": 1, "median_s": None, "mean_s": None}
    # The first request flagged only at 14 s, when the remark has already started: missed.
    slow = _decision((14, 16), (26, 40))
    assert change_follow_times(slow, T, changes, to_need=True) == [None, 0.0]
    # A "never mind" 0.7 s after its request: no tick between them, nothing to follow.
    quick = label_changes([(0.0, 10.0, False), (10.0, 11.9, True), (11.9, 20.0, False)],
                          [(10.0, 11.2), (11.9, 12.5)], end_s=20.0)
    t = np.arange(20.0)
    assert changes_without_a_tick(t, quick) == 1
    assert change_follow_times(np.zeros(20, dtype=bool), t, quick, to_need=True) == []
    assert change_follow_times(np.zeros(20, dtype=bool), t, quick, to_need=False) == [0.5]  # 13 s - 12.5 s
    assert delay_summary([None, 0.0, 2.0, 3.0]) == pytest.approx(
        {"events": 4, "followed": 3, "missed": 1, "median_s": 2.0, "mean_s": 5.0 / 3.0})
