"""``helpcue-client stream`` against a real server: recordings whose clock starts late,
inputs that are all rejected, sources that cannot be read, recording on the server, and
utterances as CSV."""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from helpcue.engine import NeedEngine
from helpcue.server.config import ServerConfig
from helpcue_client import messages as m
from helpcue_client.sources import merge, openface_gaze, utterances_tsv
from server_testing import DATA, OPENFACE_V1, REPO, RunningServer, offline_estimates

SHIFT_S = 1000.0


@pytest.fixture(scope="module")
def record_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("recordings")


@pytest.fixture(scope="module")
def server(default_bundle_dir: object, record_dir: Path) -> Iterator[RunningServer]:
    with RunningServer(ServerConfig(port=0, metrics_port=None, warm_up_perception=False,
                                    record_dir=record_dir)) as s:
        yield s


def stream(server: RunningServer, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "helpcue_client.cli", "stream", "--target", server.target, *args],
                          cwd=REPO, capture_output=True, text=True, timeout=120, check=False)


def estimates(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line)["estimate"] for line in path.read_text().splitlines()]


def openface_csv(tmp_path: Path) -> Path:
    """Six seconds of OpenFace 2.x rows at 30 Hz, the gaze turning to the robot and away
    (the vendored real CSVs last 0.1 s, one estimate)."""
    out = tmp_path / "gaze.csv"
    with out.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["frame", "timestamp", "confidence", "success", "gaze_angle_x", "gaze_angle_y"])
        for i in range(180):
            writer.writerow([i + 1, f"{i / 30:.6f}", "0.98", "1", "0.01", "0.44" if (i // 50) % 2 == 0 else "0.02"])
    return out


def shifted_openface(src: Path, tmp_path: Path) -> Path:
    """``src`` with every timestamp SHIFT_S later (a clock that does not start at 0)."""
    with src.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    col = [h.strip() for h in rows[0]].index("timestamp")
    out = tmp_path / "shifted.csv"
    with out.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(rows[0])
        for row in rows[1:]:
            row[col] = repr(float(row[col]) + SHIFT_S)
            writer.writerow(row)
    return out


def test_a_clock_that_starts_late_is_followed(server: RunningServer, tmp_path: Path) -> None:
    gaze = openface_csv(tmp_path)
    shifted = shifted_openface(gaze, tmp_path)
    base = stream(server, "--openface", str(gaze), "--fast", "--out", str(tmp_path / "base.jsonl"))
    late = stream(server, "--openface", str(shifted), "--fast", "--out", str(tmp_path / "late.jsonl"))
    assert base.returncode == 0 and late.returncode == 0, late.stderr
    assert "rejected" not in late.stderr
    a, b = estimates(tmp_path / "base.jsonl"), estimates(tmp_path / "late.jsonl")
    assert len(b) == len(a) >= 6
    # start_s = 1000 (the first input's time rounded down): the same grid, 1000 s later.
    assert [e["t_s"] - SHIFT_S for e in b] == pytest.approx([e["t_s"] for e in a], abs=1e-6)
    assert [e["p_need"] for e in b] == pytest.approx([e["p_need"] for e in a], abs=1e-6)
    # An explicit --start-s wins: at 0 every input is too far past it and is rejected, and
    # after max_consecutive_rejections of them the session ends with INVALID_ARGUMENT.
    zero = stream(server, "--openface", str(shifted), "--fast", "--start-s", "0", "--out", str(tmp_path / "z.jsonl"))
    assert zero.returncode == 1
    assert len(openface_gaze(shifted)) > 100
    assert ("helpcue-client: the server refused the call: INVALID_ARGUMENT: gaze_sample.capture_time_s: "
            "100 input messages in a row were "
            "rejected") in zero.stderr, zero.stderr
    assert estimates(tmp_path / "z.jsonl") == []
    # Fewer than that, all rejected: the session ends OK and the client says so (exit 1).
    rows = shifted.read_text().splitlines()
    few = tmp_path / "few.csv"
    few.write_text("\n".join(rows[:41]) + "\n")
    run = stream(server, "--openface", str(few), "--fast", "--start-s", "0")
    assert run.returncode == 1 and "the server rejected every input (40 of 40)" in run.stderr, run.stderr


def test_a_recording_that_starts_after_0_keeps_the_clock_at_0(server: RunningServer, tmp_path: Path) -> None:
    """Under 600 s the clock stays at 0 (as for helpcue score): batched gaze from 0.5 s and
    an utterance that begins before the first gaze are all accepted."""
    rows = openface_csv(tmp_path).read_text().splitlines()
    late = tmp_path / "late.csv"
    late.write_text("\n".join([rows[0], *rows[45:]]) + "\n")  # the gaze starts at 1.5 s
    tsv = tmp_path / "asr.tsv"
    tsv.write_text("0.8\t2.0\twhere does this piece go\n")
    run = stream(server, "--openface", str(late), "--utterances", str(tsv), "--gaze-per-message", "30", "--fast",
                 "--out", str(tmp_path / "e.jsonl"))
    assert run.returncode == 0 and "rejected" not in run.stderr, run.stderr
    assert estimates(tmp_path / "e.jsonl")[0]["t_s"] == 0.0


@pytest.mark.parametrize(("args", "cause"), [
    (["--openface", str(OPENFACE_V1), "--audio", str(DATA / "speech" / "whisper_jfk.flac")],
     "whisper_jfk.flac: not a WAV file"),
    (["--video", "/nonexistent.mp4"], "no video file /nonexistent.mp4"),
    (["--openface", "/nonexistent.csv"], "No such file or directory"),
])
def test_a_bad_source_is_reported_as_itself(server: RunningServer, args: list[str], cause: str) -> None:
    assert server.server is not None
    resumable = len(server.server.registry.resumable)
    run = stream(server, *args, "--fast")
    assert run.returncode == 2, run.stderr
    assert run.stderr.startswith("helpcue-client: error: ") and cause in run.stderr, run.stderr
    assert "Exception iterating requests" not in run.stderr and "Traceback" not in run.stderr
    assert len(server.server.registry.resumable) == resumable  # no session was opened
    # The sources are checked before any connection: with no server at all, the same error.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        closed = f"127.0.0.1:{s.getsockname()[1]}"
    run = subprocess.run([sys.executable, "-m", "helpcue_client.cli", "stream", "--target", closed, *args, "--fast"],
                         cwd=REPO, capture_output=True, text=True, timeout=120, check=False)
    assert run.returncode == 2 and cause in run.stderr, run.stderr


def test_record_flag(server: RunningServer, record_dir: Path, tmp_path: Path) -> None:
    assert m.session_config(record=True).config.record and not m.session_config().config.record
    run = stream(server, "--openface", str(OPENFACE_V1), "--fast", "--record", "--session-id", "rec-1",
                 "--out", str(tmp_path / "e.jsonl"))
    assert run.returncode == 0, run.stderr
    assert [p.name for p in record_dir.glob("rec-1*.mcap")] == ["rec-1.mcap"]
    with RunningServer(ServerConfig(port=0, metrics_port=None, warm_up_perception=False)) as plain:
        run = stream(plain, "--openface", str(OPENFACE_V1), "--fast", "--record")
    assert run.returncode == 1 and "UNIMPLEMENTED: config.record" in run.stderr, run.stderr


def test_utterances_as_csv(server: RunningServer, engine: NeedEngine, tmp_path: Path) -> None:
    tsv = tmp_path / "asr.tsv"
    tsv.write_text("0.4\t1.2\twhere does this piece go\n2.0\t2.6\tok, I think I have it\n")
    table = 'start_s,end_s,text\n0.4,1.2,where does this piece go\n2.0,2.6,"ok, I think I have it"\n'
    gaze = openface_csv(tmp_path)
    expected = offline_estimates(engine, list(merge(openface_gaze(gaze), utterances_tsv(tsv))))
    for name in ("asr.csv", "asr.txt"):  # by extension, by content
        (tmp_path / name).write_text(table)
        out = tmp_path / f"{name}.jsonl"
        run = stream(server, "--openface", str(gaze), "--utterances", str(tmp_path / name), "--fast",
                     "--out", str(out))
        assert run.returncode == 0, run.stderr
        rows = estimates(out)
        assert [r["t_s"] for r in rows] == pytest.approx([e.t_s for e in expected], abs=1e-9)
        assert [r["p_need"] for r in rows] == pytest.approx([e.p_need for e in expected], abs=1e-12)
        assert any(r.get("last_utterance") == "ok, I think I have it" for r in rows)


def test_audio_stall_flag(server: RunningServer, tmp_path: Path) -> None:
    assert not m.session_config().config.HasField("audio_stall_s")
    out = tmp_path / "all.jsonl"
    run = stream(server, "--openface", str(OPENFACE_V1), "--fast", "--audio-stall-s", "0", "--all", "--out", str(out))
    assert run.returncode == 0, run.stderr
    started = [json.loads(line)["started"] for line in out.read_text().splitlines() if '"started"' in line]
    assert started and started[0].get("audio_stall_s", 0.0) == 0.0 and "audio_stall_s" in started[0]
    run = stream(server, "--openface", str(OPENFACE_V1), "--fast", "--audio-stall-s", "-1")
    assert run.returncode != 0 and "audio_stall_s" in run.stderr, run.stderr


def test_utterance_csv_reads_what_helpcue_score_reads(tmp_path: Path) -> None:
    """A byte-order mark and any column order, as the scorer's transcript reader takes them."""
    from helpcue_client.sources import utterances_file

    plain = tmp_path / "plain.csv"
    plain.write_text('start_s,end_s,text\n0.4,1.2,where does this piece go\n2.0,2.6,"ok, I have it"\n')
    moved = tmp_path / "moved.txt"
    moved.write_text('\ufefftext,start_s,end_s\nwhere does this piece go,0.4,1.2\n"ok, I have it",2.0,2.6\n',
                     encoding="utf-8")
    assert utterances_file(moved) == utterances_file(plain)
    assert [u.utterance.text for u in utterances_file(plain)] == ["where does this piece go", "ok, I have it"]
