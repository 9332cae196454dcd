"""Inputs from files and devices, as client messages in originating-time order.

* :func:`openface_gaze` — an OpenFace CSV (2.x with ``gaze_angle_*``, or 1.x with only the
  eyes' gaze vectors, from which the angles are computed as OpenFace 2.0 does). Values
  are separated by ``", "``; names are stripped; ``success`` = 0 rows become samples with
  ``success=False``. With several faces, the one with most successful rows is used.
* :func:`utterances_tsv` — ``start_s<TAB>end_s<TAB>text`` lines (a robot's own ASR log);
  :func:`utterances_csv` — the ``start_s,end_s,text`` CSV with a header that ``helpcue
  score`` and recording folders (``transcript.csv``) use; :func:`utterances_file` — either,
  by extension (``.csv`` / ``.tsv``) or else by content.
* :func:`wav_audio` — a 16-bit PCM WAV file as audio chunks.
* :func:`video_frames` / :func:`video_audio` — a video file as JPEG frames (OpenCV, extra
  ``video``) and its sound track (the ``ffmpeg`` program).
* :func:`microphone_audio` — live microphone chunks (extra ``live``).
* :func:`merge` — several time-ordered message streams as one, ordered by input time.
* :func:`vocabulary_file` — task words for ``SessionConfig.vocabulary``: UTF-8, one word or
  phrase a line, blank lines and ``#`` lines skipped (the server checks the entries).

Files are opened and checked when the function is called, not when its first message is
read: a missing file, a file that is not a 16-bit PCM WAV, or a video OpenCV cannot open
raises ``OSError`` / ``ValueError`` / ``RuntimeError`` at once, before a session starts.
"""

from __future__ import annotations

import csv
import heapq
import math
import shutil
import subprocess
import wave
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from helpcue_client.messages import audio_chunk, gaze_sample, input_time, utterance, video_frame
from helpcue_client.proto import helpcue_pb2 as pb

__all__ = ["merge", "microphone_audio", "openface_gaze", "utterances_csv", "utterances_file", "utterances_tsv",
           "video_audio", "video_frames", "vocabulary_file", "wav_audio"]

#: Largest vocabulary file read (the server's limit on a vocabulary file too).
MAX_VOCABULARY_FILE_BYTES = 16 * 1024


def vocabulary_file(path: Path) -> list[str]:
    """The entries of a vocabulary file (module docstring), in order."""
    p = Path(path)
    size = p.stat().st_size
    if size > MAX_VOCABULARY_FILE_BYTES:
        raise ValueError(f"{p}: vocabulary file of {size} bytes; at most {MAX_VOCABULARY_FILE_BYTES}")
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    return [s for s in (line.strip() for line in text.splitlines()) if s and not s.startswith("#")]


def _float(row: dict[str, str], name: str, where: str) -> float:
    try:
        v = float(row[name])
    except (KeyError, ValueError):
        raise ValueError(f"{where}: column {name!r}: expected a number, got {row.get(name)!r}") from None
    return v


def openface_gaze(path: Path, *, face_id: int | None = None) -> list[pb.ClientMessage]:
    """Gaze samples of one face of an OpenFace CSV (see module docstring)."""
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f, skipinitialspace=True)
        header = [h.strip() for h in next(reader)]
        rows = [dict(zip(header, (v.strip() for v in r), strict=False)) for r in reader if r]
    if "timestamp" not in header:
        raise ValueError(f"{path}: no 'timestamp' column: not an OpenFace CSV")
    if "face_id" in header:
        ids = {int(float(r["face_id"])) for r in rows}
        if face_id is None and ids:
            ok = {i: sum(1 for r in rows if int(float(r["face_id"])) == i and r.get("success", "1") == "1")
                  for i in ids}
            face_id = max(sorted(ids), key=lambda i: ok[i])
        rows = [r for r in rows if face_id is None or int(float(r["face_id"])) == face_id]
    out = []
    has_angles = "gaze_angle_x" in header
    for lineno, r in enumerate(rows, 2):
        where = f"{path}:{lineno}"
        t = _float(r, "timestamp", where)
        success = r.get("success", "1") in ("1", "1.0")
        conf = min(1.0, max(0.0, _float(r, "confidence", where))) if "confidence" in r else 1.0
        x = y = 0.0
        if success:
            if has_angles:
                x, y = _float(r, "gaze_angle_x", where), _float(r, "gaze_angle_y", where)
            else:
                g = [(_float(r, f"gaze_0_{c}", where) + _float(r, f"gaze_1_{c}", where)) / 2 for c in "xyz"]
                x, y = math.atan2(g[0], -g[2]), math.atan2(g[1], -g[2])
        pose = [_float(r, f"pose_R{c}", where) if success and f"pose_R{c}" in r else 0.0 for c in "xyz"]
        out.append(gaze_sample(t, x, y, pose_rx_rad=pose[0], pose_ry_rad=pose[1], pose_rz_rad=pose[2],
                               confidence=conf, success=success))
    return out


