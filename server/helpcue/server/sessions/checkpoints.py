"""Each attached session's checkpoints in the state store, and resumes from them.

With ``ServerConfig.state_store`` every attached session writes its snapshot, sealed for
its id and principal (:mod:`helpcue.server.state.state_store`), when it opens and at every
window boundary: after each estimate it sends (or, with ``checkpoint_interval_s``, after
the first estimate at least that far in session time past the last checkpoint). At most
one write per session is in flight; estimates that come while it is are folded into one
more write after it. So a server that dies loses at most the inputs after the last
checkpoint, which its client still holds and resends (docs/deploy.md: at most one window
of estimates is sent again, with the same values).

A session whose checkpoint cannot be written (the store is down, or its sealed snapshot
is over ``max_checkpoint_bytes``) goes on: it gets one ``CHECKPOINTS_STOPPED`` warning,
``helpcue_checkpoints_total{outcome}`` counts the failures, and the next estimate tries
again; the first write that succeeds after that sends ``CHECKPOINTS_RESUMED``. A write the
store refuses because another server owns the record (the session was resumed there) ends
this stream with FAILED_PRECONDITION: the session lives on elsewhere.

When a session ends (End, drain) its record is dropped and the end is recorded for its
snapshots; when it detaches its record stays, for a resume here or on any server.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from helpcue.errors import InputError, ProtocolError
from helpcue.server.observability.metrics import Metrics
from helpcue.server.sessions.events import WarningEvent
from helpcue.server.sessions.live import LiveSession
from helpcue.server.state.state_store import RedisStateStore, StoredSession, StoreUnavailableError
from helpcue.snapshots import SnapshotBinding, SnapshotKeys, seal

__all__ = ["Checkpoints"]

logger = logging.getLogger(__name__)


@dataclass
class _State:
    """One session's checkpointing."""

    #: The token it was resumed with (accepted once more: its client may not have the newer one).
    presented_token: str
    task: asyncio.Task[None] | None = None
    again: bool = False
    #: Session time of the estimate the last checkpoint followed (None: none yet).
    last_t_s: float | None = None
    #: Whether the last write succeeded (None: none tried yet).
    ok: bool | None = None
    warnings: int = 0
    written: int = 0


