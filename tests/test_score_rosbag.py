"""helpcue score on ROS 1 and ROS 2 bags written here with rosbags from the vendored face
video and espeak-ng speech: the same frames and audio as a video + wav give the same
estimates; topics are chosen or listed; formats, encodings and errors."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from helpcue.cli import main
from helpcue.engine import NeedEngine
from helpcue.errors import InputError
from helpcue.rosbag import BagOptions, RosBag
from helpcue.scoring import ScoreOptions, parse_input, score_input
from helpcue.vision.media import iter_media_frames
from lab_media import needs_speech_tools, speech_wav
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from server_testing import VIDEO

pytestmark = needs_speech_tools

T0_NS = 1_700_000_000_123_000_000  # a Unix time, as robots stamp messages
CHUNK = 1600  # samples per audio message: 0.1 s at 16 kHz, the chunks of a wav file scored as a file
AUDIO_COMMON = {  # ros-drivers/audio_common
    "audio_common_msgs/msg/AudioData": "uint8[] data",
    "audio_common_msgs/msg/AudioDataStamped": "std_msgs/Header header\naudio_common_msgs/AudioData audio",
    "audio_common_msgs/msg/AudioInfo": ("uint8 channels\nuint32 sample_rate\nstring sample_format\nuint32 bitrate\n"
                                        "string coding_format"),
}
AUDIO_COMMON_ROS2 = {  # audio_common for ROS 2 (AudioStamped carries its format)
    "audio_common_msgs/msg/AudioData": ("float32[] float32_data\nint32[] int32_data\nint32[] int24_data\n"
                                        "int16[] int16_data\nint8[] int8_data\nuint8[] uint8_data"),
    "audio_common_msgs/msg/AudioInfo": "int32 format\nint32 channels\nint32 rate\nint32 chunk",
    "audio_common_msgs/msg/Audio": "audio_common_msgs/AudioData audio_data\naudio_common_msgs/AudioInfo info",
    "audio_common_msgs/msg/AudioStamped": "std_msgs/Header header\naudio_common_msgs/Audio audio",
}


def _store(ros1: bool, audio: dict[str, str] = AUDIO_COMMON) -> Any:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    for name, text in audio.items():
        store.register(get_types_from_msg(text, name))
    return store


class BagWriter:
    """A ROS 1 or ROS 2 bag being written, with typed message constructors."""

    def __init__(self, path: Path, ros1: bool, audio: dict[str, str] = AUDIO_COMMON) -> None:
        self.ros1 = ros1
        self.store = _store(ros1, audio)
        self.writer = Writer1(path) if ros1 else Writer2(path, version=9)
        self.conns: dict[str, Any] = {}

    def __enter__(self) -> BagWriter:
        self.writer.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.writer.close()

    def header(self, ns: int) -> Any:
        stamp = self.store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        extra = {"seq": 0} if self.ros1 else {}
        return self.store.types["std_msgs/msg/Header"](stamp=stamp, frame_id="robot", **extra)

    def msg(self, msgtype: str, **fields: Any) -> Any:
        return self.store.types[msgtype](**fields)

    def write(self, topic: str, msgtype: str, record_ns: int, msg: Any) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.store)
        ser = self.store.serialize_ros1 if self.ros1 else self.store.serialize_cdr
        self.writer.write(self.conns[topic], record_ns, ser(msg, msgtype))

    def image(self, topic: str, t_ns: int, frame: np.ndarray, encoding: str = "bgr8") -> None:
        h, w = frame.shape[:2]
        data = np.ascontiguousarray(frame).reshape(-1).view(np.uint8)
        self.write(topic, "sensor_msgs/msg/Image", t_ns, self.msg(
            "sensor_msgs/msg/Image", header=self.header(t_ns), height=h, width=w, encoding=encoding,
            is_bigendian=0, step=data.size // h, data=data))

    def png(self, topic: str, t_ns: int, frame: np.ndarray) -> None:
        ok, png = cv2.imencode(".png", frame)
        assert ok
        self.write(topic, "sensor_msgs/msg/CompressedImage", t_ns, self.msg(
            "sensor_msgs/msg/CompressedImage", header=self.header(t_ns), format="bgr8; png compressed bgr8",
            data=png.reshape(-1)))


@pytest.fixture(scope="module")
def media(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """clip.mp4 (6 s of the vendored video at 16 fps, 320x180: frame k at exactly k / 16 s)
    and speech.wav (6 s, 16 kHz mono, one request at 1 s), their frames and samples."""
    d = tmp_path_factory.mktemp("bag-media")
    clip = d / "clip.mp4"
    subprocess.run(["ffmpeg", "-y", "-v", "error", "-i", str(VIDEO), "-t", "6", "-r", "16", "-vf", "scale=320:180",
                    "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p", str(clip)], check=True, capture_output=True)
    frames = list(iter_media_frames(clip))
    assert [t for t, _ in frames] == [k / 16 for k in range(len(frames))]  # times a ns stamp holds exactly
    wav = speech_wav(d / "speech.wav", [(1.0, "can you help me with this please")], 6.0)
    with open(wav, "rb") as f:
        samples = np.frombuffer(f.read()[44:], dtype="<i2")
    return {"clip": clip, "wav": wav, "frames": frames, "samples": samples, "dir": d}


def _ns(t_s: float) -> int:
    return T0_NS + round(t_s * 1e9)


def _audio_chunks(samples: np.ndarray) -> Iterator[tuple[int, np.ndarray]]:
    for i in range(0, len(samples), CHUNK):
        yield T0_NS + (i // CHUNK) * 100_000_000, samples[i:i + CHUNK]


@pytest.fixture(scope="module")
def ros1_bag(media: dict[str, Any]) -> Path:
    """Raw bgr8 Images, AudioData (no header: timed by record time) and its AudioInfo."""
    path = Path(media["dir"]) / "run.bag"
    with BagWriter(path, ros1=True) as w:
        w.write("/audio/audio_info", "audio_common_msgs/msg/AudioInfo", T0_NS, w.msg(
            "audio_common_msgs/msg/AudioInfo", channels=1, sample_rate=16000, sample_format="S16LE", bitrate=0,
            coding_format="wave"))
        for t, frame in media["frames"]:
            w.image("/camera/image_raw", _ns(t), frame)
        for ns, chunk in _audio_chunks(media["samples"]):
            w.write("/audio/audio", "audio_common_msgs/msg/AudioData", ns,
                    w.msg("audio_common_msgs/msg/AudioData", data=chunk.view(np.uint8)))
    return path


@pytest.fixture(scope="module")
def ros2_bag(media: dict[str, Any]) -> Path:
    """PNG CompressedImages, a second (depth) image topic, AudioDataStamped with header
    stamps and record times 30 ms later, no AudioInfo (the format comes from the options)."""
    path = Path(media["dir"]) / "run2"
    with BagWriter(path, ros1=False) as w:
        for k, (t, frame) in enumerate(media["frames"]):
            w.png("/camera/image_raw/compressed", _ns(t), frame)
            if k < 3:
                w.image("/camera/depth", _ns(t), np.full(frame.shape[:2], 1000, dtype=np.uint16), "mono16")
        for ns, chunk in _audio_chunks(media["samples"]):
            w.write("/mic", "audio_common_msgs/msg/AudioDataStamped", ns + 30_000_000, w.msg(
                "audio_common_msgs/msg/AudioDataStamped", header=w.header(ns),
                audio=w.msg("audio_common_msgs/msg/AudioData", data=chunk.view(np.uint8))))
    return path


@pytest.fixture(scope="module")
def reference(engine: NeedEngine, media: dict[str, Any]) -> Any:
    return score_input(parse_input(f"{media['clip']}+{media['wav']}"), engine)


@pytest.mark.slow
def test_a_ros1_bag_scores_as_its_video_and_wav(engine: NeedEngine, ros1_bag: Path, reference: Any) -> None:
    result = score_input(parse_input(str(ros1_bag)), engine)
    assert result.kind == "rosbag" and result.name == "run" and result.warnings == []
    assert result.counts["frames"] == reference.counts["frames"] == 48  # at most 15 fps: every other frame
    assert result.counts["frames_with_face"] == reference.counts["frames_with_face"] > 0.9 * result.counts["frames"]
    assert [u.text for u in result.utterances] == [u.text for u in reference.utterances]
    assert "help" in result.utterances[0].text.lower()
    assert result.utterances == reference.utterances
    assert result.estimates == reference.estimates


@pytest.mark.slow
def test_a_ros2_bag_scores_as_its_video_and_wav(engine: NeedEngine, ros2_bag: Path, reference: Any) -> None:
    with pytest.raises(InputError) as err:
        score_input(parse_input(str(ros2_bag)), engine)
    assert err.value.detail == (
        "2 image topics, choose one with --image-topic: /camera/depth (sensor_msgs/msg/Image, 3 messages), "
        "/camera/image_raw/compressed (sensor_msgs/msg/CompressedImage, 96 messages)")
    bag = BagOptions(image_topic="/camera/image_raw/compressed")
    with pytest.raises(InputError, match="does not say its sample format: give --audio-format"):
        score_input(parse_input(str(ros2_bag)), engine, ScoreOptions(bag=bag))
    bag = BagOptions(image_topic="/camera/image_raw/compressed", audio_format="S16LE", audio_rate_hz=16000,
                     audio_channels=1)
    result = score_input(parse_input(str(ros2_bag)), engine, ScoreOptions(bag=bag))
    assert result.kind == "rosbag" and result.name == "run2" and result.warnings == []
    assert result.utterances == reference.utterances
    assert result.estimates == reference.estimates


def test_the_command_line_names_topics_and_formats(default_bundle_dir: Path, ros2_bag: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["score", str(ros2_bag), "--out", str(out), "--no-plot"]) == 1
    assert "choose one with --image-topic: /camera/depth" in capsys.readouterr().err
    assert main(["score", str(ros2_bag), "--image-topic", "/nope", "--out", str(out), "--no-plot"]) == 1
    assert "no topic /nope in the bag; it has: /camera/depth" in capsys.readouterr().err
    assert main(["score", str(ros2_bag), "--audio-rate", "12345", "--out", str(out)]) == 2
    assert "--audio-rate: unsupported rate 12345 Hz" in capsys.readouterr().err
    # the depth topic alone (no face in it) with the speech: scored, with a warning
    assert main(["score", str(ros2_bag), "--image-topic", "/camera/depth", "--audio-format", "S16LE",
                 "--audio-rate", "16000", "--audio-channels", "1", "--name", "depth", "--out", str(out),
                 "--no-plot"]) == 0
    assert "no frame with a tracked face in 2 frames" in capsys.readouterr().out  # 3 at 16 fps, 2 kept at 15


@pytest.mark.slow
def test_a_separate_wav_replaces_the_bags_audio(engine: NeedEngine, ros1_bag: Path, media: dict[str, Any],
                                                reference: Any) -> None:
    result = score_input(parse_input(f"{ros1_bag}+{media['wav']}"), engine)
    assert result.estimates == reference.estimates
    assert result.warnings == ["speech.wav is scored, not the bag's audio topic /audio/audio"]


def test_a_ros2_bag_in_mcap_storage_by_folder_or_file(tmp_path: Path, media: dict[str, Any]) -> None:
    path = tmp_path / "mcap-bag"
    store = _store(ros1=False)
    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/audio", "audio_common_msgs/msg/AudioData", typestore=store)
        for ns, chunk in _audio_chunks(media["samples"][: 3 * CHUNK]):
            msg = store.types["audio_common_msgs/msg/AudioData"](data=chunk.view(np.uint8))
            w.write(conn, ns, store.serialize_cdr(msg, "audio_common_msgs/msg/AudioData"))
    (file,) = path.glob("*.mcap")
    options = BagOptions(audio_format="S16LE", audio_rate_hz=16000, audio_channels=1)
    for given in (path, file):
        spec = parse_input(str(given))
        assert spec.kind == "rosbag" and spec.rosbag == given
        with RosBag(given, options) as bag:
            assert [c.capture_time_s for c in bag.audio()] == [0.0, 0.1, 0.2]


def test_an_audio_stamped_bag_carries_its_own_format(tmp_path: Path, media: dict[str, Any]) -> None:
    """audio_common for ROS 2: AudioStamped with int16 or float32 samples and its own rate."""
    path = tmp_path / "mic"
    x = media["samples"][: 4 * CHUNK]
    with BagWriter(path, ros1=False, audio=AUDIO_COMMON_ROS2) as w:
        for k, (ns, chunk) in enumerate(_audio_chunks(x)):
            empty = {f: np.zeros(0, dtype=d) for f, d in (("float32_data", np.float32), ("int32_data", np.int32),
                                                          ("int24_data", np.int32), ("int16_data", np.int16),
                                                          ("int8_data", np.int8), ("uint8_data", np.uint8))}
            if k % 2:
                data, fmt = {**empty, "float32_data": (chunk / 32767.0).astype(np.float32)}, 1  # paFloat32
            else:
                data, fmt = {**empty, "int16_data": chunk.astype(np.int16)}, 8  # paInt16
            audio = w.msg("audio_common_msgs/msg/Audio", audio_data=w.msg("audio_common_msgs/msg/AudioData", **data),
                          info=w.msg("audio_common_msgs/msg/AudioInfo", format=fmt, channels=1, rate=16000,
                                     chunk=CHUNK))
            w.write("/audio", "audio_common_msgs/msg/AudioStamped", ns,
                    w.msg("audio_common_msgs/msg/AudioStamped", header=w.header(ns), audio=audio))
    with RosBag(path) as bag:
        assert bag.image_topic is None and bag.audio_topic == "/audio"
        chunks = bag.audio()
    assert [c.capture_time_s for c in chunks] == [0.0, 0.1, 0.2, 0.3]
    assert {(c.sample_rate_hz, c.channels) for c in chunks} == {(16000, 1)}
    got = np.frombuffer(b"".join(c.pcm16 for c in chunks), dtype="<i2").astype(np.int64)
    assert np.abs(got - x.astype(np.int64)).max() <= 1  # float32 samples round-trip to within one step


def test_mp3_audio_data_is_decoded(tmp_path: Path, media: dict[str, Any]) -> None:
    """audio_capture's default coding is MP3: the frames are joined and decoded by ffmpeg."""
    mp3 = tmp_path / "speech.mp3"
    subprocess.run(["ffmpeg", "-y", "-v", "error", "-i", str(media["wav"]), "-c:a", "libmp3lame", "-b:a", "64k",
                    str(mp3)], check=True, capture_output=True)
    data = mp3.read_bytes()
    path = tmp_path / "mp3.bag"
    with BagWriter(path, ros1=True) as w:
        w.write("/audio/audio_info", "audio_common_msgs/msg/AudioInfo", T0_NS, w.msg(
            "audio_common_msgs/msg/AudioInfo", channels=1, sample_rate=16000, sample_format="S16LE", bitrate=64000,
            coding_format="mp3"))
        for k in range(0, len(data), 1000):
            w.write("/audio/audio", "audio_common_msgs/msg/AudioData", T0_NS + k * 1000,
                    w.msg("audio_common_msgs/msg/AudioData", data=np.frombuffer(data[k:k + 1000], dtype=np.uint8)))
    with RosBag(path) as bag:
        chunks = bag.audio()
    seconds = sum(len(c.pcm16) for c in chunks) / 2 / 16000
    assert 5.9 <= seconds <= 6.2 and chunks[0].capture_time_s == 0.0


