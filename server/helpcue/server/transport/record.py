"""Recording a live session (``SessionConfig.record``) to MCAP (:mod:`helpcue.recordings.mcap`).

The recorder is opened once the session is, so that a resumed session's recording starts
from the snapshot it resumed from (:func:`recorded_config`) and replays alone. A folder that
cannot be written refuses the session (UNIMPLEMENTED on ``config.record``) and leaves no
file behind.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

from helpcue.errors import BackendError
from helpcue.proto import helpcue_pb2 as pb
from helpcue.recordings.mcap import SessionRecorder
from helpcue.server.sessions.live import LiveSession, SessionOptions
from helpcue.server.sessions.registry import SessionRegistry

__all__ = ["open_recorder", "open_session_recorder", "recorded_config"]


def recorded_config(config: pb.SessionConfig, live: LiveSession) -> pb.SessionConfig:
    """The config a recording of ``live`` starts with: a session resumed with a token has
    the snapshot it continued from in place of the token (the token is a credential), so
    that the recording replays alone."""
    if not config.resume_token:
        return config
    out = pb.SessionConfig()
    out.CopyFrom(config)
    out.resume_token = ""
    out.resume_snapshot = live.resumed_from
    return out


def open_recorder(folder: Path, session_id: str, config: pb.SessionConfig) -> SessionRecorder:
    """The recorder of a session that asked to be recorded; a folder that cannot be written
    (read-only, not a folder, disk full) refuses the session with UNIMPLEMENTED on
    ``config.record``, and leaves no file behind."""
    try:
        return SessionRecorder(folder, session_id, config)
    except OSError as exc:
        why = "not a folder" if folder.exists() and not folder.is_dir() else exc.strerror or str(exc)
        raise BackendError(f"this server cannot record now: record_dir {folder}: {why}",
                           field="config.record") from None


async def open_session_recorder(registry: SessionRegistry, record_dir: Path, live: LiveSession,
                                options: SessionOptions, config: pb.SessionConfig) -> SessionRecorder:
    """The recorder of a session that asked to be recorded (opened after the session,
    whose resume snapshot it starts from). When it cannot be opened the session is
    closed again: a new one is gone, a resumed one is kept for a resume with the token
    it came with."""
    loop = asyncio.get_running_loop()
    job = loop.run_in_executor(None, open_recorder, record_dir, live.id,
                               recorded_config(config, live))
    try:
        return await asyncio.shield(job)
    except BaseException:
        # Cancelled while opening: the file it makes is removed once it is made.
        job.add_done_callback(lambda f: None if f.cancelled() or f.exception() else f.result().discard())
        if options.resume_token:
            live.token = options.resume_token
        registry.close(live, outcome="error", resumable=live.resumed)
        raise
