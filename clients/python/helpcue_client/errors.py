"""The errors the helpcue client raises: one tree, as httpx's ``_exceptions.py``::

    ClientError                      every error the client raises on purpose
    └── CallError                    a call ended with a gRPC status (CANCELLED, DEADLINE_EXCEEDED:
        │                            this class itself)
        ├── RefusedError             the server refused: bad input, a limit, protocol misuse,
        │                            no backend, no or a wrong token (.field, .detail)
        ├── ServerError              the server failed: its INTERNAL (a bug, logged there),
        │                            UNKNOWN, DATA_LOSS
        └── BrokenStreamError        the connection or the server went away (UNAVAILABLE, or
            │                        grpc's own INTERNAL for a write on a dropped connection);
            │                        from session_with_resume once it cannot resume (no
            │                        SessionStarted yet, no attempt left)
            └── ResumeTimeoutError   a resumed stream got no SessionStarted in time; it was
                                     cancelled, not ended (also a TimeoutError)

A :class:`CallError` is also a :class:`grpc.RpcError` and a :class:`grpc.Call` (a call that
is over), so code that catches ``grpc.RpcError`` and reads ``.code()`` and ``.details()``
keeps working; the error grpc raised is its ``__cause__``. ``.field`` and ``.detail`` split
the server's details, which read ``"<field>: <message>"`` (``helpcue.server.status``):
``config.session_id`` and ``expected 1-128 characters of [A-Za-z0-9._:-]``; ``field`` is
``""`` when the details name none.

:func:`mapped_errors` is the one place grpc's errors become these: both clients perform
their calls inside it, and it raises the most specific class ``from`` grpc's error.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import grpc

__all__ = [
    "BrokenStreamError",
    "CallError",
    "ClientError",
    "RefusedError",
    "ResumeTimeoutError",
    "ServerError",
    "call_error",
    "is_broken_stream",
    "mapped_errors",
    "status_of",
]

#: The details of the INTERNAL status grpc gives a call when one of its writes fails
#: because the stream is already closing (a dropped connection): the real status,
#: UNAVAILABLE, is overwritten (grpc/grpc#36066). It is made on the client's side, never
#: sent by a server.
LOCAL_WRITE_FAILURE = "Internal error from Core"

#: Status codes of a stream that broke (the server went away): worth resuming.
RETRYABLE = (grpc.StatusCode.UNAVAILABLE,)

#: The codes of a server that failed rather than refused.
_SERVER_FAILURES = (grpc.StatusCode.INTERNAL, grpc.StatusCode.UNKNOWN, grpc.StatusCode.DATA_LOSS)
#: The codes that are no refusal: the caller's or the client's own end of the call.
_NOT_REFUSALS = (grpc.StatusCode.OK, grpc.StatusCode.CANCELLED, grpc.StatusCode.DEADLINE_EXCEEDED)

#: A field path as the server writes it: ``config.session_id``, ``gaze_samples.samples[2].capture_time_s``.
_FIELD = re.compile(r"([A-Za-z_]\w*(?:\[\d+\])?(?:\.[A-Za-z_]\w*(?:\[\d+\])?)*): (.*)", re.DOTALL)

#: A finished call's trailing metadata, as grpc gives it (values may be bytes).
_Trailing = tuple[tuple[str, str | bytes], ...]


def is_broken_stream(code: grpc.StatusCode | None, details: str | None) -> bool:
    """Whether a call that ended with ``code`` / ``details`` broke (worth resuming), rather
    than being refused by the server."""
    return code in RETRYABLE or (code == grpc.StatusCode.INTERNAL and details == LOCAL_WRITE_FAILURE)


def status_of(exc: BaseException) -> tuple[grpc.StatusCode | None, str | None]:
    """The status code and details of a failed call, blocking or asyncio; (None, None) for
    an error that is not a call's."""
    if isinstance(exc, grpc.Call | grpc.aio.AioRpcError):
        return exc.code(), exc.details()
    return None, None


def split_details(details: str) -> tuple[str, str]:
    """``(field, detail)`` of a server's ``"<field>: <message>"`` details; ``("", details)``
    when they name no field."""
    match = _FIELD.fullmatch(details)
    return (match[1], match[2]) if match else ("", details)


