"""No model input counts from the session's start (issue 23, point 4).

On real need labels session time is a confound (``docs/gaze_real_labels.md``): need comes
in the middle of each session, so an input that says how long the session has run —
elapsed time, a tick index, a count of windows, a share of the window not yet filled —
would let the fusion score high without looking at the user. These tests drive the
shipped engine with one gaze and utterance stream (the real gaze of badrobotsIRL
participant p27nodbot, 52 s, ``tests/data/gaze_labels/``, and scripted utterances through
the real text model), then with the same stream later in the session, and require the same estimates:

* **start shifted** (``start_s`` +137 s, every input +137 s): catches inputs read off the
  clock itself (the originating time);
* **a long prefix before the same stream** (the session starts at 0, the user arrives
  137 s later, with the tracker reporting no face or with no input at all until then):
  catches inputs that count from the session's start — at every compared tick such an
  input is 137 s (137 ticks) larger than in the first run, so the estimates would differ.

Every tick from the stream's first on is compared, the first ``window_len`` too (a share
of the window not yet filled would count from the start for those ticks, and these labels
reward it). The stream's times are dyadic (multiples of 1/1024 s), so shifting them by
whole seconds is exact and the components agree exactly; P(need) is compared within 1e-9.

Then, the fusion model's input is the window and nothing else: its width is the
layout's, and every feature is a component's evidence.

Only the public engine API is used (``NeedEngine``, ``new_session(start_s=)``,
``push_gaze`` / ``push_utterance`` / ``advance``, the estimates' fields), so the test holds
whatever the fusion's layout.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest
from helpcue.engine import NeedEngine
from helpcue.inputs import GazeSample, NeedEstimate, Utterance
from helpcue.onnx_runtime import create_session
from helpcue.openface import read_openface_csv

GAZE = Path(__file__).parent / "data" / "gaze_labels" / "badrobots" / "p27nodbot" / "gaze.csv"
SHIFT_S = 137.0
#: Seconds between the no-face samples of a prefix (a tracker at 32 Hz seeing nobody).
PREFIX_STEP_S = 1 / 32
#: A short conversation over the track: help requests and calm remarks.
UTTERANCES = (
    Utterance(4.0, 5.5, "where does this piece go"),
    Utterance(9.25, 10.5, "ok I see it now thanks"),
    Utterance(17.0, 18.75, "can you help me with this part"),
    Utterance(23.5, 24.25, "never mind"),
    Utterance(30.0, 31.5, "I don't understand what to do next"),
    Utterance(36.0, 37.25, "oh right that works"),
    Utterance(44.5, 46.0, "which one goes on top"),
)
#: What a fusion input may be made of: the components' evidence at a tick (the names of
#: helpcue.fusion_input.CHANNELS). A clock, a tick index or a window count is none of these;
#: adding such an input must fail here.
EVIDENCE_CHANNELS = frozenset({"mutual_gaze", "confirmatory_gaze", "language", "language_p", "language_recency"})
P_TOLERANCE = 1e-9


def _dyadic(t: float) -> float:
    return round(t * 1024) / 1024


@pytest.fixture(scope="module")
def gaze() -> tuple[GazeSample, ...]:
    return tuple(dataclasses.replace(g, t_s=_dyadic(g.t_s)) for g in read_openface_csv(GAZE))


def _run(engine: NeedEngine, gaze: tuple[GazeSample, ...], *, start_s: float, offset_s: float,
         prefix: str) -> list[NeedEstimate]:
    """The stream ``offset_s`` later in a session that starts at ``start_s``; before it,
    ``prefix``: ``none`` (no input), or ``no_face`` samples from the start on."""
    session = engine.new_session(start_s=start_s)
    if prefix == "no_face":
        for k in range(math.ceil((offset_s - start_s) / PREFIX_STEP_S)):
            session.push_gaze(GazeSample(t_s=start_s + k * PREFIX_STEP_S, confidence=0.0, face=False))
    for u in UTTERANCES:
        session.push_utterance(Utterance(u.start_s + offset_s, u.end_s + offset_s, u.text))
    for g in gaze:
        session.push_gaze(dataclasses.replace(g, t_s=g.t_s + offset_s))
    return session.advance(gaze[-1].t_s + offset_s)


def _fields(e: NeedEstimate) -> dict[str, Any]:
    d = dataclasses.asdict(e)
    del d["t_s"]
    return d


def _assert_same(first: list[NeedEstimate], later: list[NeedEstimate], offset_s: float) -> None:
    later = [e for e in later if e.t_s >= offset_s - 1e-9]
    assert len(later) == len(first) > 0
    for a, b in zip(first, later, strict=True):
        # The two ticks are 137 s apart in the session: any input counting from its start,
        # or read off the clock, differs between them.
        assert b.t_s - a.t_s == pytest.approx(offset_s)
        fa, fb = _fields(a), _fields(b)
        for key in ("p_need", "mutual_gaze", "confirmatory_gaze", "language"):
            assert abs(fa.pop(key) - fb.pop(key)) <= P_TOLERANCE, (key, a.t_s)
        for key in ("attribution", "levels"):
            xa, xb = fa.pop(key), fb.pop(key)
            assert xa.keys() == xb.keys()
            assert all(abs(xa[k] - xb[k]) <= P_TOLERANCE for k in xa), (key, a.t_s)
        assert fa == fb, a.t_s


def test_the_stream_is_not_trivial(engine: NeedEngine, gaze: tuple[GazeSample, ...]) -> None:
    """The compared stream has what the fusion reads: mutual and confirmatory gaze, speech
    of both kinds, more ticks than a window, and estimates that move."""
    ests = _run(engine, gaze, start_s=0.0, offset_s=0.0, prefix="none")
    assert len(ests) > 2 * engine.params.fusion.window_len
    assert any(e.mutual_gaze > 0.5 for e in ests) and any(e.confirmatory_gaze > 0 for e in ests)
    assert max(e.language for e in ests) > 0.5 > min(e.language for e in ests)
    assert len({round(e.p_need, 6) for e in ests}) > 5


def test_the_same_inputs_later_on_the_clock_give_the_same_estimates(
        engine: NeedEngine, gaze: tuple[GazeSample, ...]) -> None:
    first = _run(engine, gaze, start_s=0.0, offset_s=0.0, prefix="none")
    later = _run(engine, gaze, start_s=SHIFT_S, offset_s=SHIFT_S, prefix="none")
    assert later[0].t_s == SHIFT_S
    _assert_same(first, later, SHIFT_S)


@pytest.mark.parametrize("prefix", ["no_face", "none"])
def test_the_same_inputs_later_in_the_session_give_the_same_estimates(
        engine: NeedEngine, gaze: tuple[GazeSample, ...], prefix: str) -> None:
    """The session starts at 0 and the user appears 137 s later: from then on every
    estimate is that of a session that started with the user."""
    first = _run(engine, gaze, start_s=0.0, offset_s=0.0, prefix="none")
    later = _run(engine, gaze, start_s=0.0, offset_s=SHIFT_S, prefix=prefix)
    assert later[0].t_s == 0.0 and len(later) == len(first) + int(SHIFT_S * engine.params.fusion.rate_hz)
    _assert_same(first, later, SHIFT_S)


def test_the_fusion_reads_the_window_and_nothing_else(engine: NeedEngine) -> None:
    """The fusion model's input width is the layout's, with no extra column, and every
    feature is a component's evidence (never a clock, a tick index or a window count)."""
    w = engine.params.fusion.window_len
    onnx = create_session(engine.ref.path / engine.ref.manifest["components"]["fusion"]["file"], field="fusion")
    width = onnx.get_inputs()[0].shape[1]
    assert width == engine.fusion.n_features == engine.params.fusion.n_features
    names = engine.fusion.layout.names
    assert len(names) == width
    assert {n.split("[", 1)[0] for n in names} <= EVIDENCE_CHANNELS, names
    # The window's features are the newest window_len ticks (index -window_len+1 .. 0), no older.
    ticks = {int(n.split("[", 1)[1].rstrip("]")) for n in names if "[" in n}
    assert ticks == set(range(-w + 1, 1)), ticks
