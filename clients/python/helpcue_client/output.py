"""The JSON that ``helpcue-client stream`` prints: one object per server message, in the
vocabulary of ``helpcue score``.

A line is ``{"<kind>": {...}}`` with the ``ServerMessage`` field that is set (``started``,
``estimate``, ``transcript``, ``warning``, ``input_rejected``, ``frame_gaze``,
``migrated``, ``ended``). Every field is printed, zeros, ``false`` and empty strings
included; an ``optional`` field the server left unset is ``null``. Numbers are JSON
numbers (uint64 counts are integers, never strings). Enum values are words:

* gaze directions as ``helpcue score`` and the engine name them: ``Center``, ``Up``,
  ``UpRight``, ``Right``, ``DownRight``, ``Down``, ``DownLeft``, ``Left``, ``UpLeft``, and
  ``None`` for no face;
* a transcript's ``source`` as in ``helpcue score``'s ``utterances.csv``: ``asr`` (the
  server's speech recogniser) or ``client``;
* any other enum as its value name without the type's prefix, in lower case
  (``QUEUE_POLICY_BACKPRESSURE`` is ``backpressure``, ``WARNING_KIND_LATE_UTTERANCE`` is
  ``late_utterance``);
* an ``*_UNSPECIFIED`` value (0) is ``null``.

An estimate has exactly the keys of a line of ``helpcue score``'s ``timeline.jsonl``
(:data:`ESTIMATE_KEYS`: ``t_s``, ``bundle`` as there, ``attribution`` always with its
three modalities, ``levels`` ``{}`` for a bundle without levels, else ``flow``, ``0`` ..
``3``; ``center_x_rad`` / ``center_y_rad`` ``null`` while the session's Center is still
being searched for, ``center_source`` ``auto``, ``fixed`` or ``searching``); the server's
``server_latency_s`` is not a property of the estimate but of its delivery, and stands
beside it: ``{"estimate": {...}, "server_latency_s": 0.0021}``.
"""

from __future__ import annotations

import base64
from typing import Any

from google.protobuf.descriptor import EnumDescriptor, FieldDescriptor
from google.protobuf.message import Message

from helpcue_client.proto import helpcue_pb2 as pb

__all__ = ["DIRECTION_NAMES", "ESTIMATE_KEYS", "fields_json", "message_json"]

#: ``GazeDirection`` values as ``helpcue score`` names them.
DIRECTION_NAMES: dict[int, str | None] = {
    pb.GAZE_DIRECTION_UNSPECIFIED: None, pb.GAZE_DIRECTION_NO_FACE: "None", pb.GAZE_DIRECTION_UP: "Up",
    pb.GAZE_DIRECTION_UP_RIGHT: "UpRight", pb.GAZE_DIRECTION_RIGHT: "Right",
    pb.GAZE_DIRECTION_DOWN_RIGHT: "DownRight", pb.GAZE_DIRECTION_DOWN: "Down",
    pb.GAZE_DIRECTION_DOWN_LEFT: "DownLeft", pb.GAZE_DIRECTION_LEFT: "Left", pb.GAZE_DIRECTION_UP_LEFT: "UpLeft",
    pb.GAZE_DIRECTION_CENTER: "Center",
}
_SOURCES: dict[int, str | None] = {pb.TRANSCRIPT_SOURCE_UNSPECIFIED: None, pb.TRANSCRIPT_SOURCE_SERVER_ASR: "asr",
                                   pb.TRANSCRIPT_SOURCE_CLIENT: "client"}
#: The keys of an estimate, in order: those of ``helpcue score``'s timeline.jsonl lines.
ESTIMATE_KEYS: tuple[str, ...] = ("t_s", "p_need", "needs_help", "mutual_gaze", "confirmatory_gaze", "language",
                                  "gaze_direction", "last_utterance", "attribution", "levels", "bundle",
                                  "bundle_version", "center_x_rad", "center_y_rad", "center_source")
_CENTER_SOURCES: dict[int, str | None] = {pb.CENTER_SOURCE_UNSPECIFIED: None, pb.CENTER_SOURCE_FIXED: "fixed",
                                          pb.CENTER_SOURCE_AUTO: "auto", pb.CENTER_SOURCE_SEARCHING: "searching"}
_LEVELS = (("flow", "flow"), ("level_0", "0"), ("level_1", "1"), ("level_2", "2"), ("level_3", "3"))


def _enum_word(enum: EnumDescriptor, number: int) -> str | None:
    if enum.full_name == "helpcue.v1.GazeDirection":
        return DIRECTION_NAMES.get(number)
    if enum.full_name == "helpcue.v1.TranscriptSource":
        return _SOURCES.get(number)
    value = enum.values_by_number.get(number)
    if value is None:  # a value newer than these stubs
        return str(number)
    if value.name.endswith("_UNSPECIFIED"):
        return None
    prefix = "".join("_" + c if c.isupper() else c for c in enum.name).lstrip("_").upper() + "_"
    return value.name.removeprefix(prefix).lower()


def _value(f: Any, value: Any) -> Any:
    """``value`` of the field ``f`` (a FieldDescriptor, of the Python or upb implementation)."""
    if f.type == FieldDescriptor.TYPE_MESSAGE:
        return fields_json(value)
    if f.type == FieldDescriptor.TYPE_ENUM:
        return _enum_word(f.enum_type, value)
    if f.type == FieldDescriptor.TYPE_BYTES:
        return base64.b64encode(value).decode("ascii")
    return value


def fields_json(msg: Message) -> dict[str, Any]:
    """Every field of ``msg`` by its proto name (see the module docstring)."""
    out: dict[str, Any] = {}
    for f in msg.DESCRIPTOR.fields:
        value = getattr(msg, f.name)
        if f.message_type is not None and f.message_type.GetOptions().map_entry:
            out[f.name] = {k: (fields_json(v) if isinstance(v, Message) else v) for k, v in value.items()}
        elif f.is_repeated:
            out[f.name] = [_value(f, v) for v in value]
        elif f.has_presence and f.type != FieldDescriptor.TYPE_MESSAGE and not msg.HasField(f.name):
            out[f.name] = None
        else:
            out[f.name] = _value(f, value)
    return out


def _estimate(e: pb.NeedEstimate) -> dict[str, Any]:
    levels = {name: getattr(e.levels, field) for field, name in _LEVELS} if e.HasField("levels") else {}
    a = e.attribution
    return {
        "t_s": e.time_s, "p_need": e.p_need, "needs_help": e.needs_help, "mutual_gaze": e.mutual_gaze,
        "confirmatory_gaze": e.confirmatory_gaze, "language": e.language,
        "gaze_direction": DIRECTION_NAMES.get(e.gaze_direction), "last_utterance": e.last_utterance,
        "attribution": {"mutual_gaze": a.mutual_gaze, "confirmatory_gaze": a.confirmatory_gaze,
                        "language": a.language},
        "levels": levels, "bundle": e.bundle_name, "bundle_version": e.bundle_version,
        "center_x_rad": e.center.x_rad if e.center.HasField("x_rad") else None,
        "center_y_rad": e.center.y_rad if e.center.HasField("y_rad") else None,
        "center_source": _CENTER_SOURCES.get(e.center.source),
    }


def message_json(msg: pb.ServerMessage) -> dict[str, Any]:
    """One server message as the JSON object ``helpcue-client stream`` prints."""
    kind = msg.WhichOneof("kind")
    if kind is None:
        return {}
    if kind == "estimate":
        return {"estimate": _estimate(msg.estimate), "server_latency_s": msg.estimate.server_latency_s}
    return {kind: fields_json(getattr(msg, kind))}
