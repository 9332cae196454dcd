"""Load, validate and warm up one bundle version: everything but publishing it.

:func:`load_version` is blocking and CPU-heavy (hashing, ONNX sessions, the golden
pair, a warm-up run); the registry runs it in its own worker thread, never on the event
loop and never on the engine thread that serves the sessions. In order:

1. ``manifest``: the structure of ``manifest.json``, every engine parameter (strictly:
   unknown names are errors), and the name/version the caller expects;
2. ``checksums``: every file of ``manifest.files`` exists and has its sha256;
   ``digest``: the bundle's digest (:func:`helpcue.bundle.bundle_digest`) equals the one
   recorded beside the manifest (``bundle.sha256``), when there is one;
3. ``onnx.text`` / ``onnx.fusion``: each model opens in onnxruntime and its declared
   inputs and outputs have the names, types and shapes the manifest implies (fusion:
   ``[N, n_features]`` in (the layout's: ``helpcue.fusion_input``), ``[N, len(classes)]``
   probabilities out);
4. ``golden.text`` / ``golden.fusion``: the manifest's golden inputs give its golden
   outputs within its tolerance;
5. ``warm_up``: a short synthetic session runs every model once.

The first failure is a :class:`~helpcue.errors.BundleError` whose ``field`` and message
say what is wrong; nothing is published, so the serving versions are untouched.
"""

from __future__ import annotations

import hashlib
import logging
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from helpcue.bundle import (
    DIGEST_FILE,
    BundleRef,
    bundle_digest,
    check_bundle_name,
    read_digest_file,
    read_manifest,
    resolve_bundle,
)
from helpcue.engine import NeedEngine
from helpcue.errors import BundleError, HelpcueError, InputError
from helpcue.fusion import FusionModel
from helpcue.fusion_input import FeatureLayout
from helpcue.inputs import MAX_TEXT_CHARS, GazeSample, Utterance
from helpcue.text import TextClassifier

__all__ = ["Check", "LoadedVersion", "files_digest", "load_version", "source_folder", "warm_up"]

logger = logging.getLogger(__name__)

#: Largest golden tolerance a manifest may state (a looser one would check nothing).
MAX_GOLDEN_TOLERANCE = 1e-3


def source_folder(
    name: str, version: int, path: str, *, models_dir: Path | None
) -> tuple[Path, str | None, int | None]:
    """The folder a Load/Validate source names, and the bundle name/version it must hold
    (None: any). A ``path`` is taken as given (a missing folder fails validation with "no
    bundle folder"); otherwise ``name`` (and ``version``, 0 for the highest) is looked up
    under ``models_dir``. Errors name the request's ``source.*`` field."""
    if name:
        check_bundle_name(name, field="source.bundle_name")
    if path:
        folder = Path(path)
        try:
            folder.stat()
        except FileNotFoundError:
            pass  # validation says "no bundle folder"
        except (OSError, ValueError) as exc:  # too long, NUL character, no permission
            raise InputError(f"cannot use {path[:200]!r}: {getattr(exc, 'strerror', None) or exc}",
                             field="source.path") from None
        return folder, (name or None), (version or None)
    if not name:
        raise InputError("name a bundle (and version), or give a folder path", field="source.bundle_name")
    folder = resolve_bundle(name, version or None, models_dir=models_dir, field="source.bundle_name")
    return folder, name, (version or None)


@dataclass(frozen=True, slots=True)
class Check:
    """One validation step that passed."""

    name: str
    detail: str


@dataclass(frozen=True, slots=True)
class LoadedVersion:
    """A validated, warmed-up version, ready to be published in the registry."""

    engine: NeedEngine
    path: Path
    checks: tuple[Check, ...]
    files_sha256: str
    load_time_s: float
    warm_time_s: float
    loaded_at_unix_s: float


def files_digest(manifest: Mapping[str, Any]) -> str:
    """sha256 over the manifest's (file name, sha256) pairs: equal digests, equal files."""
    h = hashlib.sha256()
    for name, digest in sorted(manifest["files"].items()):
        h.update(f"{name}\0{digest}\n".encode())
    return h.hexdigest()


