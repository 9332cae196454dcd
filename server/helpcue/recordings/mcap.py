"""Session recordings: every input of a session with its originating time, and the estimates, in MCAP.

MCAP (https://mcap.dev) is the robotics log format: one file of typed channels that
standard tools open. A helpcue session recording has one channel per input kind and one
per output kind, each carrying the ``helpcue.v1`` protobuf message a client sent or the
server returned (schemas: ``protos/helpcue/v1/helpcue.proto``, embedded in the file as a
``FileDescriptorSet``)::

    /helpcue/config               helpcue.v1.SessionConfig     the session's first message
    /helpcue/started              helpcue.v1.SessionStarted    what the server settled on
    /helpcue/input/video_frame    helpcue.v1.VideoFrame
    /helpcue/input/gaze_sample    helpcue.v1.GazeSample
    /helpcue/input/gaze_samples   helpcue.v1.GazeSamples       (several samples, one message)
    /helpcue/input/audio_chunk    helpcue.v1.AudioChunk
    /helpcue/input/utterance      helpcue.v1.Utterance
    /helpcue/input/robot_speech   helpcue.v1.RobotSpeech
    /helpcue/input/end            helpcue.v1.End
    /helpcue/input/migrate        helpcue.v1.Migrate           a move to another version, as applied
    /helpcue/output/estimate      helpcue.v1.NeedEstimate
    /helpcue/output/transcript    helpcue.v1.Transcript        (also warning, input_rejected,
    /helpcue/output/...                                          frame_gaze, migrated, ended)

Every op the server applies is in the file, so every session replays: the client's inputs
as they arrived, and each move to another version (``Migrate``, asked by the client or
made by the server when an operator unloaded the version) as the server applied it, with
the version it moved to and the ``sequence`` of the newest client input applied before it
(a replay applies it right after that input), and the end of a session the client did
not end itself (a half-close, a server drain) as an ``End`` where the server applied it.
Video frames are recorded as they arrived, so frames the keep-newest queue dropped are in
the file too (a replay warns; ``QUEUE_POLICY_BACKPRESSURE`` drops none).
A session resumed with a token is recorded
with the snapshot it continued from in its config (``resume_snapshot``, the token left
out), so its recording replays alone too.

Times: a message's MCAP ``log_time`` is its *originating* time (capture time; the end of
an utterance or robot speech; an estimate's tick) in nanoseconds of the session clock, so
tools lay the streams out as they happened. ``publish_time`` is when the server received
(input) or sent (output) it, Unix nanoseconds. ``sequence`` of an input is its index in
the client's stream (0 = the config): the arrival order, which a replay follows. The
exact originating times are the proto's own double fields; ``log_time`` is for display.

:class:`SessionRecorder` writes on a background thread (the caller, e.g. the server's
event loop, only enqueues) and never raises into the session. A folder that cannot be
written is an :class:`OSError` when the recorder is made (its header is written at once,
so a full disk is found then, and no file is left behind); a write that fails later
stops the recording: it is logged as a warning (the reason, no traceback), ``on_stop``
is told why, and at :meth:`SessionRecorder.close` the file is kept if it reads back
(cut short, see :func:`read_session_recording`) and removed if it does not.
:func:`read_session_recording` reads a file back for a replay (``helpcue score FILE.mcap``).

Why this file is long: the writer and the reader of one format, with the topic names and
schemas they share. The reader (RecordedSession, read_session_recording) is the seam to
cut along; it stays here until scoring's replay, its reader in the package, is next
changed.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from google.protobuf.message import DecodeError, Message

from helpcue.errors import InputError
from helpcue.proto import helpcue_pb2 as pb
from helpcue.recordings.mcap_cut import read_cut_off
from helpcue.threads import machine_fingerprint

__all__ = [
    "APPLIED_KINDS",
    "FORMAT",
    "INPUT_KINDS",
    "OUTPUT_KINDS",
    "RecordedSession",
    "SessionRecorder",
    "input_time_s",
    "read_session_recording",
    "topic_for",
]

logger = logging.getLogger(__name__)

#: Value of the ``format`` key of the file's ``helpcue`` metadata record.
FORMAT = "helpcue.session.v1"
#: ``ClientMessage`` fields recorded as inputs as they arrive (the config has its own channel).
INPUT_KINDS: tuple[str, ...] = (
    "video_frame", "gaze_sample", "gaze_samples", "audio_chunk", "utterance", "robot_speech", "end",
)
#: Inputs recorded as the server applied them (:meth:`SessionRecorder.migration`).
APPLIED_KINDS: tuple[str, ...] = ("migrate",)
#: ``ServerMessage`` fields recorded as outputs.
OUTPUT_KINDS: tuple[str, ...] = (
    "started", "estimate", "transcript", "warning", "input_rejected", "frame_gaze", "migrated", "ended",
)
_INPUT_TYPES: dict[str, type[Message]] = {
    "video_frame": pb.VideoFrame, "gaze_sample": pb.GazeSample, "gaze_samples": pb.GazeSamples,
    "audio_chunk": pb.AudioChunk,
    "utterance": pb.Utterance, "robot_speech": pb.RobotSpeech, "end": pb.End, "migrate": pb.Migrate,
}


def topic_for(kind: str) -> str:
    """The channel topic of an input or output kind (``"config"``, ``"gaze_sample"``, ``"estimate"``...)."""
    if kind in ("config", "started"):
        return f"/helpcue/{kind}"
    if kind in INPUT_KINDS or kind in APPLIED_KINDS:
        return f"/helpcue/input/{kind}"
    if kind in OUTPUT_KINDS:
        return f"/helpcue/output/{kind}"
    raise InputError(f"unknown kind {kind!r}", field="kind")


def input_time_s(kind: str, message: Any) -> float:
    """Originating time of an input or output message: the end of an utterance, robot
    speech or transcript, else its capture or tick time (0 where it has none)."""
    if kind in ("utterance", "robot_speech", "transcript"):
        return float(message.end_s)
    if kind == "gaze_samples":
        return float(message.samples[-1].capture_time_s) if message.samples else 0.0
    for name in ("capture_time_s", "time_s", "last_estimate_time_s"):
        v = getattr(message, name, None)
        if isinstance(v, float):
            return v
    return 0.0


def _ns(t_s: float) -> int:
    if not math.isfinite(t_s) or t_s <= 0.0:  # 0 for these (the proto keeps the exact value)
        return 0
    return min(round(t_s * 1e9), 2**63 - 1)


def _safe_name(session_id: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in session_id) or "session"


class SessionRecorder:
    """Write one session to ``folder/<session_id>.mcap`` (``.1.mcap``, ... if taken).

    Call :meth:`input` for every client message after the config (in arrival order),
    :meth:`migration` for every move to another version as it is applied, :meth:`output`
    for every server message, and :meth:`close` once at the end.
    Messages are written in compressed chunks of about ``chunk_size_bytes``: if the
    process dies, what was in the last unfinished chunk is lost, the rest reads back.
    """

    def __init__(
        self, folder: Path, session_id: str, config: pb.SessionConfig, *, chunk_size_bytes: int = 256 * 1024,
        on_stop: Callable[[str], None] | None = None,
    ) -> None:
        from mcap_protobuf.writer import Writer

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        base = _safe_name(session_id)
        for n in range(10_000):
            path = folder / (f"{base}.mcap" if n == 0 else f"{base}.{n}.mcap")
            try:
                self._file = path.open("xb")
                break
            except FileExistsError:
                continue
        else:  # pragma: no cover - 10 000 recordings of one id
            raise InputError(f"no free file name for session {session_id!r} in {folder}", field="record_dir")
        self.path = path
        self.session_id = session_id
        #: Told why, from the writer thread, when the recording stops early.
        self.on_stop = on_stop
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size_bytes)
            self._writer.add_metadata("helpcue", {
                "format": FORMAT, "session_id": session_id, "created_unix_ns": str(time.time_ns()),
                "machine": json.dumps(machine_fingerprint(), sort_keys=True),
            })
            self._file.flush()  # a full disk or a vanished folder shows here, not mid-session
        except OSError:
            self._remove()
            raise
        self._queue: queue.SimpleQueue[tuple[str, Message, int, int, int] | None] = queue.SimpleQueue()
        self._index = 0
        self._ended = False
        self._out_seq = 0
        self._closed = False
        self._failed = False
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name=f"helpcue-record-{base}", daemon=True)
        self._thread.start()
        start = config.start_s if config.HasField("start_s") else 0.0
        self._put("config", config, start, 0)

    # -- the caller's side (cheap, thread-safe) ----------------------------------------
    def input(
        self, kind: str, message: Message, capture_time_s: float | None = None, *, index: int | None = None
    ) -> None:
        """One client input: ``kind`` is its ``ClientMessage`` field, ``message`` that field's
        message; ``capture_time_s`` defaults to its originating time; ``index`` to the next."""
        if kind not in INPUT_KINDS:
            raise InputError(f"expected one of {', '.join(INPUT_KINDS)}, got {kind!r}", field="kind")
        with self._lock:
            self._index = self._index + 1 if index is None else index
            seq = self._index
            self._ended = self._ended or kind == "end"
        t = input_time_s(kind, message) if capture_time_s is None else capture_time_s
        self._put(kind, message, t, seq)

    def finish(self, *, after_index: int) -> None:
        """The session's end as the server applied it: an ``End`` right after the client
        input of index ``after_index``, unless the client's own ``End`` is recorded (a
        half-close or a drain ends a session without one)."""
        with self._lock:
            if self._ended:
                return
            self._ended = True
        self._put("end", pb.End(), 0.0, after_index)

    def migration(self, bundle_version: int, *, after_index: int, boundary_time_s: float) -> None:
        """A move to ``bundle_version`` as the server applied it: right after the client
        input of index ``after_index`` (0: before any), at the tick ``boundary_time_s``."""
        self._put("migrate", pb.Migrate(bundle_version=bundle_version), boundary_time_s, after_index)

    def output(self, message: pb.ServerMessage) -> None:
        """One server message (started, estimate, transcript, warning, ...)."""
        kind = message.WhichOneof("kind")
        if kind is None:
            return
        inner = getattr(message, kind)
        with self._lock:
            self._out_seq += 1
            seq = self._out_seq
        self._put(kind, inner, input_time_s(kind, inner), seq)

    def estimate(self, estimate: pb.NeedEstimate) -> None:
        """Shorthand for ``output(ServerMessage(estimate=estimate))``."""
        self.output(pb.ServerMessage(estimate=estimate))

    def close(self) -> None:
        """Write what is queued, the index and the footer; then the file is complete."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()

    def discard(self) -> None:
        """Close and delete the file (the session it was for did not start)."""
        self._failed = True
        self.close()
        self._remove()

    def _remove(self) -> None:
        with contextlib.suppress(OSError):
            self._file.close()
        with contextlib.suppress(OSError):
            self.path.unlink()

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _put(self, kind: str, message: Message, t_s: float, seq: int) -> None:
        if self._closed or self._failed:
            return
        self._queue.put((topic_for(kind), message, _ns(t_s), time.time_ns(), seq))

    # -- the writer thread ---------------------------------------------------------------
    def _run(self) -> None:
        stopped = False
        try:
            while True:
                item = self._queue.get()
                if item is None:
                    break
                if self._failed:
                    continue
                topic, message, log_ns, pub_ns, seq = item
                try:
                    self._writer.write_message(topic, message, log_time=log_ns, publish_time=pub_ns, sequence=seq)
                except OSError as exc:  # the folder, not our code: a warning, no traceback
                    self._failed = stopped = True
                    self._stop(f"recording {self.path} stopped: {exc.strerror or exc}; the session goes on "
                               "unrecorded")
                except Exception:
                    self._failed = stopped = True
                    logger.exception("recording %s failed; the session goes on unrecorded", self.path)
        finally:
            try:
                self._writer.finish()  # type: ignore[no-untyped-call]
                self._file.close()
            except OSError as exc:
                if not stopped:
                    stopped = True
                    self._stop(f"recording {self.path} cannot be finished: {exc.strerror or exc}")
                with contextlib.suppress(OSError):
                    self._file.close()
            except Exception:
                logger.exception("cannot finish recording %s", self.path)
                self._file.close()
            if stopped:
                self._keep_if_readable()

    def _stop(self, reason: str) -> None:
        logger.warning("%s", reason)
        if self.on_stop is not None:
            self.on_stop(reason)

    def _keep_if_readable(self) -> None:
        """After a failure: keep what reads back, remove a file that does not."""
        try:
            read_session_recording(self.path)
        except InputError as exc:
            logger.warning("recording %s removed: %s", self.path, exc.detail)
            with contextlib.suppress(OSError):
                self.path.unlink()


