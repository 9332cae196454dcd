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

A bundle's identity is :func:`bundle_digest`: the sha256 of its manifest in canonical
form (which holds every file's sha256) with the fields that record wall-clock facts of
the build (:data:`WALL_CLOCK_FIELDS`) left out, so two builds of the same model have one
digest. ``build_bundle`` writes it beside the manifest (:data:`DIGEST_FILE`); the shipped
default bundle's is committed with it, and ``helpcue models validate`` checks it.
The task vocabulary (:mod:`helpcue.vocabulary`) is checked by the same rules and bounds
as every vocabulary (at most :data:`~helpcue.vocabulary.MAX_BUNDLE_ENTRIES` entries); a
bundle without one has an empty vocabulary.
"""

from __future__ import annotations

import hashlib
import json
import math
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
    "DIGEST_FILE",
    "MANIFEST",
    "MANIFEST_FORMAT",
    "WALL_CLOCK_FIELDS",
    "BundleRef",
    "bundle_digest",
    "check_bundle_name",
    "default_models_dir",
    "file_sha256",
    "read_digest_file",
    "read_manifest",
    "resolve_bundle",
    "write_digest_file",
]

MANIFEST = "manifest.json"
MANIFEST_FORMAT = 1
#: Beside the manifest: the bundle's digest, one line ``<sha256>  <name>/<version>``.
DIGEST_FILE = "bundle.sha256"
#: Manifest fields that record when or how long, not what: left out of the digest.
WALL_CLOCK_FIELDS: tuple[tuple[str, ...], ...] = (("training", "build_seconds"),)
#: Bounds of a manifest, checked before any of its values is used (a bundle loaded by
#: path comes from whoever can write that folder): its size, its nesting, every number
#: (integers within ±2**53, floats finite), the version (it travels as a uint32 and an
#: int32), the file list.
MAX_MANIFEST_BYTES = 16 * 1024 * 1024
MAX_MANIFEST_DEPTH = 32
MAX_VERSION = 2**31 - 1
MAX_MANIFEST_FILES = 1000
_MAX_JSON_INT = 2**53
_SHA256 = re.compile(r"^[0-9a-f]{64}$")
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


def bundle_digest(manifest: Mapping[str, Any]) -> str:
    """sha256 of ``manifest`` as canonical JSON (sorted keys, no spaces) without
    :data:`WALL_CLOCK_FIELDS`: equal digests, the same files, parameters and metrics."""
    doc = json.loads(json.dumps(manifest))
    for path in WALL_CLOCK_FIELDS:
        node = doc
        for key in path[:-1]:
            node = node.get(key, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(path[-1], None)
    canonical = json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return hashlib.sha256(canonical.encode("ascii")).hexdigest()


def read_digest_file(path: Path) -> str | None:
    """The digest recorded in the bundle folder ``path`` (:data:`DIGEST_FILE`), or None
    when it has none; a malformed file is a :class:`BundleError`."""
    fpath = path / DIGEST_FILE
    try:
        text = fpath.read_text(encoding="ascii")[:200]
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise BundleError(f"cannot read {fpath}: {exc}", field=DIGEST_FILE) from None
    digest = text.split(maxsplit=1)[0] if text.strip() else ""
    if not _SHA256.match(digest):
        raise BundleError("expected '<sha256 of 64 hex digits>  <name>/<version>'", field=DIGEST_FILE)
    return digest


def write_digest_file(path: Path, manifest: Mapping[str, Any]) -> str:
    """Write :data:`DIGEST_FILE` for ``manifest`` into the bundle folder ``path``; returns the digest."""
    digest = bundle_digest(manifest)
    (path / DIGEST_FILE).write_text(f"{digest}  {manifest['name']}/{manifest['version']}\n", encoding="ascii")
    return digest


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
        with mpath.open("rb") as f:
            raw = f.read(MAX_MANIFEST_BYTES + 1)
        if len(raw) > MAX_MANIFEST_BYTES:
            raise BundleError(f"manifest larger than {MAX_MANIFEST_BYTES} bytes", field="manifest")
        manifest = json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
    except FileNotFoundError:
        raise BundleError(f"no manifest: {mpath}", field="manifest") from None
    except OSError as exc:
        raise BundleError(f"cannot read {mpath}: {exc.strerror or exc}", field="manifest") from None
    except RecursionError:
        raise BundleError("manifest is not valid JSON: nested too deeply", field="manifest") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise BundleError(f"manifest is not valid JSON: {exc}", field="manifest") from None
    if not isinstance(manifest, dict):
        raise BundleError("manifest must be a JSON object", field="manifest")
    _check_values(manifest)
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
    version = manifest["version"]
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= MAX_VERSION:
        raise BundleError(f"expected an integer in [1, {MAX_VERSION}], got {version!r}", field="manifest.version")
    files = manifest["files"]
    if not isinstance(files, dict) or not files or len(files) > MAX_MANIFEST_FILES:
        raise BundleError(f"expected an object of 1 to {MAX_MANIFEST_FILES} file name → sha256",
                          field="manifest.files")
    for fname, digest in files.items():
        if len(fname) > 255 or not isinstance(digest, str) or not _SHA256.match(digest):
            raise BundleError("expected a file name of at most 255 characters and a sha256 of 64 hex digits",
                              field=f"manifest.files.{fname[:80]}")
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
    _check_components(manifest["components"])
    params = EngineParams.from_dict(manifest["engine"])
    return BundleRef(str(manifest["name"]), int(manifest["version"]), path, manifest, params,
                     _vocabulary(manifest["components"].get("vocabulary")))


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number a manifest may hold")


def _check_values(manifest: dict[str, Any]) -> None:
    """Nesting and numbers of the whole manifest within the bounds above."""
    stack: list[tuple[Any, str, int]] = [(manifest, "manifest", 0)]
    while stack:
        node, where, depth = stack.pop()
        if depth > MAX_MANIFEST_DEPTH:
            raise BundleError(f"nested more than {MAX_MANIFEST_DEPTH} levels deep", field=where[:200])
        if isinstance(node, dict):
            stack.extend((v, f"{where}.{k}", depth + 1) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, f"{where}[{i}]", depth + 1) for i, v in enumerate(node))
        elif isinstance(node, int) and not isinstance(node, bool) and abs(node) > _MAX_JSON_INT:
            raise BundleError(f"expected an integer within ±2**53, got one of {len(str(node))} digits",
                              field=where[:200])
        elif isinstance(node, float) and not math.isfinite(node):  # 1e999 reads as inf
            raise BundleError(f"expected a finite number, got {node}", field=where[:200])


def _check_components(components: Any) -> None:
    """The shape of ``components`` that loading the models relies on."""
    where = "manifest.components"
    if not isinstance(components, dict) or not all(isinstance(components.get(k), dict) for k in ("text", "fusion")):
        raise BundleError("expected 'text' and 'fusion' components, each an object", field=where)
    fusion = components["fusion"]
    classes = fusion.get("classes", [])
    if not isinstance(classes, list) or not 1 <= len(classes) <= 16 \
            or not all(isinstance(c, int) and not isinstance(c, bool) for c in classes):
        raise BundleError("expected a list of 1 to 16 integer class labels", field=f"{where}.fusion.classes")
    for name, key in (("fusion", "file"), ("fusion", "target"), ("text", "kind")):
        value = components[name].get(key, "")
        if not isinstance(value, str):
            raise BundleError(f"expected a string, got {type(value).__name__}", field=f"{where}.{name}.{key}")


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
