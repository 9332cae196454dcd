"""Model administration of a running server (``helpcue.v1.ModelAdmin``, token scope ``admin``)::

    from helpcue_client import ConnectOptions, ModelAdminClient

    with ModelAdminClient("127.0.0.1:50051", ConnectOptions(token=ADMIN_TOKEN)) as admin:
        admin.load("default", 2)                 # validate + warm up; serving versions untouched on failure
        admin.set_canary("default", 2, 10.0)     # 10 % of new sessions
        for v in admin.list():
            print(v.bundle_version, v.status, v.active_sessions, v.metrics["heldout.table.fusion.f1"])
        admin.set_default("default", 2)          # promote (ends the canary)
        admin.rollback("default")                # ... or back to the previous default

        # Another bundle for the sessions that name none (the server's default):
        admin.load("lab", 1)
        admin.set_canary("lab", 1, 10.0, server_default=True)
        admin.set_default("lab", 1, server_default=True)
        admin.rollback(server_default=True)      # the server's previous default again
        print(admin.server_default())            # bundle, version, canary, history

A refused call raises :class:`~helpcue_client.errors.RefusedError`, a ``grpc.RpcError``
(FAILED_PRECONDITION for a rejected bundle or a refused change, with the reason in
``.details()``); the other failures, the rest of :mod:`helpcue_client.errors`' tree.
"""

from __future__ import annotations

from types import TracebackType
from typing import Any

import grpc

from helpcue_client.core import ConnectOptions, channel_args
from helpcue_client.errors import mapped_errors
from helpcue_client.proto import model_admin_pb2 as apb
from helpcue_client.proto import model_admin_pb2_grpc as apb_grpc

__all__ = ["ModelAdminClient", "status_name"]


def status_name(status: int) -> str:
    """``"default"``, ``"canary"`` or ``"loaded"`` for a ``VersionStatus`` value."""
    return apb.VersionStatus.Name(status).removeprefix("VERSION_STATUS_").lower()


class ModelAdminClient:
    """A channel to one server's ``ModelAdmin`` service (see module docstring)."""

    def __init__(self, target: str, options: ConnectOptions | None = None, *, timeout_s: float = 300.0) -> None:
        self.target = target
        self.options = options or ConnectOptions()
        self.timeout_s = timeout_s
        creds = self.options.credentials()
        args = channel_args(self.options)
        self.channel = (grpc.secure_channel(target, creds, options=args) if creds is not None
                        else grpc.insecure_channel(target, options=args))
        self.stub = apb_grpc.ModelAdminStub(self.channel)  # type: ignore[no-untyped-call]

    def __enter__(self) -> ModelAdminClient:
        return self

    def __exit__(self, *exc: object | TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        self.channel.close()

    def _call(self, method: str, request: Any) -> Any:
        """One call of the service; a failure raises :mod:`helpcue_client.errors`' tree."""
        with mapped_errors():
            return getattr(self.stub, method)(request, metadata=self.options.metadata(), timeout=self.timeout_s)

    @staticmethod
    def _source(bundle_name: str, bundle_version: int, path: str) -> apb.BundleSource:
        return apb.BundleSource(bundle_name=bundle_name, bundle_version=bundle_version, path=path)

    def list(self, bundle_name: str = "") -> list[apb.VersionInfo]:
        resp: apb.ListResponse = self._call("List", apb.ListRequest(bundle_name=bundle_name))
        return list(resp.versions)

    def server_default(self) -> apb.ServerDefault:
        """What new sessions that name no bundle get: bundle, version, canary, history."""
        resp: apb.ListResponse = self._call("List", apb.ListRequest())
        return resp.server_default

    def load(self, bundle_name: str = "", bundle_version: int = 0, *, path: str = "") -> apb.LoadResponse:
        """Load a version from the server's repository (version 0: the highest there), or
        the bundle folder ``path`` on the server's machine."""
        resp: apb.LoadResponse = self._call("Load",
            apb.LoadRequest(source=self._source(bundle_name, bundle_version, path)))
        return resp

    def validate(self, bundle_name: str = "", bundle_version: int = 0, *, path: str = "") -> apb.ValidateResponse:
        resp: apb.ValidateResponse = self._call("Validate",
            apb.ValidateRequest(source=self._source(bundle_name, bundle_version, path)))
        return resp

    def set_default(self, bundle_name: str, bundle_version: int, *,
                    server_default: bool = False) -> apb.SetDefaultResponse:
        """Make ``bundle_version`` the bundle's default; with ``server_default`` also what
        sessions that name no bundle get."""
        resp: apb.SetDefaultResponse = self._call("SetDefault",
            apb.SetDefaultRequest(bundle_name=bundle_name, bundle_version=bundle_version,
                                  server_default=server_default))
        return resp

    def unload(self, bundle_name: str, bundle_version: int, *, force: bool = False) -> apb.UnloadResponse:
        resp: apb.UnloadResponse = self._call("Unload",
            apb.UnloadRequest(bundle_name=bundle_name, bundle_version=bundle_version, force=force))
        return resp

    def rollback(self, bundle_name: str = "", *, server_default: bool = False) -> apb.RollbackResponse:
        """The bundle's previous default again; with ``server_default``, the server's."""
        resp: apb.RollbackResponse = self._call("Rollback",
            apb.RollbackRequest(bundle_name=bundle_name, server_default=server_default))
        return resp

    def set_canary(self, bundle_name: str, bundle_version: int, percent: float, *,
                   server_default: bool = False) -> apb.SetCanaryResponse:
        """Route ``percent`` % of new sessions asking for the default to ``bundle_version``
        (0 % ends the canary); with ``server_default``, ``percent`` % of the new sessions
        that name no bundle to this version of any bundle."""
        resp: apb.SetCanaryResponse = self._call("SetCanary",
            apb.SetCanaryRequest(bundle_name=bundle_name, bundle_version=bundle_version, canary_percent=percent,
                                 server_default=server_default))
        return resp