def test_unset_stamps_fall_back_to_record_times(tmp_path: Path, media: dict[str, Any]) -> None:
    with BagWriter(tmp_path / "zero.bag", ros1=True) as w:
        for k, (_t, frame) in enumerate(media["frames"][:3]):
            img = w.msg("sensor_msgs/msg/Image", header=w.header(0), height=180, width=320, encoding="bgr8",
                        is_bigendian=0, step=960, data=frame.reshape(-1))
            w.write("/cam", "sensor_msgs/msg/Image", T0_NS + k * 50_000_000, img)
    with RosBag(tmp_path / "zero.bag") as bag:
        assert [t for t, _ in bag.frames()] == [0.0, 0.05, 0.1]
    assert bag.notes == ["/cam: header stamps are 0 (not set): timed by the bag's record times"]


def test_image_encodings_become_bgr(tmp_path: Path, media: dict[str, Any]) -> None:
    bgr = media["frames"][0][1][:4, :6]
    path = tmp_path / "enc.bag"
    with BagWriter(path, ros1=True) as w:
        w.image("/rgb", T0_NS, np.ascontiguousarray(bgr[:, :, ::-1]), "rgb8")
        w.image("/bgra", T0_NS, cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA), "bgra8")
        gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        w.image("/mono16", T0_NS, gray.astype(np.uint16) << 8, "mono16")
        padded = np.zeros((4, 24), dtype=np.uint8)  # rows of 18 bytes padded to 24 (step > width * 3)
        padded[:, :18] = bgr.reshape(4, 18)
        w.write("/padded", "sensor_msgs/msg/Image", T0_NS, w.msg(
            "sensor_msgs/msg/Image", header=w.header(T0_NS), height=4, width=6, encoding="bgr8", is_bigendian=0,
            step=24, data=padded.reshape(-1)))
        w.image("/bayer", T0_NS, bgr[:, :, 0].copy(), "bayer_rggb8")
    for topic, want in (("/rgb", bgr), ("/bgra", bgr), ("/padded", bgr), ("/mono16", cv2.cvtColor(
            gray, cv2.COLOR_GRAY2BGR))):
        with RosBag(path, BagOptions(image_topic=topic)) as bag:
            (_t, got), = list(bag.frames())
        assert got.tolist() == want.tolist(), topic
    with RosBag(path, BagOptions(image_topic="/bayer")) as bag, pytest.raises(InputError) as err:
        list(bag.frames())
    assert err.value.field == f"{path}:/bayer[0].encoding" and "unsupported encoding 'bayer_rggb8'" in err.value.detail


