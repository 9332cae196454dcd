"""Write the sample under ``data/sample/`` (see its NOTICE.md): a recording folder and a ROS 1 bag.

* ``p2/`` — the real gaze and real need labels of participant p2nodbot of badrobotsIRL
  (MIT), copied as they are, with synthetic speech: lines of the project's own labelled
  set (``data/text/utterances.csv``, source ``lego``) spoken by espeak-ng, help requests
  inside the labelled need spans and calm talk outside them (``speech.flac``), and
  what was said, when (``transcript.csv``);
* ``robot.bag`` — 6 s of the vendored py-feat clip (MIT) as a robot's camera topic
  (JPEG ``CompressedImage``, 8 frames/s, 320x180) and a help request spoken by
  espeak-ng as its microphone topic (``AudioDataStamped``, 16 kHz mono S16LE, with an
  ``AudioInfo`` topic).

The files are committed; this script says how they were made. It reads badrobotsIRL from
the shared data folder (``$HELPCUE_SHARED_DIR/data``, else ``../shared/data``), which users
do not have, and needs espeak-ng, ffmpeg and the ``ros`` extra (rosbags). Run
``.venv/bin/python data/sample/make_sample.py`` from the repository root. espeak-ng and
ffmpeg of other versions render other bytes: the committed files are the reference.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import tempfile
import wave
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from helpcue.audio.pcm import pcm16_to_float, resample
from helpcue_export.shared_data import shared_data_dir

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
PARTICIPANT = "p2nodbot"
RATE_HZ = 16_000
VOICE, WPM = "en-us", 160
#: (start s, text) of the folder's speech, all from data/text/utterances.csv (source lego).
#: p2nodbot's need spans (level 3) are 10.989-11.956, 13.045-14.739 and 17.259-29.596 s.
SPEECH = (
    (2.0, "i'm doing the left wall"),
    (6.0, "another blue one here"),
    (17.5, "i don't know which one is next"),
    (22.0, "could you help me with this"),
    (31.0, "yeah got it"),
    (34.5, "thanks robot"),
)
#: The bag: its length, frame rate, frame size, and speech.
BAG_S, BAG_FPS, BAG_SIZE = 6.0, 8, (320, 180)
BAG_SPEECH = ((1.0, "could you help me with this"),)
T0_NS = 1_700_000_000_000_000_000  # a Unix time, as robots stamp messages
CHUNK = 1600  # samples per audio message: 0.1 s


def _espeak(text: str, tmp: Path) -> np.ndarray:
    """espeak-ng's rendering at 16 kHz, float in [-1, 1], its leading and trailing silence cut."""
    wav = tmp / "tts.wav"
    subprocess.run(["espeak-ng", "-v", VOICE, "-s", str(WPM), "-w", str(wav), text], check=True, capture_output=True)
    with wave.open(str(wav)) as w:
        rate, data = w.getframerate(), w.readframes(w.getnframes())
    x = resample(pcm16_to_float(data), rate)
    nz = np.flatnonzero(np.abs(x) > 1e-3)
    return np.asarray(x[nz[0]:nz[-1] + 1])


def _speech(lines: tuple[tuple[float, str], ...], length_s: float, tmp: Path) -> tuple[np.ndarray, list[Any]]:
    """16-bit samples of ``lines`` placed at their times, and (start, end, text) of each."""
    audio = np.zeros(round(length_s * RATE_HZ))
    said = []
    for start, text in lines:
        x = _espeak(text, tmp)
        i0 = round(start * RATE_HZ)
        audio[i0:i0 + len(x)] += 0.7 * x
        said.append((start, round(start + len(x) / RATE_HZ, 3), text))
    return (np.clip(audio, -1.0, 1.0) * 32767.0).round().astype("<i2"), said


def _write_wav(path: Path, pcm: np.ndarray) -> None:
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(RATE_HZ)
        w.writeframes(pcm.tobytes())


