"""A session's whole state, and the component stage of the engine (everything but fusion).

:class:`SessionState` consumes inputs with originating times and, on
:meth:`SessionState.collect`, produces one :class:`Tick` per fusion period: the
component outputs at that time and the sliding window ending there. It is pure: no
clocks, no I/O, no model calls (the language P arrives already scored). Its
:meth:`snapshot` is JSON bytes; :meth:`restore` continues with identical outputs.

Time rules (the originating-time rule):

* ticks fall at ``k / rate_hz`` on the session clock, from the session's ``start_s``
  (default 0: originating times are seconds since the session started) on, whatever
  order inputs arrive in; an input before ``start_s`` is an :class:`InputError`;
* a tick at ``T`` uses exactly the gaze samples with ``t_s <= T`` and the utterances
  that ended at or before ``T`` — whenever they arrived;
* gaze samples must come in non-decreasing time order (:class:`OrderError` otherwise);
* an utterance that ends before the last emitted tick is *late*: it is kept for later
  ticks and counted in :attr:`SessionState.late_utterances`; online, the server's
  lateness budget makes this rare (see the server docs).

How far a session is advanced while inputs keep coming is the watermark
(:func:`helpcue.watermark.watermark_s`), which the one op-stream driver
(:mod:`helpcue.driver`, run by the live server, the batch scorer and replay) applies.

Before the window is full it is padded with neutral values (0 for the gaze models, the
language neutral for language), so estimates start at the first tick.

Why this file is long: SessionState's snapshot and restore set its private state, so they
stay in its module (tests/test_private_state.py keeps each class's private state to its
module); the rest is the pushes and the collect that share that state.
"""

from __future__ import annotations

import bisect
import json
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from helpcue.calibration import CenterCalibrator
from helpcue.errors import InputError, LimitError, OrderError
from helpcue.fusion_input import FeatureLayout
from helpcue.gaze_analyzer import GazeAnalyzer
from helpcue.gaze_models import GazeClassifier
from helpcue.inputs import MAX_TEXT_CHARS, MAX_TIME_S, GazeSample, RobotSpeech, Utterance, check_time
from helpcue.interpolation import language_value, recency, supersedes
from helpcue.params import EngineParams
from helpcue.snapshots import Fields, check_number, decode_snapshot

__all__ = [
    "MAX_PENDING_UTTERANCES",
    "MAX_SNAPSHOT_LEAD_S",
    "MAX_SNAPSHOT_PENDING_GAZE",
    "SNAPSHOT_FORMAT",
    "SessionState",
    "Tick",
]

SNAPSHOT_FORMAT = 2
#: Most utterances a session keeps pending (ended after the last tick, i.e. ahead of the
#: gaze stream); one more is a :class:`LimitError` (RESOURCE_EXHAUSTED) naming ``utterance.end_s``.
MAX_PENDING_UTTERANCES = 1000
#: Most robot-speech intervals a session keeps; older ones are dropped first.
MAX_ROBOT_SPEECH = 1000
#: How far past its next tick (s) a restored snapshot's times may lie, unless the
#: caller says otherwise (the server: its ``max_input_gap_s`` and the lags above it).
MAX_SNAPSHOT_LEAD_S = 600.0
#: Most gaze samples a snapshot may hold ahead of its next tick (a live session holds
#: those within the lateness budget and audio stall: ~70 s at most).
MAX_SNAPSHOT_PENDING_GAZE = 100_000


@dataclass(frozen=True, slots=True)
class Tick:
    """Component outputs at one fusion time, and the window that ends there."""

    t_s: float
    mutual_gaze: float
    confirmatory_gaze: float
    language: float
    gaze_direction: str
    last_utterance: str
    window: np.ndarray  # the fusion input (helpcue.fusion_input.FeatureLayout), float32
    #: Where Center was at this tick (gaze angles), None while auto calibration searches.
    center: tuple[float, float] | None = None
    #: How Center was found: ``fixed``, ``auto`` or ``searching``.
    center_source: str = "fixed"
    #: P(help) of the utterance in force (the language neutral before the first and once
    #: it is past the horizon).
    language_p: float = 0.0
    #: How recently it ended (:func:`helpcue.interpolation.recency`).
    language_recency: float = 0.0