def warm_up(engine: NeedEngine) -> None:
    """Run every model once so that the first real session pays no first-call cost."""
    s = engine.new_session()
    for i in range(30):
        s.push_gaze(GazeSample(t_s=i / 30.0, gaze_angle_x=0.0, gaze_angle_y=0.3 if i < 15 else 0.0))
    s.push_utterance(Utterance(0.1, 0.5, "where does this piece go"))
    s.finish()
    engine.score_texts(["warm up"])


def _check_evidence(metrics: Any) -> Check:
    """What the bundle's training measured on held-out participants, beside its baselines,
    and whether it passed the guard rails (informative: an old bundle without them loads)."""
    if not isinstance(metrics, dict):
        return Check("evidence", "no held-out figures in the manifest")
    h = metrics.get("headline") or {}
    rails = metrics.get("guard_rails") or {}
    cv = metrics.get("fusion_cv") or {}

    def f(v: Any) -> str:
        return f"{v:.3f}" if isinstance(v, (int, float)) else "n/a"

    parts = []
    if h:
        fa = h.get("false_alarm_rate")
        parts.append(f"held-out {h.get('set')}: fusion F1 {f(h.get('fusion_f1'))} vs language alone "
                     f"{f(h.get('language_f1'))}, always-help {f(h.get('always_help_f1'))}"
                     + (f", {100 * fa:.1f} % of calm ticks flagged" if isinstance(fa, (int, float)) else ""))
    if cv.get("folds_note") or cv.get("kept_fusion"):
        parts.append(str(cv.get("folds_note") or f"fusion kept from {cv['kept_fusion']}"))
    scenarios = metrics.get("scenarios") or {}
    for name, kinds in scenarios.items() if isinstance(scenarios, dict) else ():
        for kind, r in kinds.items() if isinstance(kinds, dict) else ():
            fa = r.get("false_alarm_rate")
            parts.append(f"{name}/{kind}: fusion F1 {f(r.get('fusion_f1'))} vs language {f(r.get('language_f1'))}, "
                         f"always-help {f(r.get('always_help_f1'))}"
                         + (f", {100 * fa:.1f} % of calm ticks flagged" if isinstance(fa, (int, float)) else ""))
    if rails:
        if rails.get("forced"):
            parts.append("written past the guard rails with --force: " + "; ".join(rails.get("reasons", [])))
        else:
            parts.append("guard rails passed" if rails.get("passed") else "guard rails failed")
        parts += [str(w) for w in rails.get("warnings", [])]
    return Check("evidence", "; ".join(parts) if parts else "no held-out figures in the manifest")


def load_version(
    path: Path, *, name: str | None = None, version: int | None = None, warm: bool = True
) -> LoadedVersion:
    """Validate and load the bundle folder ``path`` (see module docstring).

    A load that fails frees its models before the error leaves: the locals of every frame
    its traceback holds are cleared, so the (often 100 MB) ONNX sessions do not live on
    until the garbage collector finds the traceback's reference cycle."""
    try:
        return _load_version(path, name=name, version=version, warm=warm)
    except BaseException as exc:
        traceback.clear_frames(exc.__traceback__)
        cause = exc.__cause__
        while cause is not None:  # e.g. the warm-up's own error
            traceback.clear_frames(cause.__traceback__)
            cause = cause.__cause__
        raise


