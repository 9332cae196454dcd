"""The session state store: each session's sealed, owner-bound snapshot in Redis, so that a
session whose server dies resumes on another with its token (docs/deploy.md).

One record per session, under a key made from its principal and id (a SHA-256: ids of
any spelling, and nothing a client sends names a Redis key), a hash of:

* ``snapshot``: the session's snapshot sealed for its session id and principal, with an
  expiry (:func:`helpcue.snapshots.seal`; the servers share ``snapshot_keys_file``);
* ``token`` / ``prev``: SHA-256 digests of the resume tokens that may take it over: the
  newest the session was given, and the one it was last resumed with (its client may never
  have received the newer one);
* ``owner``: the server process that writes it (a random id per process), ``bundle``,
  ``version``, ``last`` (the last estimate's time).

Its time to live is ``ttl_s`` from each write. Three scripts run inside Redis, so each is
one step for every server at once:

* **put** writes a checkpoint only while the record is absent or this server owns it: a
  session taken over by another server is never overwritten by the old one (which learns
  it from the answer and ends its stream);
* **claim** hands the record to the server that presents one of its tokens and makes it
  the owner; the tokens are cleared in the same step, so one of two servers claiming at
  once gets it (a token resumes once, as on one server) and the claimant's first write
  sets the new ones;
* **drop** removes it when its session ends (only its owner may).

Beside the records, the two rules of :mod:`helpcue.server.state.snapshot_ledger` become the
deployment's: the nonces of snapshots resumed from (``SET NX`` until the snapshot's expiry)
and the sessions ended with snapshots out.

Redis down or unreachable: every call raises :class:`StoreUnavailableError` within
``timeout_s`` (the store then waits ``retry_s`` before it tries again, so sessions do not
queue on a dead store), :attr:`RedisStateStore.up` is False, and the server goes on without
checkpoints (:mod:`helpcue.server.sessions.checkpoints` says so to each session). Lives on the event
loop (``redis.asyncio``).
"""

from __future__ import annotations

import hashlib
import logging
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from helpcue.errors import ParameterError

__all__ = ["KEY_PREFIX", "RedisStateStore", "StoreUnavailableError", "StoredSession", "check_store_url",
           "token_digest"]

logger = logging.getLogger(__name__)

#: Every key the store writes begins with this.
KEY_PREFIX = "helpcue:"

_PUT = """
local cur = redis.call('HGET', KEYS[1], 'owner')
if cur and cur ~= ARGV[1] then return 0 end
redis.call('HSET', KEYS[1], 'owner', ARGV[1], 'token', ARGV[2], 'prev', ARGV[3], 'snapshot', ARGV[4],
           'bundle', ARGV[5], 'version', ARGV[6], 'last', ARGV[7])
redis.call('PEXPIRE', KEYS[1], ARGV[8])
return 1
"""
_CLAIM = """
local t = redis.call('HMGET', KEYS[1], 'token', 'prev')
if not t[1] then return false end
if ARGV[1] == '' or (t[1] ~= ARGV[1] and t[2] ~= ARGV[1]) then return false end
redis.call('HSET', KEYS[1], 'owner', ARGV[2], 'token', '', 'prev', '')
return redis.call('HMGET', KEYS[1], 'snapshot', 'bundle', 'version', 'last')
"""
_DROP = """
local cur = redis.call('HGET', KEYS[1], 'owner')
if cur == ARGV[1] then return redis.call('DEL', KEYS[1]) end
return 0
"""


class StoreUnavailableError(Exception):
    """The store did not answer (Redis down, unreachable, too slow): the caller goes on without it."""


@dataclass(frozen=True, slots=True)
class StoredSession:
    """A session's record, as a claim hands it over."""

    sealed: bytes
    bundle_name: str
    bundle_version: int
    last_estimate_s: float


def token_digest(token: str) -> str:
    """What the store keeps of a resume token (never the token itself)."""
    return hashlib.sha256(token.encode()).hexdigest() if token else ""


def check_store_url(url: str) -> str:
    """``url`` if it names a Redis server (``redis://``, ``rediss://`` or ``unix://``),
    else a ParameterError naming ``state_store``."""
    if not url.startswith(("redis://", "rediss://", "unix://")):
        raise ParameterError(f"expected redis://HOST:PORT[/DB], rediss://... or unix:///PATH, got {url!r}",
                             field="state_store")
    return url


def _key(kind: str, principal: str, session_id: str) -> str:
    digest = hashlib.sha256(f"{principal}\0{session_id}".encode()).hexdigest()
    return f"{KEY_PREFIX}{kind}:{digest}"