class SessionState:
    """Everything stateful about one session (see module docstring)."""

    def __init__(
        self,
        params: EngineParams,
        *,
        start_s: float = 0.0,
        center_offset_x_rad: float = 0.0,
        center_offset_y_rad: float = 0.0,
        calibration: Literal["auto", "fixed"] | None = None,
    ) -> None:
        """``calibration``: how Center is found — ``auto`` from the gaze
        (:mod:`helpcue.calibration`), ``fixed`` at the robot position plus the offsets;
        None: ``fixed`` when an offset is given (non-zero), else the bundle's mode."""
        self.params = params
        self.start_s = check_time(start_s, "session.start_s")
        ga = params.gaze_analyzer
        if calibration is None:
            calibration = "fixed" if (center_offset_x_rad or center_offset_y_rad) else params.calibration.mode
        if calibration not in ("auto", "fixed"):
            raise InputError(f"expected 'auto' or 'fixed', got {calibration!r}", field="calibration.mode")
        calibrator = (CenterCalibrator(params.calibration, ga.robot_x_rad, ga.robot_y_rad)
                      if calibration == "auto" else None)
        self.analyzer = GazeAnalyzer(
            ga, center_offset_x_rad=center_offset_x_rad, center_offset_y_rad=center_offset_y_rad,
            calibrator=calibrator,
        )
        self.classifier = GazeClassifier(params.gaze_models, ga.task_directions)
        self._rate = params.fusion.rate_hz
        self._k_next: int = math.ceil(self.start_s * self._rate - 1e-9)
        self._last_gaze_t: float | None = None
        self._last_tick_t: float | None = None
        self._pending: deque[tuple[float, float, float, float, bool]] = deque()
        # Utterances as (end_s, p, text), sorted by end_s; index 0 is the latest that has
        # ended at or before the last tick (if any), the rest are still to come.
        self._lang: list[tuple[float, float, str]] = []
        self._lang_cur: tuple[float, float, str] | None = None
        self._robot: list[tuple[float, float]] = []
        # The window as a doubled ring buffer: row i and row i + W hold the same sample,
        # so the W samples oldest-first are always the contiguous rows pos .. pos + W.
        w = params.fusion.window_len
        self._wlen = w
        self._layout = FeatureLayout(params.fusion, params.language.neutral)
        self._wbuf = np.empty((2 * w, 3), dtype=np.float32)
        self._wbuf[:] = (0.0, 0.0, params.language.neutral)
        self._wpos = 0
        self.late_utterances = 0
        self.gaze_samples = 0

    # ----------------------------------------------------------------- inputs
    def _check_start(self, t: float, field_name: str) -> None:
        if t < self.start_s:
            raise InputError(f"time {t} is before the session's start_s={self.start_s}", field=field_name)

    def push_gaze(self, sample: GazeSample) -> None:
        t = sample.t_s
        if self._last_gaze_t is not None and t < self._last_gaze_t:
            raise OrderError(
                f"gaze samples must be in time order: {t} < previous {self._last_gaze_t}", field="gaze.t_s"
            )
        self._check_start(t, "gaze.t_s")
        self._last_gaze_t = t
        self.gaze_samples += 1
        item = (t, sample.gaze_angle_x, sample.gaze_angle_y, sample.confidence, sample.face)
        if not self._pending and t <= self._k_next / self._rate:
            # Every tick before the next one has been emitted, so this sample can only
            # count for the next tick and later ones: take it now, exactly as collect
            # would, instead of in the burst when the tick falls due.
            if self.analyzer.update(*item):
                self.classifier.observe(self.analyzer.direction, self.analyzer.since_s)
        else:
            self._pending.append(item)

    def push_gaze_arrays(
        self,
        t_s: np.ndarray,
        gaze_angle_x: np.ndarray,
        gaze_angle_y: np.ndarray,
        confidence: np.ndarray,
        face: np.ndarray,
    ) -> None:
        """Many samples at once (columns of equal length), validated as a block."""
        n = len(t_s)
        cols = {
            "gaze.t_s": t_s,
            "gaze.gaze_angle_x": gaze_angle_x,
            "gaze.gaze_angle_y": gaze_angle_y,
            "gaze.confidence": confidence,
            "gaze.face": face,
        }
        for name, col in cols.items():
            if len(col) != n:
                raise InputError(f"expected {n} values, got {len(col)}", field=name)
        if n == 0:
            return
        t = np.asarray(t_s, dtype=np.float64)
        x = np.asarray(gaze_angle_x, dtype=np.float64)
        y = np.asarray(gaze_angle_y, dtype=np.float64)
        c = np.asarray(confidence, dtype=np.float64)
        f = np.asarray(face, dtype=bool)
        for name, col in (("gaze.t_s", t), ("gaze.confidence", c)):
            if not np.all(np.isfinite(col)):
                raise InputError(
                    f"expected finite values, got NaN/inf at index {int(np.argmin(np.isfinite(col)))}", field=name
                )
        for name, col in (("gaze.gaze_angle_x", x), ("gaze.gaze_angle_y", y)):
            bad = f & ~(np.isfinite(col) & (np.abs(col) <= math.pi))
            if bad.any():
                raise InputError(f"expected finite radians in [-pi, pi] at index {int(np.argmax(bad))}", field=name)
        check_time(float(t.min()), "gaze.t_s")
        check_time(float(t.max()), "gaze.t_s")
        if np.any(np.diff(t) < 0) or (self._last_gaze_t is not None and t[0] < self._last_gaze_t):
            raise OrderError("gaze samples must be in time order", field="gaze.t_s")
        if np.any((c < 0) | (c > 1)):
            raise InputError("expected confidence in [0, 1]", field="gaze.confidence")
        self._check_start(float(t[0]), "gaze.t_s")
        self._last_gaze_t = float(t[-1])
        self.gaze_samples += n
        self._pending.extend(zip(t.tolist(), x.tolist(), y.tolist(), c.tolist(), f.tolist(), strict=True))

    def push_language(self, utterance: Utterance, p_help: float) -> None:
        """An utterance already scored by the text classifier."""
        if not (math.isfinite(p_help) and 0.0 <= p_help <= 1.0):
            raise InputError(f"expected P(help) in [0, 1], got {p_help}", field="utterance.p_help")
        end = utterance.end_s
        self._check_start(utterance.start_s, "utterance.start_s")
        if self._last_tick_t is not None and end < self._last_tick_t:
            self.late_utterances += 1
            cur = self._lang_cur
            if cur is not None and end < cur[0]:
                return  # superseded by a later utterance that has already been used
            if cur is None or supersedes(utterance.text, self.params.language):
                self._lang_cur = (end, p_help, utterance.text)
            return
        if len(self._lang) >= MAX_PENDING_UTTERANCES:
            raise LimitError(
                f"already {MAX_PENDING_UTTERANCES} utterances ahead of the gaze stream (ended after the last "
                "estimate); send the gaze samples up to them first",
                field="utterance.end_s",
            )
        bisect.insort(self._lang, (end, p_help, utterance.text))

    def push_robot_speech(self, speech: RobotSpeech) -> None:
        self._robot.append((speech.start_s, speech.end_s))
        if len(self._robot) > MAX_ROBOT_SPEECH:
            del self._robot[0]

    # ----------------------------------------------------------------- ticks
    @property
    def last_input_s(self) -> float | None:
        """Latest originating time among the inputs so far (for ending a session)."""
        times = [
            t
            for t in (
                self._last_gaze_t,
                self._lang[-1][0] if self._lang else None,
                self._lang_cur[0] if self._lang_cur else None,
            )
            if t is not None
        ]
        return max(times) if times else None

    @property
    def last_gaze_s(self) -> float | None:
        """The newest gaze sample's time (None: no gaze yet)."""
        return self._last_gaze_t

    @property
    def pending_gaze_samples(self) -> int:
        """Gaze samples held for a tick not yet collected (newer than the next tick)."""
        return len(self._pending)

    @property
    def pending_utterances(self) -> int:
        """Utterances held ahead of the gaze stream (ended after the last tick)."""
        return len(self._lang)

    @property
    def last_tick_s(self) -> float | None:
        return self._last_tick_t

    def next_tick_s(self) -> float:
        return self._k_next / self._rate

    def collect(self, until_s: float) -> list[Tick]:
        """All ticks with time ≤ ``until_s`` not emitted yet, in order."""
        ticks: list[Tick] = []
        rate = self._rate
        gm = self.params.gaze_models
        lang_p = self.params.language
        analyzer, classifier = self.analyzer, self.classifier
        buf, wlen, layout = self._wbuf, self._wlen, self._layout
        while True:
            k = self._k_next
            t_tick = k / rate
            if t_tick > until_s + 1e-9:
                break
            self._take_pending(t_tick)
            speaking = self._robot_speaking(t_tick, gm.robot_speech_tail_s) if self._robot else False
            m, cg = classifier.values(t_tick, speaking)
            lang = self._lang
            while lang and lang[0][0] <= t_tick:
                u = lang.pop(0)
                if self._lang_cur is None or supersedes(u[2], lang_p):
                    self._lang_cur = u
            cur = self._lang_cur
            if cur is not None:
                lv = language_value(cur[1], t_tick - cur[0], lang_p)
                lr = recency(t_tick - cur[0], lang_p)
                lp = cur[1] if lr > 0.0 else lang_p.neutral  # past the horizon the utterance is spent
            else:
                lv, lp, lr = lang_p.neutral, lang_p.neutral, 0.0
            pos = self._wpos
            buf[pos] = buf[pos + wlen] = (m, cg, lv)
            pos = self._wpos = (pos + 1) % wlen
            if layout.kind == "window":
                window = buf[pos : pos + wlen].flatten()  # flatten copies
            else:
                window = layout.row(buf[pos : pos + wlen], np.array((m, cg, lv, lp, lr), dtype=np.float32))
            ticks.append(
                Tick(
                    t_tick,
                    m,
                    cg,
                    lv,
                    analyzer.direction,
                    cur[2] if cur is not None else "",
                    window,
                    analyzer.center,
                    analyzer.center_source,
                    lp,
                    lr,
                )
            )
            self._k_next = k + 1
            self._last_tick_t = t_tick
        # Samples up to the next tick time count for it whatever comes later (see push_gaze).
        self._take_pending(self._k_next / rate)
        return ticks

    def _take_pending(self, until_s: float) -> None:
        """Run the gaze analyzer and models over the pending samples with ``t_s <= until_s``."""
        pending, analyzer = self._pending, self.analyzer
        update, observe = analyzer.update, self.classifier.observe
        while pending and pending[0][0] <= until_s:
            if update(*pending.popleft()):
                observe(analyzer.direction, analyzer.since_s)

    def _robot_speaking(self, t: float, tail_s: float) -> bool:
        return any(s <= t <= e + tail_s for s, e in self._robot)

    # ----------------------------------------------------------------- snapshot
    def snapshot(self, **extra: Any) -> bytes:
        """The whole state as JSON bytes (``extra`` is stored alongside, e.g. the bundle id)."""
        state = {
            "format": SNAPSHOT_FORMAT,
            "start_s": self.start_s,
            "extra": extra,
            "analyzer": self.analyzer.state(),
            "classifier": self.classifier.state(),
            "k_next": self._k_next,
            "last_gaze_t": self._last_gaze_t,
            "last_tick_t": self._last_tick_t,
            "pending": [list(s) for s in self._pending],
            "lang": [list(e) for e in self._lang],
            "lang_cur": list(self._lang_cur) if self._lang_cur is not None else None,
            "robot": [list(r) for r in self._robot],
            "window": self._wbuf[self._wpos : self._wpos + self._wlen].tolist(),
            "late_utterances": self.late_utterances,
            "gaze_samples": self.gaze_samples,
        }
        return json.dumps(state, separators=(",", ":"), allow_nan=False).encode()

    @staticmethod
    def read_snapshot(data: bytes | Mapping[str, Any]) -> dict[str, Any]:
        """The decoded JSON object of snapshot bytes, with its format checked (bounded:
        :func:`helpcue.snapshots.decode_snapshot`). An object this returned passes through
        unchanged, so one resume decodes its snapshot once and hands the object on."""
        state = dict(data) if isinstance(data, Mapping) else decode_snapshot(data)
        if state.get("format") != SNAPSHOT_FORMAT:
            raise InputError(f"expected snapshot format {SNAPSHOT_FORMAT}", field="snapshot.format")
        return state

    @classmethod
    def restore(cls, params: EngineParams, data: bytes | Mapping[str, Any], *,
                max_lead_s: float = MAX_SNAPSHOT_LEAD_S) -> SessionState:
        """A session continued from :meth:`snapshot` bytes (or their :meth:`read_snapshot` object).

        Every value is checked before use (InputError naming it, e.g.
        ``snapshot.lang[2].end_s``): types, the engine's limits on counts and text, and
        consistency with the session clock — ``k_next`` follows from the last tick, and no
        time lies more than ``max_lead_s`` past the next tick (the server passes its
        ``max_input_gap_s`` plus the lateness budget and audio stall its ticks may lag
        by), so a restored session never has more ticks to emit than a live input
        could cause."""
        f = Fields(cls.read_snapshot(data), "snapshot")
        start = check_time(f.real("start_s", 0.0, MAX_TIME_S), "snapshot.start_s")
        s = cls(params, start_s=start)
        rate = s._rate
        k0 = s._k_next
        s._k_next = f.integer("k_next", k0, math.ceil(MAX_TIME_S * rate))
        last_tick = f.number("last_tick_t", start, MAX_TIME_S, optional=True)
        expected = None if s._k_next == k0 else (s._k_next - 1) / rate
        if last_tick != expected:
            raise InputError(f"expected {expected} (the tick before k_next={s._k_next}), got {last_tick}",
                             field="snapshot.last_tick_t")
        s._last_tick_t = last_tick
        hi = min(MAX_TIME_S, s._k_next / rate + max_lead_s)
        s._last_gaze_t = f.number("last_gaze_t", start, hi, optional=True)
        s._pending = deque(_gaze_rows(f, start, s._last_gaze_t))
        s._lang = _utterance_rows(f.rows("lang", max_rows=MAX_PENDING_UTTERANCES, width=3), "snapshot.lang", start, hi)
        if s._lang != sorted(s._lang):
            raise InputError("expected utterances in end time order", field="snapshot.lang")
        cur = f.data.get("lang_cur")
        s._lang_cur = None if cur is None else _utterance_rows([cur], "snapshot.lang_cur", start, hi)[0]
        s._robot = []
        for i, (a, b) in enumerate(f.rows("robot", max_rows=MAX_ROBOT_SPEECH, width=2)):
            sa = check_number(a, f"snapshot.robot[{i}].start_s", start, hi)
            sb = check_number(b, f"snapshot.robot[{i}].end_s", start, hi)
            assert sa is not None and sb is not None
            if sb < sa:
                raise InputError(f"end {sb} before start {sa}", field=f"snapshot.robot[{i}].end_s")
            s._robot.append((sa, sb))
        rows = f.rows("window", max_rows=s._wlen, width=3)
        if len(rows) != s._wlen:
            raise InputError(f"window of {len(rows)} samples, bundle needs {s._wlen}", field="snapshot.window")
        for i, row in enumerate(rows):
            for j, name in enumerate(("mutual", "confirmatory", "language")):
                s._wbuf[i, j] = check_number(row[j], f"snapshot.window[{i}].{name}", 0.0, 1.0)
        s._wbuf[s._wlen:] = s._wbuf[: s._wlen]
        s._wpos = 0
        s.late_utterances = f.integer("late_utterances", 0, 2**53)
        s.gaze_samples = f.integer("gaze_samples", 0, 2**53)
        s.analyzer = GazeAnalyzer.from_state(params.gaze_analyzer, params.calibration, f.child("analyzer"), hi)
        s.classifier = GazeClassifier.from_state(params.gaze_models, params.gaze_analyzer.task_directions,
                                                 f.child("classifier"), hi)
        extra = f.data.get("extra", {})
        if not isinstance(extra, dict) or len(extra) > 16:
            raise InputError("expected an object of at most 16 entries", field="snapshot.extra")
        return s