def _load_version(path: Path, *, name: str | None, version: int | None, warm: bool) -> LoadedVersion:
    t0 = time.perf_counter()
    checks: list[Check] = []
    if not path.is_dir():
        raise BundleError(f"no bundle folder {path}", field="bundle")
    ref = read_manifest(path, verify=False)
    if name is not None and ref.name != name:
        raise BundleError(f"folder {path} holds bundle {ref.name!r}, not {name!r}", field="manifest.name")
    if version is not None and ref.version != version:
        raise BundleError(f"folder {path} holds version {ref.version}, not {version}", field="manifest.version")
    checks.append(Check("manifest", f"{ref.name} version {ref.version}: structure and engine parameters"))
    ref = read_manifest(path)  # now with every file's sha256
    checks.append(Check("checksums", f"{len(ref.manifest['files'])} files match their sha256"))
    checks.append(_check_digest(ref))
    engine = _open_models(ref)
    checks.append(_check_text_io(engine.text))
    checks.append(_check_fusion_io(engine.fusion, ref))
    checks.extend(_check_golden(engine, ref.manifest.get("golden")))
    checks.append(_check_evidence(ref.manifest.get("metrics")))
    load_s = time.perf_counter() - t0
    warm_s = 0.0
    if warm:
        t1 = time.perf_counter()
        try:
            warm_up(engine)
        except HelpcueError as exc:
            raise BundleError(f"warm-up failed: {exc}", field="warm_up") from exc
        warm_s = time.perf_counter() - t1
        checks.append(Check("warm_up", f"a synthetic session ran every model ({warm_s * 1000:.0f} ms)"))
    logger.info("bundle %s version %d validated (load %.3f s, warm-up %.3f s)", ref.name, ref.version, load_s, warm_s)
    return LoadedVersion(engine, path, tuple(checks), files_digest(ref.manifest), load_s, warm_s, time.time())


def _check_digest(ref: BundleRef) -> Check:
    digest, recorded = bundle_digest(ref.manifest), read_digest_file(ref.path)
    if recorded is None:
        return Check("digest", f"sha256 {digest} (no {DIGEST_FILE} beside the manifest to compare with)")
    if recorded != digest:
        raise BundleError(f"the bundle's digest is {digest}, its {DIGEST_FILE} says {recorded}: the manifest was "
                          "changed after the build", field=DIGEST_FILE)
    return Check("digest", f"sha256 {digest}, as {DIGEST_FILE} records")


def _open_models(ref: BundleRef) -> NeedEngine:
    comps = ref.manifest["components"]
    text = TextClassifier.load(ref.path, comps["text"])
    fusion = FusionModel.load(ref.path, comps["fusion"], layout=FeatureLayout.of(ref.params))
    return NeedEngine(ref, text, fusion)


def _onnx(model: object) -> Any:
    """The onnxruntime session inside a text or fusion model (to read its declared I/O)."""
    return model.onnx_session  # type: ignore[attr-defined]


