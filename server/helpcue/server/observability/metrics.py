"""Prometheus metrics of one server, in a registry of its own, served over HTTP.

=====================================  =========  ===========================================
name                                   type       meaning
=====================================  =========  ===========================================
helpcue_active_sessions                gauge      sessions with a stream attached
helpcue_resumable_sessions             gauge      detached sessions kept for a resume
helpcue_resumable_evicted_total        counter    detached sessions forgotten before a resume, by
  {reason}                                        reason: principal_quota, server_limit, expired
helpcue_connections_closed_total       counter    connections the connection guard closed, by
  {reason}                                        reason: first_request_timeout, per_peer
helpcue_sessions_total{outcome}        counter    ended sessions by outcome (end, cancel, ...)
helpcue_inputs_total{kind}             counter    inputs queued, by kind (may still be rejected)
helpcue_inputs_rejected_total{kind}    counter    inputs rejected in-band
helpcue_estimates_total                counter    need estimates sent
helpcue_frames_dropped_total           counter    video frames dropped (keep-newest policy)
helpcue_errors_total{code}             counter    calls ended with a non-OK status, by code
helpcue_stage_seconds{stage}           histogram  time per stage: frame, audio, engine_batch,
                                                  estimate_latency (input → estimate sent)
helpcue_estimate_lag_seconds           histogram  now − originating time of an estimate, on the
                                                  session clock aligned at its first input
helpcue_batch_sessions                 histogram  sessions per fusion call
helpcue_audio_queue_seconds            histogram  seconds of audio a session has queued, after
                                                  each chunk is queued
helpcue_bundle_info{name,version}      gauge      1 for each loaded bundle version
helpcue_default_version{name}          gauge      the version new sessions of a bundle get
helpcue_canary_percent{name,version}   gauge      share of new sessions routed to a candidate
helpcue_server_default{name,version}   gauge      1 for what sessions that name no bundle get
helpcue_server_canary_percent          gauge      share of those sessions routed to the server
  {name,version}                                  canary's candidate
helpcue_version_sessions_total         counter    sessions put on a version, by ``assignment``:
  {name,version,assignment}                       default, canary, explicit, resumed, migrated
helpcue_version_active_sessions        gauge      attached sessions running a version now
  {name,version}
helpcue_version_estimates_total        counter    estimates sent, by the version that made them
  {name,version}
helpcue_checkpoints_total{outcome}     counter    session checkpoints to the state store: written,
                                                  store_down, too_large, taken (resumed elsewhere)
helpcue_state_store_up                 gauge      1 while the state store answers (0: down)
helpcue_store_resumes_total{how}       counter    sessions resumed from the state store: claimed
=====================================  =========  ===========================================
"""

from __future__ import annotations

from typing import Any
from wsgiref.simple_server import WSGIServer

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, start_http_server

__all__ = ["Metrics"]

_LATENCY_BUCKETS_S = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
_BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512)


class Metrics:
    """The server's metrics (see the module table)."""

    def __init__(self) -> None:
        r = self.registry = CollectorRegistry()
        self.active_sessions = Gauge("helpcue_active_sessions", "Sessions with a stream attached", registry=r)
        self.resumable_sessions = Gauge("helpcue_resumable_sessions", "Detached sessions kept for resume", registry=r)
        self.resumable_evicted = Counter("helpcue_resumable_evicted", "Detached sessions forgotten before a resume",
                                         ["reason"], registry=r)
        self.connections_closed = Counter("helpcue_connections_closed", "Connections closed by the connection guard",
                                          ["reason"], registry=r)
        self.sessions = Counter("helpcue_sessions", "Ended sessions by outcome", ["outcome"], registry=r)
        self.inputs = Counter("helpcue_inputs", "Accepted inputs by kind", ["kind"], registry=r)
        self.inputs_rejected = Counter("helpcue_inputs_rejected", "Inputs rejected in-band", ["kind"], registry=r)
        self.estimates = Counter("helpcue_estimates", "Need estimates sent", registry=r)
        self.frames_dropped = Counter("helpcue_frames_dropped", "Video frames dropped", registry=r)
        self.errors = Counter("helpcue_errors", "Calls ended with a non-OK status", ["code"], registry=r)
        self.stage_seconds = Histogram(
            "helpcue_stage_seconds", "Time per stage", ["stage"], buckets=_LATENCY_BUCKETS_S, registry=r
        )
        self.estimate_lag_seconds = Histogram(
            "helpcue_estimate_lag_seconds",
            "Now minus the estimate's originating time (session clock aligned at its first input)",
            buckets=_LATENCY_BUCKETS_S,
            registry=r,
        )
        self.audio_queue_seconds = Histogram(
            "helpcue_audio_queue_seconds", "Seconds of audio a session has queued, after each chunk is queued",
            buckets=(0.1, 0.25, 0.5, 1.0, 2.0, 3.0, 5.0, 7.5, 10.0, 20.0, 60.0), registry=r,
        )
        self.batch_sessions = Histogram(
            "helpcue_batch_sessions", "Sessions per fusion call", buckets=_BATCH_BUCKETS, registry=r
        )
        self.bundle_info = Gauge("helpcue_bundle_info", "Loaded bundles", ["name", "version"], registry=r)
        self.default_version = Gauge("helpcue_default_version", "Default version per bundle", ["name"], registry=r)
        self.canary_percent = Gauge(
            "helpcue_canary_percent", "Share of new sessions routed to a canary", ["name", "version"], registry=r
        )
        self.server_default = Gauge(
            "helpcue_server_default", "What sessions that name no bundle get", ["name", "version"], registry=r
        )
        self.server_canary_percent = Gauge(
            "helpcue_server_canary_percent", "Share of sessions naming no bundle routed to the server canary",
            ["name", "version"], registry=r,
        )
        self.version_sessions = Counter(
            "helpcue_version_sessions", "Sessions put on a version", ["name", "version", "assignment"], registry=r
        )
        self.version_active_sessions = Gauge(
            "helpcue_version_active_sessions", "Attached sessions per version", ["name", "version"], registry=r
        )
        self.version_estimates = Counter(
            "helpcue_version_estimates", "Estimates sent per version", ["name", "version"], registry=r
        )
        self.checkpoints = Counter("helpcue_checkpoints", "Session checkpoints to the state store by outcome",
                                   ["outcome"], registry=r)
        self.state_store_up = Gauge("helpcue_state_store_up", "1 while the state store answers", registry=r)
        self.store_resumes = Counter("helpcue_store_resumes", "Sessions resumed from the state store", ["how"],
                                     registry=r)
        self._http: WSGIServer | None = None
        self._children: dict[tuple[str, tuple[str, ...]], Any] = {}

    def child(self, metric: str, *labels: str) -> Any:
        """``getattr(self, metric).labels(*labels)``, looked up once: a labelled child is
        found under a lock in prometheus-client, which costs microseconds on every input."""
        key = (metric, labels)
        found = self._children.get(key)
        if found is None:
            found = self._children[key] = getattr(self, metric).labels(*labels)
        return found

    def serve_http(self, host: str, port: int) -> int:
        """Serve ``/metrics`` on ``host:port`` (0: a free port) in a thread; returns the port."""
        try:
            server, _thread = start_http_server(port, addr=host, registry=self.registry)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot listen on metrics {host}:{port}: {exc.strerror or exc}") from exc
        self._http = server
        return int(server.server_port)

    def close(self) -> None:
        if self._http is not None:
            self._http.shutdown()
            self._http.server_close()
            self._http = None
