"""OpenFace CSVs of image sequences (``frame, face, confidence, ...``: no ``timestamp``,
no ``success``), written here from the vendored OpenFace files: timed by a frame rate or
a frame-time column, ``face`` read as ``face_id``, success derived from confidence."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpcue.cli import main
from helpcue.errors import InputError
from helpcue.openface import DERIVED_SUCCESS_MIN_CONFIDENCE, FrameTiming, read_openface_frames
from helpcue.recordings.folders import read_recording_dir

DATA = Path(__file__).parent / "data" / "openface"
V1 = DATA / "pyfeat_OpenFace_Test_v1format.csv"
V2_MULTI = DATA / "openface2_multi.csv"
FPS = 30.0


def _table(path: Path) -> tuple[list[str], list[list[str]]]:
    lines = path.read_text().splitlines()
    return [h.strip() for h in lines[0].split(",")], [[v.strip() for v in ln.split(",")] for ln in lines[1:]]


def _write(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    path.write_text("\n".join(", ".join(r) for r in [header, *rows]) + "\n")
    return path


def image_sequence(src: Path, dst: Path, *, extra: dict[str, list[str]] | None = None) -> Path:
    """``src`` as a published image-sequence file: ``face_id`` renamed ``face``, no
    ``timestamp`` and no ``success`` column (``extra`` columns appended)."""
    header, rows = _table(src)
    keep = [j for j, h in enumerate(header) if h not in ("timestamp", "success")]
    out_header = ["face" if header[j] == "face_id" else header[j] for j in keep]
    out_rows = [[r[j] for j in keep] for r in rows]
    for name, values in (extra or {}).items():
        out_header.append(name)
        out_rows = [[*r, v] for r, v in zip(out_rows, values, strict=True)]
    return _write(dst, out_header, out_rows)


def with_frame_times(src: Path, dst: Path, fps: float) -> Path:
    """``src`` with its ``timestamp`` set to exactly ``(frame - 1) / fps``."""
    header, rows = _table(src)
    f, t = header.index("frame"), header.index("timestamp")
    for r in rows:
        r[t] = repr((int(r[f]) - 1) / fps)
    return _write(dst, header, rows)


def test_an_image_sequence_reads_like_the_file_it_came_from(tmp_path: Path) -> None:
    seq = image_sequence(V2_MULTI, tmp_path / "seq.csv")
    with pytest.raises(InputError, match="missing column 'timestamp'"):
        read_openface_frames(seq)
    got = read_openface_frames(seq, timing=FrameTiming(fps=FPS))
    want = read_openface_frames(V2_MULTI)
    assert got.face_id == want.face_id == 0  # the face with the most successful frames, read from `face`
    assert got.lines.tolist() == want.lines.tolist()
    np.testing.assert_allclose(got.t_s, want.t_s, atol=5e-4)  # the source's times are k / 30 to 3 decimals
    assert got.t_s[0] == 0.0 and got.t_s[1] == 1.0 / FPS
    # no success column: success = confidence > 0.725, OpenFace's own rule; the source agrees
    assert got.success.tolist() == want.success.tolist() == (got.confidence > DERIVED_SUCCESS_MIN_CONFIDENCE).tolist()
    assert not got.success.all()
    for col in ("gaze_angle_x", "gaze_angle_y", "confidence", "pose_rx"):
        assert getattr(got, col).tolist() == getattr(want, col).tolist()
    assert read_openface_frames(seq, face_id=1, timing=FrameTiming(fps=FPS)).face_id == 1


def test_a_real_openface_1_file_as_an_image_sequence(tmp_path: Path) -> None:
    seq = image_sequence(V1, tmp_path / "seq.csv")
    got = read_openface_frames(seq, timing=FrameTiming(fps=25.0))
    want = read_openface_frames(V1)
    assert len(got) == len(want) == 100 and got.success.all()
    assert got.t_s.tolist() == [k / 25.0 for k in range(100)]
    assert got.gaze_angle_x.tolist() == want.gaze_angle_x.tolist()


def test_frames_numbered_from_zero_start_at_zero(tmp_path: Path) -> None:
    header, rows = _table(image_sequence(V1, tmp_path / "a.csv"))
    f = header.index("frame")
    for r in rows:
        r[f] = str(int(r[f]) - 1)
    got = read_openface_frames(_write(tmp_path / "b.csv", header, rows), timing=FrameTiming(fps=10.0))
    assert got.t_s[:3].tolist() == [0.0, 0.1, 0.2]


def test_a_frame_time_column(tmp_path: Path) -> None:
    header, rows = _table(V2_MULTI)
    times = [repr(0.5 * int(r[header.index("frame")])) for r in rows]
    seq = image_sequence(V2_MULTI, tmp_path / "seq.csv", extra={"frame_time_s": times})
    got = read_openface_frames(seq, timing=FrameTiming(time_column="frame_time_s"))
    assert got.t_s.tolist() == [0.5 * f for f in range(1, 21)]  # face 0 is in frames 1 .. 20
    with pytest.raises(InputError) as err:
        read_openface_frames(seq, timing=FrameTiming(time_column="t"))
    assert err.value.field == f"{seq}:1:t" and "missing column 't'" in err.value.detail


@pytest.mark.parametrize(
    ("change", "field", "message"),
    [
        ({"frame": "2.5"}, "4:frame", "expected a non-negative integer, got 2.5"),
        ({"frame": "-1"}, "4:frame", "expected a non-negative integer, got -1.0"),
        ({"frame": "1"}, "4:frame", "frame goes backwards (2.0 then 1.0) within face 0"),
        ({"confidence": "high"}, "4:confidence", "expected a number, got 'high'"),
    ],
)
def test_bad_cells_of_an_image_sequence_name_line_and_column(tmp_path: Path, change: dict[str, str], field: str,
                                                            message: str) -> None:
    header, rows = _table(image_sequence(V1, tmp_path / "a.csv"))
    for col, value in change.items():
        rows[2][header.index(col)] = value  # line 4 of the file
    bad = _write(tmp_path / "bad.csv", header, rows)
    with pytest.raises(InputError) as err:
        read_openface_frames(bad, timing=FrameTiming(fps=FPS))
    assert (err.value.field, err.value.detail) == (f"{bad}:{field}", message)


def test_frame_timing_is_checked() -> None:
    for kwargs, field in (({"fps": 0.0}, "fps"), ({"fps": float("nan")}, "fps"), ({"fps": 5000.0}, "fps"),
                          ({"time_column": " t"}, "time_column"), ({"fps": 30.0, "time_column": "t"}, "time_column")):
        with pytest.raises(InputError) as err:
            FrameTiming(**kwargs)
        assert err.value.field == field


def test_a_frame_rate_needs_a_frame_column(tmp_path: Path) -> None:
    header, rows = _table(image_sequence(V1, tmp_path / "a.csv"))
    f = header.index("frame")
    bad = _write(tmp_path / "b.csv", [h for j, h in enumerate(header) if j != f],
                 [[v for j, v in enumerate(r) if j != f] for r in rows])
    with pytest.raises(InputError) as err:
        read_openface_frames(bad, timing=FrameTiming(fps=FPS))
    assert err.value.field == f"{bad}:1:frame"


def test_score_times_an_image_sequence_by_fps(default_bundle_dir: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """Same rows, same times: the image sequence scored with --fps gives the timeline of
    the file it came from (with its timestamps set to the same frame times)."""
    timed = with_frame_times(V2_MULTI, tmp_path / "timed.csv", FPS)
    seq = image_sequence(V2_MULTI, tmp_path / "seq.csv")
    out = tmp_path / "out"
    assert main(["score", str(seq), "--out", str(out / "no-fps"), "--no-plot"]) == 1
    assert "seq: error: " in capsys.readouterr().err
    assert main(["score", str(timed), str(seq), "--fps", "30", "--out", str(out), "--no-plot"]) == 0
    assert (out / "seq" / "timeline.csv").read_text() == (out / "timed" / "timeline.csv").read_text()
    summary = json.loads((out / "seq" / "summary.json").read_text())
    assert summary["counts"]["frames_with_face"] == 18 and summary["counts"]["frames"] == 20


def test_a_recording_folder_names_its_frame_rate(tmp_path: Path) -> None:
    folder = tmp_path / "p01"
    folder.mkdir()
    image_sequence(V2_MULTI, folder / "gaze.csv")
    with pytest.raises(InputError, match=r"recording\.json gaze_fps"):
        read_recording_dir(folder)
    (folder / "recording.json").write_text(json.dumps({"gaze_fps": FPS}))
    rec = read_recording_dir(folder)
    assert len(rec.gaze) == 20 and rec.gaze[1].t_s == 1.0 / FPS
    (folder / "recording.json").write_text(json.dumps({"gaze_fps": -3}))
    with pytest.raises(InputError) as err:
        read_recording_dir(folder)
    assert err.value.field == f"{folder / 'recording.json'}:gaze_fps"
