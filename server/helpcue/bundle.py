"""Model bundles: the text model, the fusion forest and the engine parameters they were
trained with, versioned together under ``models/<bundle>/<version>/``.

A bundle folder holds ONNX files and ``manifest.json``::

    {
      "format": 1,
      "name": "default", "version": 1,
      "files": {"text.onnx": "<sha256>", "fusion.onnx": "<sha256>", ...},
      "components": {
        "text":   {"kind": "naive_bayes" | "minilm", "files": {...}, "options": {...}, "neutral_p": ...},
        "fusion": {"file": "fusion.onnx", "target": "binary" | "levels", "classes": [...]},
        "vocabulary": {"entries": ["brick", "wheel", ...], "source": "..."}    # optional
      },
      "engine":   {"gaze_analyzer": {...}, "gaze_models": {...}, "language": {...}, "fusion": {...}},
      "training": {...},   # seeds, data hashes, how it was made
      "metrics":  {...}    # the evaluation report at build time
    }

:func:`read_manifest` checks the structure and every file's sha256; a mismatch, a
missing file or an unknown parameter is a :class:`BundleError` naming what is wrong.
The task vocabulary (:mod:`helpcue.vocabulary`) is checked by the same rules and bounds
as every vocabulary (at most :data:`~helpcue.vocabulary.MAX_BUNDLE_ENTRIES` entries); a
bundle without one has an empty vocabulary.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from helpcue.errors import BundleError, InputError, ParameterError
from helpcue.params import EngineParams
from helpcue.vocabulary import MAX_BUNDLE_ENTRIES, NO_VOCABULARY, Vocabulary

__all__ = [
    "BUNDLE_NAME_RULE",
    "MANIFEST",
    "MANIFEST_FORMAT",
    "BundleRef",
    "check_bundle_name",
    "default_models_dir",
    "file_sha256",
    "read_manifest",
    "resolve_bundle",
]

MANIFEST = "manifest.json"
MANIFEST_FORMAT = 1
#: What a bundle name may be: it names a folder directly under the models root, so no
#: separators, no leading dot, no ``..``, at most 64 characters.
BUNDLE_NAME_RULE = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
_BUNDLE_NAME = re.compile(BUNDLE_NAME_RULE)
_TOP_KEYS = {"format", "name", "version", "files", "components", "engine", "training", "metrics", "golden"}


def default_models_dir() -> Path:
    """``$HELPCUE_MODELS`` if set, else the repository's ``models/`` folder."""
    env = os.environ.get("HELPCUE_MODELS")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "models"


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True, slots=True)
class BundleRef:
    """Where a bundle version lives, and its checked manifest."""

    name: str
    version: int
    path: Path
    manifest: Mapping[str, Any]
    params: EngineParams
    #: The task vocabulary the bundle's speech recognition expects.
    vocabulary: Vocabulary = NO_VOCABULARY


def check_bundle_name(name: str, *, field: str = "bundle_name") -> str:
    """``name`` if it follows :data:`BUNDLE_NAME_RULE` (and holds no ``..``); otherwise an
    :class:`InputError` naming ``field``. Every path that turns a bundle name into a folder
    goes through this, so no name can leave the models root."""
    if not _BUNDLE_NAME.fullmatch(name) or ".." in name:
        shown = name if len(name) <= 80 else f"{name[:80]}... ({len(name)} characters)"
        raise InputError(f"expected a bundle name of 1-64 characters of [A-Za-z0-9._-], starting with a letter "
                         f"or digit, without '..'; got {shown!r}", field=field)
    return name