def test_bags_without_images_or_audio_and_broken_bags(tmp_path: Path) -> None:
    path = tmp_path / "other.bag"
    with BagWriter(path, ros1=True) as w:
        w.write("/chatter", "std_msgs/msg/String", T0_NS, w.msg("std_msgs/msg/String", data="hi"))
    with pytest.raises(InputError) as err:
        RosBag(path)
    assert "no image topic" in err.value.detail and "the bag has: /chatter (std_msgs/msg/String, 1 messages)" in \
        err.value.detail
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\nnot really")
    with pytest.raises(InputError, match="cannot read as a ROS bag") as err:
        RosBag(broken)
    assert err.value.field == str(broken)


def test_without_rosbags_one_clear_message(tmp_path: Path) -> None:
    """The optional extra missing: the recording fails with the install command."""
    code = ("import sys; sys.modules['rosbags'] = None\n"
            "from pathlib import Path\nfrom helpcue.rosbag import RosBag\nfrom helpcue.errors import BackendError\n"
            f"try:\n    RosBag(Path({str(tmp_path / 'x.bag')!r}))\nexcept BackendError as exc:\n    print(exc)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == ("rosbags: reading ROS bags needs the rosbags package: pip install 'helpcue[ros]' "
                                   "(scripts/setup installs it)")