def _gaze_rows(f: Fields, start: float, last_gaze_t: float | None) -> list[tuple[float, float, float, float, bool]]:
    rows = f.rows("pending", max_rows=MAX_SNAPSHOT_PENDING_GAZE, width=5)
    if rows and last_gaze_t is None:
        raise InputError("pending gaze samples but no last_gaze_t", field="snapshot.pending")
    out: list[tuple[float, float, float, float, bool]] = []
    prev = start
    for i, (t, x, y, c, face) in enumerate(rows):
        name = f"snapshot.pending[{i}]"
        tt = check_number(t, f"{name}.t_s", prev, last_gaze_t if last_gaze_t is not None else start)
        xx = check_number(x, f"{name}.gaze_angle_x", -math.pi, math.pi)
        yy = check_number(y, f"{name}.gaze_angle_y", -math.pi, math.pi)
        cc = check_number(c, f"{name}.confidence", 0.0, 1.0)
        if not isinstance(face, bool):
            raise InputError("expected true or false", field=f"{name}.face")
        assert tt is not None and xx is not None and yy is not None and cc is not None
        prev = tt
        out.append((tt, xx, yy, cc, face))
    return out


def _utterance_rows(rows: list[Any], name: str, start: float, hi: float) -> list[tuple[float, float, str]]:
    out = []
    for i, row in enumerate(rows):
        where = f"{name}[{i}]" if name.endswith("lang") else name
        if not isinstance(row, list) or len(row) != 3:
            raise InputError("expected [end_s, p_help, text]", field=where)
        end = check_number(row[0], f"{where}.end_s", start, hi)
        p = check_number(row[1], f"{where}.p_help", 0.0, 1.0)
        text = row[2]
        if not isinstance(text, str) or len(text) > MAX_TEXT_CHARS:
            raise InputError(f"expected text of at most {MAX_TEXT_CHARS} characters", field=f"{where}.text")
        assert end is not None and p is not None
        out.append((end, p, text))
    return out
