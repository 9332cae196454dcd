"""ROS 1 and ROS 2 bags as the camera frames and audio a robot would stream.

Bags are read with ``rosbags`` (pure Python, no ROS install; the optional extra
``helpcue[ros]``, which ``scripts/setup`` installs). A ROS 1 bag is a ``.bag`` file; a
ROS 2 bag is the folder holding its ``metadata.yaml`` (SQLite or MCAP storage).

**Topics.** An image topic (``sensor_msgs/msg/Image`` or ``CompressedImage``) and an audio
topic (``audio_common_msgs/msg/AudioData``, ``AudioDataStamped`` or ``AudioStamped``) are
chosen by :class:`BagOptions` (``--image-topic`` / ``--audio-topic``); when one is not
named, the only topic of its kind is used, several are an error that lists them, none
means the recording has no such stream.

**Time.** Messages are timed by their header stamps; time 0 of the recording is the
earliest first stamp of the chosen topics. ``AudioData`` has no header: its first chunk
is timed by the bag's record time, the following ones by the samples before them. A
topic whose stamps are all 0 (never set) is timed by record times, with a note. A frame
stamped before the previous one is skipped (the server would reject it), with a note.

**Audio format.** ``AudioStamped`` (audio_common for ROS 2) carries its own format and
rate. Otherwise :class:`BagOptions` (``--audio-format``, ``--audio-rate``,
``--audio-channels``) or an ``audio_common_msgs/msg/AudioInfo`` topic give them; the
options win over the info topic. Sample formats (GStreamer names) :data:`SAMPLE_FORMATS`;
coding ``wave`` (raw samples) or ``mp3`` (audio_capture's default; decoded with ffmpeg to
16 kHz mono). Every chunk becomes little-endian 16-bit PCM, as a client sends it.

**Frames.** ``Image`` encodings :data:`IMAGE_ENCODINGS`, rows with padding (``step``) or
not; ``CompressedImage`` JPEG or PNG, checked as the server checks frames. Every problem
is an :class:`~helpcue.errors.InputError` naming the bag, topic and field.

Why this file is long: one reader for one format (the bag's topics, frames and audio); the
functions below the class are the per-encoding decoders it calls.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np

from helpcue.errors import BackendError, InputError
from helpcue.inputs import MAX_TIME_S

__all__ = ["AUDIO_TYPES", "IMAGE_ENCODINGS", "IMAGE_TYPES", "SAMPLE_FORMATS", "BagAudio", "BagOptions", "RosBag"]

IMAGE_TYPES = frozenset({"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"})
AUDIO_TYPES = frozenset({"audio_common_msgs/msg/AudioData", "audio_common_msgs/msg/AudioDataStamped",
                         "audio_common_msgs/msg/AudioStamped"})
INFO_TYPE = "audio_common_msgs/msg/AudioInfo"
#: Raw sample formats and their numpy types (all converted to little-endian int16).
SAMPLE_FORMATS: dict[str, str] = {"S16LE": "<i2", "S16BE": ">i2", "S32LE": "<i4", "F32LE": "<f4", "U8": "u1",
                                  "S8": "i1"}
#: ``AudioStamped``'s ``info.format`` (PortAudio constants) → the array field that holds the samples.
_PORTAUDIO = {1: "float32_data", 2: "int32_data", 4: "int24_data", 8: "int16_data", 16: "int8_data",
              32: "uint8_data"}
#: ``sensor_msgs/Image`` encodings read, with their bytes per pixel.
IMAGE_ENCODINGS: dict[str, int] = {"bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono8": 1, "mono16": 2,
                                   "yuv422": 2, "uyvy": 2, "yuv422_yuy2": 2, "yuyv": 2}
_TO_BGR = {"bgra8": cv2.COLOR_BGRA2BGR, "rgba8": cv2.COLOR_RGBA2BGR, "rgb8": cv2.COLOR_RGB2BGR,
           "mono8": cv2.COLOR_GRAY2BGR, "yuv422": cv2.COLOR_YUV2BGR_UYVY, "uyvy": cv2.COLOR_YUV2BGR_UYVY,
           "yuv422_yuy2": cv2.COLOR_YUV2BGR_YUY2, "yuyv": cv2.COLOR_YUV2BGR_YUY2}
_MAX_SIDE_PX = 8192
#: ``audio_common_msgs`` of ros-drivers/audio_common (ROS 1 and ROS 2), for ROS 2 bags that
#: carry no message definitions of their own.
_AUDIO_COMMON_MSGS = {
    "audio_common_msgs/msg/AudioData": "uint8[] data",
    "audio_common_msgs/msg/AudioDataStamped": "std_msgs/Header header\naudio_common_msgs/AudioData audio",
    "audio_common_msgs/msg/AudioInfo": ("uint8 channels\nuint32 sample_rate\nstring sample_format\nuint32 bitrate\n"
                                        "string coding_format"),
}


@dataclass(frozen=True, kw_only=True, slots=True)
class BagOptions:
    """Which topics of a bag to read, and the audio format when the bag does not say it.

    Errors name ``image_topic``, ``audio_topic``, ``audio_format``, ``audio_rate_hz``,
    ``audio_channels``.
    """

    image_topic: str | None = None
    audio_topic: str | None = None
    audio_format: str | None = None
    audio_rate_hz: int | None = None
    audio_channels: int | None = None

    def __post_init__(self) -> None:
        from helpcue.audio.pcm import check_format

        for name in ("image_topic", "audio_topic"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, str) or not v.strip()):
                raise InputError(f"expected a topic name, got {v!r}", field=name)
        if self.audio_format is not None and self.audio_format not in SAMPLE_FORMATS:
            raise InputError(f"expected one of {', '.join(SAMPLE_FORMATS)}, got {self.audio_format!r}",
                             field="audio_format")
        try:
            check_format(16000 if self.audio_rate_hz is None else self.audio_rate_hz,
                         1 if self.audio_channels is None else self.audio_channels)
        except InputError as exc:
            raise InputError(exc.detail, field="audio_rate_hz" if exc.field == "sample_rate_hz"
                             else "audio_channels") from None


class BagAudio(NamedTuple):
    """One audio message as a client's chunk: start time (s), format, little-endian PCM16."""

    capture_time_s: float
    sample_rate_hz: int
    channels: int
    pcm16: bytes


