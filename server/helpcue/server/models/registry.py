"""The model registry of a running server: loaded bundle versions keyed by (bundle, version).

The repository on disk is ``models/<bundle>/<version>/`` (integer versions, each a folder
with its ``manifest.json``; see :mod:`helpcue.bundle`). The registry holds the versions a
server has *loaded*, and per bundle:

* the **default** version: what a new session that asks for the bundle without a version
  gets (at start: the highest version loaded of it);
* the **history** of earlier defaults, for :meth:`ModelRegistry.rollback`;
* an optional **canary**: a candidate version and a share of new sessions. The
  assignment is deterministic: a new session of id ``S`` (the server picks a random id
  when the client sends none) goes to the candidate when
  ``int.from_bytes(sha256(S)[:8], "big") % 10000 < round(percent * 100)``
  (:func:`canary_bucket`); the same id always lands on the same side.

And for the server as a whole — what a new session whose config names no bundle gets —
the server's default bundle (any loaded bundle, changed at run time), its history and a
server canary across bundles: :mod:`helpcue.server.models.server_default`.

Loading (:meth:`ModelRegistry.load`) runs :func:`~helpcue.server.models.validation.load_version`
in the registry's own worker thread, one load at a time, never on the event loop and
never on the engine thread; only a version that passed every check is published (one
dict assignment on the event loop), so a failed load leaves the serving versions as they
were. Everything else here is bookkeeping on the event loop. With a state file
(``ServerConfig.state_file``, :mod:`helpcue.server.models.serving_state`) every change is
written to disk and restored at the next start. Sessions are not the
registry's business: they hold their engine object (pinned), and
:mod:`helpcue.server.transport.admin` asks the session registry who uses what.

Why this file is long: the per-bundle tracks (defaults, histories, canaries) and the loads
they follow work on the same maps of loaded versions. The server-wide track is an object
of its own (helpcue.server.models.server_default) and the state file a module of its own
(helpcue.server.models.serving_state).
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from helpcue.bundle import check_bundle_name, resolve_bundle
from helpcue.engine import NeedEngine
from helpcue.errors import BundleError, InputError, ParameterError, ProtocolError
from helpcue.server.config import ServerConfig
from helpcue.server.models import serving_state
from helpcue.server.models.server_default import Canary, Key, ServerDefaultTrack
from helpcue.server.models.serving_state import BundleState, ServerState, ServingState
from helpcue.server.models.validation import LoadedVersion, load_version, source_folder
from helpcue.server.observability.metrics import Metrics

__all__ = ["ASSIGNMENT_RULE", "Canary", "ModelRegistry", "VersionStats", "canary_bucket"]

logger = logging.getLogger(__name__)

ASSIGNMENT_RULE = "int.from_bytes(sha256(session_id)[:8], 'big') % 10000 < round(canary_percent * 100)"


def canary_bucket(session_id: str) -> int:
    """The session's bucket in 0..9999 (see the module docstring)."""
    return int.from_bytes(hashlib.sha256(session_id.encode()).digest()[:8], "big") % 10000


@dataclass(slots=True)
class VersionStats:
    """New sessions put on a version since it was loaded, by how; estimates sent."""

    sessions: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    estimates: int = 0