class RedisStateStore:
    """See the module docstring."""

    def __init__(self, url: str, *, ttl_s: float, timeout_s: float = 0.5, retry_s: float = 1.0,
                 on_up: Callable[[bool], None] | None = None) -> None:
        import redis.asyncio as aioredis
        from redis.backoff import NoBackoff
        from redis.retry import Retry

        self.url = check_store_url(url)
        self.ttl_s = ttl_s
        self.retry_s = retry_s
        #: This process, as the owner of the records it writes.
        self.owner = secrets.token_hex(8)
        self._client: Any = aioredis.Redis.from_url(
            url, socket_timeout=timeout_s, socket_connect_timeout=timeout_s, retry=Retry(NoBackoff(), 0),
            health_check_interval=0)
        self._put = self._client.register_script(_PUT)
        self._claim = self._client.register_script(_CLAIM)
        self._drop = self._client.register_script(_DROP)
        self._on_up = on_up
        #: Whether the last call reached the store (True until one fails).
        self.up = True
        self._retry_at = 0.0

    async def close(self) -> None:
        await self._client.aclose()

    async def _call(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """``await fn(...)``; StoreUnavailableError when Redis does not answer (and for
        ``retry_s`` after that without asking it)."""
        import redis.exceptions

        if not self.up and time.monotonic() < self._retry_at:
            raise StoreUnavailableError(f"state store {self.url} is down; next try in "
                                   f"{self._retry_at - time.monotonic():.1f} s")
        try:
            result = await fn(*args, **kwargs)
        except (redis.exceptions.ConnectionError, redis.exceptions.TimeoutError, OSError) as exc:
            self._retry_at = time.monotonic() + self.retry_s
            self._set_up(False, str(exc))
            raise StoreUnavailableError(f"state store {self.url}: {exc}") from exc
        self._set_up(True, "")
        return result

    def _set_up(self, up: bool, why: str) -> None:
        if up == self.up:
            return
        self.up = up
        if up:
            logger.warning("state store reachable again: checkpoints resume", extra={"state_store": self.url})
        else:
            logger.warning("state store unreachable: sessions go on without checkpoints",
                           extra={"state_store": self.url, "error": why})
        if self._on_up is not None:
            self._on_up(up)

    async def ping(self) -> bool:
        try:
            await self._call(self._client.ping)
        except StoreUnavailableError:
            return False
        return True

    # ------------------------------------------------------------ session records
    async def put(self, principal: str, session_id: str, *, sealed: bytes, token: str, prev_token: str,
                  bundle_name: str, bundle_version: int, last_estimate_s: float) -> bool:
        """Write a checkpoint; False when another server owns the record (the session was
        resumed there)."""
        ok = await self._call(self._put, keys=[_key("s", principal, session_id)], args=[
            self.owner, token_digest(token), token_digest(prev_token), sealed, bundle_name, str(bundle_version),
            repr(float(last_estimate_s)), max(1, round(self.ttl_s * 1000))])
        return bool(ok)

    async def claim(self, principal: str, session_id: str, token: str) -> StoredSession | None:
        """The record of ``(principal, session_id)`` if ``token`` is one of its tokens (this
        server then owns it, and the tokens are used up); None otherwise."""
        got = await self._call(self._claim, keys=[_key("s", principal, session_id)],
                               args=[token_digest(token), self.owner])
        if not got:
            return None
        sealed, bundle, version, last = got
        return StoredSession(bytes(sealed), bytes(bundle).decode(), int(version), float(last))

    async def held(self, principal: str, session_id: str) -> bool:
        """A record exists (the session is attached or detached on some server)."""
        return bool(await self._call(self._client.exists, _key("s", principal, session_id)))

    async def owner_of(self, principal: str, session_id: str) -> str | None:
        """The server that owns the session's record (None: no record)."""
        got = await self._call(self._client.hget, _key("s", principal, session_id), "owner")
        return None if got is None else bytes(got).decode()

    async def drop(self, principal: str, session_id: str) -> None:
        """Remove the record of a session that ended here (only its owner's)."""
        await self._call(self._drop, keys=[_key("s", principal, session_id)], args=[self.owner])

    # ------------------------------------------------------------ snapshot ledger
    async def use_nonce(self, nonce: str, expires_unix_s: float) -> bool:
        """Record a snapshot's nonce as used until its expiry; False if it was already."""
        ok = await self._call(self._client.set, f"{KEY_PREFIX}nonce:{nonce}", b"1", nx=True,
                              pxat=max(1, round(expires_unix_s * 1000)))
        return bool(ok)

    async def mark_ended(self, principal: str, session_id: str, until_unix_s: float) -> None:
        """The session ended (End, drain): its snapshots out until then no longer resume."""
        if until_unix_s > time.time():
            await self._call(self._client.set, _key("ended", principal, session_id), b"1",
                             pxat=round(until_unix_s * 1000))

    async def ended(self, principal: str, session_id: str) -> bool:
        return bool(await self._call(self._client.exists, _key("ended", principal, session_id)))
