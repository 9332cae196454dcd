"""Watching a session from outside: what a live session or a scored recording tells an observer.

A :class:`SessionObserver` is given to the server's session registry
(:class:`helpcue.server.sessions.registry.SessionRegistry`) or to the batch scorer
(:func:`helpcue.scoring.runner.score_input`). For each session it is asked once for a
:class:`SessionWatch` (``None``: not watched, and nothing more is done for that session);
the watch then receives what the session's pipeline produced, as it produced it:

* ``gaze``: every gaze sample handed to the engine (sent by the client, or measured on a frame);
* ``frame``: a video frame that went through the vision stage, with what the stage saw
  (:class:`~helpcue.vision.pipeline.FrameGaze`: mesh, iris, gaze vector);
* ``estimates``: need estimates, as sent to the client (live) or as scored (offline);
* ``center``: the Gaze Analyzer's Center calibration offset (``GazeAnalyzer.offset_x`` /
  ``offset_y``) as of an originating time;
* ``utterance``: a transcript and its P(help), ``source`` ``asr`` (recognised by the
  server), ``client`` (sent as text) or ``transcript`` (a transcript file);
* ``robot_speech``: the robot spoke;
* ``close``: the session is over (or detached; a resume asks for a new watch).

Rules for implementations: a watch never changes what the session computes; its methods
return nothing, must not raise, and must not block, since they are called on the server's
event loop and in its perception threads (a watch hands the work to its own thread or
process and drops what it cannot keep up with). Times are originating times in seconds;
images are not modified by the caller after the call.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from helpcue.inputs import GazeSample, NeedEstimate, RobotSpeech, Utterance

if TYPE_CHECKING:
    from helpcue.engine import NeedEngine
    from helpcue.vision.pipeline import FrameGaze

__all__ = ["SessionInfo", "SessionObserver", "SessionWatch"]


@dataclass(frozen=True, kw_only=True, slots=True)
class SessionInfo:
    """What a watcher knows about a session when it starts: its id, the bundle version it
    runs on, the decision threshold, and the gaze layout (where the robot is, in gaze
    angles, and the size of the Center ellipse, radians)."""

    session_id: str
    bundle: str
    bundle_version: int
    threshold: float
    fusion_rate_hz: float
    robot_x_rad: float
    robot_y_rad: float
    center_radius_x_rad: float
    center_radius_y_rad: float
    #: ``live`` for a server session, else the kind of scored input (``mcap``, ``video``, ...).
    source: str = "live"

    @classmethod
    def of(cls, session_id: str, engine: NeedEngine, source: str = "live") -> SessionInfo:
        ga = engine.params.gaze_analyzer
        return cls(session_id=session_id, bundle=engine.name, bundle_version=engine.version,
                   threshold=engine.params.fusion.threshold, fusion_rate_hz=engine.params.fusion.rate_hz,
                   robot_x_rad=ga.robot_x_rad, robot_y_rad=ga.robot_y_rad,
                   center_radius_x_rad=ga.center_radius_x_rad, center_radius_y_rad=ga.center_radius_y_rad,
                   source=source)


class SessionWatch(Protocol):
    """One watched session (see the module docstring for the rules)."""

    def gaze(self, sample: GazeSample) -> None: ...

    def frame(self, image_bgr: np.ndarray, jpeg: bytes | None, gaze: FrameGaze) -> None:
        """A frame (BGR uint8) and what vision saw on it; ``jpeg``: the frame's own JPEG bytes, if it came so."""

    def estimates(self, estimates: Sequence[NeedEstimate]) -> None: ...

    def center(self, t_s: float, offset_x_rad: float, offset_y_rad: float) -> None: ...

    def utterance(self, utterance: Utterance, p_help: float, source: str) -> None: ...

    def robot_speech(self, speech: RobotSpeech) -> None: ...

    def close(self) -> None: ...


class SessionObserver(Protocol):
    """Decides which sessions are watched, and watches them."""

    def watch(self, info: SessionInfo) -> SessionWatch | None: ...
