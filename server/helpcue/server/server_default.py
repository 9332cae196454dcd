"""The server's default: what a new session whose config names no bundle gets.

:class:`~helpcue.server.registry.ModelRegistry` keeps, besides each bundle's default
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

This mixin holds the rules of that track; the registry holds the state and calls them.
What the rules need of the registry they are mixed into is :class:`ServerDefaultHost`, the
self-type of each rule (a protocol, checked by mypy where the registry calls them; nothing
of it exists on the registry at run time).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

from helpcue.errors import ProtocolError
from helpcue.server.metrics import Metrics

__all__ = ["Canary", "Key", "ServerDefaultHost", "ServerDefaultRules"]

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


class ServerDefaultHost(Protocol):
    """What :class:`ServerDefaultRules` use of the registry they are mixed into (their
    ``self``): its state, three of its methods, and the rules that the rules call."""

    #: The server's default bundle; ``defaults[default_bundle]`` is its version.
    default_bundle: str
    #: Each bundle's default version.
    defaults: dict[str, int]
    #: Each bundle's earlier defaults, oldest first.
    history: dict[str, list[int]]
    #: Each bundle's own canary.
    canaries: dict[str, Canary]
    #: Earlier server defaults (bundle, version), oldest first.
    server_history: list[Key]
    server_canary: Canary | None
    metrics: Metrics | None

    def _need_loaded(self, name: str, version: int) -> None:
        """Raise :class:`~helpcue.errors.ProtocolError` unless ``name`` ``version`` is loaded."""

    def _set_default(self, name: str, version: int) -> None:
        """Make ``version`` the default of ``name`` (the metrics follow)."""

    def persist(self) -> None:
        """Write the serving state, if it is kept."""

    def server_default(self) -> Key: ...

    def _set_server_canary(self, canary: Canary | None) -> None: ...

    def _server_metrics(self) -> None: ...


class ServerDefaultRules:
    """The server-default rules of :class:`~helpcue.server.registry.ModelRegistry`
    (``self`` is a :class:`ServerDefaultHost`)."""

    def server_default(self: ServerDefaultHost) -> Key:
        """What a new session that names no bundle gets (the server canary aside)."""
        return self.default_bundle, self.defaults[self.default_bundle]

    def server_canary_percent(self: ServerDefaultHost, key: Key) -> float:
        """The share of sessions naming no bundle that ``key`` gets as the server canary (or 0)."""
        sc = self.server_canary
        return sc.percent if sc is not None and (sc.bundle, sc.version) == key else 0.0

    def _rollback_server(self: ServerDefaultHost) -> tuple[Key, Key]:
        if not self.server_history:
            raise ProtocolError("the server has no earlier default to roll back to", field="server_default")
        to_name, to_version = self.server_history[-1]
        self._need_loaded(to_name, to_version)
        current = self.server_default()
        self.server_history.pop()
        self._set_server_canary(None)
        if self.defaults[to_name] != to_version:
            history = self.history[to_name]
            if history and history[-1] == to_version:
                history.pop()
            else:
                history.append(self.defaults[to_name])
            self._set_default(to_name, to_version)
        self.default_bundle = to_name
        self._server_metrics()
        self.persist()
        logger.info("server default rolled back", extra={"from": f"{current[0]}:{current[1]}",
                                                         "bundle": to_name, "bundle_version": to_version})
        return current, (to_name, to_version)

    def _server_canary(self: ServerDefaultHost, name: str, version: int, percent: float) -> None:
        old = self.server_canary
        if percent == 0.0:
            self._set_server_canary(None)
            self.persist()
            return
        self._need_loaded(name, version)
        if (name, version) == self.server_default():
            raise ProtocolError(f"bundle {name!r} version {version} is the server's default already",
                                field="bundle_version")
        own = self.canaries.get(self.default_bundle)
        if own is not None:
            raise ProtocolError(f"the server's default bundle {self.default_bundle!r} has a canary of its own "
                                f"(version {own.version}, {own.percent:g} %): end it first", field="server_default")
        self._set_server_canary(Canary(version, round(percent * 100), name))
        self.persist()
        logger.info("server canary set", extra={"bundle": name, "bundle_version": version, "percent": percent,
                                                "replaces": None if old is None else f"{old.bundle}:{old.version}"})

    def _end_server_canary_if_default(self: ServerDefaultHost) -> None:
        """After a bundle's default changed: a server canary that is now the server's
        default itself ends (and the metrics follow)."""
        sc = self.server_canary
        self._set_server_canary(None if sc is not None and (sc.bundle, sc.version) == self.server_default() else sc)

    def _set_server_canary(self: ServerDefaultHost, canary: Canary | None) -> None:
        self.server_canary = canary
        self._server_metrics()

    def _server_metrics(self: ServerDefaultHost) -> None:
        if self.metrics is None:
            return
        self.metrics.server_default.clear()
        self.metrics.server_default.labels(*map(str, self.server_default())).set(1)
        self.metrics.server_canary_percent.clear()
        if self.server_canary is not None:
            sc = self.server_canary
            self.metrics.server_canary_percent.labels(sc.bundle, str(sc.version)).set(sc.percent)
