"""The ONE mapping from helpcue's error tree to gRPC status codes.

=====================  ===================  ==========================================
error                  status code          when
=====================  ===================  ==========================================
InputError (OrderError) INVALID_ARGUMENT    bad client input; the details name the field
LimitError             RESOURCE_EXHAUSTED   a documented limit (sessions, queues, idle)
AccessError            PERMISSION_DENIED    what the call names belongs to another principal
ProtocolError          FAILED_PRECONDITION  a valid message at the wrong moment
BackendError           UNIMPLEMENTED        an input kind this server has no backend for
BundleError            FAILED_PRECONDITION  at run time; at start it fails the start
ParameterError         FAILED_PRECONDITION  as BundleError (a bundle's bad parameter)
DrainingError          UNAVAILABLE          the server is shutting down
anything else          INTERNAL             our bug: logged with its traceback
=====================  ===================  ==========================================

Details are ``"<field>: <message>"`` so the client sees what to fix. Inside a session a
rejected input is reported in-band (``InputRejected`` with the same numeric code) and the
session goes on; only errors that end the session become the call's status.
"""

from __future__ import annotations

import logging
from typing import NoReturn

import grpc

from helpcue.errors import (
    AccessError,
    BackendError,
    BundleError,
    DrainingError,
    HelpcueError,
    InputError,
    LimitError,
    ParameterError,
    ProtocolError,
)

__all__ = ["abort", "code_number", "details_for", "status_for"]

logger = logging.getLogger(__name__)


def status_for(exc: BaseException) -> grpc.StatusCode:
    """The gRPC status code of ``exc`` (see the module table)."""
    if isinstance(exc, InputError):
        return grpc.StatusCode.INVALID_ARGUMENT
    if isinstance(exc, LimitError):
        return grpc.StatusCode.RESOURCE_EXHAUSTED
    if isinstance(exc, ProtocolError):
        return grpc.StatusCode.FAILED_PRECONDITION
    if isinstance(exc, AccessError):
        return grpc.StatusCode.PERMISSION_DENIED
    if isinstance(exc, BackendError):
        return grpc.StatusCode.UNIMPLEMENTED
    if isinstance(exc, DrainingError):
        return grpc.StatusCode.UNAVAILABLE
    if isinstance(exc, (BundleError, ParameterError)):
        return grpc.StatusCode.FAILED_PRECONDITION
    return grpc.StatusCode.INTERNAL


def code_number(code: grpc.StatusCode) -> int:
    """The numeric value of a status code (3 for INVALID_ARGUMENT), for in-band reports."""
    value: int = code.value[0]
    return value


def details_for(exc: BaseException) -> str:
    """What the client reads; an unexpected error is logged here with its traceback."""
    if isinstance(exc, HelpcueError):
        return str(exc)
    logger.error("internal error: %r", exc, exc_info=exc)
    return f"internal error ({type(exc).__name__}); the server log has the details"


async def abort(context: grpc.aio.ServicerContext[object, object], exc: BaseException) -> NoReturn:
    """End the call with the status of ``exc``."""
    await context.abort(status_for(exc), details_for(exc))
    raise AssertionError("unreachable: context.abort raises")  # pragma: no cover
