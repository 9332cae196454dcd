"""Build a model bundle: the paper's two-stage training, exported to ONNX.

    python -m helpcue_export.build_bundle [--name default] [--version N] [--recordings DIR ...]

Stage 1 trains the text model on the labelled utterance set (``data/text``). The engine
then runs over labelled sessions — simulated ones (``helpcue_export.simulate``) and
real-input ones (real gaze, synthetic speech: ``helpcue_export.real_input``), or a lab's
own recordings (``docs/recordings.md``) — to give DS1, the component outputs with
originating times, saved under ``<bundle>/ds1/``. Stage 2 (``helpcue_export.stage2``)
windows DS1 and trains the fusion model (monotone gradient-boosted trees by default, or
the paper's random forest), calibrates it and chooses its threshold for a false-alarm
budget, all by participant-grouped cross-validation of the training participants. The
held-out participants are scored once, at the end, beside language alone and
always-help; a bundle whose fusion is worse than language alone, or no better than
always-help, is refused unless ``--force`` (and the manifest then says so). A lab with
too few recordings to train a fusion model keeps the base bundle's and re-chooses only
the threshold. The bundle folder gets the ONNX files, DS1 and ``manifest.json`` (file
hashes, every engine parameter, training data hashes, seeds, metrics). It is written to
a temporary folder and renamed into place, so a half-built version never appears.

Why this file is long: one build, read top to bottom: the spec and its checks, the digest
of its inputs, the steps in their order (base fusion, fusion training, stage 2, the guard
rails, the manifest) and the command line that fills the spec. The steps' own work already
lives apart (training_sets, train_fusion, fusion_models, stage2, bundle_evidence,
text_models); what is left is their order, which a split would spread over two files.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from helpcue.bundle import (
    MANIFEST,
    MANIFEST_FORMAT,
    default_models_dir,
    file_sha256,
    read_manifest,
    resolve_bundle,
    write_digest_file,
)
from helpcue.engine import NeedEngine
from helpcue.errors import BundleError, HelpcueError, InputError, ParameterError
from helpcue.fusion import FusionModel
from helpcue.fusion_input import FeatureLayout
from helpcue.params import EngineParams, FusionParams, GazeAnalyzerParams, LanguageParams
from helpcue.recordings.folders import Recording
from helpcue.text import TextClassifier
from helpcue.vocabulary import MAX_BUNDLE_ENTRIES, Vocabulary, check_entries, read_vocabulary_file

from helpcue_export import evaluate, fusion_models, stage2, train_fusion
from helpcue_export.bundle_evidence import gated_reports, golden, headline, scenario_summary
from helpcue_export.fusion_models import FusionSpec
from helpcue_export.scenarios import scenario_of
from helpcue_export.task_vocabulary import load_task_vocabulary
from helpcue_export.text_models import TextModelSpec, train_and_export_text_model
from helpcue_export.training_sets import heldout_sets, select_sets

__all__ = ["BuildRefusedError", "BuildSpec", "build_bundle", "heldout_recordings", "inputs_sha256"]

logger = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
#: Sources whose content decides whether the default bundle is up to date.
_INPUT_FILES = (
    "data/text/utterances.csv",
    "data/text/help_talk.csv",
    "data/text/probes.csv",
    "data/text/closers.csv",
    "data/text/task_vocabulary.txt",
    "export/helpcue_export/build_bundle.py",
    "export/helpcue_export/bundle_evidence.py",
    "export/helpcue_export/training_sets.py",
    "export/helpcue_export/train_fusion.py",
    "export/helpcue_export/fusion_models.py",
    "export/helpcue_export/stage2.py",
    "export/helpcue_export/real_input.py",
    "export/helpcue_export/real_input_data.py",
    "data/real_input/tracks/pexels_woman.csv",
    "data/real_input/train/sessions.json",
    "data/real_input/heldout/sessions.json",
    "export/helpcue_export/text_models.py",
    "export/helpcue_export/text_minilm.py",
    "export/helpcue_export/simulate.py",
    "export/helpcue_export/simulate_gaze.py",
    "export/helpcue_export/simulate_params.py",
    "export/helpcue_export/simulate_speech.py",
    "export/helpcue_export/evaluate.py",
    "export/helpcue_export/evaluate_scenarios.py",
    "export/helpcue_export/simulate_conversation.py",
    "export/helpcue_export/real_input_scripts.py",
    "export/helpcue_export/scenarios.py",
    "export/helpcue_export/metrics.py",
    "export/helpcue_export/text_report.py",
    "server/helpcue/fusion.py",
    "server/helpcue/fusion_input.py",
    "server/helpcue/engine.py",
    "server/helpcue/session.py",
    "server/helpcue/gaze_analyzer.py",
    "server/helpcue/calibration.py",
    "server/helpcue/scoring/metrics.py",
    "server/helpcue/gaze_models.py",
    "server/helpcue/interpolation.py",
    "server/helpcue/params.py",
    "server/helpcue/text.py",
    "server/helpcue/vocabulary.py",
)


def default_engine_params() -> EngineParams:
    """Engine parameters of the default bundle (the paper's where it is exact).

    The paper fixes the window (20) but not the fusion rate; labels are per second, so
    the fusion runs at 1 Hz and its window spans 20 s of gaze. The fusion reads the
    ``conversation`` layout (``helpcue.fusion_input``): the gaze window and the language
    evidence of the utterance in force now, so a calm remark ends a request as soon as it
    is heard; hesitation sounds do not replace the utterance in force. The layout, the
    language interpolation (how the need of a request decays without new speech: ramped
    down over 30 s), the inputs (language only, :class:`BuildSpec`) and the fusion model
    were chosen by ``helpcue_export.design_sweep`` on training participants only
    (``reports/design_sweep.md``).
    """
    return EngineParams(
        gaze_analyzer=GazeAnalyzerParams(),
        language=LanguageParams(interpolation="linear", horizon_s=30.0, neutral=0.0, skip_fillers=True),
        fusion=FusionParams(rate_hz=1.0, window_len=20, threshold=0.5, layout="conversation"),
    )


@dataclass(frozen=True, kw_only=True)
class BuildSpec:
    """What to build. ``recordings`` (labelled recording folders) replace the default sets.

    ``false_alarm_budget``: the threshold flags at most this share of the training
    participants' calm ticks (out of fold); with ``per_kind_budget``, of each scenario
    kind's calm ticks too (a guarantee per conversation style, paid for in recall where
    the text model over-fires on one style's calm remarks: ``reports/design_sweep.md``).
    ``force``: write the bundle even when a guard rail refuses it (the manifest records
    why). ``base_bundle``: the bundle (NAME, NAME:VERSION or a folder) whose fusion a lab
    with fewer than
    ``MIN_FUSION_PARTICIPANTS`` training recordings keeps. ``fusion_inputs``: what the
    fusion reads (``stage2.FUSION_INPUTS``); ``"auto"`` cross-validates both on the training
    participants and keeps the gaze inputs unless the language-only model's out-of-fold F1
    on the calibration participants is higher. The default reads language only: on real
    people with real need labels gaze did not beat a time-only and a shuffled-label
    control (``reports/gaze_real_labels.md``), and the default bundle's real-input
    participants pair real gaze with scripted speech, so nothing it is trained on shows
    that gaze can keep or end a need; a lab whose recordings pair its users' gaze with
    their own labels gives it the weight its data supports with ``auto``.
    """

    name: str = "default"
    version: int | None = None
    seed: int = 0
    text: TextModelSpec = field(default_factory=lambda: TextModelSpec(kind="minilm"))
    engine: EngineParams = field(default_factory=default_engine_params)
    fusion: FusionSpec = field(default_factory=FusionSpec)
    forest: train_fusion.ForestSpec = field(default_factory=train_fusion.ForestSpec)
    fusion_target: Literal["binary", "levels"] = "binary"
    fusion_inputs: Literal["auto", "gaze_and_language", "language"] = "language"
    n_train_participants: int = 21
    n_heldout_participants: int = 21
    real_input: bool = True
    recordings: tuple[Path, ...] = ()
    heldout_share: float = 0.3
    cv_folds: int = 10
    false_alarm_budget: float = 0.10
    per_kind_budget: bool = False
    force: bool = False
    base_bundle: str = "default"
    text_report: bool = True
    vocabulary: tuple[str, ...] | None = None
    folder_speech: Literal["audio", "transcript"] = "audio"

    def __post_init__(self) -> None:
        if not 0.0 < self.false_alarm_budget < 1.0:
            raise ParameterError(f"expected a share in (0, 1), got {self.false_alarm_budget}",
                                 field="false_alarm_budget")
        if self.fusion_target == "levels" and self.fusion.kind != "forest":
            raise ParameterError("a five-level fusion needs the forest (--fusion-model forest)", field="fusion_target")
        if self.fusion_inputs not in ("auto", *stage2.FUSION_INPUTS):
            raise ParameterError(f"expected auto or one of {stage2.FUSION_INPUTS}, got {self.fusion_inputs!r}",
                                 field="fusion_inputs")
        if self.cv_folds < 2:
            raise ParameterError(f"expected at least 2 folds, got {self.cv_folds}", field="cv_folds")
        if self.folder_speech not in ("audio", "transcript"):
            raise ParameterError(f"expected audio or transcript, got {self.folder_speech!r}", field="folder_speech")
        if self.vocabulary is not None:
            try:
                check_entries(self.vocabulary, field="vocabulary", max_entries=MAX_BUNDLE_ENTRIES)
            except InputError as exc:
                raise ParameterError(exc.detail, field=exc.field) from None


class BuildRefusedError(BundleError):
    """A guard rail refused the bundle (the reasons are in the message)."""


def inputs_sha256(spec: BuildSpec) -> str:
    """Digest of everything the bundle is built from (sources, data — the frozen real-input
    sessions whole — and the spec)."""
    h = hashlib.sha256()
    frozen = sorted(str(p.relative_to(REPO)) for p in (REPO / "data" / "real_input").rglob("*.csv")
                    if p.parent.parent.name in ("train", "heldout"))
    for rel in (*_INPUT_FILES, *frozen):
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


def heldout_recordings(manifest: dict[str, Any]) -> list[Recording]:
    """Every held-out recording a bundle was evaluated on (all sets, in order)."""
    return [r for recs in heldout_sets(manifest).values() for r in recs]


def _base_fusion(spec: BuildSpec, models_dir: Path) -> tuple[Path, dict[str, Any]] | None:
    """The base bundle's folder and manifest, when its fusion can be kept for ``spec``."""
    try:
        if Path(spec.base_bundle).is_dir():
            folder = Path(spec.base_bundle)
        else:
            name, _, ver = spec.base_bundle.partition(":")
            folder = resolve_bundle(name, int(ver) if ver else None, models_dir=models_dir)
        ref = read_manifest(folder)
    except (HelpcueError, ValueError):
        return None
    return folder, dict(ref.manifest)


def build_bundle(spec: BuildSpec, models_dir: Path | None = None) -> Path:
    """Train and write one bundle version; returns its folder. :class:`BuildRefusedError` when
    a guard rail refuses it (see module docstring) and ``spec.force`` is off."""
    t0 = time.perf_counter()
    root_dir = models_dir or default_models_dir()
    root = root_dir / spec.name
    version = spec.version
    if version is None:
        existing = [int(p.name) for p in root.glob("*") if p.name.isdigit()]
        version = max(existing, default=0) + 1
    final = root / str(version)
    tmp = root / f".{version}.building"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    notes: list[str] = []

    # Stage 1: the text model.
    text_entry = train_and_export_text_model(spec.text, tmp)
    text = TextClassifier.load(tmp, text_entry)
    logger.info("stage 1: %s text model trained (%.1f s)", text_entry["kind"], time.perf_counter() - t0)

    # The task vocabulary, then the sessions (a folder's audio heard with it), and whether
    # they can train a fusion model of their own.
    if spec.vocabulary is not None:
        vocabulary, vocabulary_source = Vocabulary(spec.vocabulary), "given (--vocabulary)"
    else:
        vocabulary = load_task_vocabulary()
        vocabulary_source = "data/text/task_vocabulary.txt (from the train split: helpcue_export.task_vocabulary)"
    sets = select_sets(recordings=spec.recordings, heldout_share=spec.heldout_share, seed=spec.seed,
                       n_train=spec.n_train_participants, n_heldout=spec.n_heldout_participants,
                       real_input=spec.real_input and not spec.recordings, folder_speech=spec.folder_speech,
                       vocabulary=vocabulary)
    params = spec.engine
    base = None
    if spec.recordings and len(sets.train) < stage2.MIN_FUSION_PARTICIPANTS:
        base = _base_fusion(spec, root_dir)
        if base is None:
            raise BuildRefusedError(
                f"{len(sets.train)} training recordings are too few to train a fusion model (at least "
                f"{stage2.MIN_FUSION_PARTICIPANTS}), and the base bundle {spec.base_bundle!r} whose fusion would be "
                "kept cannot be read", field="recordings")
        params = EngineParams.from_dict(base[1]["engine"])
        notes.append(f"{len(sets.train)} training recordings are too few to train a fusion model (at least "
                     f"{stage2.MIN_FUSION_PARTICIPANTS}): kept the fusion of {base[1]['name']} v{base[1]['version']} "
                     "and chose only its threshold on your recordings")
        logger.warning(notes[-1])

    # DS1: the architecture over the labelled sessions.
    ds1_train = [train_fusion.compute_ds1(r, params, text) for r in sets.train]
    ds1_held = {k: [train_fusion.compute_ds1(r, params, text) for r in recs] for k, recs in sets.heldout.items()}
    ds1_hashes = {}
    for split, ds1s in [("train", ds1_train), *((f"heldout/{k}", v) for k, v in ds1_held.items())]:
        for i, d in enumerate(ds1s):
            p = tmp / "ds1" / split / f"{i:03d}_{d.name}.csv"
            train_fusion.write_ds1(d, p)
            ds1_hashes[str(p.relative_to(tmp))] = file_sha256(p)
    logger.info("DS1: %d training, %s held-out recordings (%.1f s)", len(ds1_train),
                {k: len(v) for k, v in ds1_held.items()}, time.perf_counter() - t0)

    # Stage 2: cross-validation, calibration, threshold, then the final model.
    layout = FeatureLayout.of(params)
    kinds = [scenario_of(r.metadata) for r in sets.train]
    fusion_entry, cv_report = _stage2(spec, params, ds1_train, sets.train_sources, kinds, base, tmp, notes)
    threshold = float(cv_report["threshold"])
    params = dataclasses.replace(params, fusion=dataclasses.replace(params.fusion, threshold=threshold))
    x_held = np.vstack([train_fusion.stack(v, layout)[0] for v in ds1_held.values() if v] or
                       [np.zeros((0, layout.n_features), np.float32)])

    files = {str(f): "" for f in text_entry["files"].values()} | {"fusion.onnx": ""}
    manifest: dict[str, Any] = {
        "format": MANIFEST_FORMAT,
        "name": spec.name,
        "version": version,
        "files": {f: file_sha256(tmp / f) for f in sorted(files)},
        "components": {"text": text_entry, "fusion": fusion_entry,
                       "vocabulary": {"entries": list(vocabulary.entries), "source": vocabulary_source}},
        "engine": params.to_dict(),
        "training": {
            "seed": spec.seed,
            "spec": _spec_dict(spec),
            "inputs_sha256": inputs_sha256(spec),
            "sessions": sets.manifest,
            "train_sources": {s: sets.train_sources.count(s) for s in sorted(set(sets.train_sources))},
            "ds1_sha256": ds1_hashes,
            "notes": notes,
        },
        "metrics": {"fusion_cv": cv_report},
    }
    _write_manifest(tmp, manifest)

    # Held-out participants, once, through the deployed engine (ONNX); then the guard rails.
    engine = NeedEngine.load(tmp)
    held = {k: evaluate.heldout_report(engine, recs, seed=spec.seed) for k, recs in sets.heldout.items() if recs}
    # The simulator proves mechanics, not usefulness: it gates only a bundle that has nothing else.
    gated = gated_reports(held)
    rails: dict[str, Any] = stage2.guard_rails(gated, budget=spec.false_alarm_budget) if gated else {
        "passed": True, "reasons": [], "warnings": ["no held-out recordings: the guard rails could not be checked"],
        "budget": spec.false_alarm_budget}
    for msg in rails["warnings"]:
        logger.warning("%s", msg)
    if not rails["passed"]:
        if not spec.force:
            shutil.rmtree(tmp, ignore_errors=True)
            raise BuildRefusedError("not written: " + "; ".join(rails["reasons"]) + " (--force writes it anyway; the "
                               "manifest then records this)", field="guard_rails")
        rails["forced"] = True
        logger.warning("written anyway (--force): %s", "; ".join(rails["reasons"]))
    manifest["metrics"]["heldout"] = held
    manifest["metrics"]["headline"] = headline(held)
    manifest["metrics"]["scenarios"] = scenario_summary(held)
    manifest["metrics"]["guard_rails"] = rails
    manifest["metrics"]["rate_hz"] = params.fusion.rate_hz
    if spec.text_report:
        from helpcue_export.text_report import evaluate_text_models, markdown_table

        text_report = evaluate_text_models(seed=spec.seed)
        manifest["metrics"]["text"] = {"report": text_report, "markdown": markdown_table(text_report)}
    manifest["golden"] = golden(engine, x_held)
    manifest["training"]["build_seconds"] = round(time.perf_counter() - t0, 1)
    _write_manifest(tmp, manifest)
    read_manifest(tmp)  # the checks a loader makes
    write_digest_file(tmp, manifest)
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    logger.info("bundle %s version %d written to %s (%.1f s)", spec.name, version, final, time.perf_counter() - t0)
    return final


def _stage2(spec: BuildSpec, params: EngineParams, ds1_train: Sequence[train_fusion.DS1], sources: Sequence[str],
            kinds: Sequence[str], base: tuple[Path, dict[str, Any]] | None, tmp: Path,
            notes: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The fusion component of the manifest and the cross-validation report (folds used,
    out-of-fold scores with baselines, calibration, threshold); ``kinds`` is each training
    recording's scenario (``helpcue_export.scenarios``), whose calm ticks each keep within
    the false-alarm budget."""
    layout = FeatureLayout.of(params)
    budget = spec.false_alarm_budget
    if base is not None:  # too few recordings: the base bundle's fusion, a threshold of our own
        folder, manifest = base
        entry = dict(manifest["components"]["fusion"])
        shutil.copy2(folder / str(entry["file"]), tmp / "fusion.onnx")
        entry["file"] = "fusion.onnx"
        entry["kept_from"] = f"{manifest['name']}/{manifest['version']}"
        engine_fusion = FusionModel.load(tmp, entry, layout=layout)
        x, levels, _g = train_fusion.stack(ds1_train, layout)
        p = engine_fusion.predict(x).p_need if len(x) else np.zeros(0)
        calm = ~train_fusion.help_target(levels).astype(bool)
        if calm.sum() >= 60:
            threshold = fusion_models.threshold_for_budget(p, calm, budget)
        else:
            threshold = float(manifest["engine"]["fusion"]["threshold"])
            notes.append(f"only {int(calm.sum())} calm ticks in the training recordings: kept the base threshold")
        report = stage2.ds1_report(ds1_train, p, threshold, layout) if len(x) else {}
        return entry, {"kept_fusion": entry["kept_from"], "threshold": threshold, "budget": budget,
                       "threshold_chosen_on": f"{len(ds1_train)} training recordings (in-sample)", "report": report}
    choices = ["gaze_and_language", "language"] if spec.fusion_inputs == "auto" else [spec.fusion_inputs]
    cvs = {inputs: stage2.cross_validate(ds1_train, layout=layout, spec=spec.fusion,
                                         kinds=kinds if spec.per_kind_budget else None,
                                         forest=spec.forest, target=spec.fusion_target, folds=spec.cv_folds,
                                         budget=budget, seed=spec.seed, sources=sources, inputs=inputs)
           for inputs in choices}
    scores = {inputs: stage2.calibration_f1(c) for inputs, c in cvs.items()}
    inputs = max(choices, key=lambda k: (scores[k], k == "gaze_and_language"))  # a tie keeps the gaze
    cv = cvs[inputs]
    if len(choices) > 1:
        notes.append(f"fusion inputs: {inputs} (out-of-fold F1 on the calibration participants: "
                     + ", ".join(f"{k} {v:.3f}" for k, v in scores.items()) + ")")
        logger.info("stage 2: %s", notes[-1])
    logger.info("stage 2: %s (%s, %s), out-of-fold F1 %s at threshold %.4f", spec.fusion.kind, inputs,
                cv.folds_note, cv.report["fusion"]["f1"], cv.threshold)
    model = stage2.fit_final(ds1_train, layout=layout, spec=spec.fusion, forest=spec.forest,
                             target=spec.fusion_target, seed=spec.seed, inputs=inputs)
    fusion_models.export_fusion(model, layout.n_features, tmp / "fusion.onnx")
    a, b = cv.calibration
    entry = {"file": "fusion.onnx", "model": spec.fusion.kind, "target": spec.fusion_target, "inputs": inputs,
             "classes": [int(c) for c in model.classes_.tolist()], "n_features": layout.n_features,
             "features": list(layout.names),
             "calibration": {"kind": "platt", "a": a, "b": b}}
    report = {"folds": cv.folds, "folds_note": cv.folds_note, "threshold": cv.threshold, "budget": budget,
              "threshold_chosen_on": f"out-of-fold predictions of {len(ds1_train)} training participants",
              "calibration": {"a": a, "b": b}, "report": cv.report, "inputs": inputs,
              "inputs_compared": {k: {"calibration_f1": scores[k], "threshold": c.threshold,
                                      "report": c.report["fusion"]} for k, c in cvs.items()}}
    return entry, report


def _write_manifest(folder: Path, manifest: dict[str, Any]) -> None:
    text = json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False)
    (folder / MANIFEST).write_text(text + "\n", encoding="utf-8")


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
    ap.add_argument("--text-weighting", choices=("source_balanced", "class_balanced"), default="source_balanced",
                    help="text model training weights: every source the same (default) or every class the same")
    ap.add_argument("--no-written-data", action="store_true",
                    help="train the text model on the corpora alone, without data/text/help_talk.csv")
    ap.add_argument("--fusion-model", choices=("monotone_gbt", "forest"), default="monotone_gbt",
                    help="monotone gradient-boosted trees (default) or the paper's random forest")
    ap.add_argument("--fusion-inputs", choices=("auto", "gaze_and_language", "language"),
                    default=BuildSpec.fusion_inputs,
                    help="what the fusion reads (default: %(default)s; gaze did not beat the controls on real "
                    "labels); auto: both cross-validated on the training participants, language only when it "
                    "scores higher out of fold (for recordings whose gaze and labels come from the same people)")
    ap.add_argument("--fusion-target", choices=("binary", "levels"), default="binary",
                    help="levels: the forest on the five levels (estimates then carry the level distribution)")
    ap.add_argument("--false-alarm-budget", type=float, default=0.10,
                    help="the threshold flags at most this share of the training participants' calm ticks "
                         "(default: %(default)s)")
    ap.add_argument("--per-kind-budget", action="store_true",
                    help="hold the false-alarm budget on each scenario kind of the training participants, not only "
                         "on all of them (fewer interruptions in the chattiest kind, at a cost in recall)")
    ap.add_argument("--force", action="store_true", help="write the bundle even when a guard rail refuses it")
    ap.add_argument("--base-bundle", default="default",
                    help="NAME[:VERSION] whose fusion a lab with too few recordings keeps (default: %(default)s)")
    ap.add_argument("--robot-position", type=_pair, default=None, metavar="X,Y",
                    help="where the robot is in the users' gaze angles (rad; default 0,0), the centre of the "
                         "region automatic calibration searches")
    ap.add_argument("--calibration", choices=("auto", "fixed"), default="auto",
                    help="how sessions find Center: from the gaze (auto) or at the robot position (fixed)")
    ap.add_argument("--no-real-input", action="store_true", help="train on simulated sessions only")
    ap.add_argument("--recordings", type=Path, nargs="*", default=(), help="labelled recording folders")
    ap.add_argument("--no-text-report", action="store_true", help="skip the text-model CV report (~1 min)")
    ap.add_argument("--vocabulary", type=Path, default=None, metavar="FILE",
                    help="the bundle's task vocabulary, one word or phrase a line, at most 100 (default: "
                         "data/text/task_vocabulary.txt)")
    ap.add_argument("--folder-speech", choices=("audio", "transcript"), default="audio",
                    help="what a recording folder with audio and transcript.csv trains on (default: %(default)s, "
                         "through the server's speech recognition)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    engine = default_engine_params()
    if args.robot_position is not None:
        engine = dataclasses.replace(engine, gaze_analyzer=dataclasses.replace(
            engine.gaze_analyzer, robot_x_rad=args.robot_position[0], robot_y_rad=args.robot_position[1]))
    engine = dataclasses.replace(engine, calibration=dataclasses.replace(engine.calibration, mode=args.calibration))
    try:
        vocabulary = (read_vocabulary_file(args.vocabulary, max_entries=MAX_BUNDLE_ENTRIES).entries
                      if args.vocabulary is not None else None)
        spec = BuildSpec(
            name=args.name,
            version=args.version,
            seed=args.seed,
            text=TextModelSpec(kind=args.text_model, question_words=not args.no_question_words,
                               negations=not args.no_negations, written_data=not args.no_written_data,
                               weighting=args.text_weighting, seed=args.seed),
            engine=engine,
            fusion=FusionSpec(kind=args.fusion_model),
            fusion_target=args.fusion_target,
            fusion_inputs=args.fusion_inputs,
            false_alarm_budget=args.false_alarm_budget,
            per_kind_budget=args.per_kind_budget,
            force=args.force,
            base_bundle=args.base_bundle,
            real_input=not args.no_real_input,
            recordings=tuple(args.recordings),
            text_report=not args.no_text_report,
            vocabulary=vocabulary,
            folder_speech=args.folder_speech,
        )
        print(build_bundle(spec, args.models_dir))
    except HelpcueError as exc:
        print(f"build_bundle: {exc}", file=sys.stderr)
        return 1
    return 0


def _pair(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in radians, got {text!r}") from None
    return x, y


if __name__ == "__main__":
    raise SystemExit(main())
