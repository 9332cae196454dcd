"""Which labelled sessions a bundle is trained on and which it is held out on.

Without a lab's recordings the default sets are (``docs/training.md``):

* **training participants** — 21 simulated sessions (``helpcue_export.simulate``, seed
  ``seed``, split ``train``) and 40 real-input sessions (real gaze of the vendored py-feat
  clip through our vision, the train split's utterances spoken by espeak-ng, heard through
  the server's own speech recognition: ``helpcue_export.real_input``), 4 of each of its
  ten conversation scenarios (``helpcue_export.scenarios``);
* **held-out participants** — 21 other simulated sessions (seed ``seed + 1000``, split
  ``heldout``) and 30 real-input sessions of the same track with the held-out split's
  utterances and other seeds (so voices and rates), 3 of each scenario. The real-input
  evaluation of ``helpcue evaluate`` adds the FACSvatar track (never trained on) where
  ``../shared`` is present, 30 sessions more.

With ``--recordings`` the lab's folders are split by recording: ``heldout_share`` of them
(at least one when there are two or more) held out, the rest trained on. A folder with
audio (``speech.wav``, ...) is heard as the server would hear it: its audio through the
server's voice activity detection and speech recognition, with the bundle's task
vocabulary (:func:`read_training_recording`), unless ``folder_speech="transcript"`` and
it has a ``transcript.csv``. The manifest says, per recording, where its utterances came
from (``utterances_from``: ``asr``, ``transcript`` or ``none``).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from helpcue.recordings.folder_audio import find_folder_audio
from helpcue.recordings.folders import Recording, read_recording_dir
from helpcue.vocabulary import NO_VOCABULARY, Vocabulary

from helpcue_export.real_input_data import REAL_INPUT as _REAL_INPUT
from helpcue_export.real_input_data import frozen_sessions

__all__ = ["REAL_INPUT", "TrainingSets", "heldout_sets", "read_training_recording", "real_input_sessions",
           "select_sets"]

logger = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]

#: The real-input sets (defined with their frozen data: :data:`helpcue_export.real_input_data.REAL_INPUT`).
REAL_INPUT = _REAL_INPUT


def real_input_sessions(which: str, tracks: Sequence[str] | None = None) -> list[Path]:
    """The cached real-input session folders of ``which`` (``train`` or ``heldout``), built
    on first use (espeak-ng and the speech recogniser: minutes), optionally of some tracks only."""

    folders = frozen_sessions(REPO / ".cache" / "real_input", REAL_INPUT[which])
    if tracks is None:
        return folders
    return [f for f in folders if any(f"-{t}-" in f.name for t in tracks)]


@dataclass(frozen=True)
class TrainingSets:
    """Training participants (with the source of each) and the named held-out sets."""

    train: list[Recording]
    train_sources: list[str]
    heldout: dict[str, list[Recording]]
    manifest: dict[str, Any]


def read_training_recording(folder: Path, *, folder_speech: str = "audio",
                            vocabulary: Vocabulary = NO_VOCABULARY) -> tuple[Recording, str]:
    """A lab's recording folder as training sees it, and where its utterances came from:
    ``"asr"`` (its audio through the server's speech stage with ``vocabulary``, then the
    folder's ``vocabulary.txt`` words first), ``"transcript"`` (``transcript.csv``) or
    ``"none"``. With both audio and a transcript, ``folder_speech`` picks (``"audio"``:
    what the server would hear; ``"transcript"``: the clean transcript)."""
    from helpcue.scoring.stages import transcribe_folder_audio

    rec = read_recording_dir(folder)
    if find_folder_audio(folder) is None or (folder_speech == "transcript" and rec.utterances):
        return rec, "transcript" if rec.utterances else "none"
    heard = transcribe_folder_audio(folder, vocabulary=vocabulary)
    assert heard is not None  # the folder has audio (checked above)
    for w in heard.warnings:
        logger.warning("%s: %s", folder, w)
    return dataclasses.replace(rec, utterances=tuple(sorted(heard.utterances, key=lambda u: u.end_s))), "asr"


def select_sets(*, recordings: Sequence[Path], heldout_share: float, seed: int, n_train: int, n_heldout: int,
                real_input: bool, folder_speech: str = "audio", vocabulary: Vocabulary = NO_VOCABULARY) -> TrainingSets:
    """The sets of a build (see module docstring)."""
    if recordings:
        read = [(read_training_recording(p, folder_speech=folder_speech, vocabulary=vocabulary), p)
                for p in recordings]
        heard_from = {rec.name: how for (rec, how), _p in read}
        pairs = sorted(((rec, p) for (rec, _how), p in read), key=lambda rp: rp[0].name)
        order = np.random.default_rng(seed).permutation(len(pairs))
        n_held = max(1, round(heldout_share * len(pairs))) if len(pairs) > 1 else 0
        held_pairs = [pairs[i] for i in sorted(order[:n_held].tolist())]
        train_pairs = [pairs[i] for i in sorted(order[n_held:].tolist())]
        source: dict[str, Any] = {
            "kind": "recordings",
            "train": [r.name for r, _ in train_pairs],
            "heldout": [r.name for r, _ in held_pairs],
            "heldout_paths": [str(p.resolve()) for _, p in held_pairs],
            "folder_speech": folder_speech,
            "utterances_from": {name: heard_from[name] for name in sorted(heard_from)},
        }
        return TrainingSets([r for r, _ in train_pairs], ["recordings"] * len(train_pairs),
                            {"recordings": [r for r, _ in held_pairs]}, source)
    from helpcue_export.simulate import simulate_participants

    train = simulate_participants(n_train, seed=seed, split="train")
    sources = ["simulated"] * len(train)
    held: dict[str, list[Recording]] = {
        "simulated": simulate_participants(n_heldout, seed=seed + 1000, split="heldout")}
    source = {
        "kind": "simulated+real_input" if real_input else "simulated",
        "train": {"n": n_train, "seed": seed, "split": "train"},
        "heldout": {"n": n_heldout, "seed": seed + 1000, "split": "heldout"},
    }
    if real_input:
        real = [read_recording_dir(p) for p in real_input_sessions("train")]
        train += real
        sources += ["real_input"] * len(real)
        held["real_input"] = heldout_real_input(trainable_only=True)
        source["real_input"] = {"train": REAL_INPUT["train"] | {"tracks": list(REAL_INPUT["train"]["tracks"])},
                                "heldout_tracks": ["pexels_woman"]}
    return TrainingSets(train, sources, held, source)


def heldout_real_input(*, trainable_only: bool) -> list[Recording]:
    """The held-out real-input sessions: of the vendored track only (``trainable_only``,
    the same on every machine), or of every track on this machine."""
    tracks = ("pexels_woman",) if trainable_only else None
    return [read_recording_dir(p) for p in real_input_sessions("heldout", tracks)]


def heldout_sets(manifest: dict[str, Any]) -> dict[str, list[Recording]]:
    """Regenerate (or re-read) the held-out sets a bundle was evaluated on."""
    src = manifest["training"]["sessions"]
    if src["kind"] == "recordings":
        entries = manifest["components"].get("vocabulary", {}).get("entries", [])
        vocabulary = Vocabulary(tuple(entries))
        how = str(src.get("folder_speech", "transcript"))
        return {"recordings": [read_training_recording(Path(p), folder_speech=how, vocabulary=vocabulary)[0]
                               for p in src["heldout_paths"]]}
    from helpcue_export.simulate import simulate_participants

    h = src["heldout"]
    out: dict[str, list[Recording]] = {
        "simulated": simulate_participants(int(h["n"]), seed=int(h["seed"]), split=str(h["split"]))}
    if "real_input" in src:
        out["real_input"] = heldout_real_input(trainable_only=True)
    return out