def resolve_bundle(name: str = "default", version: int | None = None, *, models_dir: Path | None = None,
                   field: str = "bundle_name") -> Path:
    """Folder of ``name`` at ``version`` (the highest integer version when None) under the
    models root; a name that breaks :data:`BUNDLE_NAME_RULE` is an :class:`InputError`
    naming ``field``."""
    check_bundle_name(name, field=field)
    base = models_dir or default_models_dir()
    root = base / name
    if root.parent != base:  # cannot happen after the name check; kept as the last guard
        raise InputError(f"bundle name {name!r} leaves the models root", field=field)
    if version is None:
        versions = sorted(int(p.name) for p in root.glob("*") if p.name.isdigit() and (p / MANIFEST).is_file())
        if not versions:
            raise BundleError(
                f"no versions of bundle {name!r} under {root} (build the default bundle with scripts/setup)",
                field="bundle",
            )
        version = versions[-1]
    path = root / str(version)
    if not (path / MANIFEST).is_file():
        raise BundleError(f"bundle {name!r} version {version} not found: no {path / MANIFEST}", field="bundle")
    return path


def read_manifest(path: Path, *, verify: bool = True) -> BundleRef:
    """Read and check the manifest of the bundle folder ``path``."""
    mpath = path / MANIFEST
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BundleError(f"no manifest: {mpath}", field="manifest") from None
    except OSError as exc:
        raise BundleError(f"cannot read {mpath}: {exc.strerror or exc}", field="manifest") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise BundleError(f"manifest is not valid JSON: {exc}", field="manifest") from None
    if not isinstance(manifest, dict):
        raise BundleError("manifest must be a JSON object", field="manifest")
    unknown = sorted(set(manifest) - _TOP_KEYS)
    if unknown:
        raise ParameterError(f"unknown manifest key; expected {sorted(_TOP_KEYS)}", field=unknown[0])
    for key in ("format", "name", "version", "files", "components", "engine"):
        if key not in manifest:
            raise BundleError("missing", field=f"manifest.{key}")
    if manifest["format"] != MANIFEST_FORMAT:
        raise BundleError(f"expected format {MANIFEST_FORMAT}, got {manifest['format']!r}", field="manifest.format")
    if not isinstance(manifest["name"], str):
        raise BundleError(f"expected a string, got {manifest['name']!r}", field="manifest.name")
    try:
        check_bundle_name(manifest["name"], field="manifest.name")
    except InputError as exc:
        raise BundleError(exc.detail, field="manifest.name") from None
    if not isinstance(manifest["version"], int) or isinstance(manifest["version"], bool) or manifest["version"] < 1:
        raise BundleError(f"expected a positive integer, got {manifest['version']!r}", field="manifest.version")
    files = manifest["files"]
    if not isinstance(files, dict) or not files:
        raise BundleError("expected an object of file name → sha256", field="manifest.files")
    if verify:
        for fname, digest in files.items():
            fpath = path / fname
            if Path(fname).is_absolute() or ".." in Path(fname).parts:
                raise BundleError("file names must be relative to the bundle folder", field=f"manifest.files.{fname}")
            if not fpath.is_file():
                raise BundleError(f"missing file {fpath}", field=f"manifest.files.{fname}")
            actual = file_sha256(fpath)
            if actual != digest:
                raise BundleError(
                    f"checksum mismatch for {fname}: manifest {digest}, file {actual}",
                    field=f"manifest.files.{fname}",
                )
    components = manifest["components"]
    if not isinstance(components, dict) or "text" not in components or "fusion" not in components:
        raise BundleError("expected 'text' and 'fusion' components", field="manifest.components")
    params = EngineParams.from_dict(manifest["engine"])
    return BundleRef(str(manifest["name"]), int(manifest["version"]), path, manifest, params,
                     _vocabulary(components.get("vocabulary")))


def _vocabulary(entry: object) -> Vocabulary:
    """The manifest's ``components.vocabulary`` (absent: empty), checked."""
    field = "manifest.components.vocabulary"
    if entry is None:
        return Vocabulary()
    if not isinstance(entry, dict) or not isinstance(entry.get("entries"), list):
        raise BundleError('expected {"entries": [word or phrase, ...], ...}', field=field)
    try:
        return Vocabulary.of(entry["entries"], field=f"{field}.entries", max_entries=MAX_BUNDLE_ENTRIES)
    except InputError as exc:
        raise BundleError(exc.detail, field=exc.field) from None
