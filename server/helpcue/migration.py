"""Moving a live session to another bundle version, between two ticks.

A session is pinned to the version it started on. It moves only when it asks
(``Migrate``) or when an operator force-unloads its version; either way the move is an
engine op, applied on the engine thread at its place in the session's op stream, so
every tick before it was fused by the old version and every tick after by the new one
(the *window boundary*).

What moves depends on the two versions' engine parameters (:func:`compatible`):

``restored``
    They agree in everything that shapes the session's state (gaze analyzer, gaze
    models, language interpolation, fusion rate and window; the decision threshold may
    differ). The state is snapshotted and restored into the new engine as it is: the
    window, the gaze history, the utterances with the P(help) the old text model gave
    them. Utterances from now on are scored by the new text model.
``fresh``
    They differ. The new version starts a fresh window right after the old version's
    last tick (padded with neutral values like a new session; the gaze direction and
    last utterance start afresh). Inputs the old state held beyond its last tick — gaze
    samples and utterances still waiting for the watermark — are carried over, the
    utterances re-scored by the new text model, so no input is lost.
``unchanged``
    The session runs the requested version already.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Literal

import numpy as np

from helpcue.engine import NeedEngine, Session
from helpcue.inputs import Utterance
from helpcue.params import EngineParams
from helpcue.session import SessionState

__all__ = ["compatible", "migrate_session"]

#: Added to the old version's last tick to start the fresh window strictly after it.
_AFTER_S = 1e-6


def compatible(a: EngineParams, b: EngineParams) -> bool:
    """Whether a session state made under ``a`` continues unchanged under ``b``."""
    threshold = dataclasses.replace(b.fusion, threshold=a.fusion.threshold)
    return a == dataclasses.replace(b, fusion=threshold)


def migrate_session(
    session: Session, target: NeedEngine, *, center_offset_x_rad: float = 0.0, center_offset_y_rad: float = 0.0
) -> tuple[Session, Literal["restored", "fresh", "unchanged"]]:
    """``session`` continued on ``target``, and how (``restored``, ``fresh``, ``unchanged``).

    Blocking (a snapshot, and re-scoring pending utterances): run it on the engine thread.
    The calibration offsets are the session's own, for a fresh start.
    """
    if session.engine is target:
        return session, "unchanged"
    data = session.snapshot()
    if compatible(session.engine.params, target.params):
        return Session(target, SessionState.restore(target.params, data)), "restored"
    state = SessionState.read_snapshot(data)
    pending = state["pending"]  # gaze samples after the last tick: [t, x, y, confidence, face]
    lang = state["lang"]  # utterances ending after the last tick: [end_s, p_help, text]
    last_tick = state["last_tick_t"]
    start = float(state["start_s"]) if last_tick is None else float(last_tick) + _AFTER_S
    times = [float(s[0]) for s in pending] + [float(u[0]) for u in lang]
    if times:
        start = min(start, min(times))
    old_cal = session.state.analyzer.calibrator
    fresh = target.new_session(
        start_s=start, center_offset_x_rad=center_offset_x_rad, center_offset_y_rad=center_offset_y_rad,
        calibration="auto" if old_cal is not None else "fixed",
    )
    old_ga, new_ga = session.engine.params.gaze_analyzer, target.params.gaze_analyzer
    if (old_cal is not None and session.engine.params.calibration == target.params.calibration
            and (old_ga.robot_x_rad, old_ga.robot_y_rad) == (new_ga.robot_x_rad, new_ga.robot_y_rad)):
        # Where this user's robot is does not depend on the bundle: keep what was found.
        fresh.state.analyzer.calibrator = copy.deepcopy(old_cal)
    if pending:
        cols = list(zip(*pending, strict=True))
        fresh.push_gaze_arrays(
            np.asarray(cols[0], dtype=np.float64), np.asarray(cols[1], dtype=np.float64),
            np.asarray(cols[2], dtype=np.float64), np.asarray(cols[3], dtype=np.float64),
            np.asarray(cols[4], dtype=bool),
        )
    if lang:
        # The snapshot keeps an utterance's end and text; it counts from its end on.
        fresh.push_utterances([Utterance(float(end), float(end), str(text)) for end, _p, text in lang])
    # The session's counts go on (late utterances so far, gaze samples taken: the carried-over
    # ones were counted when they first came).
    fresh.state.late_utterances = session.state.late_utterances
    fresh.state.gaze_samples = session.state.gaze_samples
    return fresh, "fresh"
