"""Python client of the helpcue gRPC server (``helpcue.v1``); needs only grpcio and protobuf.

* :class:`Client` (blocking) and :class:`AsyncClient` (asyncio): sessions, scoring,
  session state; ``session_with_resume`` (on both) reconnects and resumes (a resumed
  stream the server does not start in time: :class:`ResumeTimeoutError`).
* :mod:`helpcue_client.errors`: what a failed call raises, one tree (:class:`ClientError`,
  :class:`CallError`: :class:`RefusedError`, :class:`ServerError`, :class:`BrokenStreamError`);
  each is also a ``grpc.RpcError``.
* :mod:`helpcue_client.transport`: the seam the clients call through;
  :mod:`helpcue_client.mock`: an in-memory one, to run a client with no server.
* :class:`ModelAdminClient`: the server's model registry (load, validate, canary,
  promote, roll back, unload; needs an ``admin`` token).
* :mod:`helpcue_client.messages`: builders for the client messages, real-time pacing.
* :mod:`helpcue_client.sources`: inputs from OpenFace CSVs, WAV files, video files.
* ``helpcue-client stream``: the command line (:mod:`helpcue_client.cli`).
"""

from __future__ import annotations

from helpcue_client import messages
from helpcue_client.admin import ModelAdminClient
from helpcue_client.aio import AsyncClient
from helpcue_client.client import Client, ConnectOptions
from helpcue_client.errors import (
    BrokenStreamError,
    CallError,
    ClientError,
    RefusedError,
    ResumeTimeoutError,
    ServerError,
)
from helpcue_client.proto import helpcue_pb2 as pb

__all__ = ["AsyncClient", "BrokenStreamError", "CallError", "Client", "ClientError", "ConnectOptions",
           "ModelAdminClient", "RefusedError", "ResumeTimeoutError", "ServerError", "messages", "pb"]
__version__ = "0.1.0"
