"""The detached sessions kept for a resume, with a quota per principal.

When a stream ends without ``End`` its session is kept here for ``idle_timeout_s``: its
snapshot (being taken on the engine thread), its resume token and its version, under the
key ``(principal, session_id)`` (a principal's session ids are its own: another
principal's id of the same spelling is another session). Room is shared fairly:

* each principal keeps at most ``per_principal`` detached sessions; one more forgets that
  principal's own oldest (``principal_quota``), never another principal's;
* all principals together keep at most ``limit``; one more forgets the oldest of the
  principal that keeps the most (``server_limit``), so a principal that churns sessions
  can only evict its own while others keep within an equal share;
* a session detached for longer than ``idle_timeout_s`` is forgotten (``expired``).

Each forgetting is counted by its reason (``on_evict``: the server's
``helpcue_resumable_evicted_total{reason}``). Lives on the event loop; not thread-safe.
"""

from __future__ import annotations

import asyncio
import secrets
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol

from helpcue.engine import NeedEngine
from helpcue.server.state.state_store import StoredSession
from helpcue.snapshots import SnapshotBinding

__all__ = ["Detached", "ResumableStore", "SessionKey", "SessionsElsewhere"]

#: A session's key: (principal, session id).
SessionKey = tuple[str, str]


class SessionsElsewhere(Protocol):
    """Where a session this server does not hold may be: the state store
    (:class:`helpcue.server.sessions.checkpoints.Checkpoints`) or the other workers of this host
    (:class:`helpcue.server.transport.worker_peers.WorkerPeers`)."""

    async def claim(self, principal: str, session_id: str, token: str) -> StoredSession | None:
        """Its record, taken over with ``token`` (None: none with that token)."""

    async def held(self, principal: str, session_id: str) -> bool:
        """Whether some other server or worker holds the id (attached or detached)."""

    async def use_snapshot(self, binding: SnapshotBinding) -> None:
        """The single-use and not-after-End rules beyond this server (InputError if refused)."""


@dataclass
class Detached:
    """A session whose stream is gone, kept for a resume."""

    token: str
    engine: NeedEngine
    snapshot: asyncio.Future[bytes]
    expires_s: float  # time.monotonic() after which it is forgotten
    last_estimate_s: float
    #: The token its stream was resumed with: accepted once more beside ``token``, whose
    #: SessionStarted its client may never have received.
    prev_token: str = ""

    def takes(self, token: str) -> bool:
        """Whether ``token`` resumes it (compared in constant time)."""
        return bool(token) and (secrets.compare_digest(self.token, token)
                                or (bool(self.prev_token) and secrets.compare_digest(self.prev_token, token)))


class ResumableStore:
    """See the module docstring."""

    def __init__(self, limit: int, per_principal: int, on_evict: Callable[[str], None] | None = None) -> None:
        self.limit = limit
        self.per_principal = per_principal
        self._on_evict = on_evict
        self._entries: OrderedDict[SessionKey, Detached] = OrderedDict()
        #: Per principal, its keys oldest first, each with the order it came in.
        self._by_principal: dict[str, OrderedDict[SessionKey, int]] = {}
        self._next = 0

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: object) -> bool:
        return key in self._entries

    def items(self) -> Iterator[tuple[SessionKey, Detached]]:
        return iter(list(self._entries.items()))

    def values(self) -> Iterator[Detached]:
        return iter(list(self._entries.values()))

    def get(self, key: SessionKey) -> Detached | None:
        return self._entries.get(key)

    def held_by(self, principal: str) -> int:
        """Detached sessions ``principal`` keeps."""
        return len(self._by_principal.get(principal, ()))

    def pop(self, key: SessionKey) -> Detached | None:
        det = self._entries.pop(key, None)
        if det is not None:
            keys = self._by_principal[key[0]]
            del keys[key]
            if not keys:
                del self._by_principal[key[0]]
        return det

    def put(self, key: SessionKey, det: Detached) -> None:
        """Keep ``det`` under ``key`` (replacing one kept there), then forget what the
        quotas do not leave room for (module docstring)."""
        if self.limit <= 0:
            return
        self.pop(key)
        self._entries[key] = det
        self._by_principal.setdefault(key[0], OrderedDict())[key] = self._next
        self._next += 1
        mine = self._by_principal[key[0]]
        while len(mine) > self.per_principal:
            self._evict(next(iter(mine)), "principal_quota")
        while len(self._entries) > self.limit:
            # The principal that keeps the most; of those with as many, the one whose oldest came first.
            biggest = max(self._by_principal.values(), key=lambda keys: (len(keys), -next(iter(keys.values()))))
            self._evict(next(iter(biggest)), "server_limit")

    def expire(self, now_s: float) -> int:
        """Forget the sessions detached for longer than their time; how many."""
        gone = [k for k, d in self._entries.items() if d.expires_s < now_s]
        for key in gone:
            self._evict(key, "expired")
        return len(gone)

    def _evict(self, key: SessionKey, reason: str) -> None:
        self.pop(key)
        if self._on_evict is not None:
            self._on_evict(reason)