def _rosbags() -> Any:
    try:
        import rosbags.highlevel
        import rosbags.typesys
    except ImportError:
        raise BackendError("reading ROS bags needs the rosbags package: pip install 'helpcue[ros]' "
                           "(scripts/setup installs it)", field="rosbags") from None
    return rosbags


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class RosBag:
    """One bag open for reading: the chosen topics, their time origin, and notes (use as a
    context manager). :meth:`audio` and :meth:`frames` each read the bag once."""

    def __init__(self, path: Path, options: BagOptions | None = None) -> None:
        self.path = Path(path)
        self.options = options or BagOptions()
        self.notes: list[str] = []
        rb = _rosbags()
        store = rb.typesys.get_typestore(rb.typesys.Stores.LATEST)
        for msgtype, text in _AUDIO_COMMON_MSGS.items():
            store.register(rb.typesys.get_types_from_msg(text, msgtype))
        try:
            self._reader = rb.highlevel.AnyReader([self.path], default_typestore=store)
            self._reader.open()
        except Exception as exc:  # rosbags raises its own errors and OSError for unreadable bags
            raise InputError(f"cannot read as a ROS bag: {exc}", field=str(self.path)) from None
        try:
            self._choose_topics()
            firsts = [t for t in (self._first_ns(self.image_topic), self._first_ns(self.audio_topic)) if t is not None]
        except BaseException:
            self.close()
            raise
        self.t0_ns = min(firsts) if firsts else 0

    def __enter__(self) -> RosBag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._reader.stack is not None:  # the reader is open
            self._reader.close()

    # ------------------------------------------------------------------ topics
    def _topics(self) -> dict[str, tuple[str, int]]:
        return {c.topic: (c.msgtype, c.msgcount) for c in self._reader.connections}

    def listing(self, types: frozenset[str] | None = None) -> str:
        """The bag's topics (of ``types``) as ``/topic (type, N messages)``, comma-separated."""
        return ", ".join(f"{t} ({m}, {n} messages)" for t, (m, n) in sorted(self._topics().items())
                         if types is None or m in types) or "no topics"

    def _choose(self, wanted: str | None, types: frozenset[str], kind: str, flag: str) -> str | None:
        topics = self._topics()
        if wanted is not None:
            if wanted not in topics:
                raise InputError(f"no topic {wanted} in the bag; it has: {self.listing()}", field=str(self.path))
            if topics[wanted][0] not in types:
                raise InputError(f"{wanted} is {topics[wanted][0]}, expected one of {', '.join(sorted(types))}",
                                 field=str(self.path))
            return wanted
        found = sorted(t for t, (m, _) in topics.items() if m in types)
        if len(found) > 1:
            raise InputError(f"{len(found)} {kind} topics, choose one with {flag}: {self.listing(types)}",
                             field=str(self.path))
        return found[0] if found else None

    def _choose_topics(self) -> None:
        self.image_topic = self._choose(self.options.image_topic, IMAGE_TYPES, "image", "--image-topic")
        self.audio_topic = self._choose(self.options.audio_topic, AUDIO_TYPES, "audio", "--audio-topic")
        if self.image_topic is None and self.audio_topic is None:
            raise InputError(f"no image topic ({', '.join(sorted(IMAGE_TYPES))}) and no audio topic "
                             f"({', '.join(sorted(AUDIO_TYPES))}); the bag has: {self.listing()}",
                             field=str(self.path))
        self._stamped = {t: self._has_stamps(t) for t in (self.image_topic, self.audio_topic) if t is not None}

    def _messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        """(record time ns, message) of one topic, in record order."""
        conns = [c for c in self._reader.connections if c.topic == topic]
        for conn, rec_ns, raw in self._reader.messages(connections=conns):
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # a message that does not match its definition
                raise InputError(f"cannot decode a {conn.msgtype} message: {exc}", field=f"{self.path}:{topic}") \
                    from None
            yield int(rec_ns), msg

    def _has_stamps(self, topic: str) -> bool:
        """Whether the topic's messages carry header stamps that were set (checked on the first)."""
        first = next(self._messages(topic), None)
        if first is None or not hasattr(first[1], "header"):
            return False
        if _ns(first[1].header.stamp) == 0:
            self.notes.append(f"{topic}: header stamps are 0 (not set): timed by the bag's record times")
            return False
        return True

    def _time_ns(self, topic: str, rec_ns: int, msg: Any) -> int:
        return _ns(msg.header.stamp) if self._stamped[topic] else rec_ns

    def _first_ns(self, topic: str | None) -> int | None:
        if topic is None:
            return None
        first = next(self._messages(topic), None)
        return None if first is None else self._time_ns(topic, *first)

    def _seconds(self, ns: int) -> float:
        return (ns - self.t0_ns) / 1e9

    # ------------------------------------------------------------------ frames
    def frames(self, keep: Callable[[float], bool] = lambda t: True) -> Iterator[tuple[float, np.ndarray]]:
        """``(t_s, BGR frame)`` of the image topic, in order; ``keep(t)`` picks the frames to
        decode (the client's frame-rate rule)."""
        topic = self.image_topic
        if topic is None:
            return
        last: float | None = None
        skipped = 0
        for i, (rec_ns, msg) in enumerate(self._messages(topic)):
            t = self._seconds(self._time_ns(topic, rec_ns, msg))
            if (last is not None and t < last) or not 0.0 <= t <= MAX_TIME_S:
                skipped += 1
                continue
            if not keep(t):
                continue
            last = t
            yield t, _image_bgr(msg, f"{self.path}:{topic}[{i}]")
        if skipped:
            self.notes.append(f"{topic}: {skipped} frame(s) stamped before the frame before them were skipped")

    # ------------------------------------------------------------------ audio
    def audio(self) -> list[BagAudio]:
        """The audio topic as PCM16 chunks, one per message (empty without an audio topic)."""
        topic = self.audio_topic
        if topic is None:
            return []
        fmt = self._audio_format(topic)
        chunks: list[BagAudio] = []
        mp3: list[bytes] = []
        samples = 0
        first_ns: int | None = None
        for i, (rec_ns, msg) in enumerate(self._messages(topic)):
            where = f"{self.path}:{topic}[{i}]"
            body = getattr(msg, "audio", msg)
            if hasattr(body, "audio_data"):  # AudioStamped: its own format and rate
                pcm, rate, channels = _typed_audio(body, where)
            elif fmt is None:
                raise InputError(f"{topic} ({self._topics()[topic][0]}) does not say its sample format: give "
                                 "--audio-format, --audio-rate and --audio-channels, or record the AudioInfo topic",
                                 field=f"{self.path}:{topic}")
            else:
                first_ns = self._time_ns(topic, rec_ns, msg) if first_ns is None else first_ns
                if fmt[3] == "mp3":
                    mp3.append(bytes(body.data))
                    continue
                pcm, rate, channels = _raw_audio(bytes(body.data), fmt[0], where), fmt[1], fmt[2]
            if self._stamped[topic]:
                t = self._seconds(_ns(msg.header.stamp))
            else:  # AudioData: the first chunk at its record time, the next ones after its samples
                t = self._seconds(first_ns if first_ns is not None else rec_ns) + samples / rate
            samples += len(pcm) // (2 * channels)
            if pcm:
                chunks.append(BagAudio(t, rate, channels, pcm))
        if mp3 and fmt is not None and first_ns is not None:
            chunks = _mp3_chunks(b"".join(mp3), self._seconds(first_ns), f"{self.path}:{topic}")
        return chunks

    def _audio_format(self, topic: str) -> tuple[str, int, int, str] | None:
        """(sample format, rate, channels, coding) from the options, else the info topic."""
        o = self.options
        info_topics = [t for t, (m, _) in self._topics().items() if m == INFO_TYPE]
        info = next((msg for t in info_topics for _, msg in self._messages(t)), None)
        fmt = o.audio_format or (str(info.sample_format).upper() if info is not None else None)
        rate = o.audio_rate_hz or (int(info.sample_rate) if info is not None else None)
        channels = o.audio_channels or (int(info.channels) if info is not None else None)
        coding = str(info.coding_format).lower() if info is not None and info.coding_format else "wave"
        if fmt is None or rate is None or channels is None:
            return None
        if info is not None and (fmt, rate, channels) != (str(info.sample_format).upper(), int(info.sample_rate),
                                                          int(info.channels)):
            self.notes.append(f"{topic}: the options' format {fmt} {rate} Hz x {channels} is used, not the info "
                              f"topic's {info.sample_format} {info.sample_rate} Hz x {info.channels}")
        where = f"{self.path}:{info_topics[0] if info is not None else topic}"
        if coding not in ("wave", "wav", "raw", "mp3"):
            raise InputError(f"unsupported coding_format {coding!r}: expected wave or mp3",
                             field=f"{where}:coding_format")
        if fmt not in SAMPLE_FORMATS:
            raise InputError(f"unsupported sample_format {fmt!r}: expected one of {', '.join(SAMPLE_FORMATS)}",
                             field=f"{where}:sample_format")
        BagOptions(audio_rate_hz=rate, audio_channels=channels)  # the server's rates and channel counts
        return fmt, rate, channels, "mp3" if coding == "mp3" else "wave"


