"""Which bundle version a running server serves, found in this machine's models folder.

``helpcue score --from-server HOST:PORT`` and ``helpcue evaluate --from-server HOST:PORT``
use the version the server gives to new sessions: its default (the server's default
bundle at its default version, or the default of ``--bundle NAME``), never its canary.
The server's ``ModelAdmin.List`` (token scope ``admin`` when the server has a tokens file:
``--token-file`` or ``$HELPCUE_ADMIN_TOKEN``) names the version and the sha256 digest of
its model files; the files used here are ``MODELS/<bundle>/<version>/`` or, when that is
missing or holds other files, the folder the server loaded it from (on the same machine),
and they must have that digest: a command never scores with a version the server is not
serving under the same name. Every failure is a :class:`~helpcue.errors.ParameterError`
naming ``--from-server`` (a usage error, exit 2).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from helpcue.bundle import check_bundle_name, default_models_dir, read_manifest
from helpcue.errors import HelpcueError, ParameterError

__all__ = ["ServedBundle", "add_server_arguments", "served_bundle", "unavailable_message"]

FIELD = "--from-server"


@dataclass(frozen=True, slots=True)
class ServedBundle:
    """A version the server serves, and the local folder with the same files."""

    name: str
    version: int
    folder: Path
    target: str

    def describe(self) -> str:
        return f"the default of the server at {self.target}"


def add_server_arguments(p: argparse.ArgumentParser) -> None:
    """``--from-server`` and the options of its call."""
    p.add_argument("--from-server", metavar="HOST:PORT", default=None,
                   help="use the bundle version this running server gives new sessions (its default; with --bundle "
                        "NAME, that bundle's default there), from the local models folder")
    p.add_argument("--token-file", type=Path, default=None,
                   help="with --from-server: file whose first line is an admin token (default: $HELPCUE_ADMIN_TOKEN)")
    p.add_argument("--tls-ca", type=Path, default=None, help="with --from-server: CA certificate (PEM) of the server")


def unavailable_message(target: str, details: str, flag: str) -> str:
    """What to say when no server answers at ``target`` (``flag`` names another one)."""
    return (f"no helpcue server answered at {target} ({details}); start one with 'helpcue serve' (it listens on "
            f"127.0.0.1:50051 unless --host/--port say otherwise), or name a running one with {flag} HOST:PORT")


def _token(path: Path | None) -> str | None:
    if path is None:
        return os.environ.get("HELPCUE_ADMIN_TOKEN") or None
    try:
        words = path.read_text(encoding="utf-8").split()
    except OSError as exc:
        raise ParameterError(f"cannot read {path}: {exc.strerror or exc}", field="--token-file") from None
    return words[0] if words else None


def _list(target: str, token: str | None, tls_ca: Path | None, timeout_s: float) -> Any:
    import grpc

    from helpcue.proto import model_admin_pb2 as apb
    from helpcue.proto import model_admin_pb2_grpc as apb_grpc

    if tls_ca is not None:
        try:
            creds = grpc.ssl_channel_credentials(root_certificates=tls_ca.read_bytes())
        except OSError as exc:
            raise ParameterError(f"cannot read {tls_ca}: {exc.strerror or exc}", field="--tls-ca") from None
        channel = grpc.secure_channel(target, creds)
    else:
        channel = grpc.insecure_channel(target)
    metadata = (("authorization", f"Bearer {token}"),) if token else ()
    try:
        stub = apb_grpc.ModelAdminStub(channel)  # type: ignore[no-untyped-call]
        return stub.List(apb.ListRequest(), timeout=timeout_s, metadata=metadata)
    except grpc.RpcError as exc:
        code = exc.code() if isinstance(exc, grpc.Call) else None
        details = (exc.details() if isinstance(exc, grpc.Call) else None) or str(exc)
        if code == grpc.StatusCode.UNAVAILABLE and "shutting down" not in details:  # not a drain
            raise ParameterError(unavailable_message(target, details, FIELD), field=FIELD) from None
        raise ParameterError(f"the server at {target} refused to list its versions: "
                             f"{getattr(code, 'name', code)}: {details}", field=FIELD) from None
    finally:
        channel.close()


def _digest(folder: Path) -> str | None:
    from helpcue.server.models.validation import files_digest

    try:
        return files_digest(read_manifest(folder, verify=False).manifest)
    except HelpcueError:
        return None


def served_bundle(target: str, *, bundle: str = "", token_file: Path | None = None, tls_ca: Path | None = None,
                  models_dir: Path | None = None, timeout_s: float = 30.0) -> ServedBundle:
    """The version the server at ``target`` gives new sessions (of ``bundle``; empty: the
    sessions that name no bundle), and the local folder with its files."""
    from helpcue.proto import model_admin_pb2 as apb

    if bundle:
        check_bundle_name(bundle, field="--bundle")
    resp = _list(target, _token(token_file), tls_ca, timeout_s)
    if bundle:
        defaults = [v for v in resp.versions if v.bundle_name == bundle and v.status == apb.VERSION_STATUS_DEFAULT]
        if not defaults:
            loaded = sorted({v.bundle_name for v in resp.versions})
            raise ParameterError(f"the server at {target} has no bundle {bundle!r} loaded (loaded: {loaded})",
                                 field=FIELD)
        info = defaults[0]
    else:
        sd = resp.server_default
        found = [v for v in resp.versions if (v.bundle_name, v.bundle_version) == (sd.bundle_name, sd.bundle_version)]
        if not sd.bundle_name or not found:
            raise ParameterError(f"the server at {target} did not say what its default is (an older server?)",
                                 field=FIELD)
        info = found[0]
    root = models_dir or default_models_dir()
    local = root / info.bundle_name / str(info.bundle_version)
    for folder in (local, Path(info.path)):
        if (folder / "manifest.json").is_file() and _digest(folder) == info.files_sha256:
            read_manifest(folder)  # every file's checksum, as a load checks it
            return ServedBundle(info.bundle_name, info.bundle_version, folder, target)
    raise ParameterError(
        f"the server at {target} serves {info.bundle_name} v{info.bundle_version} (files sha256 "
        f"{info.files_sha256[:12]}..., loaded from {info.path}), and no folder here has those files: {local} is "
        f"{'another build' if (local / 'manifest.json').is_file() else 'missing'}; copy that version into the models "
        "folder (or give --models-dir)", field=FIELD)
