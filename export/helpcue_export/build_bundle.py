"""Build a model bundle: the paper's two-stage training, exported to ONNX.

    python -m helpcue_export.build_bundle [--name default] [--version N] [--recordings DIR ...]

Stage 1 trains the text model on the labelled utterance set (``data/text``). The engine
then runs over labelled sessions — simulated ones (``helpcue_export.simulate``) or a
lab's own recordings (``docs/recordings.md``) — to give DS1, the component outputs with
originating times, saved under ``<bundle>/ds1/``. Stage 2 windows DS1 and trains the
random forest (binary and five-level, compared by participant-grouped 10-fold CV). The
bundle folder gets the ONNX files, DS1 and ``manifest.json`` (file hashes, every engine
parameter, training data hashes, seeds, metrics). It is written to a temporary folder
and renamed into place, so a half-built version never appears.
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import hashlib
import json
import logging
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from helpcue.bundle import MANIFEST, MANIFEST_FORMAT, default_models_dir, file_sha256, read_manifest
from helpcue.engine import NeedEngine
from helpcue.params import EngineParams, FusionParams, GazeAnalyzerParams, LanguageParams
from helpcue.recording import LEVELS, Recording, read_recording_dir
from helpcue.text import TextClassifier

from helpcue_export import evaluate, train_fusion
from helpcue_export.metrics import best_threshold, prf
from helpcue_export.text_models import TextModelSpec, train_and_export_text_model

__all__ = ["BuildSpec", "build_bundle", "ensure_default_bundle"]

logger = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
#: Sources whose content decides whether the default bundle is up to date.
_INPUT_FILES = (
    "data/text/utterances.csv",
    "export/helpcue_export/build_bundle.py",
    "export/helpcue_export/train_fusion.py",
    "export/helpcue_export/text_models.py",
    "export/helpcue_export/text_minilm.py",
    "export/helpcue_export/simulate.py",
    "export/helpcue_export/simulate_gaze.py",
    "export/helpcue_export/simulate_params.py",
    "export/helpcue_export/simulate_speech.py",
    "export/helpcue_export/evaluate.py",
    "export/helpcue_export/metrics.py",
    "export/helpcue_export/text_report.py",
    "server/helpcue/fusion.py",
    "server/helpcue/engine.py",
    "server/helpcue/session.py",
    "server/helpcue/gaze_analyzer.py",
    "server/helpcue/gaze_models.py",
    "server/helpcue/interpolation.py",
    "server/helpcue/params.py",
    "server/helpcue/text.py",
)


#: The real-input sessions (:mod:`helpcue_export.real_input`) of training and evaluation:
#: training from the vendored track with the train split's utterances; evaluation from every
#: track on the machine with the held-out split's (the FACSvatar track lives in ../shared).
REAL_INPUT: dict[str, dict[str, Any]] = {
    "train": {"split": "train", "tracks": ("pexels_woman",), "per_track": 20, "seed": 1},
    "heldout": {"split": "heldout", "tracks": ("facsvatar_p0", "pexels_woman"), "per_track": 10, "seed": 2},
}


def real_input_sessions(which: str, tracks: Sequence[str] | None = None) -> list[Path]:
    """The cached real-input session folders of ``which`` (``train`` or ``heldout``), built
    on first use (espeak-ng and the speech recogniser: minutes), optionally of some tracks only."""
    from helpcue_export.real_input import cached_sessions

    spec = dict(REAL_INPUT[which])
    folders = cached_sessions(REPO / ".cache" / "real_input", **spec)
    if tracks is None:
        return folders
    return [f for f in folders if any(f"-{t}-" in f.name for t in tracks)]


def default_engine_params() -> EngineParams:
    """Engine parameters of the default bundle (the paper's where it is exact).

    The paper fixes the window (20) but not the fusion rate; labels are per second, and
    at 1 Hz the window spans 20 s of behaviour. On simulated sessions 1 Hz beat 10 Hz
    (2 s of context) clearly; see docs/training.md for the comparison.
    """
    return EngineParams(
        gaze_analyzer=GazeAnalyzerParams(),
        language=LanguageParams(interpolation="linear", horizon_s=15.0, neutral=0.0),
        fusion=FusionParams(rate_hz=1.0, window_len=20, threshold=0.5),
    )


@dataclass(frozen=True, kw_only=True)
class BuildSpec:
    """What to build. ``recordings`` (labelled recording folders) replace simulation."""

    name: str = "default"
    version: int | None = None
    seed: int = 0
    text: TextModelSpec = field(default_factory=lambda: TextModelSpec(kind="minilm"))
    engine: EngineParams = field(default_factory=default_engine_params)
    forest: train_fusion.ForestSpec = field(default_factory=train_fusion.ForestSpec)
    fusion_target: Literal["auto", "binary", "levels"] = "auto"
    n_train_participants: int = 21
    n_heldout_participants: int = 21
    recordings: tuple[Path, ...] = ()
    heldout_share: float = 0.3
    cv_folds: int = 10
    text_report: bool = True


def inputs_sha256(spec: BuildSpec) -> str:
    """Digest of everything the bundle is built from (sources, data, spec)."""
    h = hashlib.sha256()
    for rel in _INPUT_FILES:
        p = REPO / rel
        h.update(rel.encode())
        h.update(p.read_bytes() if p.is_file() else b"<absent>")
    h.update(json.dumps(_spec_dict(spec), sort_keys=True).encode())
    return h.hexdigest()


def _spec_dict(spec: BuildSpec) -> dict[str, Any]:
    d = dataclasses.asdict(spec)
    d["recordings"] = [str(p) for p in spec.recordings]
    d["engine"] = spec.engine.to_dict()
    return d


def _recordings(spec: BuildSpec) -> tuple[list[Recording], list[Recording], dict[str, Any]]:
    if spec.recordings:
        pairs = sorted(((read_recording_dir(p), p) for p in spec.recordings), key=lambda rp: rp[0].name)
        rng = np.random.default_rng(spec.seed)
        order = rng.permutation(len(pairs))
        n_held = max(1, round(spec.heldout_share * len(pairs))) if len(pairs) > 1 else 0
        held = [pairs[i] for i in sorted(order[:n_held].tolist())]
        train = [pairs[i] for i in sorted(order[n_held:].tolist())]
        source: dict[str, Any] = {
            "kind": "recordings",
            "train": [r.name for r, _ in train],
            "heldout": [r.name for r, _ in held],
            "heldout_paths": [str(p.resolve()) for _, p in held],
        }
        return [r for r, _ in train], [r for r, _ in held], source
    from helpcue_export.simulate import simulate_participants

    train = simulate_participants(spec.n_train_participants, seed=spec.seed, split="train")
    held = simulate_participants(spec.n_heldout_participants, seed=spec.seed + 1000, split="heldout")
    source = {
        "kind": "simulated",
        "train": {"n": spec.n_train_participants, "seed": spec.seed, "split": "train"},
        "heldout": {"n": spec.n_heldout_participants, "seed": spec.seed + 1000, "split": "heldout"},
    }
    return train, held, source


def heldout_recordings(manifest: dict[str, Any]) -> list[Recording]:
    """Regenerate (or re-read) the held-out recordings a bundle was evaluated on."""
    src = manifest["training"]["sessions"]
    if src["kind"] == "simulated":
        from helpcue_export.simulate import simulate_participants

        h = src["heldout"]
        return simulate_participants(int(h["n"]), seed=int(h["seed"]), split=str(h["split"]))
    return [read_recording_dir(Path(p)) for p in src["heldout_paths"]]


def _grouped_cv(x: np.ndarray, levels: np.ndarray, groups: np.ndarray, spec: BuildSpec, target: str) -> dict[str, Any]:
    from sklearn.model_selection import GroupKFold

    y = levels if target == "levels" else train_fusion.help_target(levels)
    y_help = train_fusion.help_target(levels)
    n_splits = min(spec.cv_folds, len(np.unique(groups)))
    oof = np.zeros(len(y))
    f1s = []
    for k, (tr, te) in enumerate(GroupKFold(n_splits=n_splits).split(x, y, groups)):
        rf = train_fusion.fit_forest(x[tr], y[tr], spec.forest, spec.seed + k)
        p = train_fusion.p_help_from_proba(rf.predict_proba(x[te]), rf.classes_.tolist(), target)
        oof[te] = p
        f1s.append(prf(y_help[te], p >= 0.5)["f1"])
    th = best_threshold(y_help, oof)
    return {
        "folds": n_splits,
        "cv_f1_mean": float(np.mean(f1s)),
        "cv_f1_sd": float(np.std(f1s)),
        "cv_at_threshold": prf(y_help, oof >= th),
        "threshold": th,
    }


def build_bundle(spec: BuildSpec, models_dir: Path | None = None) -> Path:
    """Train and write one bundle version; returns its folder."""
    t0 = time.perf_counter()
    root = (models_dir or default_models_dir()) / spec.name
    version = spec.version
    if version is None:
        existing = [int(p.name) for p in root.glob("*") if p.name.isdigit()]
        version = max(existing, default=0) + 1
    final = root / str(version)
    tmp = root / f".{version}.building"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)

    # Stage 1: the text model.
    text_entry = train_and_export_text_model(spec.text, tmp)
    text = TextClassifier.load(tmp, text_entry)
    logger.info("stage 1: %s text model trained (%.1f s)", text_entry["kind"], time.perf_counter() - t0)

    # DS1: the architecture over the labelled sessions.
    params = spec.engine
    train_recs, held_recs, source = _recordings(spec)
    ds1_train = [train_fusion.compute_ds1(r, params, text) for r in train_recs]
    ds1_held = [train_fusion.compute_ds1(r, params, text) for r in held_recs]
    ds1_hashes = {}
    for split, ds1s in (("train", ds1_train), ("heldout", ds1_held)):
        for i, d in enumerate(ds1s):
            p = tmp / "ds1" / split / f"{i:03d}_{d.name}.csv"
            train_fusion.write_ds1(d, p)
            ds1_hashes[str(p.relative_to(tmp))] = file_sha256(p)
    logger.info("DS1: %d + %d recordings (%.1f s)", len(ds1_train), len(ds1_held), time.perf_counter() - t0)

    # Stage 2: windows → forest, binary vs levels by grouped CV.
    w, neutral = params.fusion.window_len, params.language.neutral
    x, levels, groups = train_fusion.stack(ds1_train, w, neutral)
    xh, levels_h, _ = train_fusion.stack(ds1_held, w, neutral)
    yh = train_fusion.help_target(levels_h)
    comparison: dict[str, Any] = {}
    forests: dict[str, Any] = {}
    for target in ("binary", "levels"):
        cv = _grouped_cv(x, levels, groups, spec, target)
        y = levels if target == "levels" else train_fusion.help_target(levels)
        rf = train_fusion.fit_forest(x, y, spec.forest, spec.seed)
        proba = rf.predict_proba(xh)
        p_held = train_fusion.p_help_from_proba(proba, rf.classes_.tolist(), target)
        cv["heldout"] = prf(yh, p_held >= cv["threshold"])
        if target == "levels":
            pred_level = np.asarray(rf.classes_)[np.argmax(proba, axis=1)]
            cv["heldout_level_accuracy"] = float(np.mean(pred_level == levels_h))
            if set(rf.classes_.tolist()) != set(range(len(LEVELS))):
                cv["note"] = f"training data lacks levels {sorted(set(range(5)) - set(rf.classes_.tolist()))}"
        comparison[target] = cv
        forests[target] = rf
        logger.info("stage 2: %s forest, CV F1 %.3f (%.1f s)", target, cv["cv_f1_mean"], time.perf_counter() - t0)
    if spec.fusion_target == "auto":
        levels_ok = len(forests["levels"].classes_) == len(LEVELS)
        better = comparison["levels"]["cv_f1_mean"] >= comparison["binary"]["cv_f1_mean"] - 0.01
        chosen = "levels" if levels_ok and better else "binary"
    else:
        chosen = spec.fusion_target
    comparison[chosen]["chosen"] = True
    threshold = float(comparison[chosen]["threshold"])
    params = dataclasses.replace(params, fusion=dataclasses.replace(params.fusion, threshold=threshold))
    train_fusion.export_forest(forests[chosen], params.fusion.n_features, tmp / "fusion.onnx")
    classes = [int(c) for c in forests[chosen].classes_.tolist()]

    files = {str(f): "" for f in text_entry["files"].values()}
    files["fusion.onnx"] = ""
    manifest: dict[str, Any] = {
        "format": MANIFEST_FORMAT,
        "name": spec.name,
        "version": version,
        "files": {f: file_sha256(tmp / f) for f in sorted(files)},
        "components": {
            "text": text_entry,
            "fusion": {"file": "fusion.onnx", "target": chosen, "classes": classes, "n_features": 3 * w},
        },
        "engine": params.to_dict(),
        "training": {
            "seed": spec.seed,
            "spec": _spec_dict(spec),
            "inputs_sha256": inputs_sha256(spec),
            "sessions": source,
            "ds1_sha256": ds1_hashes,
            "rows": {"train": len(x), "heldout": len(xh)},
        },
        "metrics": {"fusion_cv": comparison},
    }
    _write_manifest(tmp, manifest)

    # The report through the deployed engine (ONNX), and a golden pair for validation.
    engine = NeedEngine.load(tmp)
    held = evaluate.evaluate_engine(engine, held_recs, seed=spec.seed)
    held["source"] = "simulated sessions" if source["kind"] == "simulated" else "held-out recordings"
    manifest["metrics"]["heldout"] = held
    manifest["metrics"]["rate_hz"] = params.fusion.rate_hz
    if spec.text_report:
        from helpcue_export.text_report import evaluate_text_models, markdown_table

        text_report = evaluate_text_models(seed=spec.seed)
        manifest["metrics"]["text"] = {"report": text_report, "markdown": markdown_table(text_report)}
    manifest["golden"] = _golden(engine, xh)
    manifest["training"]["build_seconds"] = round(time.perf_counter() - t0, 1)
    _write_manifest(tmp, manifest)
    read_manifest(tmp)  # the checks a loader makes
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    logger.info("bundle %s version %d written to %s (%.1f s)", spec.name, version, final, time.perf_counter() - t0)
    return final


_GOLDEN_TEXTS = ("can you help me", "okay", "where does this piece go", "got it this goes here")


def _golden(engine: NeedEngine, windows: np.ndarray) -> dict[str, Any]:
    rows = windows[np.linspace(0, len(windows) - 1, 8).astype(int)] if len(windows) else windows
    out = engine.fusion.predict(rows)
    return {
        "texts": list(_GOLDEN_TEXTS),
        "text_p_help": engine.text.predict(list(_GOLDEN_TEXTS)).tolist(),
        "fusion_windows": rows.astype(float).tolist(),
        "fusion_p_need": out.p_need.tolist(),
        "tolerance": 1e-5,
    }


def _write_manifest(folder: Path, manifest: dict[str, Any]) -> None:
    text = json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False)
    (folder / MANIFEST).write_text(text + "\n", encoding="utf-8")


def ensure_default_bundle(models_dir: Path | None = None) -> Path:
    """Build ``default`` version 1 unless it exists, verifies, and was built from the
    current sources and data (``training.inputs_sha256``)."""
    spec = BuildSpec(version=1)
    root = models_dir or default_models_dir()
    folder = root / spec.name / "1"
    want = inputs_sha256(spec)
    root.mkdir(parents=True, exist_ok=True)
    # One builder at a time (parallel test runs, set-up racing a test run).
    with (root / ".default-build.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _ensure(spec, root, folder, want)


def _ensure(spec: BuildSpec, root: Path, folder: Path, want: str) -> Path:
    if (folder / MANIFEST).is_file():
        try:
            ref = read_manifest(folder)
            if ref.manifest.get("training", {}).get("inputs_sha256") == want:
                logger.info("default bundle is up to date: %s", folder)
                return folder
            logger.info("default bundle is stale (sources or data changed): rebuilding")
        except Exception as exc:  # any defect means: rebuild
            logger.warning("default bundle is unusable (%s): rebuilding", exc)
    return build_bundle(spec, root)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m helpcue_export.build_bundle",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--name", default="default")
    ap.add_argument("--version", type=int, default=None, help="default: next integer version")
    ap.add_argument("--models-dir", type=Path, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--text-model", choices=("naive_bayes", "minilm"), default="minilm")
    ap.add_argument("--no-question-words", action="store_true")
    ap.add_argument("--no-negations", action="store_true")
    ap.add_argument("--fusion-target", choices=("auto", "binary", "levels"), default="auto")
    ap.add_argument("--recordings", type=Path, nargs="*", default=(), help="labelled recording folders")
    ap.add_argument("--no-text-report", action="store_true", help="skip the text-model CV report (~1 min)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    spec = BuildSpec(
        name=args.name,
        version=args.version,
        seed=args.seed,
        text=TextModelSpec(
            kind=args.text_model,
            question_words=not args.no_question_words,
            negations=not args.no_negations,
            seed=args.seed,
        ),
        fusion_target=args.fusion_target,
        recordings=tuple(args.recordings),
        text_report=not args.no_text_report,
    )
    print(build_bundle(spec, args.models_dir))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