def _to_pcm16(x: np.ndarray) -> bytes:
    """Samples of any numeric type as little-endian int16 bytes (floats in [-1, 1], clipped)."""
    bits = 8 * x.dtype.itemsize
    y: np.ndarray
    if x.dtype.kind == "f":
        y = np.round(np.clip(x.astype(np.float64), -1.0, 1.0) * 32767.0)
    elif x.dtype.kind == "u":  # unsigned 8-bit: 128 is silence
        y = (x.astype(np.int64) - 128) << 8
    elif bits <= 16:
        y = x.astype(np.int64) << (16 - bits)
    else:
        y = x.astype(np.int64) >> (bits - 16)
    return np.asarray(y, dtype="<i2").tobytes()


def _raw_audio(data: bytes, fmt: str, where: str) -> bytes:
    dtype = np.dtype(SAMPLE_FORMATS[fmt])
    if len(data) % dtype.itemsize:
        raise InputError(f"expected whole {fmt} samples ({dtype.itemsize} bytes each), got {len(data)} bytes",
                         field=f"{where}.data")
    return data if fmt == "S16LE" else _to_pcm16(np.frombuffer(data, dtype=dtype))


def _typed_audio(audio: Any, where: str) -> tuple[bytes, int, int]:
    """``AudioStamped.audio``: samples in the array its ``info.format`` names."""
    info = audio.info
    name = _PORTAUDIO.get(int(info.format))
    if name is None:
        raise InputError(f"unknown format {info.format}: expected one of {sorted(_PORTAUDIO)} (PortAudio)",
                         field=f"{where}.audio.info.format")
    x = np.asarray(getattr(audio.audio_data, name))
    if name == "int24_data":
        x = x.astype(np.int64) >> 8
    rate, channels = int(info.rate), int(info.channels)
    try:
        BagOptions(audio_rate_hz=rate, audio_channels=channels)
    except InputError as exc:
        raise InputError(exc.detail, field=f"{where}.audio.info.{'rate' if 'rate' in exc.field else 'channels'}") \
            from None
    pcm = x.astype("<i2").tobytes() if name in ("int16_data", "int24_data") else _to_pcm16(x)
    if len(pcm) % (2 * channels):
        raise InputError(f"expected whole {channels}-channel frames, got {len(pcm) // 2} samples",
                         field=f"{where}.audio.audio_data.{name}")
    return pcm, rate, channels


