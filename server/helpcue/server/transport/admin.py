"""``helpcue.v1.ModelAdmin``: the model registry over gRPC (token scope ``admin``).

Translation only: the rules live in :class:`~helpcue.server.models.registry.ModelRegistry`
(loading, defaults, history, canaries) and in the session registry (who runs what);
errors map to statuses through :mod:`helpcue.server.status` (a rejected bundle is a
:class:`~helpcue.errors.BundleError`, FAILED_PRECONDITION with the problem in the
details; a refused change — unloading a version in use, rolling back with no history —
is a :class:`~helpcue.errors.ProtocolError`, FAILED_PRECONDITION too). Every call checks
its bundle name against :data:`helpcue.bundle.BUNDLE_NAME_RULE` first (INVALID_ARGUMENT
naming ``bundle_name`` or ``source.bundle_name``); any other exception is our bug and ends
the call with INTERNAL (logged with its traceback, counted in ``helpcue_errors_total``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, NoReturn

import grpc

from helpcue.bundle import check_bundle_name
from helpcue.errors import BundleError, ParameterError, ProtocolError
from helpcue.ops import MigrateOp, Origin
from helpcue.proto import model_admin_pb2 as apb
from helpcue.proto import model_admin_pb2_grpc as apb_grpc
from helpcue.server.models.registry import ASSIGNMENT_RULE, ModelRegistry
from helpcue.server.models.validation import Check
from helpcue.server.observability.metrics import Metrics
from helpcue.server.sessions.queues import Item
from helpcue.server.sessions.registry import SessionRegistry
from helpcue.server.status import abort, status_for

__all__ = ["ModelAdminServicer", "flat_metrics"]

logger = logging.getLogger(__name__)

if TYPE_CHECKING:
    Context = grpc.aio.ServicerContext[Any, Any]
else:
    Context = grpc.aio.ServicerContext

#: Most metrics a VersionInfo carries (the manifest's text report alone has hundreds).
MAX_METRICS = 400
_STATUS = {"default": apb.VERSION_STATUS_DEFAULT, "canary": apb.VERSION_STATUS_CANARY,
           "loaded": apb.VERSION_STATUS_LOADED}


#: Sections of a manifest's ``metrics`` listed first, so that the cap never drops them.
FIRST_METRICS = ("headline", "scenarios")


def flat_metrics(metrics: Any, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of a manifest's ``metrics`` (lists and strings skipped), dotted keys;
    at the top, :data:`FIRST_METRICS` first, then the rest in the manifest's order."""
    out: dict[str, float] = {}
    if not isinstance(metrics, Mapping):
        return out
    items = list(metrics.items())
    if not prefix:
        items.sort(key=lambda kv: FIRST_METRICS.index(kv[0]) if kv[0] in FIRST_METRICS else len(FIRST_METRICS))
    for key, value in items:
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flat_metrics(value, name + "."))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[name] = float(value)
        if len(out) >= MAX_METRICS:
            break
    return dict(list(out.items())[:MAX_METRICS])


def _checks(checks: tuple[Check, ...]) -> list[apb.ValidationCheck]:
    return [apb.ValidationCheck(name=c.name, detail=c.detail) for c in checks]


