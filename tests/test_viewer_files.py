"""The viewer's files and its command's end, with real processes:

* ``helpcue view`` stopped by SIGTERM cleans up as on Ctrl-C (SIGINT): it exits 0, its
  ``rerun --serve-web`` child is gone and its temporary folder removed;
* the same input gives the same recording (``docs/viewer.md``, "Same input, same file?"):
  two ``helpcue score --rrd`` runs of the sample bag, and two ``helpcue view --no-open``
  runs of a scored folder, write files equal in everything but what the doc lists as
  differing (Rerun's row and chunk ids, the layout's recording id and ``log_time``, the
  order of chunks), and with no wall-clock time in the recording itself.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from viewer_testing import rrd_data

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"


def helpcue(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    done = subprocess.run([sys.executable, "-m", "helpcue.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=600, env=env, check=False)
    assert done.returncode == 0, (args, done.stdout, done.stderr)
    return done


@pytest.fixture(scope="module")
def scored(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sample recording folder, scored (``OUT/p2/``: timeline, utterances)."""
    out = tmp_path_factory.mktemp("scored")
    helpcue("score", str(SAMPLE / "p2"), "--out", str(out), "--no-plot", "--no-progress",
            "--folder-speech", "transcript")
    return out / "p2"


def _children(pid: int) -> dict[int, str]:
    """The live child processes of ``pid``: pid → command line."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                out[int(stat.parent.name)] = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError, ValueError):  # the process ended while we looked
            continue
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT (Ctrl-C)"])
def test_view_stopped_by_a_signal_ends_its_viewer_and_removes_its_files(scored: Path, tmp_path: Path,
                                                                       stop: signal.Signals) -> None:
    temp = tmp_path / "tmp"
    temp.mkdir()
    env = {**os.environ, "TMPDIR": str(temp)}
    proc = subprocess.Popen([sys.executable, "-m", "helpcue.cli", "view", str(scored)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        wrote = []
        line = ""
        for line in proc.stdout:
            if line.startswith("wrote "):
                wrote.append(Path(line.split(" ", 1)[1].strip()))
            if line.startswith("viewer: "):
                break
        assert line.startswith("viewer: http://127.0.0.1:"), line
        (rrd,) = wrote
        folder = rrd.parent
        assert folder.parent == temp and folder.name.startswith("helpcue-view-") and rrd.is_file()
        viewers = {pid: cmd for pid, cmd in _children(proc.pid).items() if "--serve-web" in cmd}
        assert len(viewers) == 1, _children(proc.pid)
        (viewer,) = viewers
        proc.send_signal(stop)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    deadline = time.monotonic() + 10  # the parent waited for it; this only covers /proc catching up
    while _alive(viewer) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(viewer), f"the viewer process {viewer} is still running"
    assert not folder.exists() and list(temp.iterdir()) == []


def test_the_same_bag_gives_the_same_recording(tmp_path: Path) -> None:
    files = []
    for run in ("a", "b"):
        helpcue("score", str(SAMPLE / "robot.bag"), "--out", str(tmp_path / run), "--rrd", "--no-plot",
                "--no-progress")
        files.append(tmp_path / run / "robot" / "robot.rrd")
    first, second = (rrd_data(f) for f in files)
    assert first == second
    assert (first["application_id"], first["recording_id"]) == ("helpcue", "robot")
    recording = "\n".join(first["recording"])
    assert "camera/image" in recording and "camera/mesh" in recording  # the frames went through vision
    assert "log_time" not in recording and "start_time" not in recording  # no wall-clock time in the recording
    assert len(first["layout"]) > 10


def test_viewing_the_same_scored_folder_twice_gives_the_same_recording(scored: Path, tmp_path: Path) -> None:
    for run in ("a", "b"):
        helpcue("view", str(scored), "--rrd-dir", str(tmp_path / run), "--no-open")
    first, second = rrd_data(tmp_path / "a" / "p2.rrd"), rrd_data(tmp_path / "b" / "p2.rrd")
    assert first == second and first["recording_id"] == "p2"
    assert "speech/user" in "\n".join(first["recording"])
