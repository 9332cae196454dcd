"""The op stream: what a session's inputs become for the engine, and what applying them makes.

Every way of running a session — the live server, ``helpcue score`` on a recording
folder, the replay of an MCAP session recording, the tests — turns its inputs into the
same typed *ops* and hands them to one :class:`helpcue.driver.SessionDriver`, which
applies them in order by the originating-time rule. An op is one frozen dataclass per
kind; :data:`Op` is their union:

===================  ==========================================================
:class:`GazeOp`      one gaze sample (from the client, or measured on a frame)
:class:`GazeBlockOp` many gaze samples as arrays (files: one call for a block)
:class:`UtteranceOp` an utterance, possibly already scored by a text model
:class:`RobotSpeechOp` the robot speaking
:class:`AudioMarkOp` audio has been processed up to a time
:class:`MigrateOp`   move the session to another bundle version, here
:class:`RejectedOp`  an input refused before the engine, reported in its place
:class:`FinishOp`    the end of the inputs (the client's ``End``)
===================  ==========================================================

Each op carries its :class:`Origin`: when the server received the input it came from and
its index in the client's stream (offline: zeros). Applying ops makes *outputs*, in op
order: :class:`DueTick` (a tick to fuse), :class:`TranscriptEvent`,
:class:`WarningEvent`, :class:`RefusedInput` and :class:`MigratedEvent`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from helpcue.engine import NeedEngine
from helpcue.errors import HelpcueError
from helpcue.inputs import GazeSample, RobotSpeech, Utterance
from helpcue.session import Tick

__all__ = [
    "NO_ORIGIN",
    "AudioMarkOp",
    "DueTick",
    "FinishOp",
    "GazeBlockOp",
    "GazeOp",
    "MigrateOp",
    "MigratedEvent",
    "MigrationMode",
    "Op",
    "Origin",
    "Output",
    "RefusedInput",
    "RejectedOp",
    "RobotSpeechOp",
    "TranscriptEvent",
    "UtteranceOp",
    "UtteranceSource",
    "WarningEvent",
    "WarningKind",
]

#: What a warning is about (``helpcue.v1.WarningKind``).
WarningKind = Literal["audio_stalled", "late_utterance", "frames_dropped", "recording_stopped", "checkpoints_stopped",
                      "checkpoints_resumed"]
#: How a session moved to another version (:mod:`helpcue.migration`).
MigrationMode = Literal["restored", "fresh", "unchanged"]

#: Where an utterance came from: the client sent it, the server's speech recogniser heard
#: it, or a recording's transcript file holds it.
UtteranceSource = Literal["client", "asr", "transcript"]


@dataclass(frozen=True, slots=True)
class Origin:
    """The input an op came from: its monotonic arrival time at the server, its index in
    the client's stream (1 = the first message after the config; 0: none) and the
    ClientMessage field it was (``gaze_sample``, ``audio_chunk``...; empty offline)."""

    arrival_s: float = 0.0
    index: int = 0
    input_kind: str = ""


#: The origin of an op made offline (files, replay, tests).
NO_ORIGIN = Origin()


@dataclass(frozen=True, slots=True)
class GazeOp:
    """One gaze sample. ``field`` is where it was in its message, for errors: the time
    field refused is ``{field}.capture_time_s`` (``gaze_sample``, ``gaze_samples.samples[k]``,
    ``video_frame``)."""

    sample: GazeSample
    field: str = "gaze_sample"
    origin: Origin = NO_ORIGIN


@dataclass(frozen=True, slots=True, eq=False)
class GazeBlockOp:
    """Gaze samples as arrays of equal length, in time order (one engine call)."""

    t_s: np.ndarray
    gaze_angle_x: np.ndarray
    gaze_angle_y: np.ndarray
    confidence: np.ndarray
    face: np.ndarray
    origin: Origin = NO_ORIGIN

    def __len__(self) -> int:
        return len(self.t_s)

    def columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.t_s, self.gaze_angle_x, self.gaze_angle_y, self.confidence, self.face

    def part(self, a: int, b: int) -> GazeBlockOp:
        """Samples ``a:b`` as a block of their own."""
        return GazeBlockOp(self.t_s[a:b], self.gaze_angle_x[a:b], self.gaze_angle_y[a:b], self.confidence[a:b],
                           self.face[a:b], self.origin)


@dataclass(frozen=True, slots=True)
class UtteranceOp:
    """An utterance. ``p_help`` is its P(help) when it was scored before it reached the
    engine (the server scores on its text threads) by the text model of ``scored_by``;
    the driver scores it itself when it was not, or when ``scored_by`` is not the
    version the session is on when the op is applied (a migration came between)."""

    utterance: Utterance
    source: UtteranceSource = "client"
    p_help: float | None = None
    scored_by: NeedEngine | None = None
    origin: Origin = NO_ORIGIN


@dataclass(frozen=True, slots=True)
class RobotSpeechOp:
    speech: RobotSpeech
    origin: Origin = NO_ORIGIN


@dataclass(frozen=True, slots=True)
class AudioMarkOp:
    """The session's audio has been processed up to ``end_s`` (the end of a chunk), and
    every utterance of it up to ``settled_s`` has been given out (None: not known; a
    resumed session hears its audio again from there)."""

    end_s: float
    origin: Origin = NO_ORIGIN
    settled_s: float | None = None


@dataclass(frozen=True, slots=True)
class MigrateOp:
    """Move the session to ``engine`` at this place in the op stream (:mod:`helpcue.migration`);
    the calibration offsets are the session's own, for a fresh start."""

    engine: NeedEngine
    reason: str
    center_offset_x_rad: float = 0.0
    center_offset_y_rad: float = 0.0
    origin: Origin = NO_ORIGIN


