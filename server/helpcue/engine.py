"""The need engine: a loaded bundle, and sessions that turn inputs into need estimates.

This is the one engine the gRPC servicer, the batch scorer, training (DS1) and the tests
all drive::

    engine = NeedEngine.load()                  # default bundle, highest version
    session = engine.new_session()
    session.push_gaze(GazeSample(t_s=0.0, gaze_angle_x=0.01, gaze_angle_y=0.4))
    session.push_utterance(Utterance(0.2, 1.1, "where does this piece go"))
    estimates = session.advance(until_s=1.5)    # every tick with time <= 1.5 s
    blob = session.snapshot()                   # ... later, elsewhere:
    session = engine.restore_session(blob)

:meth:`NeedEngine.advance_many` advances many sessions with one fusion call. The engine
holds no clock and does no I/O after loading; the same inputs give byte-identical
estimates.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from helpcue.bundle import BundleRef, read_manifest, resolve_bundle
from helpcue.errors import BundleError, InputError
from helpcue.fusion import LEVEL_NAMES, MODALITIES, FusionModel
from helpcue.fusion_input import FeatureLayout
from helpcue.inputs import GazeSample, NeedEstimate, RobotSpeech, Utterance
from helpcue.session import MAX_SNAPSHOT_LEAD_S, SessionState, Tick
from helpcue.text import TextClassifier
from helpcue.vocabulary import Vocabulary

__all__ = ["NeedEngine", "Session"]


class NeedEngine:
    """A bundle's models, loaded once and shared by any number of sessions."""

    def __init__(self, ref: BundleRef, text: TextClassifier, fusion: FusionModel) -> None:
        self.ref = ref
        self.params = ref.params
        self.text = text
        self.fusion = fusion

    @property
    def name(self) -> str:
        return self.ref.name

    @property
    def version(self) -> int:
        return self.ref.version

    @property
    def vocabulary(self) -> Vocabulary:
        """The bundle's task vocabulary (for the speech recogniser; :mod:`helpcue.vocabulary`)."""
        return self.ref.vocabulary

    @classmethod
    def load(
        cls,
        path: Path | None = None,
        *,
        name: str = "default",
        version: int | None = None,
        models_dir: Path | None = None,
    ) -> NeedEngine:
        """Load a bundle folder (``path``), or ``name``/``version`` from the repository."""
        folder = path if path is not None else resolve_bundle(name, version, models_dir=models_dir)
        ref = read_manifest(folder)
        comps = ref.manifest["components"]
        text = TextClassifier.load(folder, comps["text"])
        fusion = FusionModel.load(folder, comps["fusion"], layout=FeatureLayout.of(ref.params))
        return cls(ref, text, fusion)

    def new_session(
        self, *, start_s: float = 0.0, center_offset_x_rad: float = 0.0, center_offset_y_rad: float = 0.0,
        calibration: Literal["auto", "fixed"] | None = None,
    ) -> Session:
        """A fresh session whose clock starts at ``start_s`` (ticks from there on).

        Center: ``calibration="auto"`` finds it from the user's gaze
        (:mod:`helpcue.calibration`); ``"fixed"`` puts it at the bundle's robot position
        plus the offsets; None (the default) is ``fixed`` when an offset is non-zero, else
        the bundle's mode (``auto`` unless the bundle says otherwise)."""
        for name, v in (("center_offset_x_rad", center_offset_x_rad), ("center_offset_y_rad", center_offset_y_rad)):
            if not (isinstance(v, (int, float)) and abs(v) <= 1.0):
                raise InputError(f"expected radians in [-1, 1], got {v!r}", field=f"calibration.{name}")
        state = SessionState(
            self.params,
            start_s=start_s,
            center_offset_x_rad=float(center_offset_x_rad),
            center_offset_y_rad=float(center_offset_y_rad),
            calibration=calibration,
        )
        return Session(self, state)

    def restore_session(self, data: bytes | Mapping[str, Any], *,
                        max_lead_s: float = MAX_SNAPSHOT_LEAD_S) -> Session:
        """A session continued from :meth:`Session.snapshot` bytes of this bundle (or those
        bytes decoded once by :meth:`SessionState.read_snapshot`); every value is checked
        first (:meth:`SessionState.restore`)."""
        data = SessionState.read_snapshot(data)
        extra = data.get("extra", {})
        if not isinstance(extra, dict) or extra.get("bundle") != self.name \
                or extra.get("bundle_version") != self.version:
            extra = extra if isinstance(extra, dict) else {}
            raise InputError(
                f"snapshot is of bundle {extra.get('bundle')!r} version {extra.get('bundle_version')!r}, "
                f"this engine runs {self.name!r} version {self.version}",
                field="snapshot.bundle",
            )
        return Session(self, SessionState.restore(self.params, data, max_lead_s=max_lead_s))

    def score_texts(self, texts: Sequence[str]) -> np.ndarray:
        """P(help) of each text under the bundle's text model."""
        return self.text.predict(texts)

    def advance_many(self, items: Sequence[tuple[Session, float]]) -> list[list[NeedEstimate]]:
        """Advance each session to its ``until_s``, with one fusion call for all ticks."""
        ticks_per = []
        for session, until in items:
            if session.engine is not self:
                raise BundleError("session belongs to another engine", field="session")
            ticks_per.append(session.state.collect(until))
        return self.estimates(ticks_per)

    def estimates(self, ticks_per: Sequence[Sequence[Tick]]) -> list[list[NeedEstimate]]:
        """Fuse component ticks (of one or many sessions) into estimates, in one call."""
        flat = [t for ticks in ticks_per for t in ticks]
        if not flat:
            return [[] for _ in ticks_per]
        out = self.fusion.predict(np.stack([t.window for t in flat]))
        threshold = self.params.fusion.threshold
        name, version = self.name, self.version
        p_all = out.p_need.tolist()
        attr_all = out.attribution.tolist()
        levels_all = out.levels.tolist() if out.levels is not None else None
        result: list[list[NeedEstimate]] = []
        i = 0
        for ticks in ticks_per:
            ests = []
            for t in ticks:
                p = p_all[i]
                ests.append(
                    NeedEstimate(
                        t_s=t.t_s,
                        p_need=p,
                        needs_help=p >= threshold,
                        mutual_gaze=t.mutual_gaze,
                        confirmatory_gaze=t.confirmatory_gaze,
                        language=t.language,
                        gaze_direction=t.gaze_direction,
                        last_utterance=t.last_utterance,
                        attribution=dict(zip(MODALITIES, attr_all[i], strict=True)),
                        levels=dict(zip(LEVEL_NAMES, levels_all[i], strict=True)) if levels_all is not None else {},
                        bundle=name,
                        bundle_version=version,
                        center_x_rad=t.center[0] if t.center is not None else None,
                        center_y_rad=t.center[1] if t.center is not None else None,
                        center_source=t.center_source,
                    )
                )
                i += 1
            result.append(ests)
        return result


