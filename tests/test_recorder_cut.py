"""Session recordings cut off inside their first chunk (the server killed before the
chunk was closed, or a partial copy): replayed as far as the data goes, or an error
that says where the file ends."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpcue.cli import main
from helpcue.errors import InputError
from helpcue.openface import read_openface_csv
from helpcue.proto import helpcue_pb2 as pb
from helpcue.recordings.mcap import RecordedSession, SessionRecorder, read_session_recording
from server_testing import OPENFACE_V1


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 6-minute gaze session (the real OpenFace clip, repeated) written with the default chunk size."""
    folder = tmp_path_factory.mktemp("rec")
    rec = SessionRecorder(folder, "long", pb.SessionConfig(session_id="long", start_s=0.0))
    clip = read_openface_csv(OPENFACE_V1)
    for i in range(3000):
        g = clip[i % len(clip)]
        rec.input("gaze_sample", pb.GazeSample(
            capture_time_s=i * 0.12, gaze_angle_x_rad=g.gaze_angle_x, gaze_angle_y_rad=g.gaze_angle_y,
            pose_rx_rad=g.pose_rx, pose_ry_rad=g.pose_ry, pose_rz_rad=g.pose_rz, confidence=g.confidence,
            success=g.face))
    rec.input("end", pb.End())
    rec.close()
    return rec.path


def _first_chunk(path: Path) -> tuple[int, int]:
    """Start offset and length of the file's first chunk (of several zstd blocks)."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    c = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert c.compression == "zstd" and c.uncompressed_size > 2 * 128 * 1024 > c.compressed_size
    return c.chunk_start_offset, c.chunk_length


def _cut(path: Path, size: int, out: Path) -> Path:
    out.write_bytes(path.read_bytes()[:size])
    return out


def test_a_cut_inside_the_first_chunk_keeps_its_whole_blocks(recording: Path, tmp_path: Path) -> None:
    start, length = _first_chunk(recording)
    whole = read_session_recording(recording)
    cut = read_session_recording(_cut(recording, start + length - 100, tmp_path / "cut.mcap"))
    assert cut.truncated and not whole.truncated
    assert cut.config.session_id == "long"
    assert 0 < len(cut.inputs) < len(whole.inputs)
    assert cut.inputs == whole.inputs[: len(cut.inputs)]
    # replayed with the documented warning, like a file cut after its chunks
    assert main(["score", str(tmp_path / "cut.mcap"), "--out", str(tmp_path / "o"), "--no-plot",
                 "--no-progress"]) == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    [scored] = summary["recordings"]
    assert scored["counts"]["gaze_samples"] == len(cut.inputs)
    assert any("no footer" in w and "replayed as far as it goes" in w for w in scored["warnings"])


def test_a_cut_before_any_whole_block_says_where_the_file_ends(recording: Path, tmp_path: Path) -> None:
    start, _length = _first_chunk(recording)
    size = start + 2000
    path = _cut(recording, size, tmp_path / "short.mcap")
    with pytest.raises(InputError) as err:
        read_session_recording(path)
    assert err.value.field == str(path)
    assert f"cut off after {size} bytes" in err.value.detail


@pytest.mark.parametrize("size", [8, 100])
def test_a_cut_in_the_header_is_still_a_cut_off_file(recording: Path, tmp_path: Path, size: int) -> None:
    path = _cut(recording, size, tmp_path / "head.mcap")
    with pytest.raises(InputError, match=f"cut off after {size} bytes"):
        read_session_recording(path)


def test_junk_is_not_an_mcap_file(tmp_path: Path) -> None:
    path = tmp_path / "junk.mcap"
    path.write_bytes(b"not an mcap file at all")
    with pytest.raises(InputError, match="not a readable MCAP file"):
        read_session_recording(path)


def test_every_cut_reads_a_prefix_or_fails_cleanly(recording: Path, tmp_path: Path) -> None:
    """Cut at many sizes: either a prefix of the inputs in arrival order, or an InputError."""
    whole = read_session_recording(recording)
    size = recording.stat().st_size
    read: list[RecordedSession] = []
    for n in range(8, size, size // 37):
        try:
            rec = read_session_recording(_cut(recording, n, tmp_path / "x.mcap"))
        except InputError as exc:
            assert "cut off after" in exc.detail
            continue
        assert rec.inputs == whole.inputs[: len(rec.inputs)]
        read.append(rec)
    assert read and all(r.truncated for r in read)
