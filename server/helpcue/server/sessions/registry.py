"""Live sessions: the registry, idle timeout, resume, drain.

A :class:`~helpcue.server.sessions.live.LiveSession` is one attached stream; the servicer hands it
each decoded message (:meth:`~helpcue.server.sessions.live.LiveSession.submit`). Its inputs go through an
:class:`~helpcue.server.sessions.queues.InputQueue` (policies there) to the session's *processor*
task (:mod:`helpcue.server.sessions.processor`), which runs perception (frames, audio) in the
bounded pools, one input at a time in arrival order, and hands engine ops to the
:class:`~helpcue.server.sessions.batcher.Batcher`.
Results come back as events on the session's output queue (at most
``max_output_queue``; a client that stops reading ends with RESOURCE_EXHAUSTED).

Lifecycle and limits (all in :class:`~helpcue.server.config.ServerConfig`):

* at most ``max_sessions`` attached sessions; one more is RESOURCE_EXHAUSTED;
* session ids are the principal's own (:func:`~helpcue.server.transport.security.principal_of`):
  sessions are kept by ``(principal, session_id)``, so another token's session of the same
  id is another session, and a resume token or snapshot works for its principal only;
* a session id can be attached once; a second stream with it is FAILED_PRECONDITION;
* no input for ``idle_timeout_s``: the session ends with RESOURCE_EXHAUSTED;
* when a stream ends without ``End`` (cancel, disconnect, idle, error) the session is
  freed at once (it no longer counts as active) and its snapshot is kept for
  ``idle_timeout_s`` (:mod:`helpcue.server.state.resumable`: at most
  ``max_resumable_sessions_per_principal`` per principal, ``max_resumable_sessions`` in
  all): a ``SessionConfig`` with the same ``session_id`` and its ``resume_token`` continues it.
  Ops that had not reached the engine when the stream broke are lost;
  ``SessionStarted.resumed_after_time_s`` says up to which originating time the
  restored state has inputs, so the client resends from there;
* snapshots (``GetSessionState``) are sealed with their session id, principal, expiry
  (``snapshot_ttl_s``) and a nonce (:mod:`helpcue.snapshots`); one resumes that session,
  for that principal, once, before it expires and not after the session ended
  (:mod:`helpcue.server.state.snapshot_ledger`);
* drain: no new sessions (UNAVAILABLE); each open session processes what it has queued,
  gets its last estimates (``End`` semantics) and ``SessionEnded(SERVER_DRAINING)``;
* versions: a session is pinned to the engine (bundle version) it was opened on, and a
  resume by token continues on that version whatever the default is now (unless the
  config names another version: INVALID_ARGUMENT). A session whose version was
  force-unloaded while it was detached migrates to the bundle's default as it resumes.

Watching (:mod:`helpcue.observer`): with an observer, each session opened (or resumed) is
offered to it; a session it watches passes its frames (from the perception pool), gaze,
estimates and transcripts to the watch, which is closed when the session is.

Why this file is long: the lifecycle of a session (open: new, from a resume token, a
snapshot or the state store; close, the idle sweep, drain, state) works on the
registry's maps of attached and detached sessions, and each step reads the others' checks.
What stands alone has its own module (live, resumable, checkpoints, batcher, processor,
admission).
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import Any

from helpcue.driver import BatchLimits
from helpcue.engine import NeedEngine, Session
from helpcue.errors import AccessError, DrainingError, InputError, LimitError, ProtocolError
from helpcue.observer import SessionInfo, SessionObserver
from helpcue.ops import MigrateOp, Origin
from helpcue.perception import PerceptionOptions
from helpcue.server.config import ServerConfig
from helpcue.server.observability.metrics import Metrics
from helpcue.server.sessions.batcher import Batcher
from helpcue.server.sessions.checkpoints import Checkpoints
from helpcue.server.sessions.live import LiveLimits, LiveSession, SessionOptions
from helpcue.server.sessions.processor import SessionProcessor
from helpcue.server.sessions.queues import InputQueue, Item
from helpcue.server.sessions.session_core import SessionCore
from helpcue.server.state.resumable import Detached, ResumableStore, SessionKey, SessionsElsewhere
from helpcue.server.state.snapshot_ledger import SnapshotLedger
from helpcue.server.tasks import cancel_and_wait
from helpcue.session import SessionState
from helpcue.snapshots import SnapshotBinding, SnapshotKeys, seal, unseal
from helpcue.watermark import MAX_AUDIO_STALL_S

__all__ = ["SessionRegistry"]

logger = logging.getLogger(__name__)

class SessionRegistry:
    """All live and resumable sessions of one server."""

    def __init__(
        self,
        config: ServerConfig,
        engines: dict[tuple[str, int], NeedEngine],
        *,
        metrics: Metrics,
        engine_pool: ThreadPoolExecutor,
        perception_pool: ThreadPoolExecutor,
        asr_pool: ThreadPoolExecutor,
        vad_pool: ThreadPoolExecutor,
        perception: PerceptionOptions,
        text_pool: ThreadPoolExecutor,
        default_of: Callable[[str], NeedEngine] | None = None,
        snapshot_keys: SnapshotKeys | None = None,
        observer: SessionObserver | None = None,
        checkpoints: Checkpoints | None = None,
    ) -> None:
        self.config = config
        #: The sessions' checkpoints in the state store (None: no store; docs/deploy.md).
        self.checkpoints = checkpoints
        #: Where a session this server does not hold may be (the store, or this host's other
        #: workers: set by helpcue.server.transport.worker_peers); None: nowhere.
        self.elsewhere: SessionsElsewhere | None = checkpoints
        #: Seal the snapshots handed out and open those given back (helpcue.snapshots).
        self.snapshot_keys = snapshot_keys if snapshot_keys is not None else SnapshotKeys.random()
        #: Offered every session as it opens (None: no session is watched).
        self.observer = observer
        #: The loaded versions (the model registry's dict, shared).
        self.engines = engines
        #: The default engine of a bundle name (for sessions whose version was unloaded).
        self.default_of = default_of
        self.metrics = metrics
        self.engine_pool = engine_pool
        self.perception_pool = perception_pool
        self.asr_pool = asr_pool
        self.perception = perception
        #: Each session's inputs through perception to the engine ops (its pools shared by used time).
        self.processor = SessionProcessor(config, perception=perception, metrics=metrics,
                                          perception_pool=perception_pool, vad_pool=vad_pool, asr_pool=asr_pool,
                                          text_pool=text_pool)
        #: The text threads, shared with ScoreUtterance clients.
        self.text = self.processor.text
        limits = BatchLimits(max_ops=config.max_session_ops_per_batch, max_ticks=config.max_session_ticks_per_batch)
        self.batcher = Batcher(engine_pool, metrics, window_s=config.batch_window_ms / 1000.0, limits=limits)
        self.active: dict[SessionKey, LiveSession] = {}
        self.resumable = ResumableStore(config.max_resumable_sessions, config.max_resumable_sessions_per_principal,
                                        on_evict=self._evicted)
        #: What this server knows of the snapshots it issued and was given back.
        self.ledger = SnapshotLedger()
        self.draining = False
        self._sweeper: asyncio.Task[None] | None = None
        #: Ends being recorded in the state store (kept until done).
        self._store_tasks: set[asyncio.Task[None]] = set()

    # ------------------------------------------------------------ life cycle
    def start(self) -> None:
        self.batcher.start()
        self._sweeper = asyncio.get_running_loop().create_task(self._sweep(), name="helpcue-sweeper")

    async def stop(self) -> None:
        await cancel_and_wait(self._sweeper)
        await self.batcher.stop()

    async def _sweep(self) -> None:
        while True:
            await asyncio.sleep(min(1.0, self.config.idle_timeout_s / 4))
            now = time.monotonic()
            for live in list(self.active.values()):
                if now - live.last_input_s > self.config.idle_timeout_s and not live.ending and not live.working:
                    live.fail(LimitError(f"no input for {self.config.idle_timeout_s:g} s", field="idle_timeout_s"))
            self.resumable.expire(now)
            self.metrics.resumable_sessions.set(len(self.resumable))

    def _evicted(self, reason: str) -> None:
        self.metrics.resumable_evicted.labels(reason).inc()
        if reason != "expired":
            logger.info("resumable session forgotten", extra={"reason": reason})

    # ------------------------------------------------------------ open / close
    async def open(self, options: SessionOptions, *,
                   resolve_engine: Callable[[str, int, str], NeedEngine]) -> LiveSession:
        """Attach a session (new, or resumed by token or snapshot) of ``options.principal``;
        ``resolve_engine`` is the model registry's rule for the versions its client asks to
        migrate to (:meth:`~helpcue.server.models.registry.ModelRegistry.resolve`)."""
        if self.draining:
            raise DrainingError("the server is shutting down; connect to another instance")
        principal = options.principal
        sid = options.session_id or secrets.token_hex(8)
        engine = options.engine
        resumed = False
        core: SessionCore
        if options.resume_token:
            self._check_free((principal, sid), options)
            det = self.resumable.get((principal, sid))
            if det is not None and det.takes(options.resume_token) and not await self._taken_over(
                    principal, sid, options.resume_token):
                pinned: NeedEngine = det.engine
                self.resumable.pop((principal, sid))
                data = await det.snapshot
            else:  # another server's (or this one's, restarted): from the state store
                pinned, data = await self._claim_stored(principal, sid, options.resume_token)
                self.resumable.pop((principal, sid))
            if options.explicit_version and pinned is not engine:
                raise InputError(f"session {sid!r} runs bundle {pinned.name} v{pinned.version}",
                                 field="config.bundle_version")
            engine = pinned  # pinned: the version it ran on, whatever the default is now
            core = await self._in_engine(self._restore, engine, data, options)
            resumed = True
        elif options.resume_snapshot:
            binding, data = unseal(options.resume_snapshot, self.snapshot_keys)
            if binding.principal != principal:
                raise AccessError("the snapshot was issued to another principal (token or client certificate); a "
                                  "snapshot resumes for the one that asked GetSessionState for it",
                                  field="config.resume_snapshot")
            if options.session_id and options.session_id != binding.session_id:
                raise InputError(f"the snapshot is of session {binding.session_id!r}: leave session_id empty or "
                                 "give that one", field="config.session_id")
            sid = binding.session_id
            self.ledger.check(binding, time.time())  # a used snapshot is refused as used, attached or not
            self._check_free((principal, sid), options)
            if self.elsewhere is not None:  # the deployment's record of used snapshots and ended sessions
                await self.elsewhere.use_snapshot(binding)
            self.ledger.use(binding, time.time())  # used from here on, whatever comes next
            core = await self._in_engine(self._restore, engine, data, options)
            resumed = True
        else:
            self._check_free((principal, sid), options)
            if self.elsewhere is not None and options.session_id and await self.elsewhere.held(principal, sid):
                raise ProtocolError(f"session {sid!r} is attached or kept for a resume on another server (or worker) "
                                    "of this deployment: resume it with its resume_token, or use another id",
                                    field="config.session_id")
            data = b""
            core = self._core(engine.new_session(
                start_s=options.start_s,
                center_offset_x_rad=options.center_offset_x_rad,
                center_offset_y_rad=options.center_offset_y_rad,
                calibration=options.calibration,
            ), options)
        after = (core.session.state.last_input_s or 0.0) if resumed else 0.0
        self._check_free((principal, sid), options)  # again: another stream may have taken it while this awaited
        if options.resume_snapshot and not options.resume_token:
            self.resumable.pop((principal, sid))  # its detached state, if any: the snapshot continues it instead
        cfg = self.config
        live = LiveSession(
            id=sid,
            principal=principal,
            token=secrets.token_urlsafe(24),
            options=options,
            core=core,
            queue=InputQueue(lossless=options.lossless, max_items=cfg.max_queued_inputs,
                             max_frames=cfg.max_frame_queue, max_audio_s=cfg.max_audio_queue_s,
                             max_bytes=cfg.max_queued_input_bytes),
            out=asyncio.Queue(),
            resumed=resumed,
            resumed_after_s=after,
            opened_engine=engine,
            batcher=self.batcher,
            metrics=self.metrics,
            resolve_engine=resolve_engine,
            limits=LiveLimits(max_output_queue=cfg.max_output_queue, max_output_queue_bytes=cfg.max_output_queue_bytes,
                              realtime_audio_burst_s=cfg.realtime_audio_burst_s,
                              max_consecutive_rejections=cfg.max_consecutive_rejections),
            resumed_from=data,
            resumed_with=options.resume_token,
            # a resumed session: where each stream stands, the client resends from there
            # (SessionStarted.resume_point), and the audio already heard before the break
            resume_marks=(core.watermark.gaze_t, replace(core.marks)) if resumed else None,
            audio_skip_until_s=core.marks.audio_settled_s if resumed else None,
            watch=None if self.observer is None else self.observer.watch(SessionInfo.of(sid, engine)),
        )
        self.active[live.key] = live
        self.metrics.active_sessions.set(len(self.active))
        self.update_version_gauges()
        if self.checkpoints is not None:
            self.checkpoints.opened(live, options.resume_token)
        key = (engine.name, engine.version)
        if resumed and self.engines.get(key) is not engine and self.default_of is not None:
            target = self.default_of(engine.name)
            await live.add_op(MigrateOp(
                target, f"version {engine.version} was unloaded while the session was detached",
                options.center_offset_x_rad, options.center_offset_y_rad, Origin(time.monotonic(), 0, "migrate")))
        if core.backlogged:  # ticks still due when it was snapshotted: they need no input to come
            self.batcher.notify(live)
        task = asyncio.get_running_loop().create_task(self.processor.run(live), name=f"helpcue-session-{sid}")
        live.tasks.append(task)
        logger.info("session opened", extra={"session_id": sid, "principal": principal, "resumed": resumed,
                                             "bundle": engine.name, "bundle_version": engine.version})
        return live

    async def _taken_over(self, principal: str, sid: str, token: str) -> bool:
        """Whether a session detached here was resumed on another server since (the state
        store's record of it is another server's): this copy is stale and goes."""
        if self.checkpoints is None or not await self.checkpoints.owned_elsewhere(principal, sid):
            return False
        self.resumable.pop((principal, sid))
        return True

    async def _claim_stored(self, principal: str, sid: str, token: str) -> tuple[NeedEngine, bytes]:
        """A session detached elsewhere (or before this server restarted), taken from the
        state store with ``token``: its version here and its snapshot (checked as any
        sealed snapshot is: this session, this principal, not expired)."""
        missing = InputError(f"no resumable session {sid!r} with this token (expired after "
                             f"{self.config.idle_timeout_s:g} s, or never existed)", field="config.resume_token")
        stored = None if self.elsewhere is None else await self.elsewhere.claim(principal, sid, token)
        if stored is None:
            raise missing
        binding, data = unseal(stored.sealed, self.snapshot_keys)
        if binding.principal != principal or binding.session_id != sid:
            raise missing
        if binding.expires_unix_s < time.time():
            raise InputError(f"session {sid!r}: its stored state expired (state_store_ttl_s)",
                             field="config.resume_token")
        engine = self.engines.get((stored.bundle_name, stored.bundle_version))
        if engine is None:
            raise InputError(f"session {sid!r} runs bundle {stored.bundle_name} v{stored.bundle_version}, which "
                             "this server has not loaded", field="config.resume_token")
        return engine, data

    def _check_free(self, key: SessionKey, options: SessionOptions) -> None:
        """A session may be opened as ``key`` now: not attached, not detached (a detached
        session's resumable state is changed only with its token or a snapshot of it, both
        its principal's), and room left."""
        sid = key[1]
        if key in self.active:
            raise ProtocolError(f"session {sid!r} is already attached to another stream", field="config.session_id")
        if not (options.resume_token or options.resume_snapshot) and key in self.resumable:
            raise ProtocolError(f"session {sid!r} is detached and kept for a resume for up to "
                                f"{self.config.idle_timeout_s:g} s: resume it with its resume_token, or use "
                                "another id", field="config.session_id")
        if len(self.active) >= self.config.max_sessions:
            raise LimitError(f"the server holds its maximum of {self.config.max_sessions} sessions",
                             field="max_sessions")

    def close(self, live: LiveSession, *, outcome: str, resumable: bool) -> None:
        """Free ``live`` now; keep its snapshot for a resume when ``resumable``."""
        if live.closed:
            return
        live.mark_closed()
        for task in live.tasks:
            task.cancel()
        if live.watch is not None:
            live.watch.close()
        # A cancelled task keeps its CancelledError, whose traceback holds the task's frame,
        # which holds ``live``: without this the cycle (and whatever the frames hold) lives
        # until a full garbage collection, rare in a serving process (app.settle_gc).
        live.tasks.clear()
        for pool in (self.processor.vision, self.processor.vad, self.processor.asr, self.processor.text):
            pool.forget(live.pool_key)
        if self.active.get(live.key) is live:
            del self.active[live.key]
        self.metrics.active_sessions.set(len(self.active))
        self.update_version_gauges()
        self.metrics.sessions.labels(outcome).inc()
        snap: asyncio.Future[bytes] | None = None
        if resumable and self.config.max_resumable_sessions > 0 and not self.draining:
            loop = asyncio.get_running_loop()
            snap = asyncio.wrap_future(self.engine_pool.submit(live.core.snapshot), loop=loop)
            snap.add_done_callback(lambda f: f.exception())  # retrieved here if nobody resumes
            self.resumable.put(live.key, Detached(
                live.token, live.core.engine, snap, time.monotonic() + self.config.idle_timeout_s,
                live.core.last_estimate_s, prev_token=live.resumed_with,
            ))
        elif not resumable:  # ended (End or a drain): its snapshots no longer resume
            self.ledger.ended(live.key, time.time())
        if self.checkpoints is not None:
            if resumable:
                self.checkpoints.detached(live, snap)
            else:
                task = asyncio.get_running_loop().create_task(self.checkpoints.ended(live))
                self._store_tasks.add(task)
                task.add_done_callback(self._store_tasks.discard)
        self.metrics.resumable_sessions.set(len(self.resumable))
        logger.info("session closed", extra={"session_id": live.id, "outcome": outcome, "resumable": resumable,
                                             "estimates_sent": live.estimates_sent})

    def version_counts(self) -> dict[tuple[str, int], tuple[int, int]]:
        """(attached, resumable) sessions per (bundle, version) they run on."""
        counts: dict[tuple[str, int], list[int]] = {}
        for live in self.active.values():
            e = live.core.engine
            counts.setdefault((e.name, e.version), [0, 0])[0] += 1
        for det in self.resumable.values():
            counts.setdefault((det.engine.name, det.engine.version), [0, 0])[1] += 1
        return {k: (a, r) for k, (a, r) in counts.items()}

    def sessions_on(self, engine: NeedEngine) -> list[LiveSession]:
        """Attached sessions running ``engine`` now."""
        return [live for live in self.active.values() if live.core.engine is engine]

    def update_version_gauges(self) -> None:
        counts = self.version_counts()
        for key in set(counts) | set(self.engines):
            self.metrics.version_active_sessions.labels(key[0], str(key[1])).set(counts.get(key, (0, 0))[0])

    def _core(self, session: Session, options: SessionOptions) -> SessionCore:
        return SessionCore(session, lateness_budget_s=options.lateness_budget_s, audio_stall_s=options.audio_stall_s,
                           decimation=options.decimation, want_estimates="estimate" in options.outputs,
                           want_transcripts="transcript" in options.outputs,
                           max_input_gap_s=self.config.max_input_gap_s,
                           max_pending_gaze_samples=self.config.max_pending_gaze_samples,
                           max_pending_utterances=self.config.max_pending_utterances)

    def _restore(self, engine: NeedEngine, data: bytes, options: SessionOptions) -> SessionCore:
        # A snapshot taken while ticks were still due from an op (the batch's tick budget)
        # has its newest input up to an input gap, plus the budget and the audio stall
        # the watermark lags by, past its next tick.
        lead = self.config.max_input_gap_s + self.config.max_lateness_budget_s + MAX_AUDIO_STALL_S + 1.0
        state = SessionState.read_snapshot(data)  # decoded once, handed on
        core = self._core(engine.restore_session(state, max_lead_s=lead), options)
        core.load_state(state, max_lead_s=lead, arrival_s=time.monotonic())
        return core

    async def _in_engine(self, fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(self.engine_pool, fn, *args)

    # ------------------------------------------------------------ state
    async def state(self, principal: str, session_id: str, token: str) -> dict[str, Any]:
        """What ``GetSessionState`` returns (the token is the session's capability, within
        ``principal``'s sessions): the snapshot sealed with its binding."""
        key = (principal, session_id)
        live = self.active.get(key)
        if live is not None and secrets.compare_digest(live.token, token or "-"):
            data = await self._in_engine(live.core.snapshot)
            return {"attached": True, "engine": live.core.engine, "snapshot": self._seal(key, data),
                    "last": live.core.last_estimate_s, "left": 0.0}
        det = self.resumable.get(key)
        if det is not None and secrets.compare_digest(det.token, token or "-"):
            data = await det.snapshot
            return {"attached": False, "engine": det.engine, "snapshot": self._seal(key, data),
                    "last": det.last_estimate_s, "left": max(0.0, det.expires_s - time.monotonic())}
        raise InputError(f"no session {session_id!r} with this resume token", field="session_id")

    def _seal(self, key: SessionKey, data: bytes) -> bytes:
        """``data`` sealed for ``key``'s principal and session, valid for ``snapshot_ttl_s``."""
        now = time.time()
        binding = SnapshotBinding(key[1], key[0], now + self.config.snapshot_ttl_s, secrets.token_hex(16))
        sealed = seal(data, self.snapshot_keys, binding)
        if len(sealed) > self.config.snapshot_room_bytes:  # the live limits keep it within (ServerConfig)
            raise LimitError(f"the session's snapshot has {len(sealed)} bytes, more than the "
                             f"{self.config.snapshot_room_bytes} a message may carry", field="max_message_bytes")
        self.ledger.issued(binding, now)
        return sealed

    # ------------------------------------------------------------ processing
    async def drain(self, grace_s: float) -> None:
        """Stop accepting sessions; end each open one cleanly within ``grace_s``."""
        self.draining = True
        lives = list(self.active.values())
        for live in lives:
            live.ending = True
            for task in live.tasks[1:]:  # the readers: no more inputs
                task.cancel()
            await live.queue.put(Item("end", None, time.monotonic(), -1))
        deadline = time.monotonic() + grace_s
        while self.active and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        for live in list(self.active.values()):
            live.fail(LimitError(f"not ended within the drain grace of {grace_s:g} s", field="drain_grace_s"))