class Session:
    """One user's session on one engine: push inputs, advance, snapshot."""

    def __init__(self, engine: NeedEngine, state: SessionState) -> None:
        self.engine = engine
        self.state = state

    def push_gaze(self, sample: GazeSample) -> None:
        self.state.push_gaze(sample)

    def push_gaze_arrays(
        self,
        t_s: np.ndarray,
        gaze_angle_x: np.ndarray,
        gaze_angle_y: np.ndarray,
        confidence: np.ndarray,
        face: np.ndarray,
    ) -> None:
        self.state.push_gaze_arrays(t_s, gaze_angle_x, gaze_angle_y, confidence, face)

    def push_utterance(self, utterance: Utterance) -> float:
        """Score the utterance with the text model and add it; returns its P(help)."""
        p = float(self.engine.text.predict([utterance.text])[0])
        self.state.push_language(utterance, p)
        return p

    def push_utterances(self, utterances: Sequence[Utterance]) -> np.ndarray:
        """Score many utterances in one text-model call and add them."""
        if not utterances:
            return np.zeros(0)
        ps = self.engine.text.predict([u.text for u in utterances])
        for u, p in zip(utterances, ps.tolist(), strict=True):
            self.state.push_language(u, p)
        return ps

    def push_robot_speech(self, speech: RobotSpeech) -> None:
        self.state.push_robot_speech(speech)

    def advance(self, until_s: float | None = None) -> list[NeedEstimate]:
        """Estimates for every tick up to ``until_s`` (default: the last gaze sample)."""
        if until_s is None:
            last = self.state.last_gaze_s
            until_s = last if last is not None else -1.0
        return self.engine.estimates([self.state.collect(until_s)])[0]

    def finish(self) -> list[NeedEstimate]:
        """Estimates up to the latest input of any stream (the end of a recording)."""
        last = self.state.last_input_s
        return [] if last is None else self.advance(last)

    def snapshot(self, **extra: Any) -> bytes:
        """The session's state as JSON bytes, naming its bundle; ``extra`` is stored alongside
        (the op-stream driver keeps its watermark there: :meth:`helpcue.driver.SessionDriver.snapshot`)."""
        return self.state.snapshot(bundle=self.engine.name, bundle_version=self.engine.version, **extra)
