"""Transport security and bearer tokens.

* **TLS** from PEM files (``tls_cert_file``, ``tls_key_file``); with
  ``tls_client_ca_file`` the server also *requires* a client certificate signed by that
  CA (mutual TLS; a client without one cannot even connect).
* **Tokens** from ``tokens_file``: one token per line, ``TOKEN SCOPES [NAME]``, where
  SCOPES is a comma-separated subset of ``robot`` (sessions, scoring, session state) and
  ``admin`` (model management); ``#`` starts a comment. Tokens are at least 16
  characters; only their SHA-256 is kept in memory and compared in constant time.
  Clients send ``authorization: Bearer TOKEN`` metadata.
* **Codes**: no token or an unknown token → UNAUTHENTICATED; a known token without the
  method's scope → PERMISSION_DENIED. The health and reflection services need no token
  (load balancers probe them); every other method needs one.
* **Binding**: loopback needs nothing; any other address needs TLS and tokens, or an
  explicit ``--insecure`` (checked in :class:`~helpcue.server.config.ServerConfig`);
  :func:`exposure_warnings` says what a start exposes (logged as warnings): an
  ``--insecure`` bind, a bind of every interface, a metrics endpoint off loopback.
* **One token per call**: a call with more than one ``authorization`` header is
  UNAUTHENTICATED (which one counts would depend on the proxies in between).
* **Principals** (:func:`principal_of`): who a call is, for what belongs to a caller
  (session ids, resume tokens, snapshots, resumable quotas): ``token:NAME`` for a bearer
  token (tokens with the same NAME are one principal, e.g. the old and the new token of
  a robot during a rotation), else ``cert:SUBJECT`` for a client certificate (its first
  subject alternative name, else its common name), else ``anonymous`` (no tokens and no
  client certificates: every caller is the same principal).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import stat
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import grpc

from helpcue.errors import ParameterError
from helpcue.server.config import ServerConfig

__all__ = [
    "ANONYMOUS",
    "SCOPES",
    "AuthInterceptor",
    "TokenTable",
    "exposure_warnings",
    "load_tokens",
    "principal_of",
    "required_scope",
    "server_credentials",
]

logger = logging.getLogger(__name__)

SCOPES = frozenset({"robot", "admin"})
MIN_TOKEN_CHARS = 16
#: Methods callable without a token.
_OPEN_PREFIXES = ("/grpc.health.v1.Health/", "/grpc.reflection.v1alpha.ServerReflection/",
                  "/grpc.reflection.v1.ServerReflection/")
_ROBOT_PREFIXES = ("/helpcue.v1.NeedService/",)


@dataclass(frozen=True, slots=True)
class _Token:
    name: str
    scopes: frozenset[str]
    digest: bytes


class TokenTable:
    """Known tokens by SHA-256; :meth:`lookup` compares in constant time."""

    def __init__(self, tokens: list[_Token]) -> None:
        self._tokens = tokens

    def __len__(self) -> int:
        return len(self._tokens)

    def lookup(self, token: str) -> _Token | None:
        digest = hashlib.sha256(token.encode()).digest()
        found = None
        for t in self._tokens:  # no early exit: time does not depend on which token matched
            if hmac.compare_digest(t.digest, digest):
                found = t
        return found


ANONYMOUS = "anonymous"


def principal_of(context: grpc.aio.ServicerContext[Any, Any], tokens: TokenTable | None) -> str:
    """Who the caller of ``context`` is (see the module docstring). With ``tokens`` the
    call has already passed :class:`AuthInterceptor`, so its one bearer token is known."""
    if tokens is not None:
        for key, value in context.invocation_metadata() or ():
            if key == "authorization":
                text = value.decode("latin-1") if isinstance(value, bytes) else str(value)
                found = tokens.lookup(text.partition(" ")[2].strip())
                if found is not None:
                    return f"token:{found.name}"
    auth = context.auth_context() or {}
    for prop in ("x509_subject_alternative_name", "x509_common_name"):
        for first in auth.get(prop) or ():
            return f"cert:{first.decode('utf-8', 'replace') if isinstance(first, bytes) else first}"
    return ANONYMOUS


def load_tokens(path: Path) -> TokenTable:
    """Read a tokens file (see module docstring); errors name ``FILE:LINE``."""
    try:
        text = path.read_text(encoding="utf-8")
        mode = path.stat().st_mode
    except OSError as exc:
        raise ParameterError(f"cannot read tokens file: {exc}", field="tokens_file") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        logger.warning("tokens file %s is readable by group/others; chmod 600 it", path)
    tokens: list[_Token] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        where = f"{path}:{lineno}"
        if len(parts) not in (2, 3):
            raise ParameterError("expected 'TOKEN SCOPES [NAME]'", field=where)
        token, scopes_text = parts[0], parts[1]
        if len(token) < MIN_TOKEN_CHARS:
            raise ParameterError(f"tokens must have at least {MIN_TOKEN_CHARS} characters", field=where)
        scopes = frozenset(s for s in scopes_text.split(",") if s)
        if not scopes or not scopes <= SCOPES:
            raise ParameterError(f"expected scopes from {sorted(SCOPES)}, got {scopes_text!r}", field=where)
        name = parts[2] if len(parts) == 3 else f"line{lineno}"
        tokens.append(_Token(name, scopes, hashlib.sha256(token.encode()).digest()))
    if not tokens:
        raise ParameterError("no tokens in file", field="tokens_file")
    return TokenTable(tokens)


_ALL_INTERFACES = ("0.0.0.0", "::", "[::]", "")


def exposure_warnings(config: ServerConfig) -> list[str]:
    """What the configured binds expose that an operator should know (see module docstring)."""
    out = []
    if config.host in _ALL_INTERFACES:
        out.append(f"listening on every network interface ({config.host or '*'}:{config.port})")
    missing = [name for name, unset in (("TLS", config.tls_cert_file is None), ("tokens", config.tokens_file is None))
               if unset]
    if config.insecure and missing and not config.is_loopback:
        what = "read the traffic" if missing == ["TLS"] else "open sessions and manage models"
        out.append(f"--insecure: {config.host} is served without {' and '.join(missing)}: anyone who can reach "
                   f"it can {what}")
    if config.metrics_port is not None and config.metrics_host not in ("127.0.0.1", "::1", "localhost", "[::1]"):
        every = " (every interface)" if config.metrics_host in _ALL_INTERFACES else ""
        out.append(f"metrics endpoint on {config.metrics_host}{every}: plain HTTP without authentication")
    return out


def required_scope(method: str) -> str | None:
    """The scope a full method name needs; None for the open (health, reflection) ones."""
    if method.startswith(_OPEN_PREFIXES):
        return None
    if method.startswith(_ROBOT_PREFIXES):
        return "robot"
    return "admin"


def server_credentials(config: ServerConfig) -> grpc.ServerCredentials | None:
    """TLS credentials from the config's PEM files, or None for plaintext."""
    if config.tls_cert_file is None or config.tls_key_file is None:
        return None

    def read(path: Path, field: str) -> bytes:
        try:
            return path.read_bytes()
        except OSError as exc:
            raise ParameterError(f"cannot read {path}: {exc}", field=field) from None

    cert = read(config.tls_cert_file, "tls_cert_file")
    key = read(config.tls_key_file, "tls_key_file")
    ca = read(config.tls_client_ca_file, "tls_client_ca_file") if config.tls_client_ca_file else None
    return grpc.ssl_server_credentials([(key, cert)], root_certificates=ca, require_client_auth=ca is not None)


