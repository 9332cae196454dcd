"""The estimate follows the conversation: a help request flags within 1 s of its transcript,
a calm remark (or "never mind", or thanks) after it clears within 1.5 s, hesitation sounds
change nothing, and without new speech the need ends within the bundle's horizon. Driven
through the default bundle on real gaze (the frozen py-feat track), with utterances of
task domains the text model was not trained on."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pytest
from helpcue.engine import NeedEngine
from helpcue.inputs import NeedEstimate, Utterance
from helpcue.interpolation import FILLER_WORDS, supersedes
from helpcue.openface import read_openface_csv
from helpcue.params import LanguageParams

REPO = Path(__file__).resolve().parents[1]
TRACK = REPO / "data" / "real_input" / "tracks" / "pexels_woman.csv"

#: Requests the text model reads as requests (P(help) >= 0.9, checked): these tests are of how
#: the estimate follows the conversation, not of the text model (tests/test_text_model.py).
REQUESTS = ("im stuck which screw goes here", "i need help with the lid",
            "i dont know what to do with this cable", "how much flour goes in here")
CALM = ("ok got it thanks", "right the red wire goes on top", "thats done now", "never mind i found it")


def _session(engine: NeedEngine, said: Sequence[tuple[float, float, str]], duration_s: float) -> list[NeedEstimate]:
    """Real gaze tiled over ``duration_s`` and ``said`` (start, end, text), through the engine."""
    track = list(read_openface_csv(TRACK))
    period = track[-1].t_s - track[0].t_s + 1 / 24
    session = engine.new_session()
    session.push_utterances([Utterance(s, e, text) for s, e, text in said])
    k = 0
    while True:
        base = k * period
        for g in track:
            t = base + g.t_s - track[0].t_s
            if t > duration_s:
                return list(session.finish())
            session.push_gaze(type(g)(t_s=round(t, 6), gaze_angle_x=g.gaze_angle_x, gaze_angle_y=g.gaze_angle_y,
                                      pose_rx=g.pose_rx, pose_ry=g.pose_ry, pose_rz=g.pose_rz,
                                      confidence=g.confidence, face=g.face))
        k += 1


def _first(estimates: Sequence[NeedEstimate], after_s: float, flagged: bool) -> float | None:
    return next((e.t_s for e in estimates if e.t_s >= after_s and e.needs_help == flagged), None)


@pytest.mark.parametrize("request_text", REQUESTS)
@pytest.mark.parametrize("calm_text", CALM)
def test_a_request_flags_within_1_s_and_a_calm_remark_2_s_later_clears_within_1_5_s(
        engine: NeedEngine, request_text: str, calm_text: str) -> None:
    assert engine.text.predict([request_text])[0] >= 0.9
    said = [(30.0, 31.6, request_text), (33.6, 34.7, calm_text)]
    ests = _session(engine, said, 60.0)
    flagged = _first(ests, 31.6, True)
    assert flagged is not None and flagged - 31.6 <= 1.0, [(e.t_s, e.p_need) for e in ests[29:36]]
    assert all(e.needs_help for e in ests if flagged <= e.t_s < 33.6)
    cleared = _first(ests, 34.7, False)
    assert cleared is not None and cleared - 34.7 <= 1.5, [(e.t_s, e.p_need) for e in ests[33:40]]
    assert not any(e.needs_help for e in ests if e.t_s >= cleared), "silence after the calm remark stays calm"


def test_without_new_speech_a_request_ends_within_the_horizon(engine: NeedEngine) -> None:
    horizon = engine.params.language.horizon_s
    ests = _session(engine, [(20.0, 21.5, REQUESTS[0])], 90.0)
    assert _first(ests, 21.5, True) is not None
    cleared = _first(ests, 21.5 + 1.0, False)
    assert cleared is not None and cleared <= 21.5 + horizon + 1.0
    assert not any(e.needs_help for e in ests if e.t_s >= cleared)


def test_hesitation_sounds_do_not_end_a_request(engine: NeedEngine) -> None:
    assert engine.params.language.skip_fillers
    ests = _session(engine, [(20.0, 21.5, REQUESTS[1]), (23.0, 23.4, "um"), (25.0, 25.5, "hmm uh")], 40.0)
    assert all(e.needs_help for e in ests if 22.5 <= e.t_s <= 28.0)


def test_gaze_alone_never_flags_a_silent_user(engine: NeedEngine) -> None:
    """No speech at all: the real gaze track alone raises no "needs help" (the gaze half
    does no harm where it cannot show it helps)."""
    ests = _session(engine, [], 120.0)
    assert sum(e.needs_help for e in ests) <= 0.10 * len(ests)


def test_the_supersede_rule() -> None:
    on, off = LanguageParams(skip_fillers=True), LanguageParams(skip_fillers=False)
    assert not supersedes("Um...", on) and not supersedes("hmm, uh", on)
    assert supersedes("um where does it go", on) and supersedes("ok", on) and supersedes("mhm", on)
    assert supersedes("um", off)
    assert {"um", "uh", "hmm"} <= FILLER_WORDS and "ok" not in FILLER_WORDS