def utterances_tsv(path: Path) -> list[pb.ClientMessage]:
    """``start_s<TAB>end_s<TAB>text`` lines; ``#`` lines are comments."""
    out = []
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split("\t", 2)
        if len(parts) != 3:
            raise ValueError(f"{path}:{lineno}: expected start_s<TAB>end_s<TAB>text")
        out.append(utterance(float(parts[0]), float(parts[1]), parts[2].strip()))
    return sorted(out, key=lambda m: m.utterance.end_s)


def utterances_csv(path: Path) -> list[pb.ClientMessage]:
    """``start_s,end_s,text`` rows under that header (text CSV-quoted when it holds commas),
    as ``helpcue score`` reads them and recording folders hold them (``transcript.csv``)."""
    with path.open(newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f)
        header = [h.strip() for h in next(reader, [])]
        if not {"start_s", "end_s", "text"} <= set(header):
            raise ValueError(f"{path}:1: expected a header with start_s, end_s and text, got {','.join(header)!r}")
        out = []
        for lineno, row in enumerate(reader, 2):
            if not row or not "".join(row).strip():
                continue
            if len(row) < len(header):
                raise ValueError(f"{path}:{lineno}: expected {len(header)} columns ({','.join(header)})")
            where = f"{path}:{lineno}"
            values = dict(zip(header, row, strict=False))
            out.append(utterance(_float(values, "start_s", where), _float(values, "end_s", where),
                                 values["text"].strip()))
    return sorted(out, key=lambda m: m.utterance.end_s)


def utterances_file(path: Path) -> list[pb.ClientMessage]:
    """Utterances from a ``.csv`` (:func:`utterances_csv`) or ``.tsv`` (:func:`utterances_tsv`)
    file; any other name is read as CSV when its first line is the ``start_s,end_s,text``
    header, else as TSV."""
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return utterances_csv(path)
    if suffix == ".tsv":
        return utterances_tsv(path)
    with path.open(encoding="utf-8-sig") as f:
        first = {h.strip() for h in f.readline().split(",")}
    return utterances_csv(path) if {"start_s", "end_s", "text"} <= first else utterances_tsv(path)


def wav_audio(path: Path, *, chunk_s: float = 0.1, start_s: float = 0.0) -> Iterator[pb.ClientMessage]:
    """A 16-bit PCM WAV file as chunks of ``chunk_s`` seconds (checked at once: a file that
    is not a 16-bit PCM WAV raises ``ValueError`` here)."""
    try:
        with wave.open(str(path), "rb") as w:
            width = w.getsampwidth()
    except (wave.Error, EOFError) as exc:
        raise ValueError(f"{path}: not a WAV file ({exc}); convert it first, e.g. "
                         f"ffmpeg -i {path} -ac 1 -ar 16000 audio.wav") from None
    if width != 2:
        raise ValueError(f"{path}: expected 16-bit PCM, got {8 * width}-bit")
    return _wav_chunks(path, chunk_s, start_s)


def _wav_chunks(path: Path, chunk_s: float, start_s: float) -> Iterator[pb.ClientMessage]:
    with wave.open(str(path), "rb") as w:
        rate, channels = w.getframerate(), w.getnchannels()
        frames = max(1, int(rate * chunk_s))
        n = 0
        while True:
            data = w.readframes(frames)
            if not data:
                return
            yield audio_chunk(start_s + n / rate, data, sample_rate_hz=rate, channels=channels)
            n += len(data) // (2 * channels)


def video_audio(path: Path, *, chunk_s: float = 0.1, rate_hz: int = 16000) -> Iterator[pb.ClientMessage]:
    """The sound track of a video as 16 kHz mono chunks (through ``ffmpeg``, run at once: a
    file it cannot read raises ``RuntimeError`` here)."""
    if shutil.which("ffmpeg") is None:
        raise RuntimeError("taking audio out of a video needs the ffmpeg program")
    proc = subprocess.run(
        ["ffmpeg", "-nostdin", "-v", "error", "-i", str(path), "-vn", "-ac", "1", "-ar", str(rate_hz),
         "-f", "s16le", "-"], capture_output=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"ffmpeg failed on {path}: {proc.stderr.decode(errors='replace')[-500:]}")
    data = proc.stdout
    step = 2 * int(rate_hz * chunk_s)
    return (audio_chunk(i / 2 / rate_hz, data[i:i + step], sample_rate_hz=rate_hz, channels=1)
            for i in range(0, len(data), step))


