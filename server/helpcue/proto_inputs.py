"""``helpcue.v1`` input messages as the engine's inputs, in one place: the server
(:mod:`helpcue.server.transport.wire`), MCAP replay (:mod:`helpcue.scoring.replay`) and the tests
turn a proto ``GazeSample``, ``Utterance`` or ``RobotSpeech`` into the engine's
(:mod:`helpcue.inputs`) with these functions, and a ``CalibrationMode`` into the
engine's calibration mode with :data:`CALIBRATION_MODES`."""

from __future__ import annotations

from typing import Literal

from helpcue.inputs import GazeSample, RobotSpeech, Utterance
from helpcue.proto import helpcue_pb2 as pb

__all__ = ["CALIBRATION_MODES", "gaze_sample_of", "robot_speech_of", "utterance_of"]

#: A session config's ``calibration.mode`` as the engine's (None: the bundle's own).
CALIBRATION_MODES: dict[int, Literal["auto", "fixed"] | None] = {
    pb.CALIBRATION_MODE_UNSPECIFIED: None, pb.CALIBRATION_MODE_AUTO: "auto", pb.CALIBRATION_MODE_FIXED: "fixed"}


def gaze_sample_of(g: pb.GazeSample) -> GazeSample:
    """The engine's gaze sample of ``g``: ``confidence`` unset is 1, ``success`` unset is
    true (a face). Bad values are :class:`~helpcue.errors.InputError` on the engine's
    field names (``gaze.gaze_angle_x``, ...); the server renames them to the proto's."""
    return GazeSample(
        t_s=g.capture_time_s, gaze_angle_x=g.gaze_angle_x_rad, gaze_angle_y=g.gaze_angle_y_rad,
        pose_rx=g.pose_rx_rad, pose_ry=g.pose_ry_rad, pose_rz=g.pose_rz_rad,
        confidence=g.confidence if g.HasField("confidence") else 1.0,
        face=g.success if g.HasField("success") else True,
    )


def utterance_of(u: pb.Utterance) -> Utterance:
    """The engine's utterance of ``u`` (its checks: :class:`~helpcue.inputs.Utterance`)."""
    return Utterance(u.start_s, u.end_s, u.text)


def robot_speech_of(r: pb.RobotSpeech) -> RobotSpeech:
    """The engine's robot-speech interval of ``r`` (its checks: :class:`~helpcue.inputs.RobotSpeech`)."""
    return RobotSpeech(r.start_s, r.end_s)