class ClientError(Exception):
    """Base of every error the helpcue client raises on purpose (module docstring)."""


class CallError(ClientError, grpc.RpcError, grpc.Call):
    """A call ended with a gRPC status: ``.code()``, ``.details()`` (as on a grpc call),
    ``.field`` and ``.detail`` (the details split at the field the server names)."""

    def __init__(self, code: grpc.StatusCode, details: str, *, trailing_metadata: _Trailing = ()) -> None:
        super().__init__(f"{code.name}: {details}")
        self._code = code
        self._details = details
        self._trailing = trailing_metadata
        #: The field the server names (a dotted path in the request), or "".
        self.field, self.detail = split_details(details)

    # grpc.Call: a call that is over.
    def code(self) -> grpc.StatusCode:
        return self._code

    def details(self) -> str:
        return self._details

    def initial_metadata(self) -> _Trailing:
        return ()

    def trailing_metadata(self) -> _Trailing:  # type: ignore[override]  # grpc.RpcError's and grpc.Call's differ
        return self._trailing

    def is_active(self) -> bool:
        return False

    def time_remaining(self) -> float:
        return 0.0

    def cancel(self) -> bool:
        return False

    def add_callback(self, callback: Callable[[], Any]) -> bool:
        return False


class RefusedError(CallError):
    """The server refused the call: INVALID_ARGUMENT (bad input: ``.field`` names it),
    RESOURCE_EXHAUSTED (a limit), FAILED_PRECONDITION (protocol misuse, a bundle or
    change refused), UNIMPLEMENTED (no backend), UNAUTHENTICATED, PERMISSION_DENIED, ...
    Retrying it unchanged gets the same answer."""


class ServerError(CallError):
    """The server failed (its INTERNAL: a bug, logged there with its traceback; UNKNOWN;
    DATA_LOSS): report it."""


class BrokenStreamError(CallError):
    """The connection or the server went away (UNAVAILABLE, a server draining, or grpc's
    own INTERNAL for a write on a dropped connection). ``session_with_resume`` resumes such
    a stream; it raises this once it cannot (no ``SessionStarted`` yet, no attempt left)."""


class ResumeTimeoutError(BrokenStreamError, TimeoutError):
    """A resumed stream got no ``SessionStarted`` within its bound; it was cancelled (not
    ended: no ``End`` was sent), so the session stays resumable for the server's idle
    timeout. ``.code()`` is CANCELLED, the call's own end."""

    def __init__(self, session_id: str, timeout_s: float) -> None:
        super().__init__(grpc.StatusCode.CANCELLED,
                         f"session {session_id!r}: no SessionStarted within {timeout_s:g} s of reconnecting; "
                         "the stream was cancelled, not ended")
        self.session_id = session_id
        self.timeout_s = timeout_s

    def __str__(self) -> str:
        return self.details()


def call_error(exc: BaseException) -> CallError:
    """The most specific :class:`CallError` for grpc's error ``exc`` (a blocking call's
    or a ``grpc.aio`` one); ``exc`` itself when it is one already."""
    if isinstance(exc, CallError):
        return exc
    code, details = status_of(exc)
    code = code or grpc.StatusCode.UNKNOWN
    details = details if details is not None else str(exc)
    trailing = exc.trailing_metadata() if isinstance(exc, grpc.Call | grpc.aio.AioRpcError) else None
    kind: type[CallError] = CallError
    if is_broken_stream(code, details):
        kind = BrokenStreamError
    elif code in _SERVER_FAILURES:
        kind = ServerError
    elif code not in _NOT_REFUSALS:
        kind = RefusedError
    return kind(code, details, trailing_metadata=tuple(trailing or ()))


@contextmanager
def mapped_errors() -> Iterator[None]:
    """Performs a call: grpc's errors leave it as :class:`CallError` (raised ``from``
    grpc's), the same for both clients."""
    try:
        yield
    except CallError:
        raise
    except grpc.RpcError as exc:
        raise call_error(exc) from exc
