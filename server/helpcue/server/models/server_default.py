"""The server's default: what a new session whose config names no bundle gets.

:class:`~helpcue.server.models.registry.ModelRegistry` keeps, besides each bundle's default
version, history and canary, one track for the server as a whole:

* the **server's default bundle** (``default_bundle``; at start the first of
  ``--bundles``), served at that bundle's default version, so a new version of it that
  becomes the bundle's default serves those sessions too;
* ``set_default(..., server_default=True)`` makes any loaded version of any bundle the
  server's default (e.g. ``lab`` version 1 while ``default`` version 1 served): the
  previous (bundle, version) goes on the **server history**;
* ``rollback(..., server_default=True)`` makes the last of that history the server's
  default again (that bundle's default version included);
* a **server canary**: a candidate (bundle, version) of any bundle and a share of those
  sessions, by the bundle canaries' bucket rule. One canary reaches them at a time: it is
  refused while the server's default bundle has a canary of its own, and the other way
  round; a promotion or rollback of the server's default ends it.

:class:`ServerDefaultTrack` holds that track, its state and its rules; the registry holds
one (:attr:`ModelRegistry.server <helpcue.server.models.registry.ModelRegistry.server>`) and
calls it. What the track needs of the registry's per-bundle tracks is
:class:`BundleTracks`, handed to it when it is made: each bundle's default and canary,
whether a version is loaded, the rollback's step on a bundle's own track, and writing the
serving state.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

from helpcue.errors import ProtocolError
from helpcue.server.observability.metrics import Metrics

__all__ = ["BundleTracks", "Canary", "Key", "ServerDefaultTrack"]

logger = logging.getLogger(__name__)

Key = tuple[str, int]


@dataclass(frozen=True, slots=True)
class Canary:
    """A candidate version and the share of new sessions it gets (``basis_points`` =
    percent * 100). ``bundle`` is the candidate's bundle: for a bundle's own canary, that
    bundle; for the server canary, any bundle."""

    version: int
    basis_points: int
    bundle: str = ""

    @property
    def percent(self) -> float:
        return self.basis_points / 100.0


class BundleTracks(Protocol):
    """What :class:`ServerDefaultTrack` uses of the registry's per-bundle tracks."""

    @property
    def defaults(self) -> Mapping[str, int]:
        """Each bundle's default version."""

    @property
    def canaries(self) -> Mapping[str, Canary]:
        """Each bundle's own canary."""

    def check_loaded(self, name: str, version: int) -> None:
        """Raise :class:`~helpcue.errors.ProtocolError` unless ``name`` ``version`` is loaded."""

    def return_to(self, name: str, version: int) -> None:
        """Make ``version`` the default of ``name`` again, as a rollback of the server's default does."""

    def persist(self) -> None:
        """Write the serving state, if it is kept."""


class ServerDefaultTrack:
    """The server's default bundle, its history and the server canary (module docstring)."""

    def __init__(self, bundles: BundleTracks, default_bundle: str, metrics: Metrics | None = None) -> None:
        self._bundles = bundles
        #: The server's default bundle; ``bundles.defaults[default_bundle]`` is its version.
        self.default_bundle = default_bundle
        #: Earlier server defaults (bundle, version), oldest first.
        self.history: list[Key] = []
        self.canary: Canary | None = None
        self._metrics = metrics

    def current(self) -> Key:
        """What a new session that names no bundle gets (the server canary aside)."""
        return self.default_bundle, self._bundles.defaults[self.default_bundle]

    def canary_percent(self, key: Key) -> float:
        """The share of sessions naming no bundle that ``key`` gets as the server canary (or 0)."""
        sc = self.canary
        return sc.percent if sc is not None and (sc.bundle, sc.version) == key else 0.0

    def attach_metrics(self, metrics: Metrics) -> None:
        self._metrics = metrics
        self._update_metrics()

    def restore(self, default_bundle: str, history: list[Key]) -> None:
        """The default bundle and history of a serving state (the canary is set apart)."""
        self.default_bundle = default_bundle
        self.history = list(history)

    def promote(self, name: str, version: int, before: Key) -> None:
        """``name`` (at its default, ``version``) is the server's default bundle now, and
        ``before`` was the server's default: the server canary ends, and ``before`` goes on
        the history when it differs."""
        self.end_canary()
        if before != (name, version):
            self.history.append(before)
        self.default_bundle = name

    def rollback(self) -> tuple[Key, Key]:
        """The last of the history becomes the server's default again (that bundle's default
        version included); the server canary ends. Returns (from, to)."""
        if not self.history:
            raise ProtocolError("the server has no earlier default to roll back to", field="server_default")
        to_name, to_version = self.history[-1]
        self._bundles.check_loaded(to_name, to_version)
        current = self.current()
        self.history.pop()
        self.end_canary()
        self._bundles.return_to(to_name, to_version)
        self.default_bundle = to_name
        self._update_metrics()
        self._bundles.persist()
        logger.info("server default rolled back", extra={"from": f"{current[0]}:{current[1]}",
                                                         "bundle": to_name, "bundle_version": to_version})
        return current, (to_name, to_version)

    def set_canary(self, name: str, version: int, percent: float) -> None:
        """Route ``percent`` % of the new sessions that name no bundle to ``name`` at
        ``version`` (0: end the server canary)."""
        old = self.canary
        if percent == 0.0:
            self.end_canary()
            self._bundles.persist()
            return
        self._bundles.check_loaded(name, version)
        if (name, version) == self.current():
            raise ProtocolError(f"bundle {name!r} version {version} is the server's default already",
                                field="bundle_version")
        own = self._bundles.canaries.get(self.default_bundle)
        if own is not None:
            raise ProtocolError(f"the server's default bundle {self.default_bundle!r} has a canary of its own "
                                f"(version {own.version}, {own.percent:g} %): end it first", field="server_default")
        self._set_canary(Canary(version, round(percent * 100), name))
        self._bundles.persist()
        logger.info("server canary set", extra={"bundle": name, "bundle_version": version, "percent": percent,
                                                "replaces": None if old is None else f"{old.bundle}:{old.version}"})

    def end_canary(self) -> None:
        self._set_canary(None)

    def end_canary_if_default(self) -> None:
        """After a bundle's default changed: a server canary that is now the server's
        default itself ends (and the metrics follow)."""
        sc = self.canary
        self._set_canary(None if sc is not None and (sc.bundle, sc.version) == self.current() else sc)

    def forget(self, key: Key) -> None:
        """``key`` is unloaded: a server canary of it ends, and the history loses it (a
        rollback cannot go back to a version that is gone)."""
        sc = self.canary
        if sc is not None and (sc.bundle, sc.version) == key:
            self.end_canary()
        self.history = [k for k in self.history if k != key]

    def _set_canary(self, canary: Canary | None) -> None:
        self.canary = canary
        self._update_metrics()

    def _update_metrics(self) -> None:
        if self._metrics is None:
            return
        self._metrics.server_default.clear()
        self._metrics.server_default.labels(*map(str, self.current())).set(1)
        self._metrics.server_canary_percent.clear()
        if self.canary is not None:
            sc = self.canary
            self._metrics.server_canary_percent.labels(sc.bundle, str(sc.version)).set(sc.percent)
