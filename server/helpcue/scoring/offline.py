"""The engine side of scoring: a session driven offline by the one op-stream driver.

:class:`OfflineRun` hands a recording's ops to :class:`helpcue.driver.SessionDriver` —
the driver the live server runs, with the same watermark rule, migrations and warnings —
with no batch limits and no input-gap limit (the file is the user's own), keeps the ticks
and fuses them at the end, each by the version that made it. A run with a watch
(:mod:`helpcue.observer`) applies the ops one at a time and tells it, after each, the
gaze, utterance or robot speech the op gave the engine and the Center calibration as of
the newest tick (:func:`split_gaze_blocks` makes that once per fusion period).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from helpcue.driver import SessionDriver
from helpcue.engine import Session
from helpcue.inputs import GazeSample, NeedEstimate
from helpcue.observer import SessionWatch
from helpcue.ops import (
    DueTick,
    GazeBlockOp,
    GazeOp,
    Op,
    Output,
    RefusedInput,
    RobotSpeechOp,
    TranscriptEvent,
    UtteranceOp,
    WarningEvent,
)
from helpcue.scoring.stages import GazeArrays

__all__ = ["OfflineRun", "ScoredUtterance", "compare_estimates", "merged_ops", "split_gaze_blocks"]


@dataclass(frozen=True, slots=True)
class ScoredUtterance:
    """An utterance as the engine used it; ``source`` is ``transcript``, ``asr`` or ``client``."""

    start_s: float
    end_s: float
    text: str
    p_help: float
    source: str


class OfflineRun:
    """A session driven offline (module docstring): ``apply`` the ops, then ``fuse``."""

    def __init__(self, driver: SessionDriver, *, watch: SessionWatch | None = None) -> None:
        self.driver = driver
        self.watch = watch
        self.ticks: list[DueTick] = []
        self.utterances: list[ScoredUtterance] = []
        #: Inputs the engine refused, as ``kind: error`` lines.
        self.rejected: list[str] = []
        #: The driver's warnings (``late_utterance``, ``audio_stalled``), as lines.
        self.warnings: list[str] = []
        self.engine_s = 0.0
        #: Seconds spent scoring utterances with the text model.
        self.text_s = 0.0

    @property
    def session(self) -> Session:
        """The session as it is now (after any migration)."""
        return self.driver.session

    def apply(self, ops: Sequence[Op]) -> None:
        """Apply ``ops`` (all of them: no batch limits offline)."""
        t0 = time.perf_counter()
        text0 = self.text_s
        if self.watch is None:
            self._take(self._apply([self._scored(op) for op in ops]))
        else:
            for op in ops:
                outputs = self._apply([self._scored(op)])
                self._take(outputs)
                if not any(isinstance(o, RefusedInput) for o in outputs):
                    self._tell_watch(self.watch, op, outputs)
        self.engine_s += time.perf_counter() - t0 - (self.text_s - text0)

    def _apply(self, ops: list[Op]) -> list[Output]:
        outputs, done = self.driver.apply(ops)
        assert done == len(ops) and not self.driver.backlogged  # UNLIMITED: nothing is left for later
        return outputs

    def _scored(self, op: Op) -> Op:
        """An utterance scored by the text model of the version the session is on, one at a
        time as the server scores it (the time it takes is ``text_s``); other ops as they are.
        Scored here before a migration in the same call, the driver scores it again."""
        if not isinstance(op, UtteranceOp) or op.p_help is not None:
            return op
        engine = self.driver.engine
        t0 = time.perf_counter()
        p = float(engine.score_texts([op.utterance.text])[0])
        self.text_s += time.perf_counter() - t0
        return UtteranceOp(op.utterance, op.source, p, engine, op.origin)

    def _take(self, outputs: list[Output]) -> None:
        for o in outputs:
            if isinstance(o, DueTick):
                self.ticks.append(o)
            elif isinstance(o, TranscriptEvent):
                u = o.utterance
                self.utterances.append(ScoredUtterance(u.start_s, u.end_s, u.text, o.p_help, o.source))
            elif isinstance(o, RefusedInput):
                self.rejected.append(f"{o.input_kind}: {o.error}")
            elif isinstance(o, WarningEvent):
                self.warnings.append(f"{o.kind}: {o.message}")

    def _tell_watch(self, watch: SessionWatch, op: Op, outputs: list[Output]) -> None:
        if isinstance(op, GazeOp):
            watch.gaze(op.sample)
        elif isinstance(op, GazeBlockOp):
            t, x, y, c, face = (a.tolist() for a in op.columns())
            for i in range(len(t)):
                watch.gaze(GazeSample(t_s=t[i], gaze_angle_x=x[i], gaze_angle_y=y[i], confidence=c[i],
                                      face=bool(face[i])))
        elif isinstance(op, RobotSpeechOp):
            watch.robot_speech(op.speech)
        for o in outputs:
            if isinstance(o, TranscriptEvent):
                watch.utterance(o.utterance, o.p_help, o.source)
        state = self.driver.session.state
        if state.last_tick_s is not None:
            c = state.analyzer.center
            if c is not None:
                p = state.params.gaze_analyzer
                watch.center(state.last_tick_s, c[0] - p.robot_x_rad, c[1] - p.robot_y_rad)

    def fuse(self) -> list[NeedEstimate]:
        """The estimates of every tick kept, each fused by the version that made it."""
        out: list[NeedEstimate] = []
        for _key, group in itertools.groupby(self.ticks, key=lambda d: id(d.engine)):
            due = list(group)
            out += due[0].engine.estimates([[d.tick for d in due]])[0]
        return out


def merged_ops(gaze: GazeArrays, events: Sequence[tuple[float, int, list[Op]]]) -> list[Op]:
    """Gaze (stream 0) and other events ``(time, stream >= 1, ops)`` in the order
    ``helpcue_client.sources.merge`` sends them: by time, ties by stream (so gaze at an
    event's time goes first); the gaze between two events becomes one block."""
    out: list[Op] = []
    pos = 0
    for t, _stream, ops in sorted(events, key=lambda e: (e[0], e[1])):
        end = int(np.searchsorted(gaze.t_s, t, side="right"))
        if end > pos:
            out.append(GazeBlockOp(*gaze.block(pos, end)))
            pos = end
        out.extend(ops)
    if pos < len(gaze):
        out.append(GazeBlockOp(*gaze.block(pos, len(gaze))))
    return out


def split_gaze_blocks(ops: Sequence[Op], period_s: float) -> list[Op]:
    """``ops`` with each gaze block cut where its times cross a multiple of ``period_s``
    (the same samples, in the same order; the originating-time rule makes the estimates
    identical, and a watch hears from the driver once per period)."""
    out: list[Op] = []
    for op in ops:
        if not isinstance(op, GazeBlockOp) or len(op) < 2:
            out.append(op)
            continue
        slot = np.floor(op.t_s / period_s)
        cuts = np.flatnonzero(np.diff(slot)) + 1
        for a, b in zip([0, *cuts.tolist()], [*cuts.tolist(), len(op)], strict=True):
            out.append(op.part(a, b))
    return out


def compare_estimates(recorded: Sequence[Any], reproduced: Sequence[NeedEstimate]) -> dict[str, Any]:
    """Recorded (proto) vs reproduced estimates, matched by tick time."""
    by_t = {round(e.t_s, 6): e for e in reproduced}
    matched = 0
    max_diff = 0.0
    mismatches: list[float] = []
    for r in recorded:
        e = by_t.get(round(r.time_s, 6))
        if e is None:
            mismatches.append(r.time_s)
            continue
        matched += 1
        max_diff = max(max_diff, abs(r.p_need - e.p_need))
        same = (r.p_need == e.p_need and r.needs_help == e.needs_help and r.mutual_gaze == e.mutual_gaze
                and r.confirmatory_gaze == e.confirmatory_gaze and r.language == e.language
                and r.last_utterance == e.last_utterance and r.attribution.language == e.attribution.get("language"))
        if not same:
            mismatches.append(r.time_s)
    return {
        "recorded_estimates": len(recorded),
        "matched": matched,
        "identical": not mismatches and matched == len(recorded),
        "mismatches": len(mismatches),
        "first_mismatch_s": mismatches[0] if mismatches else None,
        "max_abs_p_need_diff": max_diff,
    }