class ModelAdminServicer(apb_grpc.ModelAdminServicer):
    def __init__(self, models: ModelRegistry, sessions: SessionRegistry, metrics: Metrics) -> None:
        self.models = models
        self.sessions = sessions
        self.metrics = metrics

    async def _fail(self, context: Context, exc: BaseException) -> NoReturn:
        """End the call with the status of ``exc`` (INTERNAL for anything outside the
        error tree) and count it."""
        self.metrics.errors.labels(status_for(exc).name).inc()
        await abort(context, exc)

    def _name(self, name: str) -> str:
        """A request's ``bundle_name`` (empty: the server's default bundle), checked."""
        return check_bundle_name(name) if name else self.models.default_bundle

    def info(self, key: tuple[str, int]) -> apb.VersionInfo:
        loaded = self.models.versions[key]
        stats = self.models.stats[key]
        engine = loaded.engine
        active, resumable = self.sessions.version_counts().get(key, (0, 0))
        canary = self.models.canaries.get(key[0])
        params = engine.params
        return apb.VersionInfo(
            bundle_name=key[0], bundle_version=key[1], status=_STATUS[self.models.status(key)],
            path=str(loaded.path), files_sha256=loaded.files_sha256, active_sessions=active,
            resumable_sessions=resumable, sessions_default=stats.sessions.get("default", 0),
            sessions_canary=stats.sessions.get("canary", 0), sessions_explicit=stats.sessions.get("explicit", 0),
            sessions_migrated=stats.sessions.get("migrated", 0), estimates=stats.estimates,
            canary_percent=canary.percent if canary is not None and canary.version == key[1] else 0.0,
            metrics=flat_metrics(engine.ref.manifest.get("metrics")), fusion_rate_hz=params.fusion.rate_hz,
            window_len=params.fusion.window_len, text_model_kind=engine.text.kind, threshold=params.fusion.threshold,
            load_time_s=loaded.load_time_s, warm_time_s=loaded.warm_time_s,
            loaded_at_unix_s=loaded.loaded_at_unix_s, server_default=self.models.server.current() == key,
            server_canary_percent=self.models.server.canary_percent(key),
        )

    def server_default(self) -> apb.ServerDefault:
        """What new sessions that name no bundle get, the server canary and the history."""
        name, version = self.models.server.current()
        sc = self.models.server.canary
        return apb.ServerDefault(
            bundle_name=name, bundle_version=version,
            canary=None if sc is None else apb.BundleVersion(bundle_name=sc.bundle, bundle_version=sc.version),
            canary_percent=0.0 if sc is None else sc.percent,
            history=[apb.BundleVersion(bundle_name=b, bundle_version=v) for b, v in self.models.server.history])

    async def List(self, request: apb.ListRequest, context: Context) -> apb.ListResponse:  # noqa: N802
        try:
            if request.bundle_name:
                check_bundle_name(request.bundle_name)
            keys = sorted(k for k in self.models.versions
                          if not request.bundle_name or k[0] == request.bundle_name)
            versions = [self.info(k) for k in keys]
        except Exception as exc:
            await self._fail(context, exc)
        return apb.ListResponse(versions=versions, server_default_bundle=self.models.default_bundle,
                                server_default=self.server_default())

    async def Load(self, request: apb.LoadRequest, context: Context) -> apb.LoadResponse:  # noqa: N802
        src = request.source
        try:
            loaded, already = await self.models.load(src.bundle_name, src.bundle_version, src.path)
        except Exception as exc:
            logger.warning("load refused: %s", exc)
            await self._fail(context, exc)
        key = (loaded.engine.name, loaded.engine.version)
        return apb.LoadResponse(version=self.info(key), checks=_checks(loaded.checks), already_loaded=already)

    async def Validate(self, request: apb.ValidateRequest, context: Context) -> apb.ValidateResponse:  # noqa: N802
        src = request.source
        try:
            loaded = await self.models.validate(src.bundle_name, src.bundle_version, src.path)
        except (BundleError, ParameterError) as exc:
            return apb.ValidateResponse(valid=False, bundle_name=src.bundle_name, bundle_version=src.bundle_version,
                                        problem=str(exc))
        except Exception as exc:
            await self._fail(context, exc)
        return apb.ValidateResponse(valid=True, bundle_name=loaded.engine.name, bundle_version=loaded.engine.version,
                                    checks=_checks(loaded.checks))

    async def SetDefault(  # noqa: N802
        self, request: apb.SetDefaultRequest, context: Context
    ) -> apb.SetDefaultResponse:
        try:
            name = self._name(request.bundle_name)
            before = self.models.server.current()
            previous = self.models.set_default(name, request.bundle_version, server_default=request.server_default)
        except Exception as exc:
            await self._fail(context, exc)
        return apb.SetDefaultResponse(
            previous_version=previous, version=self.info((name, request.bundle_version)),
            previous_server_default=apb.BundleVersion(bundle_name=before[0], bundle_version=before[1]),
            server_default=self.server_default())

    async def Unload(self, request: apb.UnloadRequest, context: Context) -> apb.UnloadResponse:  # noqa: N802
        version = request.bundle_version
        try:
            name = self._name(request.bundle_name)
            key = (name, version)
            self.models.check_removable(name, version)
            engine = self.models.engines[key]
            active, resumable = self.sessions.version_counts().get(key, (0, 0))
            if (active or resumable) and not request.force:
                raise ProtocolError(
                    f"bundle {name!r} version {version} is used by {active + resumable} session(s) ({active} "
                    f"attached, {resumable} resumable); let them end, or unload with force to migrate them to "
                    "the default version", field="bundle_version")
            target = self.models.resolve(name, 0, "")
            if target is engine and (active or resumable):
                raise ProtocolError(f"version {version} is the last of {name!r}: its sessions have no version to "
                                    "migrate to", field="bundle_version")
            self.models.remove(name, version)
        except Exception as exc:
            await self._fail(context, exc)
        moved = self.sessions.sessions_on(engine)
        for live in moved:
            if live.closed:
                continue
            opts = live.options
            now = time.monotonic()
            # Through the session's input queue: the move lands between two inputs, where a
            # recording of the session places it; it does not wait for a slow client's room.
            await live.queue.put(Item("migrate", MigrateOp(
                target, f"version {version} was unloaded", opts.center_offset_x_rad, opts.center_offset_y_rad,
                Origin(now, 0, "migrate")), now, 0), wait_for_room=False)
        self.sessions.update_version_gauges()
        return apb.UnloadResponse(sessions_migrated=len(moved))

    async def Rollback(self, request: apb.RollbackRequest, context: Context) -> apb.RollbackResponse:  # noqa: N802
        try:
            name = self._name(request.bundle_name)
            (from_name, from_version), (to_name, to_version) = self.models.rollback(
                name, server_default=request.server_default)
        except Exception as exc:
            await self._fail(context, exc)
        return apb.RollbackResponse(from_version=from_version, to_version=to_version, from_bundle_name=from_name,
                                    to_bundle_name=to_name)

    async def SetCanary(  # noqa: N802
        self, request: apb.SetCanaryRequest, context: Context
    ) -> apb.SetCanaryResponse:
        try:
            self.models.set_canary(self._name(request.bundle_name), request.bundle_version, request.canary_percent,
                                   server_default=request.server_default)
        except Exception as exc:
            await self._fail(context, exc)
        return apb.SetCanaryResponse(assignment_rule=ASSIGNMENT_RULE)
