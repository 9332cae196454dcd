"""``docs/training.md`` "How many recordings" states the build's rule; here the rule is
read off the code that applies it: labelled recording folders (real files, two gaze
samples and a label each) split by :func:`helpcue_export.training_sets.select_sets` with
the build's held-out share, against ``stage2.MIN_FUSION_PARTICIPANTS``."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpcue.inputs import GazeSample
from helpcue.openface import write_openface_csv
from helpcue.recordings.labels import LabelSpan, write_labels_csv
from helpcue_export.build_bundle import BuildSpec
from helpcue_export.stage2 import MIN_FUSION_PARTICIPANTS
from helpcue_export.training_sets import select_sets

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "training.md"


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("recordings")
    out = []
    for i in range(40):
        folder = root / f"p{i:02d}"
        folder.mkdir()
        write_openface_csv([GazeSample(t_s=t, gaze_angle_x=0.0, gaze_angle_y=0.0) for t in (0.0, 1.0)],
                           folder / "gaze.csv")
        write_labels_csv([LabelSpan(0.0, 1.0, "3")], folder / "labels.csv")
        out.append(folder)
    return out


def split(folders: list[Path], n: int) -> tuple[int, int]:
    """(held out, trained on) of the first ``n`` folders, as the build splits them."""
    sets = select_sets(recordings=folders[:n], heldout_share=BuildSpec().heldout_share, seed=0, n_train=0,
                       n_heldout=0, real_input=False, folder_speech="transcript")
    return len(sets.heldout["recordings"]), len(sets.train)


def test_the_documented_counts_are_the_builds(folders: list[Path]) -> None:
    section = DOC.read_text(encoding="utf-8").split("## How many recordings\n", 1)[1].split("\n## ", 1)[0]
    doc = " ".join(section.split())  # lines joined
    assert f"**A fusion of its own needs {MIN_FUSION_PARTICIPANTS} training recordings**" in doc
    own = min(n for n in range(1, 41) if split(folders, n)[1] >= MIN_FUSION_PARTICIPANTS)
    assert own == 11 and f"**{own} recordings** (3 held out)" in doc
    ten = min(n for n in range(1, 41) if split(folders, n)[0] >= 10)
    assert ten == 32 and f"**{ten} recordings** (10 held out, 22 trained on)" in doc
    rows = {1: (0, 1), 11: (3, 8), 32: (10, 22)}
    for n, (held, trained) in rows.items():
        assert split(folders, n) == (held, trained)
        assert f"| {n} | {held} | {trained} |" in doc
    assert [split(folders, n) for n in (2, 10)] == [(1, 1), (3, 7)]
    assert "| 2–10 | 1–3 | 1–7 |" in doc