class Checkpoints:
    """See the module docstring."""

    def __init__(self, store: RedisStateStore, *, engine_pool: ThreadPoolExecutor, keys: SnapshotKeys,
                 interval_s: float, max_bytes: int, snapshot_ttl_s: float, metrics: Metrics) -> None:
        self.store = store
        self.engine_pool = engine_pool
        self.keys = keys
        self.interval_s = interval_s
        self.max_bytes = max_bytes
        self.snapshot_ttl_s = snapshot_ttl_s
        self.metrics = metrics
        self._sessions: dict[int, _State] = {}
        #: Last writes of detached sessions in flight (kept until done).
        self._last: set[asyncio.Task[None]] = set()

    # ------------------------------------------------------------ resume
    async def claim(self, principal: str, session_id: str, token: str) -> StoredSession | None:
        """The stored record of a session detached on some server, taken over with ``token``
        (None: none with that token, or the store is down)."""
        try:
            got = await self.store.claim(principal, session_id, token)
        except StoreUnavailableError as exc:
            logger.warning("resume: state store not reachable: %s", exc)
            return None
        if got is not None:
            self.metrics.child("store_resumes", "claimed").inc()
        return got

    async def owned_elsewhere(self, principal: str, session_id: str) -> bool:
        """The session's record is another server's (it was resumed there); False when the
        store has none, or is down."""
        try:
            owner = await self.store.owner_of(principal, session_id)
        except StoreUnavailableError:
            return False
        return owner is not None and owner != self.store.owner

    async def held(self, principal: str, session_id: str) -> bool:
        """Some server holds a record of the session (attached or detached there); False
        when the store is down (a new session is then let in)."""
        try:
            return await self.store.held(principal, session_id)
        except StoreUnavailableError:
            return False

    async def use_snapshot(self, binding: SnapshotBinding) -> None:
        """The deployment's single-use and not-after-End rules for a ``GetSessionState``
        snapshot (:mod:`helpcue.server.state.snapshot_ledger` keeps this server's): InputError
        naming ``snapshot`` when another server has resumed it or its session ended there.
        With the store down only this server's record is checked (a warning in the log)."""
        try:
            if await self.store.ended(binding.principal, binding.session_id):
                raise InputError(f"session {binding.session_id!r} ended (End) after the snapshot was taken: it no "
                                 "longer resumes", field="snapshot")
            if not await self.store.use_nonce(binding.nonce, binding.expires_unix_s):
                raise InputError("the snapshot was already resumed from (a snapshot resumes once): ask "
                                 "GetSessionState for a new one", field="snapshot")
        except StoreUnavailableError as exc:
            logger.warning("snapshot checked against this server's record only: %s", exc)

    # ------------------------------------------------------------ a session's life
    def opened(self, live: LiveSession, presented_token: str) -> None:
        """Start checkpointing ``live``: a first write now (it reserves the id everywhere,
        and a resumed session's record gets its new tokens at once)."""
        self._sessions[id(live)] = _State(presented_token)
        self._schedule(live, None)

    def estimate(self, live: LiveSession, t_s: float) -> None:
        """``live`` sent its estimate at session time ``t_s``: a checkpoint is due (module docstring)."""
        st = self._sessions.get(id(live))
        if st is None:
            return
        if self.interval_s > 0 and st.last_t_s is not None and t_s - st.last_t_s < self.interval_s - 1e-9:
            return
        st.last_t_s = t_s
        self._schedule(live, t_s)

    def detached(self, live: LiveSession, snapshot: asyncio.Future[bytes] | None) -> None:
        """``live``'s stream is gone; its record stays for a resume (here or elsewhere),
        written once more from ``snapshot`` (the state it detached with) after any write
        in flight, so that another server resumes it from there."""
        st = self._sessions.pop(id(live), None)
        if st is None or snapshot is None:
            return
        task = asyncio.get_running_loop().create_task(self._last_write(live, st, snapshot),
                                                      name=f"helpcue-checkpoint-last-{live.id}")
        self._last.add(task)
        task.add_done_callback(self._last.discard)

    async def _last_write(self, live: LiveSession, st: _State, snapshot: asyncio.Future[bytes]) -> None:
        if st.task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await asyncio.shield(st.task)
        try:
            data = await snapshot
            await self._put(live, st, data)
        except StoreUnavailableError as exc:
            logger.info("detached session not written to the state store: %s", exc)
        except Exception:  # the snapshot failed: the record keeps the last checkpoint
            logger.exception("detached session not written to the state store")

    async def ended(self, live: LiveSession) -> None:
        """``live`` ended (End, drain): its record goes, and its snapshots no longer resume."""
        st = self._sessions.pop(id(live), None)
        if st is not None and st.task is not None:
            st.task.cancel()
        try:
            await self.store.drop(live.principal, live.id)
            await self.store.mark_ended(live.principal, live.id, time.time() + self.snapshot_ttl_s)
        except StoreUnavailableError as exc:
            logger.info("session end not recorded in the state store: %s", exc)

    # ------------------------------------------------------------ writing
    def _schedule(self, live: LiveSession, t_s: float | None) -> None:
        st = self._sessions.get(id(live))
        if st is None or live.closed:
            return
        if st.task is not None:
            st.again = True
            return
        st.task = asyncio.get_running_loop().create_task(self._write(live, st, t_s),
                                                         name=f"helpcue-checkpoint-{live.id}")

    async def _write(self, live: LiveSession, st: _State, t_s: float | None) -> None:
        loop = asyncio.get_running_loop()
        try:
            while True:
                st.again = False
                data = await loop.run_in_executor(self.engine_pool, live.core.snapshot)
                if live.closed and self._sessions.get(id(live)) is not st:
                    return
                binding = SnapshotBinding(live.id, live.principal, time.time() + self.store.ttl_s,
                                          secrets.token_hex(16))
                sealed = seal(data, self.keys, binding)
                if len(sealed) > self.max_bytes:
                    self._outcome(live, st, "too_large", t_s, f"the session's sealed snapshot has {len(sealed)} "
                                  f"bytes, more than max_checkpoint_bytes={self.max_bytes}")
                else:
                    try:
                        ok = await self._put(live, st, data, sealed)
                    except StoreUnavailableError as exc:
                        self._outcome(live, st, "store_down", t_s, str(exc))
                    else:
                        if not ok:
                            self.metrics.child("checkpoints", "taken").inc()
                            live.fail(ProtocolError(f"session {live.id!r} was resumed on another server: this "
                                                    "stream no longer holds it", field="config.session_id"))
                            return
                        self._outcome(live, st, "written", t_s, "")
                if not st.again or live.closed:
                    return
        finally:
            st.task = None

    async def _put(self, live: LiveSession, st: _State, data: bytes, sealed: bytes | None = None) -> bool:
        """Write ``data`` (sealed here unless ``sealed``) as the session's record."""
        if sealed is None:
            binding = SnapshotBinding(live.id, live.principal, time.time() + self.store.ttl_s, secrets.token_hex(16))
            sealed = seal(data, self.keys, binding)
            if len(sealed) > self.max_bytes:
                return True
        engine = live.core.engine
        return await self.store.put(live.principal, live.id, sealed=sealed, token=live.token,
                                    prev_token=st.presented_token, bundle_name=engine.name,
                                    bundle_version=engine.version, last_estimate_s=live.core.last_estimate_s)

    def _outcome(self, live: LiveSession, st: _State, outcome: str, t_s: float | None, why: str) -> None:
        self.metrics.child("checkpoints", outcome).inc()
        was = st.ok
        st.ok = outcome == "written"
        if st.ok:
            st.written += 1
            if was is False:
                st.warnings += 1
                live.emit(WarningEvent("checkpoints_resumed", "the session's state is written to the state store "
                                       "again: it can be resumed on another server", t_s or 0.0, st.warnings))
        elif was is not False:
            st.warnings += 1
            live.emit(WarningEvent("checkpoints_stopped", f"the session's state is not written to the state store "
                                   f"({why}): the session goes on, but if this server stops now it cannot be "
                                   "resumed on another", t_s or 0.0, st.warnings))
