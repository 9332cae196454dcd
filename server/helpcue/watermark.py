"""A session's watermark: the state of the originating-time rule, held by the one op-stream
driver (:class:`helpcue.driver.SessionDriver`) and kept in the session's snapshot.

It holds the newest gaze time, the newest time audio has been processed to, and the time
ticks have been collected up to (the *target*). The watermark itself is
:func:`watermark_s` of the first two: the one definition of the rule (how the driver
applies it: :mod:`helpcue.driver`). After each input a session collects its ticks up to
the watermark when it has moved past the target (:meth:`Watermark.due_s`), and the
target then moves there (:meth:`Watermark.reached`). Pure state: no clock, no I/O.
:meth:`Watermark.state` and :meth:`Watermark.restore` carry it through a snapshot, so a
resumed session waits for its streams as it did before it was detached.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from helpcue.errors import InputError
from helpcue.snapshots import Fields

__all__ = ["DEFAULT_AUDIO_STALL_S", "MAX_AUDIO_STALL_S", "Watermark", "audio_stalled", "watermark_s"]

#: How far (s of originating time) the audio stream may lag the gaze stream before the
#: watermark stops waiting for it, unless the session says otherwise (``audio_stall_s``).
DEFAULT_AUDIO_STALL_S = 2.0
#: Largest ``audio_stall_s`` a session may ask for.
MAX_AUDIO_STALL_S = 60.0


def audio_stalled(gaze_t: float | None, audio_t: float | None, audio_stall_s: float) -> bool:
    """Whether audio has been sent but lags the gaze stream by more than ``audio_stall_s``
    (a muted microphone, push-to-talk released, a lost audio device): it then no longer
    holds the watermark back. ``audio_stall_s = inf`` waits for audio for ever."""
    return gaze_t is not None and audio_t is not None and audio_t < gaze_t - audio_stall_s


def watermark_s(
    gaze_t: float | None, audio_t: float | None, *, lateness_budget_s: float, audio_stall_s: float
) -> float | None:
    """How far a session may be advanced (the originating-time rule), from the newest
    gaze time and the newest time audio was processed up to (None: none yet)::

        watermark = min(newest gaze, newest audio while audio is live) - lateness_budget_s

    where audio is *live* while ``newest audio >= newest gaze - audio_stall_s``; audio that
    lags more is stalled (:func:`audio_stalled`) and the watermark follows the gaze alone
    (``audio_stall_s = 0``: never wait for audio). Only audio and no gaze: the audio time.
    The result depends only on the inputs' times, never on when they arrived; utterances
    recognised from audio that comes back after a stall are late if they ended before
    the last tick (:attr:`helpcue.session.SessionState.late_utterances`)."""
    if gaze_t is None:
        return None if audio_t is None else audio_t - lateness_budget_s
    if audio_t is None or audio_stalled(gaze_t, audio_t, audio_stall_s):
        return gaze_t - lateness_budget_s
    return min(gaze_t, audio_t) - lateness_budget_s


@dataclass(slots=True)
class Watermark:
    """The originating-time rule's state of one session (module docstring)."""

    lateness_budget_s: float
    audio_stall_s: float = DEFAULT_AUDIO_STALL_S
    #: The newest gaze sample's time (None: no gaze yet).
    gaze_t: float | None = None
    #: The time audio has been processed to (None: no audio yet).
    audio_t: float | None = None
    #: Ticks have been collected up to this time (None: none yet).
    target_s: float | None = None

    def value_s(self) -> float | None:
        """The watermark now (None: no gaze and no audio yet)."""
        return watermark_s(self.gaze_t, self.audio_t, lateness_budget_s=self.lateness_budget_s,
                           audio_stall_s=self.audio_stall_s)

    def due_s(self) -> float | None:
        """The watermark when it has moved past the target (ticks up to it are due), else None."""
        w = self.value_s()
        return w if w is not None and (self.target_s is None or w > self.target_s) else None

    def reached(self, t: float) -> None:
        """Ticks have been collected up to ``t``."""
        self.target_s = t

    @property
    def audio_stalled(self) -> bool:
        """Audio is more than ``audio_stall_s`` behind the gaze (the watermark follows the gaze alone)."""
        return audio_stalled(self.gaze_t, self.audio_t, self.audio_stall_s)

    def state(self) -> dict[str, Any]:
        """The three times, for a snapshot (the budget and stall are the session's settings,
        given again on restore). The gaze time is kept too: after a move to a fresh window
        the session holds no gaze before its new start, but the rule still counts it."""
        return {"gaze_t": self.gaze_t, "audio_t": self.audio_t, "target_s": self.target_s}

    @classmethod
    def restore(cls, f: Fields, *, last_gaze_t: float | None, lateness_budget_s: float, audio_stall_s: float,
                lo_s: float, hi_s: float) -> Watermark:
        """The watermark of :meth:`state` read from ``f``. The audio time must lie in
        ``[0, hi_s]``, the gaze time and the target in ``[lo_s, hi_s]`` (``hi_s``: the most a
        restored time may lead the session's next tick by; ``lo_s``: as far before the
        session start as the watermark can lag the gaze), and the gaze time no earlier than
        the session's newest gaze sample ``last_gaze_t``; else InputError naming the field.
        A snapshot without a gaze time (made before it was kept) takes ``last_gaze_t``."""
        gaze_t = f.number("gaze_t", lo_s, hi_s, optional=True) if "gaze_t" in f.data else last_gaze_t
        if last_gaze_t is not None and (gaze_t is None or gaze_t < last_gaze_t):
            raise InputError(f"expected at least the session's newest gaze time {last_gaze_t}, got {gaze_t}",
                             field=f"{f.path}.gaze_t")
        return cls(lateness_budget_s, audio_stall_s, gaze_t=gaze_t,
                   audio_t=f.number("audio_t", 0.0, hi_s, optional=True),
                   target_s=f.number("target_s", lo_s, hi_s, optional=True))
