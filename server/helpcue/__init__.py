"""helpcue: tells a social robot when its user needs help, from eye gaze and speech.

The public names: the engine (:class:`NeedEngine`, loaded on first use: importing
``helpcue`` stays cheap), its inputs and outputs (:mod:`helpcue.inputs`) and the error
tree (:mod:`helpcue.errors`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

# Before anything imports numpy: every numeric library runs one thread per call, so no
# result depends on the CPUs the process may use (see helpcue.threads).
from helpcue.threads import pin_numeric_threads

pin_numeric_threads()

from helpcue.errors import (  # noqa: E402
    BackendError,
    BundleError,
    DrainingError,
    HelpcueError,
    InputError,
    LimitError,
    OrderError,
    ParameterError,
    ProtocolError,
)
from helpcue.inputs import GazeSample, NeedEstimate, RobotSpeech, Utterance  # noqa: E402

if TYPE_CHECKING:
    from helpcue.engine import NeedEngine

__version__ = "0.1.0"

__all__ = [
    "BackendError",
    "BundleError",
    "DrainingError",
    "GazeSample",
    "HelpcueError",
    "InputError",
    "LimitError",
    "NeedEngine",
    "NeedEstimate",
    "OrderError",
    "ParameterError",
    "ProtocolError",
    "RobotSpeech",
    "Utterance",
    "__version__",
]


def __getattr__(name: str) -> object:
    """``helpcue.NeedEngine``, imported when first asked for (it brings numpy and the models' code)."""
    if name == "NeedEngine":
        from helpcue.engine import NeedEngine

        return NeedEngine
    raise AttributeError(f"module 'helpcue' has no attribute {name!r}")
