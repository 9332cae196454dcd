"""The client's own input readers agree with the server package's, on real files."""

from __future__ import annotations

import wave
from pathlib import Path

import pytest
from helpcue.openface import read_openface_csv
from helpcue_client import messages as m
from helpcue_client.sources import merge, openface_gaze, utterances_tsv, wav_audio
from server_testing import DATA, OPENFACE_V1


@pytest.mark.parametrize("path", [OPENFACE_V1, DATA / "openface" / "openface2_multi.csv"])
def test_openface_reader_matches_the_servers(path: Path) -> None:
    ours = openface_gaze(path)
    theirs = read_openface_csv(path)
    assert len(ours) == len(theirs) > 10
    for msg, s in zip(ours, theirs, strict=True):
        g = msg.gaze_sample
        assert g.capture_time_s == pytest.approx(s.t_s)
        assert g.success == s.face
        assert g.confidence == pytest.approx(s.confidence)
        if s.face:
            assert (g.gaze_angle_x_rad, g.gaze_angle_y_rad) == pytest.approx((s.gaze_angle_x, s.gaze_angle_y), abs=1e-6)
            assert (g.pose_rx_rad, g.pose_ry_rad, g.pose_rz_rad) == pytest.approx((s.pose_rx, s.pose_ry, s.pose_rz))


def test_wav_chunks_carry_their_times() -> None:
    path = DATA / "speech" / "arctic_a0024.wav"
    chunks = list(wav_audio(path, chunk_s=0.25, start_s=2.0))
    with wave.open(str(path), "rb") as w:
        rate, frames = w.getframerate(), w.getnframes()
    assert chunks[0].audio_chunk.capture_time_s == 2.0
    assert chunks[1].audio_chunk.capture_time_s == pytest.approx(2.25)
    assert sum(len(c.audio_chunk.pcm16) for c in chunks) == 2 * frames
    assert {c.audio_chunk.sample_rate_hz for c in chunks} == {rate}


def test_utterances_and_merge(tmp_path: Path) -> None:
    tsv = tmp_path / "asr.tsv"
    tsv.write_text("# robot ASR\n2.0\t2.8\twhere does it go\n0.5\t1.0\tok\n")
    utts = utterances_tsv(tsv)
    assert [u.utterance.text for u in utts] == ["ok", "where does it go"]
    gaze = [m.gaze_sample(i / 2, 0.0, 0.0) for i in range(8)]
    merged = list(merge(gaze, utts))
    times = [m.input_time(x) for x in merged]
    assert times == sorted(t for t in times if t is not None) and len(merged) == 10
    with pytest.raises(ValueError, match=r"asr\.tsv:1"):
        (tmp_path / "asr.tsv").write_text("no tabs here\n")
        utterances_tsv(tsv)


def test_video_frame_times_are_the_server_reader_s(tmp_path: Path) -> None:
    """The client's frame times equal helpcue's video reader's (what helpcue score uses):
    presentation times for a variable-rate file, i / fps for a constant-rate one."""
    from helpcue.vision.media import iter_media_frames
    from helpcue_client.sources import video_frames

    for name in ("pyfeat_vfr_320x180.mp4", "pyfeat_WolfgangLanger_Pexels.mp4"):
        path = DATA / "vision" / name
        ours = [t for t, _ in iter_media_frames(path)]
        client = [msg.video_frame.capture_time_s for msg in video_frames(path)]
        assert client == ours, name