def _io(session: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    return {i.name: i for i in session.get_inputs()}, {o.name: o for o in session.get_outputs()}


def _dim_ok(dim: Any, want: int | None) -> bool:
    """A declared dimension matches ``want`` (None: any); symbolic dims match anything."""
    return want is None or not isinstance(dim, int) or dim == want


def _expect(arg: Any, where: str, *, type_: str, dims: Sequence[int | None]) -> None:
    shape = list(arg.shape)
    if arg.type != type_:
        raise BundleError(f"{arg.name!r} is {arg.type}, expected {type_}", field=where)
    if len(shape) != len(dims) or not all(_dim_ok(d, w) for d, w in zip(shape, dims, strict=True)):
        want = ["N" if w is None else w for w in dims]
        raise BundleError(f"{arg.name!r} has shape {shape}, the manifest implies {want}", field=where)


def _check_text_io(text: TextClassifier) -> Check:
    ins, outs = _io(_onnx(text))
    where = "components.text.files.model"
    if text.kind == "naive_bayes":
        need_in, need_out = {"text": ("tensor(string)", [None, 1])}, {"probabilities": ("tensor(float)", [None, 2])}
    else:
        need_in = {"input_ids": ("tensor(int64)", [None, None]), "attention_mask": ("tensor(int64)", [None, None])}
        need_out = {"p_help": ("tensor(float)", [None])}
    for names, have, kind in ((need_in, ins, "input"), (need_out, outs, "output")):
        for n, (type_, dims) in names.items():
            if n not in have:
                raise BundleError(f"{text.kind} text model has no {kind} {n!r} (has {sorted(have)})", field=where)
            arg = have[n]
            if kind == "output" and text.kind == "minilm":
                dims = [None] * max(1, len(arg.shape))  # [N] or [N, 1]
            _expect(arg, where, type_=type_, dims=dims)
    return Check("onnx.text", f"{text.kind}: inputs {sorted(ins)}, outputs {sorted(outs)}")


def _check_fusion_io(fusion: FusionModel, ref: BundleRef) -> Check:
    entry = ref.manifest["components"]["fusion"]
    ins, outs = _io(_onnx(fusion))
    where = "components.fusion.file"
    fp = ref.params.fusion
    n_features = fp.n_features
    declared = entry.get("n_features", n_features)
    if declared != n_features:
        raise BundleError(f"manifest says {declared} features, but the {fp.layout} layout of engine.fusion.window_len="
                          f"{fp.window_len} makes {n_features}", field="components.fusion.n_features")
    if len(ins) != 1:
        raise BundleError(f"expected one input, got {sorted(ins)}", field=where)
    _expect(next(iter(ins.values())), where, type_="tensor(float)", dims=[None, n_features])
    prob = outs.get("probabilities") or list(outs.values())[-1]
    classes = list(entry.get("classes", []))
    _expect(prob, where, type_="tensor(float)", dims=[None, len(classes)])
    return Check("onnx.fusion", f"input [N, {n_features}], {prob.name!r} [N, {len(classes)}] ({fusion.target})")


#: Most golden texts and windows a manifest may carry (each is run at every load).
MAX_GOLDEN_ITEMS = 256


def _numbers(value: Any, field: str, *, n: int | None = None) -> list[float]:
    """A list of ``n`` numbers in [0, 1] (window values and probabilities alike)."""
    if not isinstance(value, list) or (n is not None and len(value) != n):
        raise BundleError(f"expected a list of {n if n is not None else 'some'} numbers", field=field)
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
            raise BundleError(f"expected numbers in [0, 1], got {v!r}", field=field)
        out.append(float(v))
    return out


def _check_golden(engine: NeedEngine, golden: Any) -> list[Check]:
    if not isinstance(golden, Mapping):
        raise BundleError("the manifest has no golden input/output pair; rebuild the bundle with "
                          "helpcue_export.build_bundle", field="manifest.golden")
    tol = golden.get("tolerance")
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0 < tol <= MAX_GOLDEN_TOLERANCE:
        raise BundleError(f"expected a tolerance in (0, {MAX_GOLDEN_TOLERANCE}], got {tol!r}",
                          field="golden.tolerance")
    texts = golden.get("texts")
    if not isinstance(texts, list) or not 0 < len(texts) <= MAX_GOLDEN_ITEMS \
            or not all(isinstance(t, str) and len(t) <= MAX_TEXT_CHARS for t in texts):
        raise BundleError(f"expected a list of 1 to {MAX_GOLDEN_ITEMS} texts of at most {MAX_TEXT_CHARS} "
                          "characters", field="golden.texts")
    want_text = _numbers(golden.get("text_p_help"), "golden.text_p_help", n=len(texts))
    windows = golden.get("fusion_windows")
    if not isinstance(windows, list) or not 0 < len(windows) <= MAX_GOLDEN_ITEMS:
        raise BundleError(f"expected a list of 1 to {MAX_GOLDEN_ITEMS} windows", field="golden.fusion_windows")
    rows = [_numbers(w, "golden.fusion_windows", n=engine.fusion.n_features) for w in windows]
    want_fusion = _numbers(golden.get("fusion_p_need"), "golden.fusion_p_need", n=len(rows))
    got_text = engine.score_texts(texts).tolist()
    got_fusion = engine.fusion.predict(np.asarray(rows, dtype=np.float32)).p_need.tolist()
    checks = []
    for label, got, want, what, field in (
        ("golden.text", got_text, want_text, "texts", "golden.text_p_help"),
        ("golden.fusion", got_fusion, want_fusion, "windows", "golden.fusion_p_need"),
    ):
        diffs = [abs(g - w) for g, w in zip(got, want, strict=True)]
        worst = max(range(len(diffs)), key=diffs.__getitem__)
        if diffs[worst] > tol:
            raise BundleError(f"the model gives {got[worst]:.6f} for golden item {worst}, the manifest says "
                              f"{want[worst]:.6f} (tolerance {tol:g})", field=field)
        checks.append(Check(label, f"{len(got)} {what} within {tol:g} (largest difference {diffs[worst]:.2e})"))
    return checks
