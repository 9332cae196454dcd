"""OpenFace CSV interop: real 1.x output, the 2.x multi-face layout, our writer, bad files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from helpcue.errors import InputError
from helpcue.inputs import GazeSample
from helpcue.openface import (
    WRITTEN_COLUMNS,
    looks_like_openface,
    read_openface_csv,
    read_openface_frames,
    write_openface_csv,
)
from helpcue_export.shared_data import shared_data_dir

DATA = Path(__file__).parent / "data" / "openface"
V1 = DATA / "pyfeat_OpenFace_Test_v1format.csv"
V2_MULTI = DATA / "openface2_multi.csv"
SHARED = shared_data_dir() / "openface"
FACSVATAR = SHARED / "FACSvatar_2people_60fps_p0_clean.csv"
_H = "timestamp, confidence, success, gaze_angle_x, gaze_angle_y\n"


def _cells(path: Path, line: int) -> dict[str, str]:
    lines = path.read_text().splitlines()
    header = [h.strip() for h in lines[0].split(",")]
    return dict(zip(header, (v.strip() for v in lines[line - 1].split(",")), strict=True))


def test_v1_angles_computed_as_openface_2_does() -> None:
    samples = read_openface_csv(V1)
    assert len(samples) == 100
    assert all(s.face for s in samples)
    for line in (2, 50, 101):
        c = _cells(V1, line)
        g = [(float(c[f"gaze_0_{a}"]) + float(c[f"gaze_1_{a}"])) / 2.0 for a in "xyz"]
        s = samples[line - 2]
        assert s.t_s == float(c["timestamp"])
        assert s.gaze_angle_x == pytest.approx(math.atan2(g[0], -g[2]), abs=1e-12)
        assert s.gaze_angle_y == pytest.approx(math.atan2(g[1], -g[2]), abs=1e-12)
        assert (s.pose_rx, s.pose_ry, s.pose_rz) == (float(c["pose_Rx"]), float(c["pose_Ry"]), float(c["pose_Rz"]))
        assert s.confidence == float(c["confidence"])
    # the face looks almost straight into the camera, slightly down: small angles
    assert max(abs(s.gaze_angle_x) for s in samples) < 0.05
    assert all(0.0 < s.gaze_angle_y < 0.1 for s in samples)


def test_v2_multi_face_picks_face_with_most_successful_frames() -> None:
    frames = read_openface_frames(V2_MULTI)
    assert frames.face_id == 0
    assert len(frames) == 20
    assert frames.lines[:3].tolist() == [2, 3, 4]  # face 0 rows are lines 2.. until face 1 appears
    samples = frames.samples()
    failed = [s for s in samples if not s.face]
    assert [round(s.t_s * 30) + 1 for s in failed] == [5, 6]
    for s in failed:  # garbage ("-nan(ind)") in failed rows is ignored, angles zeroed
        assert (s.gaze_angle_x, s.gaze_angle_y, s.pose_rx, s.pose_ry, s.pose_rz) == (0.0,) * 5
        assert s.confidence == 0.03
    ok = [s for s in samples if s.face]
    assert [s.gaze_angle_x for s in ok[:3]] == [0.01, 0.02, 0.03]
    assert all(s.gaze_angle_y == 0.2 and s.pose_ry == -0.05 for s in ok)


def test_v2_explicit_face_id() -> None:
    samples = read_openface_csv(V2_MULTI, face_id=1)
    assert len(samples) == 13
    assert samples[0].t_s == 0.233  # face 1 first seen at frame 8
    assert [s.face for s in samples[:5]] == [False, True, True, True, False]  # frames 8..12: every 4th failed
    assert samples[1].gaze_angle_x == -0.3
    assert samples[1].gaze_angle_y == pytest.approx(0.45)
    with pytest.raises(InputError) as err:
        read_openface_csv(V2_MULTI, face_id=7)
    assert err.value.field == f"{V2_MULTI}:face_id"
    assert "present: [0, 1]" in str(err.value)


def test_v2_vectors_agree_with_angle_columns(tmp_path: Path) -> None:
    """Dropping the angle columns makes the reader use the 1.x path: same angles to 1e-3."""
    lines = V2_MULTI.read_text().splitlines()
    header = [h.strip() for h in lines[0].split(",")]
    drop = {header.index("gaze_angle_x"), header.index("gaze_angle_y")}
    path = tmp_path / "no_angles.csv"
    path.write_text("\n".join(", ".join(v for i, v in enumerate(ln.split(", ")) if i not in drop) for ln in lines))
    from_vectors = read_openface_csv(path)
    from_angles = read_openface_csv(V2_MULTI)
    assert len(from_vectors) == len(from_angles) == 20
    for a, b in zip(from_angles, from_vectors, strict=True):
        assert a.face == b.face
        assert b.gaze_angle_x == pytest.approx(a.gaze_angle_x, abs=1e-3)
        assert b.gaze_angle_y == pytest.approx(a.gaze_angle_y, abs=1e-3)


@pytest.mark.skipif(not FACSVATAR.exists(), reason=f"LGPL file not vendored; not found at {FACSVATAR}")
def test_real_openface_2_file() -> None:
    samples = read_openface_csv(FACSVATAR)
    assert len(samples) == 1801
    assert all(s.face for s in samples)
    c = _cells(FACSVATAR, 2)
    assert samples[0].gaze_angle_x == float(c["gaze_angle_x"])
    assert samples[0].pose_ry == float(c["pose_Ry"])
    assert samples[-1].t_s == pytest.approx(31.009)
    assert np.all(np.diff([s.t_s for s in samples]) > 0)


def test_writer_round_trip_and_format(tmp_path: Path) -> None:
    samples = (
        GazeSample(0.0, 0.1, 0.2, 0.3, -0.1, 0.05, 0.97, True),
        GazeSample(1 / 30, -0.123456789, 0.5, 0.0, 0.0, 0.0, 0.2, False),
        GazeSample(2 / 30, -3.0, 3.0, -0.3, 0.3, 0.1, 1.0, True),
    )
    path = tmp_path / "gaze.csv"
    write_openface_csv(samples, path)
    lines = path.read_text().splitlines()
    assert lines[0] == ", ".join(WRITTEN_COLUMNS)
    assert lines[2].startswith("2, 0, 0.03333333333333333, 0.2, 0, 0.0, 0.0")
    back = read_openface_csv(path)
    expected = list(samples)
    expected[1] = GazeSample(1 / 30, confidence=0.2, face=False)
    assert list(back) == expected


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.csv"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "field", "message"),
    [
        ("", "bad.csv:1", "empty file"),
        ("frame, timestamp, success\n1, 0.0, 1\n", "bad.csv:1:confidence", "missing column 'confidence'"),
        ("frame, timestamp, confidence, success\n", "bad.csv:1:gaze_angle_x", "missing gaze columns"),
        (
            _H + "0.0, 0.9, 1, 0.1, 0.1\n0.1, 0.9, 1, abc, 0.1\n",
            "bad.csv:3:gaze_angle_x",
            "expected a number, got 'abc'",
        ),
        (
            _H + "0.0, 0.9, 1, 0.1, 0.1\n\n0.1, 0.9, 2, 0.1, 0.1\n",
            "bad.csv:4:success",
            "expected 0 or 1",
        ),
        (
            _H + "0.5, 0.9, 1, 0.1, 0.1\n0.4, 0.9, 1, 0.1, 0.1\n",
            "bad.csv:3:timestamp",
            "goes backwards",
        ),
        (
            _H + "0.0, 0.9, 1, nan, 0.1\n",
            "bad.csv:2:gaze_angle_x",
            "finite value",
        ),
        (
            _H + "0.0, 1.5, 1, 0.1, 0.1\n",
            "bad.csv:2:confidence",
            "[0, 1]",
        ),
        (
            _H + "0.0, 0.9, 1\n",
            "bad.csv:2:gaze_angle_x",
            "row has 3 values",
        ),
        (
            "face_id, timestamp, confidence, success, gaze_angle_x, gaze_angle_y\n0.5, 0.0, 0.9, 1, 0.1, 0.1\n",
            "bad.csv:2:face_id",
            "non-negative integer",
        ),
    ],
)
def test_bad_files_name_line_and_column(tmp_path: Path, text: str, field: str, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(InputError) as err:
        read_openface_csv(path)
    assert err.value.field == f"{tmp_path}/{field}"
    assert message in err.value.detail


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError) as err:
        read_openface_csv(tmp_path / "none.csv")
    assert err.value.field == str(tmp_path / "none.csv")


def test_failed_rows_may_hold_garbage_but_not_in_timestamps(tmp_path: Path) -> None:
    head = "timestamp, confidence, success, gaze_angle_x, gaze_angle_y\n"
    ok = _write(tmp_path, head + "0.0, 0.9, 1, 0.1, 0.1\n0.1, -1, 0, -nan(ind), 99\n")
    samples = read_openface_csv(ok)
    assert samples[1] == GazeSample(0.1, confidence=0.0, face=False)
    bad = _write(tmp_path, head + "0.0, 0.9, 1, 0.1, 0.1\nx, 0.0, 0, 0, 0\n")
    with pytest.raises(InputError) as err:
        read_openface_csv(bad)
    assert err.value.field.endswith("bad.csv:3:timestamp")


def test_large_file_reads_whole(tmp_path: Path) -> None:
    """An hour at 30 fps in our 2.x subset: every row read, in order, values intact."""
    n = 108_000
    t = np.arange(n) / 30.0
    rng = np.random.default_rng(0)
    ax = np.round(rng.uniform(-0.5, 0.5, n), 5)
    samples = [
        GazeSample(float(ti), float(a), 0.1, confidence=0.9, face=bool(i % 50))
        for i, (ti, a) in enumerate(zip(t, ax, strict=True))
    ]
    path = tmp_path / "hour.csv"
    write_openface_csv(samples, path)
    frames = read_openface_frames(path)
    assert len(frames) == n
    assert np.array_equal(frames.t_s, t)
    assert np.array_equal(frames.gaze_angle_x, np.where(frames.success, ax, 0.0))
    assert int(frames.success.sum()) == n - n // 50


@pytest.mark.parametrize(
    ("rows", "column", "message"),
    [
        (
            "0.0, 0.9, 1, 0.1, 0.1\n1.671, 0.9, 1, 0.1, 0.1\n0.5, 0.9, 1, 0.1, 0.1\n",
            "timestamp",
            "timestamp goes backwards (1.671 then 0.5) within face 0",
        ),
        ("0.0, 0.9, 1, 1e30, 0.1\n", "gaze_angle_x", "expected a finite value in [-3.14159, 3.14159], got 1e+30"),
        ("0.0, 0.9, 1, 0.1, inf\n", "gaze_angle_y", "expected a finite value in [-3.14159, 3.14159], got inf"),
        ("0.0, nan, 1, 0.1, 0.1\n", "confidence", "expected a finite value in [0, 1], got nan"),
        ("0.0, 0.9, 2, 0.1, 0.1\n", "success", "expected 0 or 1, got 2.0"),
    ],
)
def test_bad_values_are_shown_as_plain_numbers(tmp_path: Path, rows: str, column: str, message: str) -> None:
    """Messages show the number as the file held it, never a numpy repr like np.float64(0.5)."""
    with pytest.raises(InputError) as err:
        read_openface_csv(_write(tmp_path, _H + rows))
    assert err.value.field.endswith(f":{column}")
    assert err.value.detail == message
    assert "np." not in str(err.value)


def test_openface_header_without_timestamp_names_the_column(tmp_path: Path) -> None:
    """A real 2.x file with its timestamp column cut out is still recognised as OpenFace."""
    lines = V2_MULTI.read_text().splitlines()
    header = [h.strip() for h in lines[0].split(",")]
    drop = header.index("timestamp")
    cut = "\n".join(", ".join(v for j, v in enumerate(ln.split(",")) if j != drop) for ln in lines) + "\n"
    path = _write(tmp_path, cut)
    assert looks_like_openface(h.strip() for h in cut.splitlines()[0].split(","))
    with pytest.raises(InputError) as err:
        read_openface_csv(path)
    assert str(err.value) == (
        f"{path}:1:timestamp: missing column 'timestamp' (an image sequence without it needs its frame rate or a "
        "frame-time column: helpcue score --fps/--time-column, recording.json gaze_fps/gaze_time_column)"
    )


@pytest.mark.parametrize(
    ("header", "expected"),
    [
        (["AU01_r", "AU02_c"], True),
        (["frame", "face_id", "confidence"], True),
        (["gaze_0_x", "gaze_0_y"], True),
        (["eye_lmk_x_0"], True),
        (["start_s", "end_s", "text"], False),
        (["start_s", "end_s", "level"], False),
        (["AUTHOR", "AUx"], False),
        ([], False),
    ],
)
def test_looks_like_openface(header: list[str], expected: bool) -> None:
    assert looks_like_openface(header) is expected
