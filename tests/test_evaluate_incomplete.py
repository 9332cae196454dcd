"""``helpcue evaluate`` without the shared data folder says that its real-input set is
incomplete, in its output and in its saved report, instead of quietly reporting its
headline on part of the set.

The command runs as a user runs it, in its own process, with ``HELPCUE_SHARED_DIR``
pointing at an empty folder: the FACSvatar gaze track (LGPL, never vendored) is then not
on this machine and its sessions are left out.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpcue_export.training_sets import REAL_INPUT

REPO = Path(__file__).resolve().parents[1]
FACSVATAR = "data/openface/FACSvatar_2people_60fps_p0_clean.csv"


@pytest.mark.slow
def test_evaluate_without_the_shared_data_warns_in_its_output_and_report(tmp_path: Path) -> None:
    shared = tmp_path / "empty-shared"
    shared.mkdir()
    out = tmp_path / "reports"
    env = {**os.environ, "HELPCUE_SHARED_DIR": str(shared)}
    done = subprocess.run([sys.executable, "-m", "helpcue.cli", "evaluate", "--out", str(out)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=1200, check=False)
    assert done.returncode == 0, done.stderr

    tracks = REAL_INPUT["heldout"]["tracks"]
    per_track = REAL_INPUT["heldout"]["per_track"]
    expected = (f"the real-input set is incomplete: {per_track * (len(tracks) - 1)} of {per_track * len(tracks)} "
                f"sessions, {len(tracks) - 1} of {len(tracks)} gaze tracks; missing gaze track facsvatar_p0: "
                f"{shared / FACSVATAR} is not on this machine (the track is not vendored: it lives in the shared "
                "data folder only, which HELPCUE_SHARED_DIR names, else ../shared beside the repository). Its "
                "figures are of that part only, not of the whole set the README and reports/evaluation.json quote")
    assert f"helpcue evaluate: warning: {expected}\n" in done.stderr
    printed = done.stdout.splitlines()
    assert printed[0].startswith("bundle: ") and printed[2] == f"**Warning:** {expected}"

    report = json.loads((out / "evaluation.json").read_text(encoding="utf-8"))
    assert report["warnings"] == [expected]
    real = report["real_input"]
    assert real["tracks"] == ["pexels_woman"] and real["sessions"]["sessions"] == per_track
    assert real["sessions_expected"] == per_track * len(tracks)
    assert list(real["missing_tracks"]) == ["facsvatar_p0"]
    assert real["all"]["recordings"] == per_track
    assert (out / "evaluation.md").read_text(encoding="utf-8").startswith(f"**Warning:** {expected}\n")


def test_a_complete_set_has_no_warning() -> None:
    from helpcue_export.evaluate import render_markdown

    assert not render_markdown({"warnings": [], "real_input": None}).startswith("**Warning:**")
    assert render_markdown({"warnings": ["w"]}).startswith("**Warning:** w\n")