# ---------------------------------------------------------------------------- replay side


@dataclass(frozen=True)
class RecordedSession:
    """A session read back from a recording (inputs in arrival order)."""

    path: Path
    session_id: str
    config: pb.SessionConfig
    started: pb.SessionStarted | None
    #: ``(sequence, kind, message)`` of every input, sorted by sequence (arrival order; a
    #: ``migrate``, or an ``end`` the server made, after the input of its sequence).
    inputs: list[tuple[int, str, Any]]
    estimates: list[pb.NeedEstimate]
    transcripts: list[pb.Transcript]
    ended: pb.SessionEnded | None
    #: True when the file had no footer (the server stopped before closing it).
    truncated: bool = False
    metadata: dict[str, str] = field(default_factory=dict)


_TYPES: dict[str, type[Message]] = {
    "/helpcue/config": pb.SessionConfig, "/helpcue/started": pb.SessionStarted,
    **{topic_for(k): t for k, t in _INPUT_TYPES.items()},
    "/helpcue/output/estimate": pb.NeedEstimate, "/helpcue/output/transcript": pb.Transcript,
    "/helpcue/output/warning": pb.Warning, "/helpcue/output/input_rejected": pb.InputRejected,
    "/helpcue/output/frame_gaze": pb.FrameGaze, "/helpcue/output/migrated": pb.SessionMigrated,
    "/helpcue/output/ended": pb.SessionEnded,
}