def recording_folder(out: Path, tmp: Path) -> None:
    src = shared_data_dir() / "gaze_labels" / "badrobots" / PARTICIPANT
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src / "gaze.csv", out / "gaze.csv")
    shutil.copyfile(src / "labels.csv", out / "labels.csv")
    with (src / "gaze.csv").open(newline="") as f:
        duration = max(float(r["timestamp"]) for r in csv.DictReader(f))
    pcm, said = _speech(SPEECH, duration, tmp)
    _write_wav(tmp / "speech.wav", pcm)
    subprocess.run(["ffmpeg", "-y", "-v", "error", "-i", str(tmp / "speech.wav"), "-map_metadata", "-1",
                    "-fflags", "+bitexact", "-c:a", "flac", "-compression_level", "12", str(out / "speech.flac")],
                   check=True, capture_output=True)
    with (out / "transcript.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(("start_s", "end_s", "text"))
        w.writerows(said)
    meta = {"name": "p2", "duration_s": duration, "metadata": {
        "gaze": f"real: badrobotsIRL participant {PARTICIPANT} (OpenFace 2.x gaze angles, MIT)",
        "labels": "real: hand-coded confusion, frustration or quitting = level 3, the rest 0 (badrobotsIRL, MIT)",
        "speech": f"synthetic: espeak-ng voice {VOICE} at {WPM} words/min, lines of data/text/utterances.csv "
                  "placed by helpcue (the participant's own audio is not published)",
        "transcript": "what the synthetic speech says, when",
    }}
    (out / "recording.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    for name, text in {  # ros-drivers/audio_common
        "audio_common_msgs/msg/AudioData": "uint8[] data",
        "audio_common_msgs/msg/AudioDataStamped": "std_msgs/Header header\naudio_common_msgs/AudioData audio",
        "audio_common_msgs/msg/AudioInfo": ("uint8 channels\nuint32 sample_rate\nstring sample_format\n"
                                            "uint32 bitrate\nstring coding_format"),
    }.items():
        store.register(get_types_from_msg(text, name))
    return store


def robot_bag(path: Path, tmp: Path) -> None:
    from rosbags.rosbag1 import Writer

    store = _typestore()
    types = store.types

    def header(ns: int) -> Any:
        return types["std_msgs/msg/Header"](seq=0, stamp=types["builtin_interfaces/msg/Time"](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id="robot")

    video = cv2.VideoCapture(str(REPO / "tests" / "data" / "vision" / "pyfeat_WolfgangLanger_Pexels.mp4"))
    fps = video.get(cv2.CAP_PROP_FPS)
    frames: list[np.ndarray] = []
    k = 0
    while len(frames) < BAG_S * BAG_FPS:
        ok, frame = video.read()
        if not ok:
            break
        if k == round(len(frames) * fps / BAG_FPS):
            ok, jpeg = cv2.imencode(".jpg", cv2.resize(frame, BAG_SIZE, interpolation=cv2.INTER_AREA),
                                    [cv2.IMWRITE_JPEG_QUALITY, 75])
            assert ok
            frames.append(jpeg.reshape(-1))
        k += 1
    pcm, _said = _speech(BAG_SPEECH, BAG_S, tmp)
    path.unlink(missing_ok=True)
    with Writer(path) as w:
        info = w.add_connection("/audio/audio_info", "audio_common_msgs/msg/AudioInfo", typestore=store)
        image = w.add_connection("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", typestore=store)
        audio = w.add_connection("/audio/audio_stamped", "audio_common_msgs/msg/AudioDataStamped", typestore=store)
        w.write(info, T0_NS, store.serialize_ros1(types["audio_common_msgs/msg/AudioInfo"](
            channels=1, sample_rate=RATE_HZ, sample_format="S16LE", bitrate=0, coding_format="wave"),
            "audio_common_msgs/msg/AudioInfo"))
        messages: list[tuple[int, Any, Any, str]] = []
        for i, jpeg in enumerate(frames):
            ns = T0_NS + i * 10**9 // BAG_FPS
            messages.append((ns, image, types["sensor_msgs/msg/CompressedImage"](
                header=header(ns), format="jpeg", data=jpeg), "sensor_msgs/msg/CompressedImage"))
        for i in range(0, len(pcm), CHUNK):
            ns = T0_NS + i * 10**9 // RATE_HZ
            messages.append((ns, audio, types["audio_common_msgs/msg/AudioDataStamped"](
                header=header(ns), audio=types["audio_common_msgs/msg/AudioData"](
                    data=pcm[i:i + CHUNK].view(np.uint8))), "audio_common_msgs/msg/AudioDataStamped"))
        for ns, conn, msg, msgtype in sorted(messages, key=lambda m: (m[0], m[3])):
            w.write(conn, ns, store.serialize_ros1(msg, msgtype))


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        recording_folder(HERE / "p2", tmp)
        robot_bag(HERE / "robot.bag", tmp)
    for p in sorted(HERE.rglob("*")):
        if p.is_file():
            print(f"{p.stat().st_size:>9}  {p.relative_to(REPO)}")


if __name__ == "__main__":
    main()