def _cv2() -> Any:
    try:
        import cv2
    except ImportError:
        raise RuntimeError("video needs OpenCV: pip install 'helpcue-client[video]'") from None
    return cv2


def video_frames(path: Path | int, *, fps: float | None = None, jpeg_quality: int = 85,
                 max_frames: int | None = None) -> Iterator[pb.ClientMessage]:
    """Frames of a video file (or camera index) as JPEG ``VideoFrame`` messages.

    Times are the file's presentation times, as the server's and ``helpcue score``'s video
    reader gives them (:class:`_FrameClock`: variable-frame-rate files keep their timing,
    constant-rate ones fall on i / fps); ``fps`` subsamples to at most that rate. For a
    camera the time is the wall clock since the first frame. The file or camera is opened
    at once (``FileNotFoundError`` / ``RuntimeError`` here).
    """
    cv2 = _cv2()
    if not isinstance(path, int) and not path.is_file():
        raise FileNotFoundError(f"no video file {path}")
    cap = cv2.VideoCapture(path if isinstance(path, int) else str(path))
    if not cap.isOpened():
        raise RuntimeError(f"cannot open video {path}" + ("" if isinstance(path, int) else
                                                          ": OpenCV cannot read it (not a video, or no codec)"))
    return _frames(cv2, cap, path, fps, jpeg_quality, max_frames)


class _FrameClock:
    """Frame times in decoding order, by the rule of ``helpcue.vision.media`` (the server
    package's video reader; this package cannot import it): the presentation time
    (``CAP_PROP_POS_MSEC`` after the read) when finite, >= 0 and later than the previous
    frame's, snapped to i / fps within 1 ms; otherwise the last usable time plus the frames
    since over fps."""

    def __init__(self, fps: float) -> None:
        self.fps, self.index = fps, 0
        self.last_t: float | None = None
        self._anchor: tuple[int, float] = (0, 0.0)

    def next(self, pts_s: float) -> float:
        i, last = self.index, self.last_t
        self.index += 1
        if math.isfinite(pts_s) and pts_s >= 0.0 and (last is None or pts_s > last):
            t = pts_s
            if self.fps > 0 and abs(i / self.fps - pts_s) <= 1e-3 and (last is None or i / self.fps > last):
                t = i / self.fps
            self._anchor = (i, t)
        else:
            a_index, a_t = self._anchor
            t = a_t + (i - a_index) / self.fps if self.fps > 0 else (last or 0.0)
        self.last_t = t
        return t


def _frames(cv2: Any, cap: Any, path: Path | int, fps: float | None, jpeg_quality: int,
            max_frames: int | None) -> Iterator[pb.ClientMessage]:
    import time

    native = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    clock = _FrameClock(native if math.isfinite(native) and native > 0 else 0.0)
    step_s = 1.0 / fps if fps else 0.0
    next_t = 0.0
    sent = 0
    t0 = time.monotonic()
    try:
        while max_frames is None or sent < max_frames:
            ok, frame = cap.read()
            if not ok:
                return
            if isinstance(path, int):
                t = time.monotonic() - t0
            else:
                t = clock.next(float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0)
            if t + 1e-9 < next_t:
                continue
            next_t = t + step_s
            ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
            if ok:
                sent += 1
                yield video_frame(t, buf.tobytes(), encoding="jpeg")
    finally:
        cap.release()


def microphone_audio(*, device: int | str | None = None, chunk_s: float = 0.1,
                     rate_hz: int = 16000) -> Iterator[pb.ClientMessage]:
    """Live 16 kHz mono PCM16 chunks from a microphone (extra ``live``: sounddevice).

    Times are seconds of audio captured since the first chunk, the clock the webcam
    source also starts at 0 (start both together).
    """
    try:
        import sounddevice
    except ImportError:
        raise RuntimeError("the microphone needs sounddevice: pip install 'helpcue-client[live]'") from None
    frames = int(rate_hz * chunk_s)
    n = 0
    with sounddevice.RawInputStream(samplerate=rate_hz, channels=1, dtype="int16", blocksize=frames,
                                    device=device) as stream:
        while True:
            data, _overflowed = stream.read(frames)
            yield audio_chunk(n / rate_hz, bytes(data), sample_rate_hz=rate_hz, channels=1)
            n += frames


def merge(*streams: Iterable[pb.ClientMessage]) -> Iterator[pb.ClientMessage]:
    """Time-ordered streams merged by :func:`input_time` (stable: ties keep stream order)."""
    keyed = (((input_time(m) or 0.0, k, m) for m in s) for k, s in enumerate(streams))
    for _t, _k, m in heapq.merge(*keyed, key=lambda x: (x[0], x[1])):
        yield m