def read_session_recording(path: Path) -> RecordedSession:
    """Read a recording written by :class:`SessionRecorder`.

    Raises :class:`InputError` (field = the path) for a file that is not MCAP, has no
    helpcue config channel, or holds a message that does not parse. A file cut short
    (no footer) is read up to where it ends, with ``truncated=True``: every complete
    record, and of a chunk that is cut off, the messages of its compressed blocks that
    are whole. A file cut off before any message can be read is an error that says so.
    """
    from mcap.reader import make_reader

    p = Path(path)
    name = str(p)
    if not p.is_file():
        raise InputError("no such file", field=name)
    records: list[tuple[str, int, bytes]] = []
    metadata: dict[str, str] = {}
    truncated = False
    with p.open("rb") as f:
        try:
            reader = make_reader(f)
            for _schema, channel, rec in reader.iter_messages(log_time_order=False):
                records.append((channel.topic, rec.sequence, rec.data))
            for m in reader.iter_metadata():
                if m.name == "helpcue":
                    metadata = dict(m.metadata)
        except Exception as exc:  # the reader raises several unrelated types on a damaged file
            logger.info("%s has no usable summary (%s); reading it as a stream", p, exc)
            truncated = True
            f.seek(0)
            data = f.read()
            records = read_cut_off(data, name)
            if not records:
                raise InputError(
                    f"the file is cut off after {len(data)} bytes, before its first complete block of "
                    "messages: nothing to replay",
                    field=name,
                ) from None
    config: pb.SessionConfig | None = None
    started: pb.SessionStarted | None = None
    ended: pb.SessionEnded | None = None
    inputs: list[tuple[int, str, Any]] = []
    estimates: list[pb.NeedEstimate] = []
    transcripts: list[pb.Transcript] = []
    for topic, seq, data in records:
        cls = _TYPES.get(topic)
        if cls is None:
            continue  # another tool's channel: not ours to replay
        try:
            msg = cls.FromString(data)
        except DecodeError as exc:
            raise InputError(f"message {seq} on {topic} does not parse: {exc}", field=name) from None
        if isinstance(msg, pb.SessionConfig):
            config = msg
        elif isinstance(msg, pb.SessionStarted):
            started = msg
        elif isinstance(msg, pb.SessionEnded):
            ended = msg
        elif isinstance(msg, pb.NeedEstimate):
            estimates.append(msg)
        elif isinstance(msg, pb.Transcript):
            transcripts.append(msg)
        elif topic.startswith("/helpcue/input/"):
            inputs.append((seq, topic.rsplit("/", 1)[1], msg))
    if config is None:
        raise InputError("no /helpcue/config channel: not a helpcue session recording", field=name)
    # A move, and an end the server made, come after the input they followed.
    inputs.sort(key=lambda x: (x[0], x[1] in ("migrate", "end")))
    estimates.sort(key=lambda e: e.time_s)
    sid = metadata.get("session_id") or config.session_id or (started.session_id if started else "") or p.stem
    return RecordedSession(p, sid, config, started, inputs, estimates, transcripts, ended, truncated, metadata)
