"""The model registry's serving state on disk, so that a restart keeps it.

With ``--state-file PATH`` the registry writes, after every change (load, unload, new
default, rollback, canary), one JSON document::

    {"format": 2,
     "bundles": {"default": {"loaded": [{"version": 1, "path": "/srv/models/default/1"}],
                             "default": 1, "history": [], "canary": null},
                 "lab": {"loaded": [{"version": 1, "path": "/srv/models/lab/1"}, ...],
                         "default": 2, "history": [1],
                         "canary": {"version": 3, "percent": 10.0}}},
     "server": {"default_bundle": "lab",
                "history": [{"bundle": "default", "version": 1}],
                "canary": null}}

``server`` is the server's default (:mod:`helpcue.server.models.server_default`): its bundle,
its history and the server canary (``{"bundle": ..., "version": ..., "percent": ...}``).
A file of format 1 (no ``server`` part, written before the server's default could change)
is read too: the server's default bundle is then the first of ``--bundles``.

It is written to a temporary file and renamed into place, so a crash leaves the old or
the new state, never half of one. At start the server loads ``--bundles`` as usual, then
(:meth:`helpcue.server.models.registry.ModelRegistry.restore`) every version the file lists (from
its recorded folder), then sets the recorded defaults, histories and canaries. A file that
cannot be read, or a version that no longer loads, stops the start with an error naming the
file and the version: the server does not quietly serve another version than the one
promoted. Remove or edit the file to start without it.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from helpcue.errors import ParameterError

__all__ = ["FIELD", "FORMAT", "BundleState", "ServerState", "ServingState", "document", "read_state", "write_state"]

FORMAT = 2
#: Formats this version reads.
READABLE_FORMATS = (1, 2)
FIELD = "state_file"


@dataclass(frozen=True, slots=True)
class BundleState:
    """One bundle's recorded state: loaded (version, folder), default, history, canary."""

    loaded: tuple[tuple[int, Path], ...]
    default: int
    history: tuple[int, ...]
    canary: tuple[int, float] | None


@dataclass(frozen=True, slots=True)
class ServerState:
    """The server's default bundle, its history (bundle, version) and its canary
    (bundle, version, percent)."""

    default_bundle: str
    history: tuple[tuple[str, int], ...]
    canary: tuple[str, int, float] | None


@dataclass(frozen=True, slots=True)
class ServingState:
    """A state file's content (``server`` is None for format 1)."""

    bundles: dict[str, BundleState]
    server: ServerState | None


def document(state: ServingState) -> dict[str, Any]:
    """``state`` as the JSON document described above."""
    bundles: dict[str, Any] = {}
    for name, b in sorted(state.bundles.items()):
        bundles[name] = {
            "loaded": [{"version": v, "path": str(path)} for v, path in b.loaded],
            "default": b.default,
            "history": list(b.history),
            "canary": None if b.canary is None else {"version": b.canary[0], "percent": b.canary[1]},
        }
    out: dict[str, Any] = {"format": FORMAT, "bundles": bundles}
    if state.server is not None:
        sc = state.server.canary
        out["server"] = {
            "default_bundle": state.server.default_bundle,
            "history": [{"bundle": b, "version": v} for b, v in state.server.history],
            "canary": None if sc is None else {"bundle": sc[0], "version": sc[1], "percent": sc[2]},
        }
    return out


def write_state(path: Path, state: ServingState) -> None:
    """Write :func:`document` of ``state`` to ``path`` atomically (temporary file, fsync, rename)."""
    data = json.dumps(document(state), indent=2, sort_keys=True) + "\n"
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)


def _bad(path: Path, what: str) -> ParameterError:
    return ParameterError(f"serving state {path}: {what}; fix or remove the file to start from --bundles",
                          field=FIELD)


