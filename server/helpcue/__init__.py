"""helpcue: tells a social robot when its user needs help, from eye gaze and speech."""

from __future__ import annotations

# Before anything imports numpy: every numeric library runs one thread per call, so no
# result depends on the CPUs the process may use (see helpcue.threads).
from helpcue.threads import pin_numeric_threads

pin_numeric_threads()

from helpcue.errors import (  # noqa: E402
    BackendError,
    BundleError,
    HelpcueError,
    InputError,
    LimitError,
    OrderError,
    ParameterError,
    ProtocolError,
)
from helpcue.inputs import GazeSample  # noqa: E402, NeedEstimate, RobotSpeech, Utterance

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
