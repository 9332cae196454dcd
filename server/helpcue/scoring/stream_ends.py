"""The streams of one recording that end at different times: warnings, and gaze that stops.

A video of 2.4 s with 91 s of audio is a recording whose camera stopped while its
microphone went on. Two things follow:

* a **warning** when the gaze and the audio end more than :data:`STREAM_END_TOLERANCE_S`
  apart (either way), or when the transcript or the robot's speech goes on more than
  that after the gaze ends;
* past that tolerance, the gaze stream is **continued with face-absent samples**
  (``face=False``, confidence 0) at its own frame interval up to the end of the longest
  other stream: what a robot's camera sends while it sees no one. The gaze analyzer
  then keeps the last direction for its dropout hold and reports ``None`` after it,
  exactly as for a face that leaves the picture, instead of holding the last direction
  to the end. Within the tolerance nothing is added (a sound track a frame longer than
  its video is normal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from helpcue.scoring.stages import GazeArrays

__all__ = ["MAX_ABSENT_SAMPLES", "STREAM_END_TOLERANCE_S", "StreamEnds", "continue_gaze", "stream_end_warnings"]

#: Streams of one recording may end this far apart (s) without a warning or added samples.
STREAM_END_TOLERANCE_S = 1.0
#: Most face-absent samples added after a gaze stream (the interval grows to stay within it).
MAX_ABSENT_SAMPLES = 1_000_000
#: Frame interval (s) assumed for a gaze stream of one sample; the interval used is kept in [1/120, 1] s.
_DEFAULT_STEP_S = 1.0 / 15.0


@dataclass(frozen=True, slots=True)
class StreamEnds:
    """When each stream of a recording ends (s on its clock; None: the recording has none)."""

    gaze_s: float | None = None
    audio_s: float | None = None
    transcript_s: float | None = None
    robot_speech_s: float | None = None

    def others(self) -> dict[str, float]:
        """The ends of the streams other than gaze, by name."""
        named = {"audio": self.audio_s, "transcript": self.transcript_s, "robot speech": self.robot_speech_s}
        return {k: v for k, v in named.items() if v is not None}


def stream_end_warnings(ends: StreamEnds, dropout_hold_s: float,
                        tolerance_s: float = STREAM_END_TOLERANCE_S) -> list[str]:
    """Warnings for streams that end more than ``tolerance_s`` apart (module docstring)."""
    g = ends.gaze_s
    if g is None:
        return []
    out = []
    for what, end in ends.others().items():
        if end > g + tolerance_s:
            out.append(f"streams differ in length: gaze ends at {g:.1f} s, {what} at {end:.1f} s ({end - g:.1f} s "
                       f"later, tolerance {tolerance_s:g} s): after {g:.1f} s the face is scored as absent "
                       f"(direction None after the {dropout_hold_s:g} s dropout hold)")
    a = ends.audio_s
    if a is not None and g > a + tolerance_s:
        out.append(f"streams differ in length: audio ends at {a:.1f} s, gaze at {g:.1f} s ({g - a:.1f} s later, "
                   f"tolerance {tolerance_s:g} s): nothing is heard after {a:.1f} s")
    return out


def frame_step_s(t_s: np.ndarray) -> float:
    """The median interval of a stream's times, kept in [1/120, 1] s (1/15 s for < 2 samples)."""
    steps = np.diff(t_s)
    steps = steps[steps > 0]
    step = float(np.median(steps)) if steps.size else _DEFAULT_STEP_S
    return min(1.0, max(1.0 / 120.0, step))


def continue_gaze(gaze: GazeArrays, ends: StreamEnds, tolerance_s: float = STREAM_END_TOLERANCE_S) -> GazeArrays:
    """``gaze`` followed by face-absent samples up to the end of the longest other stream,
    when that is more than ``tolerance_s`` after the last gaze sample (module docstring);
    otherwise ``gaze`` itself."""
    others = ends.others()
    if not len(gaze) or not others:
        return gaze
    last = float(gaze.t_s[-1])
    until = max(others.values())
    if until <= last + tolerance_s:
        return gaze
    step = max(frame_step_s(gaze.t_s), (until - last) / MAX_ABSENT_SAMPLES)
    k = np.arange(1, int((until - last) / step + 1e-9) + 1, dtype=np.float64)
    t = last + k * step
    zeros = np.zeros(k.size)
    return GazeArrays(np.concatenate([gaze.t_s, t]), np.concatenate([gaze.gaze_angle_x, zeros]),
                      np.concatenate([gaze.gaze_angle_y, zeros]), np.concatenate([gaze.confidence, zeros]),
                      np.concatenate([gaze.face, np.zeros(k.size, dtype=bool)]))
