"""``helpcue score --ray ADDRESS`` on a real two-node Ray cluster started by the test
(``tests/ray_cluster.py``: ``ray start --head`` and a second node, one CPU each, in a
network namespace of their own): three recordings give the files local scoring writes,
byte for byte (``summary.json`` but for its wall-clock timings), and a recording that
cannot be read fails under its name as locally while the others are scored."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from server_testing import REPO

pytestmark = pytest.mark.slow

SAMPLE = REPO / "data" / "sample" / "p2"
#: What differs between any two runs, local or not: wall-clock figures.
CLOCK_FIELDS = ("timings_s", "speed_x_real_time")


def _unclocked(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: _unclocked(v) for k, v in doc.items() if k not in CLOCK_FIELDS}
    if isinstance(doc, list):
        return [_unclocked(v) for v in doc]
    return doc


def score_command(out: Path, p3: Path, *extra: str) -> list[str]:
    """``helpcue score`` of the sample, a second recording, a missing file and the sample again."""
    return [sys.executable, "-m", "helpcue.cli", "score", str(SAMPLE), str(p3), str(out.parent / "missing.csv"),
            str(SAMPLE), "--name", "first", "--name", "second", "--name", "broken", "--name", "third",
            "--folder-speech", "transcript", "--out", str(out), "--no-progress", *extra]


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare (util-linux)")
def test_ray_cluster_scores_three_recordings_as_local_scoring_does(tmp_path: Path) -> None:
    p3 = tmp_path / "p3"  # a second real recording: the sample with its gaze a little changed
    shutil.copytree(SAMPLE, p3)
    lines = (p3 / "gaze.csv").read_text().splitlines()
    (p3 / "gaze.csv").write_text("\n".join(lines[:1] + lines[1:][::2]) + "\n")
    local = subprocess.run(score_command(tmp_path / "local", p3), cwd=REPO, capture_output=True, text=True,
                           timeout=600, check=False)
    assert local.returncode == 1, local.stderr  # the broken one failed
    in_namespace = [shutil.which("unshare") or "unshare", "--user", "--map-root-user", "--net", "--pid", "--fork",
                    "--mount-proc", sys.executable, str(REPO / "tests" / "ray_cluster.py"), "--"]
    on_ray = subprocess.run([*in_namespace, *score_command(tmp_path / "ray", p3, "--ray", "{RAY_HEAD}")], cwd=REPO,
                            capture_output=True, text=True, timeout=900, check=False)
    assert "nodes: 2" in on_ray.stdout, on_ray.stdout + on_ray.stderr
    assert on_ray.returncode == 1, on_ray.stderr
    # the failure is reported as locally: on stderr under its name, and in the run's summary
    broken = [line for line in on_ray.stderr.splitlines() if line.startswith("helpcue score: broken: error:")]
    assert broken == [line for line in local.stderr.splitlines() if line.startswith("helpcue score: broken: error:")]
    assert broken
    for name in ("first", "second", "third"):
        a, b = tmp_path / "local" / name, tmp_path / "ray" / name
        assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
        for f in ("timeline.csv", "timeline.jsonl", "utterances.csv", "timeline.png"):
            assert (a / f).read_bytes() == (b / f).read_bytes(), f"{name}/{f}"
        sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
        assert _unclocked(sa) == _unclocked(sb)
    ra, rb = (json.loads((d / "summary.json").read_text()) for d in (tmp_path / "local", tmp_path / "ray"))
    assert _unclocked(ra) == _unclocked(rb)
    assert [f["name"] for f in rb["failed"]] == ["broken"]