def _version(value: object, path: Path, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise _bad(path, f"{where}: expected a positive version, got {value!r}")
    return value


def _percent(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not (0.0 < value <= 100.0):
        return None
    return float(value)


def read_state(path: Path) -> ServingState:
    """What ``path`` records; a ParameterError naming what is wrong with it."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _bad(path, f"cannot read it ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") not in READABLE_FORMATS or not isinstance(doc.get("bundles"),
                                                                                                 dict):
        raise _bad(path, f"expected {{'format': {FORMAT} (or 1), 'bundles': {{...}}}}")
    bundles = _read_bundles(path, doc["bundles"])
    server = _read_server(path, doc.get("server"), bundles) if doc["format"] >= 2 else None
    return ServingState(bundles, server)


def _read_bundles(path: Path, entries: dict[str, Any]) -> dict[str, BundleState]:
    out: dict[str, BundleState] = {}
    for name, entry in entries.items():
        where = f"bundles.{name}"
        if not isinstance(entry, dict) or not isinstance(entry.get("loaded"), list) or not entry["loaded"]:
            raise _bad(path, f"{where}.loaded: expected a non-empty list")
        loaded = []
        for k, item in enumerate(entry["loaded"]):
            if not isinstance(item, dict) or not isinstance(item.get("path"), str):
                raise _bad(path, f"{where}.loaded[{k}]: expected {{'version': N, 'path': DIR}}")
            loaded.append((_version(item.get("version"), path, f"{where}.loaded[{k}].version"), Path(item["path"])))
        versions = {v for v, _ in loaded}
        default = _version(entry.get("default"), path, f"{where}.default")
        history = entry.get("history", [])
        if not isinstance(history, list):
            raise _bad(path, f"{where}.history: expected a list")
        hist = tuple(_version(v, path, f"{where}.history") for v in history)
        canary = entry.get("canary")
        can: tuple[int, float] | None = None
        if canary is not None:
            pct = _percent(canary.get("percent") if isinstance(canary, dict) else None)
            if pct is None:
                raise _bad(path, f"{where}.canary: expected {{'version': N, 'percent': (0, 100]}}")
            can = (_version(canary.get("version"), path, f"{where}.canary.version"), pct)
        if can is not None and can[0] == default:
            raise _bad(path, f"{where}.canary: version {default} is the default already")
        for v, what in [(default, "default"), *((h, "history") for h in hist),
                        *(((can[0], "canary"),) if can else ())]:
            if v not in versions:
                raise _bad(path, f"{where}.{what}: version {v} is not among the loaded {sorted(versions)}")
        out[name] = BundleState(tuple(loaded), default, hist, can)
    return out


def _read_server(path: Path, entry: object, bundles: dict[str, BundleState]) -> ServerState:
    def loaded(name: object, version: object, where: str) -> tuple[str, int]:
        v = _version(version, path, f"{where}.version")
        if not isinstance(name, str) or name not in bundles:
            raise _bad(path, f"{where}.bundle: expected one of the bundles {sorted(bundles)}, got {name!r}")
        if v not in {lv for lv, _ in bundles[name].loaded}:
            raise _bad(path, f"{where}: {name!r} version {v} is not among the loaded")
        return name, v

    if not isinstance(entry, dict):
        raise _bad(path, "server: expected {'default_bundle': NAME, 'history': [...], 'canary': ...}")
    name = entry.get("default_bundle")
    if not isinstance(name, str) or name not in bundles:
        raise _bad(path, f"server.default_bundle: expected one of the bundles {sorted(bundles)}, got {name!r}")
    history = entry.get("history", [])
    if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
        raise _bad(path, "server.history: expected a list of {'bundle': NAME, 'version': N}")
    hist = tuple(loaded(h.get("bundle"), h.get("version"), f"server.history[{k}]") for k, h in enumerate(history))
    canary = entry.get("canary")
    can: tuple[str, int, float] | None = None
    if canary is not None:
        pct = _percent(canary.get("percent") if isinstance(canary, dict) else None)
        if pct is None or not isinstance(canary, dict):
            raise _bad(path, "server.canary: expected {'bundle': NAME, 'version': N, 'percent': (0, 100]}")
        can = (*loaded(canary.get("bundle"), canary.get("version"), "server.canary"), pct)
        if can[:2] == (name, bundles[name].default):
            raise _bad(path, f"server.canary: {name!r} version {can[1]} is the server's default already")
        if bundles[name].canary is not None:
            raise _bad(path, f"server.canary: the default bundle {name!r} has a canary of its own")
    return ServerState(name, hist, can)
