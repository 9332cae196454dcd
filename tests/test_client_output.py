"""One output vocabulary: ``helpcue-client stream`` prints what ``helpcue score`` writes.

The same OpenFace recording and utterances, streamed to a real server by the client and
scored offline: each estimate line of the client has the keys of the scorer's
``timeline.jsonl`` and the same values (directions as ``Down``, ``Center``, ...); every
field is printed, zeros and false included; counts are JSON integers."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from helpcue.scoring.outputs import write_recording
from helpcue.server.config import ServerConfig
from helpcue_client.output import ESTIMATE_KEYS, message_json
from helpcue_client.proto import helpcue_pb2 as pb
from server_testing import REPO, RunningServer


@pytest.fixture(scope="module")
def server(default_bundle_dir: object) -> Iterator[RunningServer]:
    with RunningServer(ServerConfig(port=0, metrics_port=None, warm_up_perception=False)) as s:
        yield s


def recording(tmp_path: Path) -> tuple[Path, Path]:
    """Eight seconds of OpenFace rows (looking at the task, then at the robot, then away)
    and two utterances, as helpcue score and the client both read them."""
    gaze = tmp_path / "p07.csv"
    with gaze.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["frame", "timestamp", "confidence", "success", "gaze_angle_x", "gaze_angle_y"])
        for i in range(240):
            y = "0.44" if i < 90 else "0.01" if i < 150 else "0.44"
            w.writerow([i + 1, f"{i / 30:.6f}", "0.98", "0" if 200 <= i < 215 else "1", "0.02", y])
    transcript = tmp_path / "p07_transcript.csv"
    transcript.write_text("start_s,end_s,text\n1.0,2.2,where does this piece go\n5.0,5.6,got it\n", encoding="utf-8")
    return gaze, transcript


def lines(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


def test_client_estimates_are_the_scorer_timeline(server: RunningServer, tmp_path: Path) -> None:
    gaze, transcript = recording(tmp_path)
    out = tmp_path / "all.jsonl"
    run = subprocess.run([sys.executable, "-m", "helpcue_client.cli", "stream", "--target", server.target,
                          "--openface", str(gaze), "--utterances", str(transcript), "--fast", "--all", "--out",
                          str(out)], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 0, run.stderr
    scored = subprocess.run([sys.executable, "-m", "helpcue.cli", "score", f"{gaze}+{transcript}", "--out",
                             str(tmp_path / "scored"), "--no-plot"], capture_output=True, text=True, cwd=REPO,
                            timeout=300)
    assert scored.returncode == 0, scored.stderr
    timeline = lines(tmp_path / "scored" / "p07" / "timeline.jsonl")
    printed = lines(out)
    estimates = [line["estimate"] for line in printed if "estimate" in line]
    assert len(estimates) == len(timeline) >= 8
    for client, scorer in zip(estimates, timeline, strict=True):
        assert list(client) == list(scorer) == list(ESTIMATE_KEYS)
        assert client == scorer
    assert all(set(line) == {"estimate", "server_latency_s"} for line in printed if "estimate" in line)
    assert all(isinstance(line["server_latency_s"], float) for line in printed if "estimate" in line)
    # Zeros, false and empty are printed; directions are the scorer's words.
    first = estimates[0]
    assert first["t_s"] == 0.0 and first["mutual_gaze"] == 0.0 and first["needs_help"] is False
    assert set(first["attribution"]) == {"mutual_gaze", "confirmatory_gaze", "language"}
    assert {e["gaze_direction"] for e in estimates} >= {"Down", "Center"}
    assert "GAZE_DIRECTION" not in out.read_text()
    # Every other message: every field, numbers as numbers, enums as words.
    kinds = [next(iter(line)) for line in printed]
    assert kinds[0] == "started" and kinds[-1] == "ended" and "transcript" in kinds
    started, ended = printed[0]["started"], printed[-1]["ended"]
    assert started["queue_policy"] == "backpressure" and started["resumed"] is False
    assert started["resumed_after_time_s"] == 0.0 and isinstance(started["max_frame_queue"], int)
    assert set(started) == {f.name for f in pb.SessionStarted.DESCRIPTOR.fields}
    assert ended == {"reason": "client_end", "estimates_sent": len(estimates), "frames_dropped": 0,
                     "late_utterances": 0, "inputs_rejected": 0, "last_estimate_time_s": estimates[-1]["t_s"]}
    transcripts = [line["transcript"] for line in printed if "transcript" in line]
    assert [(t["text"], t["source"]) for t in transcripts] == [("where does this piece go", "client"),
                                                              ("got it", "client")]


def test_every_message_kind_prints_every_field() -> None:
    """A message with every field at its zero value still prints every field."""
    for field in pb.ServerMessage.DESCRIPTOR.oneofs_by_name["kind"].fields:
        msg = pb.ServerMessage()
        getattr(msg, field.name).SetInParent()
        body = message_json(msg)
        if field.name == "estimate":
            assert set(body) == {"estimate", "server_latency_s"} and list(body["estimate"]) == list(ESTIMATE_KEYS)
            assert body["estimate"]["levels"] == {} and body["estimate"]["gaze_direction"] is None
            continue
        assert field.message_type is not None
        assert set(body[field.name]) == {f.name for f in field.message_type.fields}, field.name
    optional = message_json(pb.ServerMessage(started=pb.SessionStarted()))["started"]
    assert optional["audio_stall_s"] is None and optional["queue_policy"] is None
    levels = pb.ServerMessage(estimate=pb.NeedEstimate(levels=pb.NeedLevels(level_2=0.25)))
    assert message_json(levels)["estimate"]["levels"] == {"flow": 0.0, "0": 0.0, "1": 0.0, "2": 0.25, "3": 0.0}


def test_the_scorer_writes_the_same_estimate_keys(tmp_path: Path) -> None:
    """The scorer's side of the contract: timeline.jsonl keys are ESTIMATE_KEYS."""
    from helpcue.inputs import NeedEstimate
    from helpcue.scoring.runner import ScoreResult

    e = NeedEstimate(t_s=0.0, p_need=0.0, needs_help=False, mutual_gaze=0.0, confirmatory_gaze=0.0, language=0.0,
                     gaze_direction="None", last_utterance="")
    result = ScoreResult(name="x", kind="openface", paths={}, estimates=[e], utterances=[], labels=(), duration_s=0.0,
                         threshold=0.5, bundle="default", bundle_version=1)
    write_recording(result, tmp_path / "x", plot=False)
    assert list(lines(tmp_path / "x" / "timeline.jsonl")[0]) == list(ESTIMATE_KEYS)
