"""What this server knows of the snapshots it issued and was given back: the single-use
rule, and the sessions that ended after a snapshot was taken.

A sealed snapshot carries its own binding (:class:`helpcue.snapshots.SnapshotBinding`:
session id, principal, expiry, nonce), so any server that holds the sealing key can check
whose it is and whether it has expired without asking the one that issued it. Two rules
need a record, kept here:

* **single use**: the nonce of every snapshot resumed from is recorded until the
  snapshot expires; a second resume from it is refused;
* **not after End**: when a session for which snapshots were issued ends with ``End`` (or
  a drain), its key is recorded until the last of those snapshots expires; a resume from
  any of them is refused.

Both records are this process's: with several servers behind one snapshot key and no
shared store, a snapshot can be resumed once on *each* server before it expires, and one
server does not know that a session ended on another (docs/server.md, Resume, says so).
A store shared by the servers (issue 26: Redis) holds the same two records under the
same keys (the nonce; ``principal`` and ``session_id``), each with the snapshot's expiry
as its time to live, and the rules become the deployment's.

At most :data:`MAX_RECORDS` records of each kind are kept (those of expired snapshots are
dropped first): a server that would need more refuses to issue or resume further
snapshots (RESOURCE_EXHAUSTED) until some expire. Times are wall-clock seconds since the
epoch (they are compared with the expiry inside the seal). Lives on the event loop.
"""

from __future__ import annotations

import heapq

from helpcue.errors import InputError, LimitError
from helpcue.snapshots import SnapshotBinding

__all__ = ["MAX_RECORDS", "SnapshotLedger"]

#: Records of each kind (used nonces, sessions with snapshots out, ended sessions) kept at most.
MAX_RECORDS = 100_000

_Key = tuple[str, str]


class _Expiring:
    """Keys, each with an expiry (wall-clock s), forgotten once it has passed."""

    def __init__(self) -> None:
        self.until: dict[object, float] = {}
        self._heap: list[tuple[float, int, object]] = []
        self._n = 0

    def __len__(self) -> int:
        return len(self.until)

    def add(self, key: object, until_s: float) -> None:
        until = max(until_s, self.until.get(key, until_s))
        self.until[key] = until
        self._n += 1
        heapq.heappush(self._heap, (until, self._n, key))

    def pop(self, key: object) -> float | None:
        return self.until.pop(key, None)

    def prune(self, now_s: float) -> None:
        heap = self._heap
        while heap and heap[0][0] < now_s:
            until, _n, key = heapq.heappop(heap)
            if self.until.get(key) == until:
                del self.until[key]
        if len(heap) > 2 * len(self.until) + 1024:  # entries superseded by later expiries
            self._heap = [(u, i, k) for i, (k, u) in enumerate(self.until.items())]
            heapq.heapify(self._heap)


class SnapshotLedger:
    """See the module docstring."""

    def __init__(self) -> None:
        self._used = _Expiring()  # nonces
        self._out = _Expiring()  # (principal, session id) with snapshots issued, until the last expires
        self._ended = _Expiring()  # (principal, session id) that ended with such snapshots out

    def issued(self, binding: SnapshotBinding, now_s: float) -> None:
        """A snapshot with ``binding`` is being handed out."""
        self._out.prune(now_s)
        if len(self._out) >= MAX_RECORDS:
            raise LimitError(f"{MAX_RECORDS} sessions have snapshots that have not expired yet; try again later",
                             field="snapshot_ttl_s")
        self._out.add((binding.principal, binding.session_id), binding.expires_unix_s)

    def ended(self, key: _Key, now_s: float) -> None:
        """The session ``key`` ended (End, or a drain): its snapshots no longer resume."""
        until = self._out.pop(key)
        if until is not None and until >= now_s:
            self._ended.prune(now_s)
            self._ended.add(key, until)

    def use(self, binding: SnapshotBinding, now_s: float) -> None:
        """:meth:`check`, then record the nonce as used."""
        self.check(binding, now_s)
        if len(self._used) >= MAX_RECORDS:
            raise LimitError(f"{MAX_RECORDS} snapshots were resumed from and have not expired yet; try again later",
                             field="snapshot_ttl_s")
        self._used.add(binding.nonce, binding.expires_unix_s)

    def check(self, binding: SnapshotBinding, now_s: float) -> None:
        """That ``binding`` may resume now (not expired, not used, its session not ended);
        InputError naming ``config.resume_snapshot`` otherwise. The binding's principal is
        the caller's to check first."""
        field = "snapshot"
        if binding.expires_unix_s < now_s:
            raise InputError(f"the snapshot expired {now_s - binding.expires_unix_s:.0f} s ago (a snapshot resumes "
                             "within the server's snapshot_ttl_s of GetSessionState): ask for a new one", field=field)
        self._used.prune(now_s)
        self._ended.prune(now_s)
        if binding.nonce in self._used.until:
            raise InputError("the snapshot was already resumed from (a snapshot resumes once): ask GetSessionState "
                             "for a new one", field=field)
        if (binding.principal, binding.session_id) in self._ended.until:
            raise InputError(f"session {binding.session_id!r} ended (End) after the snapshot was taken: it no "
                             "longer resumes", field=field)
