"""The README's quick tour, run as written: its commands are read out of README.md and run
one by one by a shell in a fresh folder that holds the repository's ``data/`` (as a clone
does), with the venv's ``bin`` first on ``PATH`` (what ``source .venv/bin/activate`` does).
Each must exit 0 and write what its comment says it writes. The sample it uses
(``data/sample/``) is checked here too: a recording folder in the project's format and a
ROS 1 bag, read as the commands read them.

What speech recognition hears may differ in a word across CPUs, so the checks on speech
are on what must hold on any machine (an utterance in the right place, a help request
heard as one), not on exact words.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

from helpcue.recordings.folder_audio import find_folder_audio
from helpcue.recordings.folders import read_recording_dir
from helpcue.rosbag import RosBag
from lab_media import needs_speech_tools
from viewer_testing import read_rrd

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
SAMPLE = REPO / "data" / "sample"

pytestmark = needs_speech_tools


def quick_tour() -> list[str]:
    """The command lines of the README's quick tour, comments dropped."""
    section = README.read_text(encoding="utf-8").split("\n## Quick tour\n", 1)[1].split("\n## ", 1)[0]
    block = section.split("```sh\n", 1)[1].split("```", 1)[0]
    return [line.split("  #", 1)[0].strip() for line in block.splitlines() if line.strip()]


def test_the_sample_is_a_recording_folder_and_a_bag() -> None:
    rec = read_recording_dir(SAMPLE / "p2")
    assert rec.name == "p2" and len(rec.gaze) > 1000 and rec.labels and rec.utterances
    assert {s.level for s in rec.labels} == {"0", "3"}  # real labels: coded need (3) and the rest (0)
    audio = find_folder_audio(SAMPLE / "p2")
    assert audio is not None and audio.path == SAMPLE / "p2" / "speech.flac"
    assert json.loads((SAMPLE / "p2" / "recording.json").read_text())["metadata"]["speech"].startswith("synthetic")
    help_said = [u for u in rec.utterances if any(s.start_s <= u.start_s < s.end_s and s.level == "3"
                                                  for s in rec.labels)]
    assert help_said, "the help requests are inside the labelled need spans"
    with RosBag(SAMPLE / "robot.bag") as bag:
        assert (bag.image_topic, bag.audio_topic) == ("/camera/image_raw/compressed", "/audio/audio_stamped")
        assert bag.listing() == ("/audio/audio_info (audio_common_msgs/msg/AudioInfo, 1 messages), "
                                 "/audio/audio_stamped (audio_common_msgs/msg/AudioDataStamped, 60 messages), "
                                 "/camera/image_raw/compressed (sensor_msgs/msg/CompressedImage, 48 messages)")
    notice = (SAMPLE / "NOTICE.md").read_text(encoding="utf-8")
    assert "**The speech is synthetic.**" in notice and "MIT" in notice and "LGPL" not in notice
    size = sum(p.stat().st_size for p in SAMPLE.rglob("*") if p.is_file())
    assert size < 2_000_000, size


def test_the_quick_tour_runs_as_written(tmp_path: Path) -> None:
    commands = quick_tour()
    assert [shlex.split(c)[:2] for c in commands] == [
        ["helpcue", "score"], ["helpcue", "score"], ["echo", "where does this little piece go"],
        ["helpcue", "transcribe"], ["helpcue", "view"]]
    (tmp_path / "data").symlink_to(REPO / "data")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    outputs = []
    for command in commands:
        done = subprocess.run(["bash", "-c", f"set -o pipefail; {command}"], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600, check=False)
        assert done.returncode == 0, (command, done.stdout, done.stderr)
        outputs.append(done.stdout)

    # 1. The recording folder, with its labels: timeline, utterances heard, plot, F1.
    folder = tmp_path / "tour" / "folder" / "p2"
    assert {"timeline.jsonl", "timeline.csv", "utterances.csv", "timeline.png", "summary.json"} <= \
        {p.name for p in folder.iterdir()}
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["name"] == "p2" and summary["scores"]["f1"] is not None
    heard = (folder / "utterances.csv").read_text().splitlines()
    assert len(heard) > 3 and all(line.endswith(",asr") for line in heard[1:])
    # 2. The bag: frames through vision (a face on each), speech through recognition.
    bag = json.loads((tmp_path / "tour" / "bag" / "robot" / "summary.json").read_text())
    assert bag["counts"]["frames_with_face"] == bag["counts"]["frames"] > 0
    assert bag["counts"]["utterances"] == 1 and "help" in (tmp_path / "tour" / "bag" / "robot" /
                                                           "utterances.csv").read_text().lower()
    # 3. A line of text: a help request.
    (line,) = [json.loads(x) for x in outputs[2].splitlines()]
    assert line["text"] == "where does this little piece go" and line["p_help"] > 0.5
    # 4. What speech recognition hears in the folder's audio, with times inside it.
    said = [json.loads(x) for x in outputs[3].splitlines()]
    assert len(said) >= 4 and all(0.0 <= u["start"] <= u["end"] <= 38.805 and u["text"] for u in said)
    # 5. The scored folder as a Rerun recording.
    rrd = read_rrd(tmp_path / "tour" / "rrd" / "p2.rrd")
    assert rrd.recording_id == "p2" and "need" in rrd.entities
