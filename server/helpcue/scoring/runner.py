"""Score one recording with the engine: inputs → the stream a client would send → estimates.

Same engine, same answer. A recording is turned into the sequence of inputs a robot
would stream for it (files: every input in originating-time order, as
``helpcue_client.sources.merge`` sends them; an MCAP recording: its inputs in the order
they arrived), perception runs as the server's does, and the engine is driven by the
server's rule, through the same driver (:mod:`helpcue.driver`): after each input the
session advances to its watermark (:func:`helpcue.watermark.watermark_s`), and ``End``
advances to the newest input. So ``helpcue score`` and a
live session give identical estimates for the same inputs, utterances that would arrive
late included.

Where batching pays it is used: gaze between two other inputs is pushed as one block of
arrays; all ticks of the recording go through fusion in one call; decode, vision and
speech recognition run on separate threads. Utterances are scored one text-model call
each, as the server scores them: a batched MiniLM call pads texts and changes P(help) in
the 7th digit, which would break the equality.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from helpcue.engine import NeedEngine
from helpcue.inputs import NeedEstimate
from helpcue.observer import SessionInfo, SessionObserver, SessionWatch
from helpcue.recordings.labels import LabelSpan, level_indices_at, read_labels_csv
from helpcue.scoring.files import drive_files
from helpcue.scoring.inputs import ScoreInput
from helpcue.scoring.offline import ScoredUtterance, compare_estimates
from helpcue.scoring.options import ScoreOptions
from helpcue.scoring.replay import read_recording, recorded_machine, replay_engine, replay_ops

__all__ = ["ScoreOptions", "ScoreResult", "ScoredUtterance", "score_input"]

logger = logging.getLogger(__name__)


@dataclass
class ScoreResult:
    """Everything ``helpcue score`` knows about one scored recording."""

    name: str
    kind: str
    paths: dict[str, str]
    estimates: list[NeedEstimate]
    utterances: list[ScoredUtterance]
    labels: tuple[LabelSpan, ...]
    duration_s: float
    threshold: float
    bundle: str
    bundle_version: int
    #: How the bundle version was chosen (``"recorded in the session"`` for an MCAP replay
    #: on its own version, else :attr:`ScoreOptions.bundle_source`).
    bundle_source: str = ""
    timings_s: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    #: MCAP only: the reproduced estimates compared with the recorded ones.
    replay: dict[str, Any] | None = None


# ---------------------------------------------------------------------------- one recording


def label_warnings(labels: Sequence[LabelSpan], duration_s: float, estimates: Sequence[NeedEstimate]) -> list[str]:
    """Warnings for labels that do not fit the recording: spans after its end, and
    labels that cover no estimate at all (so nothing is scored)."""
    if not labels:
        return []
    out: list[str] = []
    late = [s for s in labels if s.start_s >= duration_s]
    if late:
        first = min(late, key=lambda s: s.start_s)
        out.append(f"labels: {len(late)} of {len(labels)} span(s) start after the end of the recording "
                   f"({duration_s:.1f} s), the first [{first.start_s:g}, {first.end_s:g})")
    if estimates and not np.any(level_indices_at(labels, [e.t_s for e in estimates]) >= 0):
        out.append("labels: no estimate falls in a labelled span; nothing is scored")
    return out


def score_input(
    spec: ScoreInput,
    engine: NeedEngine,
    options: ScoreOptions | None = None,
    *,
    progress: Callable[[str, int], Callable[[int], None]] | None = None,
    observer: SessionObserver | None = None,
) -> ScoreResult:
    """Score one recording. ``progress(label, total)`` may return a per-item tick callback;
    ``observer`` watches it as a live session is watched (:mod:`helpcue.observer`).

    Raises :class:`~helpcue.errors.HelpcueError` for a recording that cannot be scored.
    """
    watch = None if observer is None else observer.watch(SessionInfo.of(spec.name, engine, spec.kind))
    try:
        return _score(spec, engine, options, progress, watch)
    finally:
        if watch is not None:
            watch.close()


def _score(
    spec: ScoreInput,
    engine: NeedEngine,
    options: ScoreOptions | None,
    progress: Callable[[str, int], Callable[[int], None]] | None,
    watch: SessionWatch | None,
) -> ScoreResult:
    opts = options or ScoreOptions()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    warnings: list[str] = []
    counts: dict[str, int] = {}
    labels: tuple[LabelSpan, ...] = ()
    replay: dict[str, Any] | None = None
    duration = 0.0

    recorded: list[Any] | None = None
    machine: dict[str, Any] | None = None
    source = opts.bundle_source
    if spec.kind == "mcap":
        recording = read_recording(spec, timings)
        engine, why = replay_engine(recording, engine, given=opts.bundle_given,
                                    allow_other_bundle=opts.allow_other_bundle, models_dir=opts.models_dir)
        source = why or source
        run, duration = replay_ops(recording, engine, opts.lateness_budget_s, opts.perception, timings,
                                      warnings, counts, progress, watch=watch, models_dir=opts.models_dir)
        recorded = recording.estimates
        machine = recorded_machine(recording)
    else:
        files = drive_files(spec, engine, opts, timings, warnings, counts, progress, watch=watch)
        run, duration, labels = files.run, files.duration_s, files.labels
    if spec.labels is not None:
        labels = read_labels_csv(spec.labels)
    t0 = time.perf_counter()
    estimates = run.fuse()
    timings["fusion"] = time.perf_counter() - t0
    if watch is not None:
        watch.estimates(estimates)
    warnings[:0] = list(spec.notes)
    warnings += label_warnings(labels, duration, estimates)
    timings["text"] = run.text_s
    timings["engine"] = run.engine_s
    if recorded is not None:
        replay = {**compare_estimates(recorded, estimates), "machine": machine}
    timings["total"] = time.perf_counter() - t_start
    counts["estimates"] = len(estimates)
    counts["utterances"] = len(run.utterances)
    counts["late_utterances"] = run.session.state.late_utterances
    counts["inputs_rejected"] = len(run.rejected)
    warnings += run.rejected[:20]
    engine_ = run.session.engine
    return ScoreResult(
        name=spec.name, kind=spec.kind, paths=spec.paths(), estimates=estimates, utterances=run.utterances,
        labels=labels, duration_s=duration, threshold=engine_.params.fusion.threshold, bundle=engine_.name,
        bundle_version=engine_.version, bundle_source=source, timings_s=timings, counts=counts, warnings=warnings,
        replay=replay,
    )
