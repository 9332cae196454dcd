"""The one error hierarchy of helpcue.

Every error helpcue raises on purpose derives from :class:`HelpcueError`; the server
maps the tree to gRPC status codes in one place (:mod:`helpcue.server.status`)::

    HelpcueError
    ├── InputError            bad client input: names the field and what was expected
    │   └── OrderError        an input's originating time goes backwards
    ├── BundleError           a model bundle is missing, corrupt or inconsistent
    ├── ParameterError        an unknown or out-of-range parameter (of a bundle, the
    │                         engine, the server's or a command's configuration)
    ├── ProtocolError         a well-formed input at the wrong moment (e.g. no config first)
    ├── LimitError            an explicit, documented limit was reached
    ├── AccessError           a caller asks for what belongs to another principal
    ├── BackendError          an optional backend (ASR engine, model folder) is unavailable
    └── DrainingError         the server is shutting down: no new sessions or calls

Errors carry a ``field`` (dotted path of the offending input field or parameter, or
``""``) so that the message a client sees says exactly what to fix.
"""

from __future__ import annotations

__all__ = [
    "AccessError",
    "BackendError",
    "BundleError",
    "DrainingError",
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


class ParameterError(HelpcueError, ValueError):
    """A parameter (of a bundle, the engine, a configuration) is unknown, of the wrong
    type or out of range. A bundle whose parameters are bad fails to load with it, as
    with a :class:`BundleError`."""


class ProtocolError(HelpcueError):
    """An input that is valid in itself arrived when the protocol does not allow it."""


class LimitError(HelpcueError):
    """A documented limit (sessions, queue length, message size) was reached."""


class AccessError(HelpcueError):
    """What a call names belongs to another principal (token or client certificate): a
    snapshot issued to another robot."""


class BackendError(HelpcueError):
    """An optional backend is not installed or not configured."""


class DrainingError(HelpcueError):
    """The server is draining (SIGTERM): no new sessions or calls."""