class ModelRegistry:
    """Loaded versions, defaults, history and canaries (see module docstring)."""

    def __init__(self, *, models_dir: Path | None, default_bundle: str, metrics: Metrics | None = None) -> None:
        self.models_dir = models_dir
        self.metrics = metrics
        self.engines: dict[Key, NeedEngine] = {}
        self.versions: dict[Key, LoadedVersion] = {}
        self.stats: dict[Key, VersionStats] = {}
        self.defaults: dict[str, int] = {}
        self.history: dict[str, list[int]] = defaultdict(list)
        self.canaries: dict[str, Canary] = {}
        #: The server's default bundle, its history and the server canary; it reads and
        #: changes the bundles' tracks through this registry's public methods.
        self.server = ServerDefaultTrack(self, default_bundle, metrics)
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="helpcue-models")
        self._lock = asyncio.Lock()
        #: Where the serving state is kept across restarts (None: in memory only).
        self.state_file: Path | None = None

    @property
    def default_bundle(self) -> str:
        """The server's default bundle (:attr:`server`'s)."""
        return self.server.default_bundle

    @classmethod
    def from_config(cls, config: ServerConfig) -> ModelRegistry:
        """Load every bundle of ``config.bundles`` (blocking; a failure raises BundleError)."""
        names = [ServerConfig.bundle_spec(spec) for spec in config.bundles]
        reg = cls(models_dir=config.models_dir, default_bundle=names[0][0])
        for name, version in names:
            path = resolve_bundle(name, version, models_dir=config.models_dir, field="bundles")
            reg.publish(load_version(path, name=name, version=version))
        for (name, version) in reg.engines:
            reg.defaults[name] = max(version, reg.defaults.get(name, 0))
        if config.state_file is not None:
            if config.state_file.exists():
                reg.restore(config.state_file)
            reg.state_file = config.state_file
            reg.persist()
        return reg

    def persist(self) -> None:
        """Write the serving state to :attr:`state_file` (if any); a failure is logged, not raised:
        the change it records has been made in memory already."""
        if self.state_file is None:
            return
        try:
            serving_state.write_state(self.state_file, self.serving_state())
        except OSError as exc:
            logger.error("serving state not written", extra={"path": str(self.state_file), "error": str(exc)})

    def serving_state(self) -> ServingState:
        """What :attr:`state_file` keeps (:mod:`helpcue.server.models.serving_state`)."""
        bundles = {}
        for name in sorted({n for n, _ in self.versions}):
            canary = self.canaries.get(name)
            bundles[name] = BundleState(
                loaded=tuple((v, self.versions[(name, v)].path.resolve()) for v in self.versions_of(name)),
                default=self.defaults[name], history=tuple(self.history.get(name, [])),
                canary=None if canary is None else (canary.version, canary.percent))
        sc = self.server.canary
        return ServingState(bundles, ServerState(self.default_bundle, tuple(self.server.history),
                                                 None if sc is None else (sc.bundle, sc.version, sc.percent)))

    def restore(self, path: Path) -> None:
        """Load the versions the state file ``path`` records and set its defaults, histories
        and canaries (blocking), through the registry's own setters."""
        recorded = serving_state.read_state(path)
        for name, state in recorded.bundles.items():
            for version, folder in state.loaded:
                if (name, version) in self.versions:
                    continue
                try:
                    self.publish(load_version(folder, name=name, version=version))
                except (BundleError, ParameterError) as exc:
                    raise BundleError(f"serving state {path}: cannot restore {name!r} version {version} from "
                                      f"{folder}: {exc}; fix it, or remove the file to start from --bundles",
                                      field=serving_state.FIELD) from exc
        self.set_tracks(recorded)

    def set_tracks(self, state: ServingState) -> None:
        """Set the defaults, histories and canaries (the bundles' and the server's) to those
        ``state`` records; the versions it names are loaded. Canaries it does not record end."""
        for name, b in state.bundles.items():
            self._set_default(name, b.default)
            self.history[name] = list(b.history)
        if state.server is not None:
            self.server.restore(state.server.default_bundle, list(state.server.history))
        self.server.end_canary()
        for name in list(self.canaries):
            self.set_canary(name, 0, 0.0)
        for name, b in state.bundles.items():
            if b.canary is not None:
                self.set_canary(name, b.canary[0], b.canary[1])
        if state.server is not None and state.server.canary is not None:
            sc = state.server.canary
            self.set_canary(sc[0], sc[1], sc[2], server_default=True)

    def attach_metrics(self, metrics: Metrics) -> None:
        self.metrics = metrics
        for name, version in self.engines:
            metrics.bundle_info.labels(name, str(version)).set(1)
        for name, version in self.defaults.items():
            metrics.default_version.labels(name).set(version)
        for name, canary in self.canaries.items():
            metrics.canary_percent.labels(name, str(canary.version)).set(canary.percent)
        self.server.attach_metrics(metrics)

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)

    # ------------------------------------------------------------ loading
    async def validate(self, name: str, version: int, path: str) -> LoadedVersion:
        """Every check of a load, in the registry's thread; nothing is published."""
        folder, want_name, want_version = source_folder(name, version, path, models_dir=self.models_dir)
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.pool, lambda: load_version(folder, name=want_name, version=want_version))

    async def load(self, name: str, version: int, path: str) -> tuple[LoadedVersion, bool]:
        """Load, validate, warm up and publish a version; returns it and whether it was
        loaded already (same files: nothing changes). A failure raises BundleError."""
        async with self._lock:
            loaded = await self.validate(name, version, path)
            key = (loaded.engine.name, loaded.engine.version)
            old = self.versions.get(key)
            if old is not None:
                if old.files_sha256 == loaded.files_sha256:
                    return old, True
                raise BundleError(
                    f"bundle {key[0]!r} version {key[1]} is loaded already with other files (from {old.path}); "
                    "versions are immutable: build a new version", field="manifest.version")
            self.publish(loaded)
            if key[0] not in self.defaults:
                self._set_default(key[0], key[1])
            self.persist()
            logger.info("bundle loaded", extra={"bundle": key[0], "bundle_version": key[1],
                                                "load_s": round(loaded.load_time_s, 3),
                                                "warm_s": round(loaded.warm_time_s, 3)})
            return loaded, False

    def publish(self, loaded: LoadedVersion) -> None:
        key = (loaded.engine.name, loaded.engine.version)
        self.versions[key] = loaded
        self.stats[key] = VersionStats()
        self.engines[key] = loaded.engine
        if self.metrics is not None:
            self.metrics.bundle_info.labels(key[0], str(key[1])).set(1)

    # ------------------------------------------------------------ lookups
    def versions_of(self, name: str) -> list[int]:
        return sorted(v for n, v in self.engines if n == name)

    def resolve(self, name: str, version: int, field: str) -> NeedEngine:
        """The loaded engine of ``name`` (empty: the server's default bundle) at ``version``
        (0: the bundle's default version); InputError naming ``field`` otherwise."""
        name = check_bundle_name(name, field=f"{field}bundle_name") if name else self.default_bundle
        versions = self.versions_of(name)
        if not versions:
            loaded = ", ".join(f"{n}:{v}" for n, v in sorted(self.engines))
            raise InputError(f"bundle {name!r} is not loaded here (loaded: {loaded})", field=f"{field}bundle_name")
        if version == 0:
            version = self.defaults[name]
        if version not in versions:
            raise InputError(f"bundle {name!r} version {version} is not loaded here (loaded: {versions})",
                             field=f"{field}bundle_version")
        return self.engines[(name, version)]

    def assign(self, name: str, version: int, session_id: str, field: str) -> tuple[NeedEngine, str]:
        """The engine a NEW session gets, and how: ``explicit`` (it named a version),
        ``canary`` (its bucket is under the canary share) or ``default``."""
        if version:
            return self.resolve(name, version, field), "explicit"
        server = self.server.canary
        if not name and server is not None and canary_bucket(session_id) < server.basis_points:
            return self.engines[(server.bundle, server.version)], "canary"
        engine = self.resolve(name, 0, field)
        canary = self.canaries.get(engine.name)
        if canary is not None and canary_bucket(session_id) < canary.basis_points:
            return self.engines[(engine.name, canary.version)], "canary"
        return engine, "default"

    def count_session(self, engine: NeedEngine, assignment: str) -> None:
        """A session was opened on (or migrated to) ``engine``."""
        stats = self.stats.get((engine.name, engine.version))
        if stats is not None:
            stats.sessions[assignment] += 1
        if self.metrics is not None:
            self.metrics.version_sessions.labels(engine.name, str(engine.version), assignment).inc()

    def count_estimate(self, name: str, version: int) -> None:
        stats = self.stats.get((name, version))
        if stats is not None:
            stats.estimates += 1
        if self.metrics is not None:
            self.metrics.child("version_estimates", name, str(version)).inc()

    def status(self, key: Key) -> str:
        if self.defaults.get(key[0]) == key[1]:
            return "default"
        canary = self.canaries.get(key[0])
        return "canary" if canary is not None and canary.version == key[1] else "loaded"

    # ------------------------------------------------------------ changes
    def check_loaded(self, name: str, version: int) -> None:
        """ProtocolError unless ``name`` ``version`` is loaded."""
        if (name, version) not in self.engines:
            raise ProtocolError(f"bundle {name!r} version {version} is not loaded (loaded: "
                                f"{self.versions_of(name)}); load it first", field="bundle_version")

    def _set_default(self, name: str, version: int) -> None:
        self.defaults[name] = version
        if self.metrics is not None:
            self.metrics.default_version.labels(name).set(version)

    def return_to(self, name: str, version: int) -> None:
        """Make ``version`` the default of ``name`` again, as a rollback of the server's
        default does: the bundle's history loses ``version`` when it was its last entry, else
        gains the current default."""
        if self.defaults[name] == version:
            return
        history = self.history[name]
        if history and history[-1] == version:
            history.pop()
        else:
            history.append(self.defaults[name])
        self._set_default(name, version)

    def set_default(self, name: str, version: int, *, server_default: bool = False) -> int:
        """Make ``version`` the default of ``name`` (ends its canary); with ``server_default``
        also the server's default (the server history gets the previous one; any server
        canary ends). Returns the bundle's previous default version."""
        name = name or self.default_bundle
        self.check_loaded(name, version)
        before = self.server.current()
        previous = self.defaults[name]
        if previous != version:
            self.history[name].append(previous)
            self._set_default(name, version)
        canary = self.canaries.get(name)
        if canary is not None and canary.version == version:
            self.set_canary(name, version, 0.0)
        if server_default:
            self.server.promote(name, version, before)
        self.server.end_canary_if_default()
        self.persist()
        logger.info("default version set", extra={"bundle": name, "bundle_version": version, "previous": previous,
                                                   "server_default": f"{self.default_bundle}:"
                                                                     f"{self.defaults[self.default_bundle]}"})
        return previous

    def rollback(self, name: str, *, server_default: bool = False) -> tuple[Key, Key]:
        """The previous default of ``name`` becomes its default again (its canary ends); with
        ``server_default``, the server's previous default (bundle, version) becomes the
        server's default again (the server canary ends). Returns (from, to)."""
        if server_default:
            return self.server.rollback()
        name = name or self.default_bundle
        if name not in self.defaults:
            raise ProtocolError(f"bundle {name!r} is not loaded", field="bundle_name")
        history = self.history[name]
        if not history:
            hint = ""
            if name == self.default_bundle and self.server.history:
                was = self.server.history[-1]
                hint = (f" (the server's default was {was[0]!r} version {was[1]} before: roll back the server's "
                        "default with server_default, --server-default of helpcue models)")
            raise ProtocolError(f"bundle {name!r} has no earlier default to roll back to{hint}", field="bundle_name")
        to = history[-1]
        self.check_loaded(name, to)
        history.pop()
        current = self.defaults[name]
        self._set_default(name, to)
        if name in self.canaries:
            self.set_canary(name, 0, 0.0)
        self.server.end_canary_if_default()
        self.persist()
        logger.info("rolled back", extra={"bundle": name, "from_version": current, "bundle_version": to})
        return (name, current), (name, to)

    def set_canary(self, name: str, version: int, percent: float, *, server_default: bool = False) -> None:
        """Route ``percent`` % of new default sessions of ``name`` to ``version`` (0: stop);
        with ``server_default``, ``percent`` % of the new sessions that name no bundle to
        ``name`` at ``version`` (any bundle)."""
        name = name or self.default_bundle
        if not (0.0 <= percent <= 100.0):
            raise InputError(f"expected a percentage in [0, 100], got {percent!r}", field="canary_percent")
        if server_default:
            self.server.set_canary(name, version, percent)
            return
        if percent > 0.0 and name == self.default_bundle and self.server.canary is not None:
            sc = self.server.canary
            raise ProtocolError(f"a server-wide canary ({sc.bundle!r} version {sc.version}, {sc.percent:g} %) "
                                f"reaches the sessions of the server's default bundle {name!r}: end it first",
                                field="bundle_name")
        old = self.canaries.pop(name, None)
        if old is not None and self.metrics is not None:
            self.metrics.canary_percent.labels(name, str(old.version)).set(0)
        if percent == 0.0:
            self.persist()
            return
        self.check_loaded(name, version)
        if self.defaults.get(name) == version:
            if old is not None:
                self.canaries[name] = old
            hint = ""
            if name != self.default_bundle:
                db, dv = self.server.current()
                hint = (f"; to canary it against the server's default ({db!r} version {dv}) for the sessions "
                        "that name no bundle, set server_default (--server-default of helpcue models)")
            raise ProtocolError(f"version {version} is the default of {name!r} already{hint}",
                                field="bundle_version")
        self.canaries[name] = Canary(version, round(percent * 100), name)
        if self.metrics is not None:
            self.metrics.canary_percent.labels(name, str(version)).set(percent)
        self.persist()
        logger.info("canary set", extra={"bundle": name, "bundle_version": version, "percent": percent})

    def check_removable(self, name: str, version: int) -> None:
        """ProtocolError unless ``version`` may be unloaded (sessions aside): it is loaded,
        and it is not the default — except as the last version of a bundle other than the
        server's default bundle, which then goes away altogether."""
        self.check_loaded(name, version)
        last = self.versions_of(name) == [version] and name != self.default_bundle
        if self.defaults.get(name) == version and not last:
            raise ProtocolError(f"version {version} is the default of {name!r}: set another default (or roll "
                                "back) first", field="bundle_version")

    def remove(self, name: str, version: int) -> None:
        """Drop a version from the registry (the caller checked its sessions)."""
        name = name or self.default_bundle
        self.check_removable(name, version)
        canary = self.canaries.get(name)
        if canary is not None and canary.version == version:
            self.set_canary(name, 0, 0.0)
        # A rollback cannot go back to a version that is gone (nor a restart restore it).
        self.server.forget((name, version))
        if name in self.history:
            self.history[name] = [v for v in self.history[name] if v != version]
        del self.engines[(name, version)]
        del self.versions[(name, version)]
        del self.stats[(name, version)]
        if not self.versions_of(name):
            self.defaults.pop(name, None)
            self.history.pop(name, None)
            if self.metrics is not None:
                self.metrics.default_version.remove(name)
        if self.metrics is not None:
            self.metrics.bundle_info.remove(name, str(version))
        self.persist()
        logger.info("bundle unloaded", extra={"bundle": name, "bundle_version": version})
