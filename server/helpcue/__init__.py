"""helpcue: tells a social robot when its user needs help, from eye gaze and speech."""

from __future__ import annotations

from helpcue.errors import (
    BackendError,
    BundleError,
    HelpcueError,
    InputError,
    LimitError,
    OrderError,
    ParameterError,
    ProtocolError,
)
from helpcue.inputs import GazeSample, NeedEstimate, RobotSpeech, Utterance

__version__ = "0.1.0"

__all__ = [
    "BackendError",
    "BundleError",
    "GazeSample",
    "HelpcueError",
    "InputError",
    "LimitError",
    "NeedEstimate",
    "OrderError",
    "ParameterError",
    "ProtocolError",
    "RobotSpeech",
    "Utterance",
    "__version__",
]
