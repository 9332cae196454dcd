"""What a live session produces, before the servicer turns it into proto messages.

Plain frozen dataclasses of engine values: the op-stream driver (:mod:`helpcue.ops`:
transcripts, warnings, migrations), the batch scheduler (estimates, rejections with their
status, on the engine thread) and the perception stage
(:class:`~helpcue.perception.FrameGazeEvent`) make them; :mod:`helpcue.server.transport.servicer`
translates them.
"""

from __future__ import annotations

from dataclasses import dataclass

from helpcue.inputs import NeedEstimate
from helpcue.ops import MigratedEvent, TranscriptEvent, WarningEvent
from helpcue.perception import FrameGazeEvent

__all__ = [
    "EndedEvent",
    "EstimateEvent",
    "Event",
    "FatalEvent",
    "FrameGazeEvent",
    "MigratedEvent",
    "RejectedEvent",
    "TranscriptEvent",
    "WarningEvent",
]


@dataclass(frozen=True, slots=True)
class EstimateEvent:
    estimate: NeedEstimate
    trigger_arrival_s: float  # monotonic arrival of the input that made it due


@dataclass(frozen=True, slots=True)
class RejectedEvent:
    status_code: int
    field: str
    message: str
    input_kind: str
    message_index: int


@dataclass(frozen=True, slots=True)
class EndedEvent:
    reason: str  # "client_end" | "server_draining"


@dataclass(frozen=True, slots=True)
class FatalEvent:
    """The session ends with the status of ``error`` (see :mod:`helpcue.server.status`)."""

    error: BaseException


Event = (
    EstimateEvent
    | TranscriptEvent
    | WarningEvent
    | RejectedEvent
    | FrameGazeEvent
    | MigratedEvent
    | EndedEvent
    | FatalEvent
)
