"""Builders for the ``helpcue.v1`` client messages, and helpers on their times.

Every input carries its originating time (seconds on the session's own clock); these
builders take it first. :func:`input_time` reads it back (the end for utterances and
robot speech, the capture time otherwise), and :func:`paced` sends a stream of inputs
in real time, each when its time has come.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator, Sequence

from helpcue_client.proto import helpcue_pb2 as pb

__all__ = [
    "audio_chunk",
    "batched_gaze",
    "end",
    "gaze_sample",
    "gaze_samples",
    "input_time",
    "migrate",
    "paced",
    "robot_speech",
    "session_config",
    "utterance",
    "video_frame",
]

_OUTPUTS = {"estimate": pb.OUTPUT_KIND_NEED_ESTIMATE, "transcript": pb.OUTPUT_KIND_TRANSCRIPT,
            "frame_gaze": pb.OUTPUT_KIND_FRAME_GAZE}


def session_config(
    *,
    session_id: str = "",
    bundle_name: str = "",
    bundle_version: int = 0,
    outputs: Sequence[str] = (),
    estimate_decimation: int = 0,
    lateness_budget_s: float | None = None,
    backpressure: bool = False,
    center_offset_x_rad: float = 0.0,
    center_offset_y_rad: float = 0.0,
    calibration: str = "",
    camera_px: tuple[float, float, float, float] | None = None,
    resume_token: str = "",
    resume_snapshot: bytes = b"",
    start_s: float | None = None,
    record: bool = False,
    audio_stall_s: float | None = None,
    vocabulary: Sequence[str] = (),
) -> pb.ClientMessage:
    """The first message of a session (``outputs`` from "estimate", "transcript", "frame_gaze").

    ``start_s``: the session clock's start (unset: 0); a recording whose clock does not start
    near 0 must set it to about its first input's time, else every input more than the
    server's ``max_input_gap_s`` (600 s) past it is rejected. ``record``: ask the server to
    record the session (MCAP, under its ``--record-dir``); a server started without one
    refuses the session with UNIMPLEMENTED (``config.record``). ``audio_stall_s``: how far
    the audio may lag the gaze before estimates stop waiting for it (unset: the server's
    2 s; 0: never wait for audio). ``calibration``: how Center is found — ``"auto"`` (from
    the user's gaze), ``"fixed"`` (the bundle's robot position plus the offsets), or ``""``
    (the server's rule: fixed when an offset is non-zero, else automatic). ``vocabulary``:
    task words for the server's speech recognition, added before the bundle's (at most 50;
    the server checks them and names a bad one, ``config.vocabulary[i]``).
    """
    modes = {"": pb.CALIBRATION_MODE_UNSPECIFIED, "auto": pb.CALIBRATION_MODE_AUTO,
             "fixed": pb.CALIBRATION_MODE_FIXED}
    if calibration not in modes:
        raise ValueError(f"calibration: expected 'auto', 'fixed' or '', got {calibration!r}")
    cfg = pb.SessionConfig(
        session_id=session_id,
        bundle_name=bundle_name,
        bundle_version=bundle_version,
        outputs=[_OUTPUTS[o] for o in outputs],
        estimate_decimation=estimate_decimation,
        queue_policy=pb.QUEUE_POLICY_BACKPRESSURE if backpressure else pb.QUEUE_POLICY_LIVE,
        calibration=pb.Calibration(center_offset_x_rad=center_offset_x_rad, center_offset_y_rad=center_offset_y_rad,
                                   mode=modes[calibration]),
        resume_token=resume_token,
        resume_snapshot=resume_snapshot,
        record=record,
        vocabulary=list(vocabulary),
    )
    if lateness_budget_s is not None:
        cfg.lateness_budget_s = lateness_budget_s
    if start_s is not None:
        cfg.start_s = start_s
    if audio_stall_s is not None:
        cfg.audio_stall_s = audio_stall_s
    if camera_px is not None:
        cfg.camera.CopyFrom(pb.CameraIntrinsics(fx_px=camera_px[0], fy_px=camera_px[1], cx_px=camera_px[2],
                                                cy_px=camera_px[3]))
    return pb.ClientMessage(config=cfg)


def gaze_sample(
    t_s: float,
    gaze_angle_x_rad: float,
    gaze_angle_y_rad: float,
    *,
    pose_rx_rad: float = 0.0,
    pose_ry_rad: float = 0.0,
    pose_rz_rad: float = 0.0,
    confidence: float | None = None,
    success: bool | None = None,
) -> pb.ClientMessage:
    g = pb.GazeSample(capture_time_s=t_s, gaze_angle_x_rad=gaze_angle_x_rad, gaze_angle_y_rad=gaze_angle_y_rad,
                      pose_rx_rad=pose_rx_rad, pose_ry_rad=pose_ry_rad, pose_rz_rad=pose_rz_rad)
    if confidence is not None:
        g.confidence = confidence
    if success is not None:
        g.success = success
    return pb.ClientMessage(gaze_sample=g)


def gaze_samples(samples: Iterable[pb.ClientMessage]) -> pb.ClientMessage:
    """Several :func:`gaze_sample` messages as one ``gaze_samples`` message (same effect, less overhead)."""
    return pb.ClientMessage(gaze_samples=pb.GazeSamples(samples=[s.gaze_sample for s in samples]))


def batched_gaze(messages: Iterable[pb.ClientMessage], per_message: int) -> Iterator[pb.ClientMessage]:
    """Runs of consecutive gaze samples as ``gaze_samples`` messages of up to ``per_message``."""
    run: list[pb.ClientMessage] = []
    for msg in messages:
        if msg.HasField("gaze_sample") and per_message > 1:
            run.append(msg)
            if len(run) == per_message:
                yield gaze_samples(run)
                run = []
            continue
        if run:
            yield gaze_samples(run)
            run = []
        yield msg
    if run:
        yield gaze_samples(run)


def utterance(start_s: float, end_s: float, text: str) -> pb.ClientMessage:
    return pb.ClientMessage(utterance=pb.Utterance(start_s=start_s, end_s=end_s, text=text))


def robot_speech(start_s: float, end_s: float) -> pb.ClientMessage:
    return pb.ClientMessage(robot_speech=pb.RobotSpeech(start_s=start_s, end_s=end_s))


def video_frame(t_s: float, data: bytes, *, encoding: str = "jpeg", width_px: int = 0,
                height_px: int = 0) -> pb.ClientMessage:
    """``encoding``: "jpeg", "png", "bgr" (raw BGR8) or "gray" (raw GRAY8)."""
    enc = {"jpeg": pb.IMAGE_ENCODING_JPEG, "png": pb.IMAGE_ENCODING_PNG, "bgr": pb.IMAGE_ENCODING_RAW_BGR8,
           "gray": pb.IMAGE_ENCODING_RAW_GRAY8}[encoding]
    return pb.ClientMessage(video_frame=pb.VideoFrame(capture_time_s=t_s, encoding=enc, data=data,
                                                      width_px=width_px, height_px=height_px))


def audio_chunk(t_s: float, pcm16: bytes, *, sample_rate_hz: int = 16000, channels: int = 1) -> pb.ClientMessage:
    return pb.ClientMessage(audio_chunk=pb.AudioChunk(capture_time_s=t_s, pcm16=pcm16,
                                                      sample_rate_hz=sample_rate_hz, channels=channels))


def end() -> pb.ClientMessage:
    return pb.ClientMessage(end=pb.End())


def migrate(bundle_version: int = 0) -> pb.ClientMessage:
    """Move the session to ``bundle_version`` of its bundle (0: the bundle's default) at
    the next window boundary; the server answers ``migrated`` (``SessionMigrated``)."""
    return pb.ClientMessage(migrate=pb.Migrate(bundle_version=bundle_version))


def input_time(msg: pb.ClientMessage) -> float | None:
    """When ``msg`` is due: capture time, or the end of an utterance / robot speech."""
    kind = msg.WhichOneof("kind")
    if kind in ("gaze_sample", "video_frame", "audio_chunk"):
        t: float = getattr(msg, kind).capture_time_s
        return t
    if kind in ("utterance", "robot_speech"):
        e: float = getattr(msg, kind).end_s
        return e
    if kind == "gaze_samples" and msg.gaze_samples.samples:
        last: float = msg.gaze_samples.samples[-1].capture_time_s
        return last
    return None


def paced(messages: Iterable[pb.ClientMessage], *, speed: float = 1.0, delay_s: float = 0.0
) -> Iterator[pb.ClientMessage]:
    """Yield each message when its :func:`input_time` (+ ``delay_s``) has come, ``speed`` × real time."""
    start_wall: float | None = None
    start_t = 0.0
    for msg in messages:
        t = input_time(msg)
        if t is not None:
            if start_wall is None:
                start_wall, start_t = time.monotonic(), t
            wait = start_wall + (t - start_t + delay_s) / speed - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        yield msg
