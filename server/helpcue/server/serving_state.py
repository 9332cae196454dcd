"""The model registry's serving state on disk, so that a restart keeps it.

With ``--state-file PATH`` the registry writes, after every change (load, unload, new
default, rollback, canary), one JSON document::

    {"format": 1,
     "bundles": {"lab": {"loaded": [{"version": 1, "path": "/srv/models/lab/1"}, ...],
                         "default": 2, "history": [1],
                         "canary": {"version": 3, "percent": 10.0}}}}

It is written to a temporary file and renamed into place, so a crash leaves the old or
the new state, never half of one. At start the server loads ``--bundles`` as usual, then
every version the file lists (from its recorded folder), then sets the recorded defaults,
histories and canaries. A file that cannot be read, or a version that no longer loads, stops
the start with an error naming the file and the version: the server does not quietly serve
another version than the one promoted. Remove or edit the file to start without it.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from helpcue.errors import BundleError, ParameterError

if TYPE_CHECKING:
    from helpcue.server.registry import ModelRegistry

__all__ = ["FORMAT", "BundleState", "read_state", "restore", "snapshot", "write_state"]

FORMAT = 1
FIELD = "state_file"


@dataclass(frozen=True, slots=True)
class BundleState:
    """One bundle's recorded state: loaded (version, folder), default, history, canary."""

    loaded: tuple[tuple[int, Path], ...]
    default: int
    history: tuple[int, ...]
    canary: tuple[int, float] | None


def snapshot(registry: ModelRegistry) -> dict[str, Any]:
    """The registry's serving state as the JSON document described above."""
    bundles: dict[str, Any] = {}
    for name in sorted({n for n, _ in registry.versions}):
        canary = registry.canaries.get(name)
        bundles[name] = {
            "loaded": [{"version": v, "path": str(registry.versions[(name, v)].path.resolve())}
                       for v in registry.versions_of(name)],
            "default": registry.defaults[name],
            "history": list(registry.history.get(name, [])),
            "canary": None if canary is None else {"version": canary.version, "percent": canary.percent},
        }
    return {"format": FORMAT, "bundles": bundles}


def write_state(path: Path, registry: ModelRegistry) -> None:
    """Write :func:`snapshot` to ``path`` atomically (temporary file, fsync, rename)."""
    data = json.dumps(snapshot(registry), indent=2, sort_keys=True) + "\n"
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


def read_state(path: Path) -> dict[str, BundleState]:
    """The bundles recorded in ``path``; a ParameterError naming what is wrong with it."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _bad(path, f"cannot read it ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(doc.get("bundles"), dict):
        raise _bad(path, f"expected {{'format': {FORMAT}, 'bundles': {{...}}}}")
    out: dict[str, BundleState] = {}
    for name, entry in doc["bundles"].items():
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
            pct = canary.get("percent") if isinstance(canary, dict) else None
            if isinstance(pct, bool) or not isinstance(pct, (int, float)) or not (0.0 < pct <= 100.0) \
                    or not math.isfinite(pct):
                raise _bad(path, f"{where}.canary: expected {{'version': N, 'percent': (0, 100]}}")
            can = (_version(canary.get("version"), path, f"{where}.canary.version"), float(pct))
        if can is not None and can[0] == default:
            raise _bad(path, f"{where}.canary: version {default} is the default already")
        for v, what in [(default, "default"), *((h, "history") for h in hist),
                        *(((can[0], "canary"),) if can else ())]:
            if v not in versions:
                raise _bad(path, f"{where}.{what}: version {v} is not among the loaded {sorted(versions)}")
        out[name] = BundleState(tuple(loaded), default, hist, can)
    return out


def restore(registry: ModelRegistry, path: Path) -> None:
    """Load the versions ``path`` records and set its defaults, histories and canaries (blocking)."""
    from helpcue.server.validation import load_version

    states = read_state(path)
    for name, state in states.items():
        for version, folder in state.loaded:
            if (name, version) in registry.versions:
                continue
            try:
                registry.publish(load_version(folder, name=name, version=version))
            except BundleError as exc:
                raise BundleError(f"serving state {path}: cannot restore {name!r} version {version} from "
                                  f"{folder}: {exc}; fix it, or remove the file to start from --bundles",
                                  field=FIELD) from exc
    for name, state in states.items():
        registry.defaults[name] = state.default
        registry.history[name] = list(state.history)
        if state.canary is not None:
            registry.set_canary(name, state.canary[0], state.canary[1])