@dataclass(frozen=True, slots=True)
class RejectedOp:
    """An input refused before the engine (perception, limits): reported in its place."""

    error: HelpcueError
    origin: Origin = NO_ORIGIN


@dataclass(frozen=True, slots=True)
class FinishOp:
    """The end of the inputs: advance to the newest input of any stream, ignoring the budget."""

    origin: Origin = NO_ORIGIN


Op = GazeOp | GazeBlockOp | UtteranceOp | RobotSpeechOp | AudioMarkOp | MigrateOp | RejectedOp | FinishOp


# --------------------------------------------------------------------------- outputs


@dataclass(frozen=True, slots=True)
class DueTick:
    """A tick that fell due, the arrival of the input that made it due, and the engine
    (version) the session was on: that version fuses it."""

    tick: Tick
    arrival_s: float
    engine: NeedEngine


@dataclass(frozen=True, slots=True)
class TranscriptEvent:
    """An utterance as the engine took it, with its P(help)."""

    utterance: Utterance
    p_help: float
    source: UtteranceSource = "client"

    @property
    def server_asr(self) -> bool:
        """Heard by the server's speech recogniser."""
        return self.source == "asr"


@dataclass(frozen=True, slots=True)
class WarningEvent:
    """Something the client should know that did not stop the session."""

    kind: WarningKind
    message: str
    time_s: float
    count: int


@dataclass(frozen=True, slots=True)
class RefusedInput:
    """An op's input was refused (``error`` says which field and why)."""

    error: HelpcueError
    input_kind: str
    index: int


@dataclass(frozen=True, slots=True)
class MigratedEvent:
    """The session moved to another version between two ticks (see :mod:`helpcue.migration`).
    ``after_index`` is where a recording places the move: the index of the newest client
    message applied before it (the client's own ``Migrate`` message, when it asked)."""

    from_bundle: str
    from_version: int
    bundle: str
    version: int
    mode: MigrationMode
    boundary_time_s: float
    reason: str
    fusion_rate_hz: float
    window_len: int
    after_index: int = 0


Output = DueTick | TranscriptEvent | WarningEvent | RefusedInput | MigratedEvent
