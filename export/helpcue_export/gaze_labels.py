"""Real gaze with real need labels as recordings: the badrobotsIRL participants.

A *gaze-label set* is a folder with one sub-folder per participant, each holding
``gaze.csv`` (OpenFace 2.x style: ``frame, face_id, timestamp, confidence, success,
gaze_angle_x, gaze_angle_y``, read by :func:`helpcue.openface.read_openface_csv`) and
``labels.csv`` (``start_s,end_s,level``, read by :func:`helpcue.recordings.labels.read_labels_csv`).
Each participant becomes one :class:`~helpcue.recordings.folders.Recording` with its gaze
and labels, **no utterances and no robot speech** (the data has no speech), Center found
automatically whatever the bundle's default (OpenFace's vertical bias, ``docs/calibration.md``),
and its duration the later of the last gaze
sample and the last label's end.

The badrobotsIRL set (MIT; ``data/gaze_labels/badrobots/NOTICE.md``) is vendored under
``data/gaze_labels/badrobots``, and :func:`load_badrobots` reads that copy, so every
machine gets the same 12 participants; without it, the shared data folder
(:func:`helpcue_export.shared_data.shared_data_dir`); without either, an empty list and a
logged warning. Read the NOTICE before training on it: session time is a confound there.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

from helpcue.calibration import CenterSetting
from helpcue.openface import read_openface_csv
from helpcue.recordings.folders import GAZE_FILE, LABELS_FILE, Recording
from helpcue.recordings.labels import read_labels_csv

from helpcue_export.shared_data import REPO, shared_data_dir

__all__ = ["BADROBOTS", "VENDORED_DIR", "badrobots_dir", "load_badrobots", "read_gaze_label_folder",
           "read_gaze_label_set"]

logger = logging.getLogger(__name__)

#: Where the set lies below a data folder (the repository's ``data/`` or the shared one).
BADROBOTS = Path("gaze_labels") / "badrobots"
#: The vendored copy, read first.
VENDORED_DIR = REPO / "data" / BADROBOTS

_SOURCE = "badrobotsIRL (IRL-CT/badrobotsIRL, commit 711462c), MIT"


def _participant_order(folder: Path) -> tuple[int, str]:
    """p2nodbot before p14nodbot: by the first number in the name, then the name."""
    m = re.search(r"\d+", folder.name)
    return (int(m.group()) if m else -1, folder.name)


def read_gaze_label_folder(folder: Path) -> Recording:
    """One participant's folder as a recording: its gaze and labels, no speech."""
    gaze = read_openface_csv(folder / GAZE_FILE)
    labels = read_labels_csv(folder / LABELS_FILE)
    ends = [gaze[-1].t_s if gaze else 0.0, labels[-1].end_s if labels else 0.0]
    metadata = {"source": _SOURCE, "gaze": "real: OpenFace 2.x gaze angles", "speech": "none",
                "labels": "real: hand-coded confusion, frustration or quitting = level 3, the rest 0"}
    return Recording(folder.name, gaze, (), (), labels, max(ends), metadata, CenterSetting("auto"))


def read_gaze_label_set(folder: Path) -> list[Recording]:
    """Every participant of a gaze-label set, in participant order (p2 before p14).

    A sub-folder without both ``gaze.csv`` and ``labels.csv`` is not a participant and is
    skipped. A missing ``folder`` gives ``[]`` and a warning.
    """
    if not folder.is_dir():
        logger.warning("no gaze-label set at %s: no participants read", folder)
        return []
    parts = [p for p in folder.iterdir() if p.is_dir() and (p / GAZE_FILE).is_file() and (p / LABELS_FILE).is_file()]
    return [read_gaze_label_folder(p) for p in sorted(parts, key=_participant_order)]


def badrobots_dir(*, vendored_dir: Path = VENDORED_DIR) -> Path | None:
    """The badrobotsIRL folder to read: the vendored copy, else the shared one, else None."""
    for folder in (vendored_dir, shared_data_dir() / BADROBOTS):
        if folder.is_dir():
            return folder
    return None


def load_badrobots(*, vendored_dir: Path = VENDORED_DIR) -> list[Recording]:
    """The badrobotsIRL participants as recordings (see the module docstring), or ``[]``
    with a warning naming both places looked in when neither holds the set.
    ``vendored_dir`` is where the vendored copy is looked for first."""
    folder = badrobots_dir(vendored_dir=vendored_dir)
    if folder is None:
        logger.warning("the badrobotsIRL gaze-label set is in neither %s nor %s: no participants read",
                       vendored_dir, shared_data_dir() / BADROBOTS)
        return []
    if folder != vendored_dir:
        logger.warning("the vendored badrobotsIRL copy (%s) is missing; reading %s", vendored_dir, folder)
    return read_gaze_label_set(folder)