if TYPE_CHECKING:
    Handler = grpc.RpcMethodHandler[Any, Any]
else:
    Handler = grpc.RpcMethodHandler


def _deny(handler: Handler, code: grpc.StatusCode, details: str) -> Handler:
    """A handler of the same kind as ``handler`` that ends the call with ``code``."""

    async def unary(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> Any:
        await context.abort(code, details)

    async def streaming(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> Any:
        await context.abort(code, details)
        yield  # pragma: no cover - makes this an async generator

    des, ser = handler.request_deserializer, handler.response_serializer
    if handler.unary_unary is not None:
        return grpc.unary_unary_rpc_method_handler(unary, des, ser)
    if handler.unary_stream is not None:
        return grpc.unary_stream_rpc_method_handler(streaming, des, ser)
    if handler.stream_unary is not None:
        return grpc.stream_unary_rpc_method_handler(unary, des, ser)
    return grpc.stream_stream_rpc_method_handler(streaming, des, ser)


class AuthInterceptor(grpc.aio.ServerInterceptor):
    """Checks ``authorization: Bearer`` tokens and their scopes before any handler runs."""

    def __init__(self, tokens: TokenTable, on_denied: Callable[[str, grpc.StatusCode], None] | None = None) -> None:
        self._tokens = tokens
        self._on_denied = on_denied

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler[Any, Any] | None]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler[Any, Any] | None:
        method = handler_call_details.method
        scope = required_scope(method)
        handler = await continuation(handler_call_details)
        if scope is None or handler is None:
            return handler
        values = [v for k, v in (handler_call_details.invocation_metadata or ()) if k == "authorization"]
        if len(values) > 1:  # which one counts would be the proxies' guess: refuse
            return self._denied(handler, method, grpc.StatusCode.UNAUTHENTICATED,
                                f"{len(values)} 'authorization' headers; send exactly one 'Bearer TOKEN'")
        auth: Any = values[0] if values else ""
        if isinstance(auth, bytes):
            auth = auth.decode("latin-1")
        kind, _, token = str(auth).partition(" ")
        found = self._tokens.lookup(token.strip()) if kind.lower() == "bearer" and token.strip() else None
        if found is None:
            return self._denied(handler, method, grpc.StatusCode.UNAUTHENTICATED,
                                "missing or unknown bearer token (metadata 'authorization: Bearer TOKEN')")
        if scope not in found.scopes:
            return self._denied(handler, method, grpc.StatusCode.PERMISSION_DENIED,
                                f"token {found.name!r} lacks scope {scope!r} needed by {method}")
        return handler

    def _denied(
        self, handler: grpc.RpcMethodHandler[Any, Any], method: str, code: grpc.StatusCode, details: str
    ) -> grpc.RpcMethodHandler[Any, Any]:
        logger.info("denied %s: %s", method, code.name)
        if self._on_denied is not None:
            self._on_denied(method, code)
        return _deny(handler, code, details)
