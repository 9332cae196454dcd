"""Session snapshots from outside: bounded decoding, checked fields, and the seal.

A snapshot (:meth:`helpcue.session.SessionState.snapshot`) is a session's whole state as
JSON bytes. One that comes back from a client is untrusted input, so three layers stand
between it and the engine:

1. **The seal** (server side). The server hands snapshots out sealed with an HMAC-SHA256
   under its snapshot key and accepts only snapshots sealed under a key it holds, so a
   hand-made or altered snapshot is refused before it is read. Inside the seal, beside
   the payload, is its :class:`SnapshotBinding`: the session id, the principal it was
   issued to, its expiry (wall-clock seconds since the epoch, given by the server: this
   module reads no clock) and a single-use nonce, so that any server holding the key can
   tell what the snapshot may be used for::

       sealed = b"HCS2" | len(key_id) (1 byte) | key_id | mac (32 bytes) | len(binding) (2 bytes, big-endian)
                | binding (JSON) | payload
       mac = HMAC-SHA256(key, b"HCS2" | key_id | len(binding) | binding | payload)

   A snapshot sealed before bindings existed (``HCS1``) is refused.

   The servers of one deployment share a key file (``snapshot_keys_file``, docs/server.md);
   its first key seals, every key in it opens, which is how keys are rotated. A server
   without one makes a random key at start: its snapshots resume on that process only.
   Offline replay of a session recording opens the seal unchecked (:func:`open_unchecked`):
   whoever replays a file trusts it.
2. **Decoding** (:func:`decode_snapshot`): at most :data:`MAX_SNAPSHOT_BYTES`, a JSON object,
   no ``NaN`` / ``Infinity``, no nesting deep enough to exhaust the parser.
3. **Fields** (:class:`Fields`): every value read with its type and bounds; the engine's
   own consistency rules (times within the session, counts within its limits) are checked
   in :meth:`helpcue.session.SessionState.restore`.

Every refusal is an :class:`~helpcue.errors.InputError` whose field names the value, e.g.
``snapshot.lang[3].end_s`` (INVALID_ARGUMENT on the wire).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import math
import re
import secrets
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from helpcue.errors import InputError, ParameterError

__all__ = [
    "MAX_SNAPSHOT_BYTES",
    "SEAL_MAGIC",
    "Fields",
    "SnapshotBinding",
    "SnapshotKeys",
    "decode_snapshot",
    "open_unchecked",
    "seal",
    "unseal",
]

log = logging.getLogger(__name__)

#: Largest snapshot accepted (bytes, sealed). A live session's is ~1 KB; the bound leaves
#: room for the most a session may hold (1000 pending utterances of 2000 characters).
MAX_SNAPSHOT_BYTES = 8 * 1024 * 1024
SEAL_MAGIC = b"HCS2"
#: The seal of snapshots made before they were bound to a session and a principal.
_UNBOUND_MAGIC = b"HCS1"
_MAC_BYTES = 32
_MAX_BINDING_BYTES = 1024
_NONCE = re.compile(r"^[0-9a-f]{32}$")
_KEY_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
_MIN_KEY_BYTES = 32
_FIELD = "snapshot"


# ------------------------------------------------------------------------------- seal
@dataclass(frozen=True)
class SnapshotKeys:
    """The keys a server seals and opens snapshots with: the first seals, all open."""

    keys: tuple[tuple[str, bytes], ...]
    ephemeral: bool = False
    _by_id: dict[str, bytes] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.keys:
            raise ParameterError("expected at least one snapshot key", field="snapshot_keys_file")
        object.__setattr__(self, "_by_id", dict(self.keys))

    @property
    def signing_id(self) -> str:
        return self.keys[0][0]

    def get(self, key_id: str) -> bytes | None:
        return self._by_id.get(key_id)

    @classmethod
    def random(cls) -> SnapshotKeys:
        """A fresh key for this process only (no ``snapshot_keys_file``)."""
        return cls(((f"local-{secrets.token_hex(4)}", secrets.token_bytes(_MIN_KEY_BYTES)),), ephemeral=True)

    @classmethod
    def from_file(cls, path: Path) -> SnapshotKeys:
        """Lines ``KEY_ID HEX_SECRET`` (secret of at least 32 bytes, 64 hex digits); ``#``
        starts a comment; the first key seals. A file others may read is logged as a warning."""
        f = "snapshot_keys_file"
        try:
            text = path.read_text(encoding="utf-8")
            mode = path.stat().st_mode
        except (OSError, UnicodeDecodeError) as exc:
            raise ParameterError(f"cannot read snapshot keys {path}: {exc}", field=f) from None
        if mode & (stat.S_IRGRP | stat.S_IROTH):
            log.warning("snapshot keys file %s can be read by other users (chmod 600 it)", path)
        keys: list[tuple[str, bytes]] = []
        for n, raw in enumerate(text.splitlines(), 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.split()
            if len(parts) != 2:
                raise ParameterError(f"{path}:{n}: expected 'KEY_ID HEX_SECRET'", field=f)
            key_id, secret = parts
            if not _KEY_ID.match(key_id):
                raise ParameterError(f"{path}:{n}: key id must be 1-64 of A-Z a-z 0-9 . _ -", field=f)
            try:
                key = bytes.fromhex(secret)
            except ValueError:
                raise ParameterError(f"{path}:{n}: the secret is not hexadecimal", field=f) from None
            if len(key) < _MIN_KEY_BYTES:
                raise ParameterError(f"{path}:{n}: the secret has {len(key)} bytes, at least {_MIN_KEY_BYTES} "
                                     "needed (e.g. `openssl rand -hex 32`)", field=f)
            if any(k == key_id for k, _ in keys):
                raise ParameterError(f"{path}:{n}: key id {key_id!r} appears twice", field=f)
            keys.append((key_id, key))
        if not keys:
            raise ParameterError(f"no keys in {path}", field=f)
        return cls(tuple(keys))


@dataclass(frozen=True, slots=True)
class SnapshotBinding:
    """What a sealed snapshot may be used for, sealed with it (module docstring).

    The server that issues a snapshot says whose it is and until when; the server that
    is given it back checks the principal and the expiry against its own clock, and
    records the nonce as used (docs/server.md, Resume)."""

    #: The session the snapshot continues (its id, 1-128 characters).
    session_id: str
    #: Who asked for it (a token's name, a client certificate's subject, or ``anonymous``).
    principal: str
    #: Wall-clock time (s since the epoch) after which it is refused.
    expires_unix_s: float
    #: 32 lowercase hexadecimal digits, fresh for every snapshot: it resumes once.
    nonce: str

    def to_json(self) -> bytes:
        return json.dumps({"sid": self.session_id, "principal": self.principal, "exp": self.expires_unix_s,
                           "nonce": self.nonce}, separators=(",", ":"), allow_nan=False).encode()

    @classmethod
    def from_json(cls, data: bytes) -> SnapshotBinding:
        """The binding of a seal that matched (so written by a key holder), checked all the same."""
        where = f"{_FIELD}.binding"
        try:
            raw = json.loads(data, parse_constant=_no_constants)
        except (ValueError, UnicodeDecodeError) as exc:
            raise InputError(f"not a snapshot binding: {exc}", field=where) from None
        f = Fields(raw, where)
        sid, principal, nonce = f.data.get("sid"), f.data.get("principal"), f.data.get("nonce")
        if not isinstance(sid, str) or not 1 <= len(sid) <= 128:
            raise InputError("expected a session id of 1-128 characters", field=f"{where}.sid")
        if not isinstance(principal, str) or not 1 <= len(principal) <= 256:
            raise InputError("expected a principal of 1-256 characters", field=f"{where}.principal")
        if not isinstance(nonce, str) or not _NONCE.match(nonce):
            raise InputError("expected 32 hexadecimal digits", field=f"{where}.nonce")
        return cls(sid, principal, f.real("exp", 0.0, 1e12), nonce)


def _mac(key: bytes, key_id: bytes, signed: bytes) -> bytes:
    return hmac.new(key, SEAL_MAGIC + key_id + signed, hashlib.sha256).digest()


def seal(payload: bytes, keys: SnapshotKeys, binding: SnapshotBinding) -> bytes:
    """``payload`` and its ``binding`` sealed under the signing key (format in the module
    docstring)."""
    key_id = keys.signing_id.encode()
    key = keys.get(keys.signing_id)
    assert key is not None  # the signing id is always among the keys
    bound = binding.to_json()
    if len(bound) > _MAX_BINDING_BYTES:
        raise InputError(f"a binding of {len(bound)} bytes, at most {_MAX_BINDING_BYTES}", field=f"{_FIELD}.binding")
    signed = len(bound).to_bytes(2, "big") + bound + payload
    return SEAL_MAGIC + bytes([len(key_id)]) + key_id + _mac(key, key_id, signed) + signed


def _split(data: bytes) -> tuple[bytes, bytes, bytes]:
    """The key id, the MAC and what they sign (the binding's length, the binding, the payload)."""
    if len(data) > MAX_SNAPSHOT_BYTES:
        raise InputError(f"snapshot of {len(data)} bytes, at most {MAX_SNAPSHOT_BYTES}", field=_FIELD)
    if data.startswith(_UNBOUND_MAGIC):
        raise InputError("a snapshot sealed without its session, principal and expiry (an older server's): ask "
                         "GetSessionState for a new one", field=_FIELD)
    if not data.startswith(SEAL_MAGIC) or len(data) < len(SEAL_MAGIC) + 1:
        raise InputError("not a sealed snapshot: give back the bytes of GetSessionState unchanged", field=_FIELD)
    n = data[len(SEAL_MAGIC)]
    start = len(SEAL_MAGIC) + 1
    key_id, mac = data[start:start + n], data[start + n:start + n + _MAC_BYTES]
    signed = data[start + n + _MAC_BYTES:]
    if n == 0 or len(mac) != _MAC_BYTES or len(signed) < 2 or len(signed) < 2 + int.from_bytes(signed[:2], "big"):
        raise InputError("not a sealed snapshot: its seal is cut short", field=_FIELD)
    return key_id, mac, signed


def _parts(signed: bytes) -> tuple[bytes, bytes]:
    m = int.from_bytes(signed[:2], "big")
    return signed[2:2 + m], signed[2 + m:]


def unseal(data: bytes, keys: SnapshotKeys) -> tuple[SnapshotBinding, bytes]:
    """The binding and the payload of a snapshot sealed under one of ``keys``; InputError
    otherwise. Whether the binding allows its use here and now is the caller's to check."""
    key_id, mac, signed = _split(data)
    key = keys.get(key_id.decode("ascii", errors="replace"))
    if key is None:
        raise InputError(f"snapshot sealed with key {key_id.decode('ascii', errors='replace')!r}, which this "
                         "server does not hold (snapshots resume on servers sharing a snapshot_keys_file)",
                         field=_FIELD)
    if not hmac.compare_digest(mac, _mac(key, key_id, signed)):
        raise InputError("snapshot seal does not match: the snapshot was altered", field=_FIELD)
    bound, payload = _parts(signed)
    return SnapshotBinding.from_json(bound), payload


def open_unchecked(data: bytes) -> bytes:
    """The payload of a sealed snapshot without checking its seal or binding (offline
    replay of a recording the user trusts; sealed by this or an older server); an
    unsealed snapshot as it is."""
    for magic in (SEAL_MAGIC, _UNBOUND_MAGIC):
        if data.startswith(magic) and len(data) > len(magic):
            start = len(magic) + 1 + data[len(magic)] + _MAC_BYTES
            rest = data[start:]
            return _parts(rest)[1] if magic == SEAL_MAGIC else rest
    return data


# ----------------------------------------------------------------------------- decode
def _no_constants(name: str) -> Any:
    raise ValueError(f"{name} is not a number a snapshot may hold")


def decode_snapshot(payload: bytes) -> dict[str, Any]:
    """The JSON object of a snapshot payload, within the limits of the module docstring."""
    if len(payload) > MAX_SNAPSHOT_BYTES:
        raise InputError(f"snapshot of {len(payload)} bytes, at most {MAX_SNAPSHOT_BYTES}", field=_FIELD)
    try:
        state = json.loads(payload, parse_constant=_no_constants)
    except RecursionError:
        raise InputError("not a session snapshot: nested too deeply", field=_FIELD) from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"not a session snapshot: {exc}", field=_FIELD) from None
    if not isinstance(state, dict):
        raise InputError(f"not a session snapshot: expected a JSON object, got {type(state).__name__}",
                         field=_FIELD)
    return state


