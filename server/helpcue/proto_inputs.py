"""``helpcue.v1`` input messages as the engine's inputs, in one place: the server
(:mod:`helpcue.server.wire`), MCAP replay (:mod:`helpcue.scoring.replay`) and the tests
turn a proto ``GazeSample`` into a :class:`~helpcue.inputs.GazeSample` with
:func:`gaze_sample_of`."""

from __future__ import annotations

from helpcue.inputs import GazeSample
from helpcue.proto import helpcue_pb2 as pb

__all__ = ["gaze_sample_of"]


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
