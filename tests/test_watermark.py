"""The originating-time rule's state (helpcue.watermark), on its own: ticks are due when
the watermark passes the target; audio holds it back until it stalls."""

from __future__ import annotations

import pytest
from helpcue.watermark import Watermark


def test_ticks_are_due_when_the_watermark_passes_the_target() -> None:
    wm = Watermark(0.5, 5.0)
    assert wm.value_s() is None and wm.due_s() is None  # nothing yet
    wm.gaze_t = 2.0
    assert wm.due_s() == pytest.approx(1.5)
    wm.reached(1.5)
    assert wm.due_s() is None  # not past the target
    wm.gaze_t = 2.25
    assert wm.due_s() == pytest.approx(1.75)


def test_audio_holds_the_watermark_back_until_it_stalls() -> None:
    wm = Watermark(0.5, 5.0, gaze_t=4.0, audio_t=3.0)
    assert wm.value_s() == pytest.approx(2.5) and not wm.audio_stalled
    wm.gaze_t = 9.0  # audio now 6 s behind: stalled, the gaze alone counts
    assert wm.audio_stalled and wm.value_s() == pytest.approx(8.5)


def test_a_resumed_session_starts_from_its_last_tick() -> None:
    wm = Watermark(0.0, target_s=10.0)
    wm.gaze_t = 10.0
    assert wm.due_s() is None
    wm.gaze_t = 11.0
    assert wm.due_s() == pytest.approx(11.0)