# ----------------------------------------------------------------------------- fields
class Fields:
    """Typed, bounded reads of one JSON object of a snapshot; errors name the path."""

    __slots__ = ("data", "path")

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, Mapping):
            raise InputError(f"expected an object, got {type(data).__name__}", field=path)
        self.data = data
        self.path = path

    def _get(self, key: str) -> Any:
        if key not in self.data:
            raise InputError("missing", field=f"{self.path}.{key}")
        return self.data[key]

    def child(self, key: str) -> Fields:
        return Fields(self._get(key), f"{self.path}.{key}")

    def number(self, key: str, lo: float, hi: float, *, optional: bool = False) -> float | None:
        return check_number(self._get(key), f"{self.path}.{key}", lo, hi, optional=optional)

    def real(self, key: str, lo: float, hi: float) -> float:
        value = self.number(key, lo, hi)
        assert value is not None
        return value

    def integer(self, key: str, lo: int, hi: int) -> int:
        return check_integer(self._get(key), f"{self.path}.{key}", lo, hi)

    def boolean(self, key: str) -> bool:
        value = self._get(key)
        if not isinstance(value, bool):
            raise InputError(f"expected true or false, got {_show(value)}", field=f"{self.path}.{key}")
        return value

    def choice(self, key: str, allowed: frozenset[str] | tuple[str, ...], *, optional: bool = False) -> str | None:
        value = self._get(key)
        if value is None and optional:
            return None
        if not isinstance(value, str) or value not in allowed:
            raise InputError(f"expected one of {sorted(allowed)}, got {_show(value)}", field=f"{self.path}.{key}")
        return value

    def rows(self, key: str, *, max_rows: int, width: int) -> list[list[Any]]:
        """A list of at most ``max_rows`` lists of ``width`` values each."""
        name = f"{self.path}.{key}"
        value = self._get(key)
        if not isinstance(value, list):
            raise InputError(f"expected a list, got {type(value).__name__}", field=name)
        if len(value) > max_rows:
            raise InputError(f"expected at most {max_rows} entries, got {len(value)}", field=name)
        for i, row in enumerate(value):
            if not isinstance(row, list) or len(row) != width:
                raise InputError(f"expected a list of {width} values", field=f"{name}[{i}]")
        return value


def check_number(value: Any, name: str, lo: float, hi: float, *, optional: bool = False) -> float | None:
    """``value`` as a float in [lo, hi] (``None`` allowed when ``optional``)."""
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"expected a number, got {_show(value)}", field=name)
    try:
        v = float(value)
    except OverflowError:  # a JSON integer beyond the largest double
        raise InputError(f"expected a number in [{lo:g}, {hi:g}], got an integer of {len(str(value))} digits",
                         field=name) from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise InputError(f"expected a number in [{lo:g}, {hi:g}], got {v:g}", field=name)
    return v


def check_integer(value: Any, name: str, lo: int, hi: int) -> int:
    """``value`` as an int in [lo, hi] (JSON integers only)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"expected an integer, got {_show(value)}", field=name)
    if not lo <= value <= hi:
        raise InputError(f"expected an integer in [{lo}, {hi}], got {value}", field=name)
    return value


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
