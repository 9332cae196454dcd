"""A session's watermark: the state of the originating-time rule, one type for the live
server (:class:`helpcue.server.session_core.SessionCore`) and the offline driver
(:class:`helpcue.scoring.driver.Driver`).

It holds the newest gaze time, the newest time audio has been processed to, and the time
ticks have been collected up to (the *target*). The watermark itself is
:func:`helpcue.session.watermark_s` of the first two::

    watermark = min(newest gaze time, newest audio time while audio is live) - lateness_budget_s

(audio is live while it is at most ``audio_stall_s`` behind the gaze). After each input a
session collects its ticks up to the watermark when it has moved past the target
(:meth:`Watermark.due_s`), and the target then moves there (:meth:`Watermark.reached`).
Pure state: no clock, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

from helpcue.session import DEFAULT_AUDIO_STALL_S, audio_stalled, watermark_s

__all__ = ["Watermark"]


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
