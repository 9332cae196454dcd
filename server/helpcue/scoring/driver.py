"""The engine side of scoring: the server's watermark rule applied to a stream of inputs.

:class:`Driver` applies *ops* (the engine inputs a live session's processor produces)
exactly as :class:`helpcue.server.session_core.SessionCore` does, with the same
:class:`~helpcue.watermark.Watermark`: after each op the session advances to its
watermark (the newest gaze time, or the newest audio time when that is earlier and audio
has not stalled, minus ``lateness_budget_s``); ``finish`` (the client's ``End``) advances to the newest input.
Ticks are kept and fused in one call. A driver with a watch (:mod:`helpcue.observer`)
tells it, after each op, the gaze, utterance or robot speech the op gave the engine and the
Center calibration as of the newest tick (:func:`split_gaze_blocks` makes that once per
fusion period).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from helpcue.engine import Session
from helpcue.errors import HelpcueError
from helpcue.inputs import GazeSample, NeedEstimate
from helpcue.observer import SessionWatch
from helpcue.scoring.stages import GazeArrays
from helpcue.session import DEFAULT_AUDIO_STALL_S, Tick
from helpcue.watermark import Watermark

__all__ = ["Driver", "ScoredUtterance", "compare_estimates", "merged_ops", "split_gaze_blocks"]

Op = tuple[str, Any]


@dataclass(frozen=True, slots=True)
class ScoredUtterance:
    """An utterance as the engine used it; ``source`` is ``transcript``, ``asr`` or ``client``."""

    start_s: float
    end_s: float
    text: str
    p_help: float
    source: str



class Driver:
    """Apply ops to a session by the server's rule (module docstring); fuse at the end.

    Ops: ``("gaze", GazeSample)``, ``("gaze_block", (t, x, y, c, face))``,
    ``("utterance", (Utterance, source))``, ``("robot_speech", RobotSpeech)``,
    ``("audio_mark", end_s)``, ``("finish", None)``.
    """

    def __init__(self, session: Session, lateness_budget_s: float,
                 audio_stall_s: float = DEFAULT_AUDIO_STALL_S, *, watch: SessionWatch | None = None) -> None:
        self.session = session
        self.watch = watch
        #: The originating-time rule's state (:mod:`helpcue.watermark`), as a live session's.
        self.watermark = Watermark(lateness_budget_s, audio_stall_s)
        self.ticks: list[Tick] = []
        self.utterances: list[ScoredUtterance] = []
        self.rejected: list[str] = []
        self.text_s = 0.0
        self.engine_s = 0.0

    def apply(self, ops: Sequence[Op]) -> None:
        state = self.session.state
        t0 = time.perf_counter()
        text0 = self.text_s
        for kind, payload in ops:
            try:
                if kind == "gaze":
                    self.session.push_gaze(payload)
                    self.watermark.gaze_t = payload.t_s
                elif kind == "gaze_block":
                    if len(payload[0]) == 0:
                        continue
                    self.session.push_gaze_arrays(*payload)
                    self.watermark.gaze_t = float(payload[0][-1])
                elif kind == "utterance":
                    utt, source = payload
                    t1 = time.perf_counter()
                    p = self.session.push_utterance(utt)
                    self.text_s += time.perf_counter() - t1
                    self.utterances.append(ScoredUtterance(utt.start_s, utt.end_s, utt.text, p, source))
                elif kind == "robot_speech":
                    self.session.push_robot_speech(payload)
                elif kind == "audio_mark":
                    self.watermark.audio_t = float(payload)
                elif kind == "finish":
                    last = state.last_input_s
                    if last is not None:
                        self.ticks.extend(state.collect(last))
                    continue
                else:  # pragma: no cover - ops are made in this package
                    raise AssertionError(f"unknown op {kind!r}")
            except HelpcueError as exc:
                self.rejected.append(f"{kind}: {exc}")
                continue
            w = self.watermark.due_s()
            if w is not None:
                self.ticks.extend(state.collect(w))
                self.watermark.reached(w)
            if self.watch is not None:
                self._tell_watch(self.watch, kind, payload)
        self.engine_s += time.perf_counter() - t0 - (self.text_s - text0)

    def _tell_watch(self, watch: SessionWatch, kind: str, payload: Any) -> None:
        if kind == "gaze":
            watch.gaze(payload)
        elif kind == "gaze_block":
            t, x, y, c, face = (a.tolist() for a in payload)
            for i in range(len(t)):
                watch.gaze(GazeSample(t_s=t[i], gaze_angle_x=x[i], gaze_angle_y=y[i], confidence=c[i],
                                      face=bool(face[i])))
        elif kind == "utterance":
            u = self.utterances[-1]
            watch.utterance(payload[0], u.p_help, u.source)
        elif kind == "robot_speech":
            watch.robot_speech(payload)
        state = self.session.state
        if state.last_tick_s is not None:
            c = state.analyzer.center
            if c is not None:
                p = state.params.gaze_analyzer
                watch.center(state.last_tick_s, c[0] - p.robot_x_rad, c[1] - p.robot_y_rad)

    def fuse(self) -> list[NeedEstimate]:
        return self.session.engine.estimates([self.ticks])[0]


def merged_ops(gaze: GazeArrays, events: Sequence[tuple[float, int, list[Op]]]) -> list[Op]:
    """Gaze (stream 0) and other events ``(time, stream >= 1, ops)`` in the order
    ``helpcue_client.sources.merge`` sends them: by time, ties by stream (so gaze at an
    event's time goes first); the gaze between two events becomes one block."""
    out: list[Op] = []
    pos = 0
    for t, _stream, ops in sorted(events, key=lambda e: (e[0], e[1])):
        end = int(np.searchsorted(gaze.t_s, t, side="right"))
        if end > pos:
            out.append(("gaze_block", gaze.block(pos, end)))
            pos = end
        out.extend(ops)
    if pos < len(gaze):
        out.append(("gaze_block", gaze.block(pos, len(gaze))))
    return out


def split_gaze_blocks(ops: Sequence[Op], period_s: float) -> list[Op]:
    """``ops`` with each ``gaze_block`` cut where its times cross a multiple of ``period_s``
    (the same samples, in the same order; the originating-time rule makes the estimates
    identical, and a watch hears from the driver once per period)."""
    out: list[Op] = []
    for kind, payload in ops:
        if kind != "gaze_block" or len(payload[0]) < 2:
            out.append((kind, payload))
            continue
        t = payload[0]
        slot = np.floor(t / period_s)
        cuts = np.flatnonzero(np.diff(slot)) + 1
        for a, b in zip([0, *cuts.tolist()], [*cuts.tolist(), len(t)], strict=True):
            out.append(("gaze_block", tuple(col[a:b] for col in payload)))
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