def _mp3_chunks(data: bytes, start_s: float, where: str, chunk_s: float = 0.1) -> list[BagAudio]:
    """MP3 frames decoded by ffmpeg to 16 kHz mono, cut into ``chunk_s`` chunks from ``start_s``."""
    exe = shutil.which("ffmpeg")
    if exe is None:
        raise BackendError("decoding MP3 audio needs the ffmpeg program (apt-get install ffmpeg)", field="ffmpeg")
    rate = 16000
    proc = subprocess.run([exe, "-nostdin", "-v", "error", "-f", "mp3", "-i", "-", "-ac", "1", "-ar", str(rate),
                           "-f", "s16le", "-"], input=data, capture_output=True, check=False)
    if proc.returncode != 0 or not proc.stdout:
        reason = proc.stderr.decode("utf-8", "replace").strip().splitlines()[-1:] or ["no audio decoded"]
        raise InputError(f"cannot decode the MP3 audio: {reason[0]}", field=where)
    pcm = proc.stdout[: len(proc.stdout) - len(proc.stdout) % 2]
    step = 2 * int(rate * chunk_s)
    return [BagAudio(start_s + i / 2 / rate, rate, 1, pcm[i:i + step]) for i in range(0, len(pcm), step)]


def _image_bgr(msg: Any, where: str) -> np.ndarray:
    """A ``sensor_msgs/Image`` or ``CompressedImage`` as a BGR uint8 array."""
    from helpcue.vision.decode import decode_image_bytes

    if hasattr(msg, "format"):  # CompressedImage
        return decode_image_bytes(bytes(msg.data), field=f"{where}.data")
    enc = str(msg.encoding).lower()
    if enc not in IMAGE_ENCODINGS:
        raise InputError(f"unsupported encoding {msg.encoding!r}: expected one of {', '.join(IMAGE_ENCODINGS)}",
                         field=f"{where}.encoding")
    w, h, step, bpp = int(msg.width), int(msg.height), int(msg.step), IMAGE_ENCODINGS[enc]
    if not (0 < w <= _MAX_SIDE_PX and 0 < h <= _MAX_SIDE_PX):
        raise InputError(f"expected sides of 1 to {_MAX_SIDE_PX} px, got {w}x{h}", field=f"{where}.width")
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < w * bpp or data.size < step * h:
        raise InputError(f"expected {h} rows of {step} >= {w * bpp} bytes for {w}x{h} {enc}, got step {step} and "
                         f"{data.size} bytes", field=f"{where}.data")
    rows = data[: step * h].reshape(h, step)[:, : w * bpp]
    if enc == "mono16":
        px = rows.view(">u2" if msg.is_bigendian else "<u2").reshape(h, w)
        bgr: np.ndarray = cv2.cvtColor((px >> 8).astype(np.uint8), cv2.COLOR_GRAY2BGR)
        return bgr
    if enc == "bgr8":
        return np.ascontiguousarray(rows.reshape(h, w, 3))
    img = rows.reshape(h, w, bpp) if bpp > 1 else rows.reshape(h, w)
    return np.ascontiguousarray(cv2.cvtColor(np.ascontiguousarray(img), _TO_BGR[enc]))
