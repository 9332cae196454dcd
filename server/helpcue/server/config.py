"""The server's configuration: one frozen, keyword-only tree, built once in ``main()``.

:class:`ServerConfig` holds the server's own fields and two sections that are the very
options their stages take, each default written once, on its class:
``perception`` (:class:`~helpcue.perception.PerceptionOptions`, the same settings as
``helpcue score``'s) and ``viewer`` (:class:`~helpcue.viewer.live.ViewerOptions`; None: no
viewer). Every class checks itself on construction.

Sources, later ones win: the defaults < a TOML file (``--config``, keys of the ``[server]``
table or top level) < environment variables ``HELPCUE_<OPTION>`` (e.g.
``HELPCUE_MAX_SESSIONS=64``) < command-line flags. Each source names an option by one
flat name (:meth:`ServerConfig.option_names`): a field of the server's own, or a section's
field by its flat name in :data:`SECTION_OPTIONS` (``asr_backend``, ``viewer_host``), with
``viewer`` the switch that turns the viewer section on. A TOML file may also give a section
as a table (``[server.perception]``, ``[server.viewer]``, which turns the viewer on) with
the section's field names. Every limit is a field with its unit in the name;
``docs/server.md`` lists them. A bad value is a :class:`~helpcue.errors.ParameterError`
naming the option as the source spelled it.

Over 400 lines on purpose: every field of the server's own is here once, with its unit,
default and bounds, so one file answers "what can ``helpcue serve`` be told"; reading a
source's values is :mod:`helpcue.server.config_sources`.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from helpcue.bundle import check_bundle_name
from helpcue.errors import HelpcueError, InputError, ParameterError
from helpcue.inputs import MAX_TEXT_CHARS
from helpcue.perception import PerceptionOptions
from helpcue.server.config_sources import read_table, read_value
from helpcue.server.state.state_store import check_store_url
from helpcue.session import MAX_PENDING_UTTERANCES, MAX_SNAPSHOT_PENDING_GAZE
from helpcue.snapshots import MAX_SNAPSHOT_BYTES
from helpcue.viewer.live import ViewerOptions

__all__ = ["ENV_PREFIX", "LOOPBACK_HOSTS", "SECTION_OPTIONS", "SNAPSHOT_BASE_BYTES", "SNAPSHOT_ENVELOPE_BYTES",
           "SNAPSHOT_GAZE_ROW_BYTES", "SNAPSHOT_UTTERANCE_ROW_BYTES", "ServerConfig"]

ENV_PREFIX = "HELPCUE_"
_LOOPBACK = ("127.0.0.1", "::1", "localhost", "[::1]")
#: The host names and addresses of loopback.
LOOPBACK_HOSTS = _LOOPBACK


#: What a snapshot holds besides its pending gaze and utterances, at most: the robot-speech
#: intervals it keeps (1000 of ~48 bytes), the window, the gaze analyzer and models, and the
#: calibration grid (up to ~3000 cells of ~29 bytes; the default bundle has 330).
SNAPSHOT_BASE_BYTES = 192 * 1024
#: One pending gaze sample in a snapshot's JSON, at most: four numbers of up to 23 characters
#: and a boolean.
SNAPSHOT_GAZE_ROW_BYTES = 104
#: One pending utterance, at most: two numbers and a text of MAX_TEXT_CHARS characters, each
#: of up to 12 bytes as JSON (a character outside the BMP is written as two \uXXXX escapes).
SNAPSHOT_UTTERANCE_ROW_BYTES = 52 + 12 * MAX_TEXT_CHARS
#: What a sealed snapshot adds, and its message around it, at most (magic, key id, MAC, the
#: binding with session id and principal; the response's other fields).
SNAPSHOT_ENVELOPE_BYTES = 4096


def _default_threads() -> int:
    return max(1, min(4, os.cpu_count() or 1))


#: The sections of :class:`ServerConfig`: field name → the options class it holds.
_SECTIONS: dict[str, type[Any]] = {"perception": PerceptionOptions, "viewer": ViewerOptions}

#: The flat names (flags ``--NAME``, ``HELPCUE_NAME``, keys of ``[server]``) of the sections'
#: fields a user sets: flat name → (section, field). The others are the server's to set
#: (``perception.asr_workers`` from the thread counts; ``viewer.isolate``, ``viewer.any_user``
#: from the host and ``insecure``).
SECTION_OPTIONS: Mapping[str, tuple[str, str]] = types.MappingProxyType({
    "vision_models_dir": ("perception", "vision_models_dir"),
    "asr_backend": ("perception", "asr_backend"),
    "asr_model_dir": ("perception", "asr_model_dir"),
    "viewer_host": ("viewer", "host"),
    "viewer_grpc_port": ("viewer", "grpc_port"),
    "viewer_web_port": ("viewer", "web_port"),
    "viewer_sessions": ("viewer", "sessions"),
    "viewer_max_fps": ("viewer", "max_fps"),
    "viewer_max_gaze_hz": ("viewer", "max_gaze_hz"),
    "viewer_memory_limit_mb": ("viewer", "server_memory_limit_mb"),
    "viewer_rrd_dir": ("viewer", "rrd_dir"),
})
#: A section field's error names it as ``section.field`` (the recogniser's as ``asr.*``);
#: a source's error names the flat option instead.
_FLAT_OF = {f"{section}.{name}": flat for flat, (section, name) in SECTION_OPTIONS.items()} | {
    "asr.backend": "asr_backend", "asr.model_dir": "asr_model_dir"}
#: Flat options read as another type than their field's: a model folder is a path (``~``
#: expanded), kept as a string by the recogniser's options.
_FLAT_TYPES: dict[str, Any] = {"asr_model_dir": Path | None}


@dataclass(frozen=True, kw_only=True)
class ServerConfig:
    """Everything ``helpcue serve`` can be told (see module docstring for the sources)."""

    # -- network
    host: str = "127.0.0.1"
    port: int = 50051
    #: Server processes behind the one port (SO_REUSEPORT; helpcue serve --workers N, or
    #: auto: one per core): docs/deploy.md.
    workers: int = 1
    metrics_host: str = "127.0.0.1"
    #: Prometheus HTTP port; 0 picks a free one; None disables the metrics endpoint.
    metrics_port: int | None = 9464
    max_message_bytes: int = 4 * 1024 * 1024
    #: Connections open at once (gRPC closes a connection beyond it as it is accepted, before
    #: any handshake); None: as many as the process's open-file limit allows (its hard limit
    #: less what the server needs besides, at most 16 384). And from one peer address (beyond
    #: it the connection guard closes the peer's connections that have made no call, oldest
    #: first, then its newest).
    max_connections: int | None = None
    max_connections_per_peer: int = 128
    #: A new connection must make its first call within this time, or it is closed.
    first_request_timeout_s: float = 10.0
    #: A connection older than this is told to go away (GOAWAY: its calls in progress go on,
    #: new ones open a new connection).
    max_connection_age_s: float = 3600.0
    #: HTTP/2 streams one connection may have open at once.
    max_streams_per_connection: int = 100
    #: A second listener for the health, reflection and ModelAdmin services only, with
    #: connections of its own, so they answer when the main port is at its limits; None: off.
    ops_host: str = "127.0.0.1"
    ops_port: int | None = None
    # -- models
    models_dir: Path | None = None
    #: Folder for session recordings (MCAP, one file per session that asks with
    #: SessionConfig.record); None: sessions asking to be recorded are refused.
    record_dir: Path | None = None
    #: Bundles to load at start, each "name" (highest version) or "name:version"; the first is the default.
    bundles: tuple[str, ...] = ("default",)
    #: File that keeps the model registry's serving state (loaded versions, defaults,
    #: history, canary) across restarts; None: it lives in memory only (docs/models.md).
    state_file: Path | None = None
    # -- limits
    max_sessions: int = 256
    max_resumable_sessions: int = 1024
    #: Detached sessions one principal (token, certificate) may keep for a resume; beyond
    #: it its own oldest is forgotten, never another principal's.
    max_resumable_sessions_per_principal: int = 64
    #: How long a sealed snapshot from GetSessionState may be resumed from (its seal holds
    #: the expiry, the session id and the principal).
    snapshot_ttl_s: float = 300.0
    max_frame_queue: int = 2
    max_audio_queue_s: float = 10.0
    #: Inputs queued per session (a gaze sample counts one, so a gaze_samples message its
    #: samples), and their bytes on the wire; one message always fits an empty queue.
    max_queued_inputs: int = 512
    max_queued_input_bytes: int = 16 * 1024 * 1024
    #: Gaze samples in one gaze_samples message; a larger message is rejected in-band.
    max_gaze_samples_per_message: int = 1000
    #: Gaze samples a session's engine holds ahead of its next estimate (waiting for the
    #: lateness budget or the audio); beyond it a sample that lets no estimate fall due is
    #: rejected in-band (RESOURCE_EXHAUSTED). At most helpcue.session.MAX_SNAPSHOT_PENDING_GAZE.
    max_pending_gaze_samples: int = 10_000
    #: Utterances not yet used by an estimate (ahead of the gaze, or waiting for the
    #: engine); one more is rejected in-band. At most helpcue.session.MAX_PENDING_UTTERANCES.
    max_pending_utterances: int = 64
    max_output_queue: int = 4096
    max_output_queue_bytes: int = 8 * 1024 * 1024
    idle_timeout_s: float = 30.0
    first_message_timeout_s: float = 10.0
    #: Streams that may wait for their SessionConfig at once (beyond: RESOURCE_EXHAUSTED), so
    #: that streams that never send one cannot fill gRPC's concurrent-call limit.
    max_unconfigured_streams: int = 64
    #: A connection must finish its TLS / HTTP/2 handshake within this time (a socket that
    #: connects and sends nothing is closed).
    handshake_timeout_s: float = 10.0
    #: A connection with no call for this long is closed (clients reconnect when they need to).
    max_connection_idle_s: float = 300.0
    lateness_budget_s: float = 0.5
    max_lateness_budget_s: float = 10.0
    max_estimate_decimation: int = 100
    #: Largest jump of an input's time past its stream's previous input (or the session start).
    max_input_gap_s: float = 600.0
    #: Input messages rejected in-band in a row after which the session ends with the last
    #: rejection's status (INVALID_ARGUMENT for bad input); 0: never.
    max_consecutive_rejections: int = 100
    #: Longest audio chunk (s of audio); a longer one is rejected in-band (RESOURCE_EXHAUSTED).
    max_audio_chunk_s: float = 10.0
    #: What one session may do in one engine batch; the rest waits for the next batch
    #: (same estimates, later), so one session cannot hold the engine thread for the others.
    max_session_ops_per_batch: int = 128
    max_session_ticks_per_batch: int = 100
    #: ScoreUtterance and GetSessionState calls in progress at once, in all and per client
    #: (peer address); one more is RESOURCE_EXHAUSTED.
    max_unary_calls: int = 16
    max_unary_calls_per_client: int = 4
    #: Wait this long after the first due session before a fusion call, to batch more sessions.
    batch_window_ms: float = 2.0
    #: Load the speech recogniser and vision models before reporting SERVING.
    warm_up_perception: bool = True
    # -- perception: the settings every session's frame and audio stages use, the same as
    # ``helpcue score``'s (options vision_models_dir, asr_backend, asr_model_dir;
    # docs/perception.md). Its asr_workers is set here: asr_threads + realtime_threads.
    perception: PerceptionOptions = dataclasses.field(default_factory=PerceptionOptions)
    # -- threads
    perception_threads: int = dataclasses.field(default_factory=_default_threads)
    asr_threads: int = 1
    #: Threads that find the speech in audio (resampling, voice activity) before the ASR
    #: threads recognise it, so that audio with no speech never waits for a recognition.
    vad_threads: int = 1
    #: Threads that score utterances with the text model (sessions' and ScoreUtterance's).
    text_threads: int = 1
    #: Threads of the speech-finding and text pools kept for real-time sessions (LIVE
    #: sessions whose audio keeps to real time), beyond vad_threads and text_threads.
    realtime_threads: int = 1
    #: How far a LIVE session's audio may run ahead of real time (s) and still count as
    #: real time; audio beyond it is bulk work (served after real-time work).
    realtime_audio_burst_s: float = 2.0
    #: Niceness of the vision threads (frame decoding, face models), so they cannot take the
    #: CPU from speech, the engine and the event loop; 0: the process's own.
    perception_nice: int = 10
    # -- shutdown
    drain_grace_s: float = 10.0
    # -- security
    tls_cert_file: Path | None = None
    tls_key_file: Path | None = None
    tls_client_ca_file: Path | None = None
    tokens_file: Path | None = None
    #: Keys that seal the snapshots GetSessionState hands out and open those given back
    #: in SessionConfig.resume_snapshot (lines "KEY_ID HEX_SECRET"; the first seals); None:
    #: a random key per process, so snapshots resume on this process only.
    snapshot_keys_file: Path | None = None
    insecure: bool = False
    # -- state store (docs/deploy.md)
    #: Redis URL of the session state store (redis://HOST:PORT/DB): every session's sealed
    #: snapshot is written there, so that it resumes on another server; None: no store.
    state_store: str | None = None
    #: Session time between a session's checkpoints; 0: after every estimate (each window boundary).
    checkpoint_interval_s: float = 0.0
    #: How long a session's record stays in the store after its last checkpoint.
    state_store_ttl_s: float = 60.0
    #: A sealed snapshot larger than this is not written (its session is warned).
    max_checkpoint_bytes: int = 1024 * 1024
    # -- logs
    log_format: Literal["text", "json"] = "text"
    # -- viewer (docs/viewer.md; needs the viewer extra)
    #: Stream sessions to a Rerun viewer (the web viewer and a gRPC port for native
    #: viewers), served and showing as these options say; None (the default): no viewer.
    #: Options ``viewer`` (the switch) and ``viewer_*``.
    viewer: ViewerOptions | None = None

    def __post_init__(self) -> None:
        for name, cls in _SECTIONS.items():
            value = getattr(self, name)
            if not isinstance(value, cls) and not (name == "viewer" and value is None):
                raise ParameterError(f"expected {cls.__name__}, got {type(value).__name__}", field=name)
        _int_range(self, "port", 0, 65535)
        _int_range(self, "workers", 1, 256)
        if self.workers > 1 and self.viewer is not None:
            raise ParameterError("the viewer runs in one server process: serve it with --workers 1", field="viewer")
        if self.metrics_port is not None:
            _int_range(self, "metrics_port", 0, 65535)
        _int_range(self, "max_message_bytes", 1024, 64 * 1024 * 1024)
        _int_range(self, "max_sessions", 1, 100_000)
        _int_range(self, "max_resumable_sessions", 0, 1_000_000)
        _int_range(self, "max_frame_queue", 1, 64)
        _int_range(self, "max_queued_inputs", 8, 1_000_000)
        _int_range(self, "max_queued_input_bytes", self.max_message_bytes, 1 << 30)
        _int_range(self, "max_gaze_samples_per_message", 1, 100_000)
        _int_range(self, "max_pending_gaze_samples", 1, MAX_SNAPSHOT_PENDING_GAZE)
        _int_range(self, "max_pending_utterances", 1, MAX_PENDING_UTTERANCES)
        _int_range(self, "max_output_queue", 16, 1_000_000)
        _int_range(self, "max_output_queue_bytes", 64 * 1024, 1 << 30)
        _int_range(self, "max_resumable_sessions_per_principal", 1, 1_000_000)
        _float_range(self, "snapshot_ttl_s", 1.0, 7 * 24 * 3600.0)
        _float_range(self, "checkpoint_interval_s", 0.0, 3600.0)
        _float_range(self, "state_store_ttl_s", 1.0, 7 * 24 * 3600.0)
        _int_range(self, "max_checkpoint_bytes", 4096, MAX_SNAPSHOT_BYTES)
        if self.state_store is not None:
            check_store_url(self.state_store)
            if self.snapshot_keys_file is None:
                raise ParameterError("the servers that share a state store must share a snapshot_keys_file (a "
                                     "session's checkpoint is sealed with it and opened by the server that resumes "
                                     "it)", field="snapshot_keys_file")
        if self.max_connections is not None:
            _int_range(self, "max_connections", 1, 1_000_000)
        _int_range(self, "max_connections_per_peer", 1, self.max_connections or 1_000_000)
        _float_range(self, "first_request_timeout_s", 0.5, 3600.0)
        _float_range(self, "max_connection_age_s", 10.0, 30 * 24 * 3600.0)
        _int_range(self, "max_streams_per_connection", 1, 100_000)
        if self.ops_port is not None:
            _int_range(self, "ops_port", 0, 65535)
            if self.ops_port and self.ops_port == self.port:
                raise ParameterError("the ops port must differ from the main port", field="ops_port")
        _int_range(self, "realtime_threads", 0, 64)
        _float_range(self, "realtime_audio_burst_s", 0.0, 60.0)
        _int_range(self, "perception_nice", 0, 19)
        _int_range(self, "max_estimate_decimation", 1, 10_000)
        _int_range(self, "max_consecutive_rejections", 0, 1_000_000)
        _int_range(self, "max_unconfigured_streams", 1, 100_000)
        _int_range(self, "perception_threads", 1, 256)
        _int_range(self, "asr_threads", 1, 256)
        _int_range(self, "text_threads", 1, 256)
        _int_range(self, "vad_threads", 1, 256)
        _int_range(self, "max_session_ops_per_batch", 1, 100_000)
        _int_range(self, "max_session_ticks_per_batch", 1, 100_000)
        _int_range(self, "max_unary_calls", 1, 100_000)
        _int_range(self, "max_unary_calls_per_client", 1, self.max_unary_calls)
        _float_range(self, "max_audio_queue_s", 0.1, 3600.0)
        _float_range(self, "max_audio_chunk_s", 0.01, self.max_audio_queue_s)
        _float_range(self, "idle_timeout_s", 0.1, 86400.0)
        _float_range(self, "first_message_timeout_s", 0.1, 3600.0)
        _float_range(self, "handshake_timeout_s", 0.1, 3600.0)
        _float_range(self, "max_connection_idle_s", 1.0, 7 * 24 * 3600.0)
        _float_range(self, "max_lateness_budget_s", 0.0, 600.0)
        _float_range(self, "lateness_budget_s", 0.0, self.max_lateness_budget_s)
        _float_range(self, "drain_grace_s", 0.0, 3600.0)
        _float_range(self, "batch_window_ms", 0.0, 100.0)
        _float_range(self, "max_input_gap_s", 1.0, 7 * 24 * 3600.0)
        bound, room = self.snapshot_bound_bytes, self.snapshot_room_bytes
        if bound > room:
            raise ParameterError(
                f"a session at the live limits (max_pending_gaze_samples={self.max_pending_gaze_samples}, "
                f"max_pending_utterances={self.max_pending_utterances}) may have a snapshot of {bound} bytes, "
                f"but one must fit in {room} bytes (max_message_bytes={self.max_message_bytes} less "
                f"{SNAPSHOT_ENVELOPE_BYTES} for the seal and the message, and at most {MAX_SNAPSHOT_BYTES}): lower "
                "them or raise max_message_bytes", field="max_pending_gaze_samples")
        if self.viewer is not None and self.viewer.host not in _LOOPBACK and not self.insecure:
            raise ParameterError(
                f"the viewer shows every session it streams to whoever reaches {self.viewer.host!r}, without "
                "TLS or tokens: bind it to loopback, or say --insecure", field="viewer.host")
        asr_workers = self.asr_threads + self.realtime_threads
        if self.perception.asr_workers != asr_workers:  # the server's to set (one shared recogniser)
            object.__setattr__(self, "perception", dataclasses.replace(self.perception, asr_workers=asr_workers))
        if not self.bundles:
            raise ParameterError("expected at least one bundle", field="bundles")
        for spec in self.bundles:
            self.bundle_spec(spec)
        if self.log_format not in ("text", "json"):
            raise ParameterError(f"expected 'text' or 'json', got {self.log_format!r}", field="log_format")
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ParameterError("tls_cert_file and tls_key_file go together", field="tls_key_file")
        if self.tls_client_ca_file is not None and self.tls_cert_file is None:
            raise ParameterError("client certificates need TLS (tls_cert_file)", field="tls_client_ca_file")
        if not self.is_loopback and not self.insecure and (self.tls_cert_file is None or self.tokens_file is None):
            raise ParameterError(
                f"binding {self.host!r} (not loopback) needs TLS (tls_cert_file, tls_key_file) and tokens "
                "(tokens_file), or an explicit --insecure",
                field="host",
            )

    @property
    def snapshot_bound_bytes(self) -> int:
        """The largest snapshot a live session can have within this config's live limits
        (see :data:`SNAPSHOT_BASE_BYTES` and the row sizes beside it)."""
        return (SNAPSHOT_BASE_BYTES + self.max_pending_gaze_samples * SNAPSHOT_GAZE_ROW_BYTES
                + (self.max_pending_utterances + 1) * SNAPSHOT_UTTERANCE_ROW_BYTES)

    @property
    def snapshot_room_bytes(self) -> int:
        """Room for a sealed snapshot: it travels in one message either way
        (GetSessionStateResponse, SessionConfig.resume_snapshot) and is read up to
        :data:`~helpcue.snapshots.MAX_SNAPSHOT_BYTES`."""
        return min(MAX_SNAPSHOT_BYTES, self.max_message_bytes) - SNAPSHOT_ENVELOPE_BYTES

    @property
    def is_loopback(self) -> bool:
        return self.host in _LOOPBACK

    @property
    def address(self) -> str:
        host = f"[{self.host}]" if ":" in self.host and not self.host.startswith("[") else self.host
        return f"{host}:{self.port}"

    @staticmethod
    def bundle_spec(spec: str) -> tuple[str, int | None]:
        """``"name"`` → (name, None); ``"name:3"`` → (name, 3)."""
        name, _, version = spec.partition(":")
        try:
            check_bundle_name(name, field="bundles")
        except InputError as exc:
            raise ParameterError(f"{exc.detail} (as 'default' or 'default:2')", field="bundles") from None
        if not version:
            return name, None
        if not version.isdigit() or int(version) < 1:
            raise ParameterError(f"expected a positive version after ':', got {spec!r}", field="bundles")
        return name, int(version)

    # ------------------------------------------------------------ sources
    @classmethod
    def option_names(cls) -> tuple[str, ...]:
        """Every option a source can set, by its flat name, in the fields' order: the
        server's own fields, and in a section's place the section's options
        (:data:`SECTION_OPTIONS`; the viewer's switch ``viewer`` first)."""
        names: list[str] = []
        for f in dataclasses.fields(cls):
            if f.name in _SECTIONS:
                names += ["viewer"] if f.name == "viewer" else []
                names += [flat for flat, (section, _) in SECTION_OPTIONS.items() if section == f.name]
            else:
                names.append(f.name)
        return tuple(names)

    @classmethod
    def option_default(cls, name: str) -> Any:
        """The default of option ``name``, read from the class that holds it (a field whose
        default depends on the machine: its value here)."""
        if name == "viewer":
            return False
        owner: type[Any] = cls
        field_name = name
        if name in SECTION_OPTIONS:
            section, field_name = SECTION_OPTIONS[name]
            owner = _SECTIONS[section]
        f = next((f for f in dataclasses.fields(owner) if f.name == field_name), None)
        if f is None or (owner is cls and field_name in _SECTIONS):
            raise ParameterError("unknown server option", field=name)
        if f.default is not dataclasses.MISSING:
            return f.default
        if f.default_factory is not dataclasses.MISSING:
            return f.default_factory()
        raise ParameterError("option without a default", field=name)  # pragma: no cover - every field has one

    @classmethod
    def option_type(cls, name: str) -> Any:
        """The type a source's value of option ``name`` is read as."""
        if name == "viewer":
            return bool
        if name in _FLAT_TYPES:
            return _FLAT_TYPES[name]
        if name in SECTION_OPTIONS:
            section, field_name = SECTION_OPTIONS[name]
            return typing.get_type_hints(_SECTIONS[section])[field_name]
        if name in _SECTIONS or name not in {f.name for f in dataclasses.fields(cls)}:
            raise ParameterError("unknown server option", field=name)
        return typing.get_type_hints(cls)[name]

    @classmethod
    def from_options(cls, values: Mapping[str, Any]) -> ServerConfig:
        """The config of options by flat name, already read as their types; the rest keep
        their defaults. An error names the option (``viewer_web_port``, not
        ``viewer.web_port``)."""
        own: dict[str, Any] = {}
        sections: dict[str, dict[str, Any]] = {name: {} for name in _SECTIONS}
        for name, value in values.items():
            if name in SECTION_OPTIONS:
                section, field_name = SECTION_OPTIONS[name]
                sections[section][field_name] = str(value) if isinstance(value, Path) and name in _FLAT_TYPES \
                    else value
            elif name != "viewer":
                own[name] = value
        try:
            own["perception"] = PerceptionOptions(**sections["perception"])
            viewer = ViewerOptions(**sections["viewer"])
            own["viewer"] = viewer if values.get("viewer") else None
            return cls(**own)
        except HelpcueError as exc:
            raise ParameterError(exc.detail, field=_FLAT_OF.get(exc.field, exc.field)) from None

    @classmethod
    def from_sources(
        cls,
        *,
        file: Path | None = None,
        env: Mapping[str, str] | None = None,
        overrides: Mapping[str, Any] | None = None,
    ) -> ServerConfig:
        """Defaults < ``file`` (TOML) < ``env`` (``HELPCUE_*``) < ``overrides`` (parsed flags),
        each by the options' flat names."""
        values: dict[str, Any] = {}
        if file is not None:
            values.update(read_toml(file))
        names = cls.option_names()
        if env is not None:
            for name in names:
                key = ENV_PREFIX + name.upper()
                if key in env:
                    values[name] = _coerce(name, env[key], source=key)
        for name, value in (overrides or {}).items():
            if name not in names:
                raise ParameterError("unknown server option", field=name)
            values[name] = _coerce(name, value, source=f"--{name.replace('_', '-')}")
        return cls.from_options(values)


def read_toml(path: Path) -> dict[str, Any]:
    """The options of a TOML file's ``[server]`` table (or its top level) by flat name,
    coerced one by one; a section may be a table of its own (``[server.perception]``,
    ``[server.viewer]``: the viewer on) keyed by the section's field names."""
    out: dict[str, Any] = {}
    known = ServerConfig.option_names()
    for name, value in read_table(path, "server").items():
        if name in _SECTIONS and isinstance(value, dict):
            flats = {field_name: flat for flat, (section, field_name) in SECTION_OPTIONS.items() if section == name}
            for key, item in value.items():
                if key not in flats:
                    raise ParameterError(f"unknown option in {path}; expected one of {sorted(flats)}",
                                         field=f"{name}.{key}")
                out[flats[key]] = _coerce(flats[key], item, source=f"{path} [{name}]")
            if name == "viewer":
                out["viewer"] = True
            continue
        if name not in known:
            raise ParameterError(f"unknown option in {path}; expected one of {sorted(known)}", field=name)
        out[name] = _coerce(name, value, source=str(path))
    return out


def _coerce(name: str, value: Any, *, source: str) -> Any:
    """``value`` (a string from env/flags, or a TOML value) as option ``name``'s type."""
    return read_value(ServerConfig.option_type(name), value, field=name, source=source)


def _int_range(cfg: ServerConfig, name: str, lo: int, hi: int) -> None:
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ParameterError(f"expected an integer in [{lo}, {hi}], got {v!r}", field=name)


def _float_range(cfg: ServerConfig, name: str, lo: float, hi: float) -> None:
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
        raise ParameterError(f"expected a number in [{lo}, {hi}], got {v!r}", field=name)
