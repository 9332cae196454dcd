"""The one error hierarchy of helpcue.

Every error helpcue raises on purpose derives from :class:`HelpcueError`; the server
maps the tree to gRPC status codes in one place (``helpcue.status``)::

    HelpcueError
    ├── InputError            bad client input: names the field and what was expected
    │   └── OrderError        an input's originating time goes backwards
    ├── BundleError           a model bundle is missing, corrupt or inconsistent
    │   └── ParameterError    an unknown or out-of-range bundle/engine parameter
    ├── ProtocolError         a well-formed input at the wrong moment (e.g. no config first)
    ├── LimitError            an explicit, documented limit was reached
    └── BackendError          an optional backend (ASR engine, model folder) is unavailable

Errors carry a ``field`` (dotted path of the offending input field or parameter, or
``""``) so that the message a client sees says exactly what to fix.
"""

from __future__ import annotations

__all__ = [
    "BackendError",
    "BundleError",
    "HelpcueError",
    "InputError",
    "LimitError",
    "OrderError",
    "ParameterError",
    "ProtocolError",
]


class HelpcueError(Exception):
    """Base of every error helpcue raises on purpose."""

    def __init__(self, message: str, *, field: str = "") -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.detail = message


class InputError(HelpcueError, ValueError):
    """Client input is malformed: wrong type, NaN, out of range, empty."""


class OrderError(InputError):
    """An input's originating time is earlier than one already accepted on its stream."""


class BundleError(HelpcueError):
    """A model bundle cannot be loaded: missing file, checksum mismatch, bad shapes."""


class ParameterError(BundleError, ValueError):
    """An engine or bundle parameter is unknown, of the wrong type or out of range."""


class ProtocolError(HelpcueError):
    """An input that is valid in itself arrived when the protocol does not allow it."""


class LimitError(HelpcueError):
    """A documented limit (sessions, queue length, message size) was reached."""


class BackendError(HelpcueError):
    """An optional backend is not installed or not configured."""
