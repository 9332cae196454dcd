"""Recordings of sessions, in the forms they come in.

- :mod:`~helpcue.recordings.folders`: recording folders (OpenFace gaze, transcript, robot
  speech, labels and a JSON sidecar) as a :class:`Recording`;
- :mod:`~helpcue.recordings.labels`: need labels, the paper's five levels over time spans;
- :mod:`~helpcue.recordings.folder_audio`: a folder's audio file and where it starts;
- :mod:`~helpcue.recordings.mcap`: the server's session recordings (MCAP), written while a
  session runs and read back for a replay; :mod:`~helpcue.recordings.mcap_cut` reads one
  that a crash cut short;
- :mod:`~helpcue.recordings.tables`: the headed CSV tables, with errors naming the cell.

OpenFace CSVs (:mod:`helpcue.openface`) and ROS bags (:mod:`helpcue.rosbag`) have modules
of their own: they are outside formats a recording folder or a scorer reads.
"""

from __future__ import annotations

from helpcue.recordings.folders import (
    Recording,
    read_recording_dir,
    read_robot_speech_csv,
    read_transcript_csv,
    write_recording_dir,
)
from helpcue.recordings.labels import LEVELS, NEED_LEVELS, LabelSpan, read_labels_csv, write_labels_csv

__all__ = [
    "LEVELS",
    "NEED_LEVELS",
    "LabelSpan",
    "Recording",
    "read_labels_csv",
    "read_recording_dir",
    "read_robot_speech_csv",
    "read_transcript_csv",
    "write_labels_csv",
    "write_recording_dir",
]
