"""What goes into the engine and what comes out of it.

Every input carries its *originating time* in seconds (``t_s``, ``start_s``, ``end_s``):
the time the underlying observation was captured, on the session's own clock. The
engine joins streams by originating time only, never by arrival time, so the same
inputs give the same estimates online and offline.

Angles follow OpenFace 2.0: radians, camera frame; ``gaze_angle_x`` > 0 is toward the
image's right (the user's left), ``gaze_angle_y`` > 0 is down; ``pose_rx/ry/rz`` are
pitch, yaw and roll of the head.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from helpcue.errors import InputError

__all__ = [
    "GazeSample",
    "NeedEstimate",
    "RobotSpeech",
    "Utterance",
    "check_time",
]

#: Longest session the engine accepts, in seconds of originating time (one week).
MAX_TIME_S = 7 * 24 * 3600.0
#: Longest utterance text the engine accepts, in characters.
MAX_TEXT_CHARS = 2000


def check_time(value: float, field_name: str) -> float:
    """Return ``value`` as float if it is a finite time in [0, MAX_TIME_S]."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"expected a number of seconds, got {type(value).__name__}", field=field_name)
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"expected a finite number of seconds, got {v}", field=field_name)
    if v < 0.0 or v > MAX_TIME_S:
        raise InputError(f"expected seconds in [0, {MAX_TIME_S:.0f}], got {v}", field=field_name)
    return v


def _check_angle(value: float, field_name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"expected radians, got {type(value).__name__}", field=field_name)
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"expected finite radians, got {v}", field=field_name)
    if abs(v) > math.pi:
        raise InputError(f"expected radians in [-pi, pi], got {v}", field=field_name)
    return v


_PI = math.pi


@dataclass(frozen=True, slots=True)
class GazeSample:
    """One gaze observation, as OpenFace or our own vision stage produces it.

    ``face`` False (or ``confidence`` below the bundle's threshold) means the tracker
    lost the face; the angles of such a sample are ignored and may be 0 or NaN.
    """

    t_s: float
    gaze_angle_x: float = 0.0
    gaze_angle_y: float = 0.0
    pose_rx: float = 0.0
    pose_ry: float = 0.0
    pose_rz: float = 0.0
    confidence: float = 1.0
    face: bool = True

    def __post_init__(self) -> None:
        # Fast path: plain floats in range (NaN fails every comparison). Anything else
        # goes through the checks that say precisely what is wrong.
        t, c = self.t_s, self.confidence
        ok = type(t) is float and 0.0 <= t <= MAX_TIME_S and type(c) is float and 0.0 <= c <= 1.0
        if ok and self.face:
            for v in (self.gaze_angle_x, self.gaze_angle_y, self.pose_rx, self.pose_ry, self.pose_rz):
                if type(v) is not float or not -_PI <= v <= _PI:
                    ok = False
                    break
        if not ok:
            self._check()

    def _check(self) -> None:
        check_time(self.t_s, "gaze.t_s")
        c = self.confidence
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not (0.0 <= float(c) <= 1.0):
            shown = float(c) if isinstance(c, (int, float)) and not isinstance(c, bool) else c
            raise InputError(f"expected confidence in [0, 1], got {shown!r}", field="gaze.confidence")
        if self.face:
            for name in ("gaze_angle_x", "gaze_angle_y", "pose_rx", "pose_ry", "pose_rz"):
                _check_angle(getattr(self, name), f"gaze.{name}")


@dataclass(frozen=True, slots=True)
class Utterance:
    """What the user said between ``start_s`` and ``end_s`` (originating times)."""

    start_s: float
    end_s: float
    text: str

    def __post_init__(self) -> None:
        check_time(self.start_s, "utterance.start_s")
        check_time(self.end_s, "utterance.end_s")
        if self.end_s < self.start_s:
            raise InputError(
                f"expected end_s >= start_s, got start_s={self.start_s} end_s={self.end_s}",
                field="utterance.end_s",
            )
        if not isinstance(self.text, str):
            raise InputError(f"expected a string, got {type(self.text).__name__}", field="utterance.text")
        if not self.text.strip():
            raise InputError("expected non-empty text", field="utterance.text")
        if len(self.text) > MAX_TEXT_CHARS:
            raise InputError(
                f"expected at most {MAX_TEXT_CHARS} characters, got {len(self.text)}", field="utterance.text"
            )


@dataclass(frozen=True, slots=True)
class RobotSpeech:
    """The robot spoke between ``start_s`` and ``end_s`` (originating times)."""

    start_s: float
    end_s: float

    def __post_init__(self) -> None:
        check_time(self.start_s, "robot_speech.start_s")
        check_time(self.end_s, "robot_speech.end_s")
        if self.end_s < self.start_s:
            raise InputError(
                f"expected end_s >= start_s, got start_s={self.start_s} end_s={self.end_s}",
                field="robot_speech.end_s",
            )


@dataclass(frozen=True, slots=True)
class NeedEstimate:
    """One output of the engine, with its reasons.

    ``attribution`` maps each modality (``mutual_gaze``, ``confirmatory_gaze``,
    ``language``) to the drop in ``p_need`` when that modality's whole window is set to
    its neutral value. ``levels`` is the five-level distribution (Flow, 0, 1, 2, 3) when
    the bundle's fusion model was trained on levels, else empty.
    """

    t_s: float
    p_need: float
    needs_help: bool
    mutual_gaze: float
    confirmatory_gaze: float
    language: float
    gaze_direction: str
    last_utterance: str
    attribution: dict[str, float] = field(default_factory=dict)
    levels: dict[str, float] = field(default_factory=dict)
    bundle: str = ""
    bundle_version: int = 0
    #: Where Center was (gaze angles, rad) when this estimate was made; None while the
    #: session's automatic calibration has not found it yet.
    center_x_rad: float | None = None
    center_y_rad: float | None = None
    #: How Center was found: ``auto`` (from the gaze), ``fixed`` (robot position plus the
    #: session's offset) or ``searching`` (auto, not found yet: no Center, no mutual gaze).
    center_source: str = "fixed"
