"""The op-stream driver (helpcue.driver) on its own: a session snapshotted and restored
between any two calls, mid-backlog and mid-finish too, continues exactly as the unbroken
one; a snapshot's driver state is checked field by field; a bare session's snapshot
still restores; a migration to a fresh window keeps the session's counts, and its
watermark through a snapshot."""

from __future__ import annotations

import json
from typing import Any

import pytest
from helpcue.driver import BatchLimits, SessionDriver
from helpcue.engine import NeedEngine
from helpcue.errors import InputError
from helpcue.inputs import GazeSample, Utterance
from helpcue.ops import (
    AudioMarkOp,
    DueTick,
    FinishOp,
    GazeOp,
    MigratedEvent,
    MigrateOp,
    Op,
    Output,
    TranscriptEvent,
    UtteranceOp,
    WarningEvent,
)
from models_testing import BUNDLE, small_repository

#: Small enough that ticks are left over from one call to the next (a backlog).
LIMITS = BatchLimits(max_ops=7, max_ticks=2)


def ops() -> list[Op]:
    """12 s of gaze at 30 Hz, audio marks 1 s behind it until 6 s (then the audio stops:
    a stall), two utterances (one of them late), a jump ahead, and the end."""
    out: list[Op] = []
    for k in range(0, 361):
        t = k / 30
        out.append(GazeOp(GazeSample(t, 0.02 if (k // 60) % 2 else 0.0, 0.45 if (k // 45) % 2 else 0.3)))
        if k % 15 == 0 and 1.0 <= t <= 6.0:
            out.append(AudioMarkOp(t - 1.0))
        if k == 120:
            out.append(UtteranceOp(Utterance(2.0, 2.6, "where does this piece go")))
        if k == 300:
            out.append(UtteranceOp(Utterance(1.0, 1.5, "never mind")))  # ended before the ticks: late
    # A jump: ticks 13 s .. 19 s fall due at once (more than one call's share), then an
    # utterance that ended before them arrives: late, as the ticks were due before it.
    # Last, an utterance that ends after the gaze: the end collects the ticks up to it (more
    # than one call's share again).
    out += [GazeOp(GazeSample(20.0, 0.0, 0.3)), UtteranceOp(Utterance(17.0, 18.0, "i need help")),
            GazeOp(GazeSample(20.5, 0.0, 0.3)), UtteranceOp(Utterance(24.0, 26.0, "thank you"))]
    return [*out, FinishOp()]


def described(outputs: list[Output]) -> list[Any]:
    """What the outputs say, comparably."""
    out: list[Any] = []
    for o in outputs:
        if isinstance(o, DueTick):
            t = o.tick
            out.append(("tick", t.t_s, t.mutual_gaze, t.confirmatory_gaze, t.language, t.gaze_direction,
                        t.last_utterance, t.window.tobytes(), t.center))
        elif isinstance(o, TranscriptEvent):
            out.append(("transcript", o.utterance, o.p_help))
        elif isinstance(o, WarningEvent):
            out.append(("warning", o.kind, o.time_s, o.count))
        else:
            out.append(o)
    return out


def drive(engine: NeedEngine, stream: list[Op], *, restore_every: int) -> list[Any]:
    """Apply ``stream`` in calls within LIMITS; every ``restore_every``-th call boundary the
    driver is snapshotted and a new one restored from it (0: never)."""
    driver = SessionDriver(engine.new_session(), lateness_budget_s=0.5, audio_stall_s=2.0)
    out: list[Any] = []
    for calls in range(1, 1000):
        outputs, done = driver.apply(stream, LIMITS)
        out += described(outputs)
        stream = stream[done:]
        if restore_every and calls % restore_every == 0:
            driver = SessionDriver.restore(engine, driver.snapshot(), lateness_budget_s=0.5, audio_stall_s=2.0)
        if not stream and driver.finished:
            return out
    raise AssertionError(f"not finished after 1000 calls: {len(stream)} ops left, backlog {driver.backlogged}")


def test_a_restored_driver_continues_as_the_unbroken_one(engine: NeedEngine) -> None:
    unbroken = drive(engine, ops(), restore_every=0)
    kinds = [o[0] for o in unbroken]
    assert kinds.count("tick") == 27 and "transcript" in kinds
    assert [o[1] for o in unbroken if o[0] == "warning"] == ["audio_stalled", "late_utterance", "late_utterance"]
    for every in (1, 2, 3, 5):
        assert drive(engine, ops(), restore_every=every) == unbroken, every


def _tampered(engine: NeedEngine, change: dict[str, Any]) -> bytes:
    driver = SessionDriver(engine.new_session(), lateness_budget_s=0.5)
    driver.apply([GazeOp(GazeSample(0.2, 0.0, 0.3)), AudioMarkOp(0.1)])
    data = json.loads(driver.snapshot())
    data["extra"]["driver"].update(change)
    return json.dumps(data).encode()


@pytest.mark.parametrize(("change", "field", "message"), [
    ({"watermark": {"gaze_t": 0.2, "audio_t": "soon", "target_s": None}}, "snapshot.extra.driver.watermark.audio_t",
     "expected a number"),
    ({"watermark": {"gaze_t": 0.2, "audio_t": 1e9, "target_s": None}}, "snapshot.extra.driver.watermark.audio_t",
     "expected a number in [0, "),
    ({"watermark": {"gaze_t": 0.2, "audio_t": None}}, "snapshot.extra.driver.watermark.target_s", "missing"),
    ({"watermark": {"gaze_t": 0.1, "audio_t": None, "target_s": None}}, "snapshot.extra.driver.watermark.gaze_t",
     "expected at least the session's newest gaze time 0.2"),
    ({"watermark": {"gaze_t": None, "audio_t": None, "target_s": None}}, "snapshot.extra.driver.watermark.gaze_t",
     "expected at least the session's newest gaze time 0.2"),
    ({"audio_stalled": 1}, "snapshot.extra.driver.audio_stalled", "expected true or false, got 1"),
    ({"due_s": 0.0, "due_finish": "yes"}, "snapshot.extra.driver.due_finish", "expected true or false"),
    ({"audio_stalls": -1}, "snapshot.extra.driver.audio_stalls", "expected"),
])
def test_a_snapshots_driver_state_is_checked(engine: NeedEngine, change: dict[str, Any], field: str,
                                             message: str) -> None:
    with pytest.raises(InputError) as info:
        SessionDriver.restore(engine, _tampered(engine, change), lateness_budget_s=0.5)
    assert info.value.field == field and message in info.value.detail


def test_a_watermark_before_the_session_start_restores(engine: NeedEngine) -> None:
    """Gaze at 0.2 s with a 0.5 s budget: the target is -0.3 s, before the start."""
    driver = SessionDriver.restore(engine, _tampered(engine, {}), lateness_budget_s=0.5)
    assert driver.watermark.target_s == pytest.approx(-0.3) and driver.watermark.gaze_t == 0.2


def test_a_snapshot_without_the_gaze_time_takes_the_sessions_newest_gaze(engine: NeedEngine) -> None:
    """Snapshots made before the watermark kept its gaze time still restore."""
    driver = SessionDriver.restore(engine, _tampered(engine, {"watermark": {"audio_t": 0.1, "target_s": None}}),
                                   lateness_budget_s=0.5)
    assert (driver.watermark.gaze_t, driver.watermark.audio_t) == (0.2, 0.1)


def test_a_bare_sessions_snapshot_restores_with_a_fresh_watermark(engine: NeedEngine) -> None:
    session = engine.new_session()
    session.push_gaze(GazeSample(0.5, 0.0, 0.3))
    session.advance(0.5)
    driver = SessionDriver.restore(engine, session.snapshot(), lateness_budget_s=0.5)
    assert (driver.watermark.gaze_t, driver.watermark.audio_t, driver.watermark.target_s) == (None, None, 0.0)
    assert not driver.backlogged and not driver.finished


def test_a_fresh_window_migration_keeps_the_sessions_counts() -> None:
    repo = small_repository()
    v1, v3 = NeedEngine.load(repo / BUNDLE / "1"), NeedEngine.load(repo / BUNDLE / "3")  # windows 20 and 12
    driver = SessionDriver(v1.new_session(), lateness_budget_s=0.0)
    gaze = [GazeOp(GazeSample(k / 30, 0.0, 0.3)) for k in range(91)]
    outputs, _ = driver.apply([*gaze, UtteranceOp(Utterance(0.2, 0.5, "hello")), MigrateOp(v3, "test")])
    moved = [o for o in outputs if isinstance(o, MigratedEvent)]
    assert [m.mode for m in moved] == ["fresh"]
    assert driver.engine is v3 and driver.session.state.late_utterances == 1
    assert driver.session.state.gaze_samples == 91


@pytest.mark.parametrize("restored", [False, True])
def test_a_fresh_window_migration_keeps_the_watermark_through_a_snapshot(restored: bool) -> None:
    """After a move to a fresh window the new session holds no gaze (all of it was before
    the last tick), but the watermark still counts the newest gaze: audio far ahead of it
    releases no ticks, restored or not."""
    repo = small_repository()
    v1, v3 = NeedEngine.load(repo / BUNDLE / "1"), NeedEngine.load(repo / BUNDLE / "3")  # windows 20 and 12
    driver = SessionDriver(v1.new_session(), lateness_budget_s=0.0)
    driver.apply([*(GazeOp(GazeSample(k / 30, 0.0, 0.3)) for k in range(91)), AudioMarkOp(3.0), MigrateOp(v3, "test")])
    assert driver.session.state.last_gaze_s is None and driver.watermark.gaze_t == 3.0
    if restored:
        driver = SessionDriver.restore(v3, driver.snapshot(), lateness_budget_s=0.0)
        assert driver.watermark.gaze_t == 3.0
    outputs, _ = driver.apply([AudioMarkOp(6.0)])
    assert [o for o in outputs if isinstance(o, DueTick)] == []
    outputs, _ = driver.apply([GazeOp(GazeSample(4.0, 0.0, 0.3))])
    ticks = [o.tick.t_s for o in outputs if isinstance(o, DueTick)]
    assert ticks[-1] == 4.0 and all(t > 3.0 for t in ticks)  # the gaze moves it, as ever
