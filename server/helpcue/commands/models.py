"""``helpcue models``: manage the bundle versions of a running server (its ModelAdmin service).

    helpcue models list                                  # versions, their roles, sessions, metrics
    helpcue models validate default 2                    # every check a load makes, nothing loaded
    helpcue models validate --local --path models/default/2   # the same checks in this process
    helpcue models load default 2                        # validate, warm up, add to the registry
    helpcue models canary default 2 10                   # 10 % of new sessions get version 2
    helpcue models set-default default 2                 # promote: new sessions get version 2
    helpcue models rollback default                      # the previous default again
    helpcue models unload default 1 [--force]            # refused while sessions use it, unless forced

    helpcue models canary lab 1 10 --server-default      # 10 % of the sessions that name no bundle get lab 1
    helpcue models set-default lab 1 --server-default    # lab 1 becomes the server's default
    helpcue models rollback --server-default             # the server's previous default again

The server is ``--target`` (default 127.0.0.1:50051); the admin token comes from
``--token-file`` or the ``HELPCUE_ADMIN_TOKEN`` environment variable (needed when the server
has a tokens file). ``--server-default`` acts on what sessions that name no bundle get,
across bundle names. A refused call prints the server's reason and exits 1, as does a
server that does not answer (the message names the address tried and how to start one);
a bundle name that is not 1-64 characters of ``[A-Za-z0-9._-]`` (first a letter or digit,
no ``..``) exits 2 before anything is sent. See docs/models.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from helpcue.bundle import check_bundle_name
from helpcue.errors import BundleError, ParameterError
from helpcue.server.config import ServerConfig

__all__ = ["add_parser", "run"]

_VERSION_HELP = "bundle version (0 or omitted: the highest in the server's repository)"


def _connect(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", default=ServerConfig().address,
                   help="HOST:PORT of the server (default: %(default)s, where helpcue serve listens by default)")
    p.add_argument("--token-file", type=Path, help="file whose first line is an admin token "
                   "(default: $HELPCUE_ADMIN_TOKEN)")
    p.add_argument("--tls", action="store_true", help="TLS with the system's CA certificates")
    p.add_argument("--tls-ca", type=Path, help="CA certificate (PEM) of the server")
    p.add_argument("--client-cert", type=Path, help="client certificate (PEM) for mutual TLS")
    p.add_argument("--client-key", type=Path, help="client key (PEM) for mutual TLS")
    p.add_argument("--server-name", help="expected TLS server name, if not the target host")
    p.add_argument("--timeout-s", type=float, default=300.0, help="deadline of each call")
    p.add_argument("--json", action="store_true", help="print the response as JSON")


def add_parser(sub: Any) -> None:
    p = sub.add_parser("models", help="manage bundle versions of a running server", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    a = actions.add_parser("list", help="loaded versions with status, sessions and metrics")
    a.add_argument("bundle", nargs="?", default="", help="only this bundle")
    for name, text in (("load", "load, validate and warm up a version"),
                       ("validate", "run every check of a load without loading")):
        a = actions.add_parser(name, help=text)
        a.add_argument("bundle", nargs="?", default="", help="bundle name in the server's repository")
        a.add_argument("version", nargs="?", type=int, default=0, help=_VERSION_HELP)
        a.add_argument("--path", default="", help="a bundle folder (on the server's machine) instead")
        if name == "validate":
            a.add_argument("--local", action="store_true", help="validate --path (or models/BUNDLE/VERSION) here, "
                           "without a server")
            a.add_argument("--models-dir", type=Path, help="repository for --local (default: $HELPCUE_MODELS "
                           "or models/)")
    a = actions.add_parser("set-default", help="the version new sessions get (ends its canary)")
    a.add_argument("bundle")
    a.add_argument("version", type=int)
    a.add_argument("--server-default", action="store_true", help="also the server's default: what sessions that "
                   "name no bundle get (any bundle; ends a server-wide canary)")
    a = actions.add_parser("unload", help="remove a version (not the default; not while in use unless --force)")
    a.add_argument("bundle")
    a.add_argument("version", type=int)
    a.add_argument("--force", action="store_true", help="migrate its sessions to the default and unload")
    a = actions.add_parser("rollback", help="make the previous default the default again (ends any canary)")
    a.add_argument("bundle", nargs="?", default="")
    a.add_argument("--server-default", action="store_true", help="roll back the server's default (bundle and "
                   "version) instead")
    a = actions.add_parser("canary", help="route a share of new sessions to a candidate version (0 %%: stop)")
    a.add_argument("bundle")
    a.add_argument("version", type=int)
    a.add_argument("percent", type=float, help="share of new sessions, 0-100")
    a.add_argument("--server-default", action="store_true", help="a share of the sessions that name no bundle, "
                   "against the server's default (the candidate may be of another bundle)")
    for action in actions.choices.values():
        _connect(action)
    p.set_defaults(func=run)


def _token(args: argparse.Namespace) -> str | None:
    if args.token_file is not None:
        try:
            lines = args.token_file.read_text(encoding="utf-8").split()
        except OSError as exc:
            raise ParameterError(f"cannot read {args.token_file}: {exc}", field="token_file") from None
        return lines[0] if lines else None
    return os.environ.get("HELPCUE_ADMIN_TOKEN") or None


def _channel(args: argparse.Namespace) -> Any:
    import grpc

    creds = None
    if args.tls or args.tls_ca or args.client_cert:
        creds = grpc.ssl_channel_credentials(
            root_certificates=args.tls_ca.read_bytes() if args.tls_ca else None,
            private_key=args.client_key.read_bytes() if args.client_key else None,
            certificate_chain=args.client_cert.read_bytes() if args.client_cert else None,
        )
    opts = [("grpc.ssl_target_name_override", args.server_name)] if args.server_name else []
    if creds is not None:
        return grpc.secure_channel(args.target, creds, options=opts)
    return grpc.insecure_channel(args.target, options=opts)


#: What the ``list`` table's two columns of roles mean, printed under it.
LIST_LEGEND = (
    "in bundle: bundle-default = the version sessions that name this bundle but no version get; "
    "canary = a share of them gets it instead",
    "for no-bundle: server-default = what sessions that name no bundle get (the server's default); "
    "server-canary:P% = P % of them get it instead",
)


def version_roles(v: Any) -> tuple[str, str]:
    """A listed version's two roles, in the ``list`` table's words: within its bundle
    (``bundle-default``, ``canary``, ``loaded``) and for the sessions that name no bundle
    (``server-default``, ``server-canary:P%``, ``-``)."""
    from helpcue.proto import model_admin_pb2 as apb

    status = apb.VersionStatus.Name(v.status).removeprefix("VERSION_STATUS_").lower()
    in_bundle = "bundle-default" if status == "default" else status
    server = ("server-default" if v.server_default else
              f"server-canary:{v.server_canary_percent:g}%" if v.server_canary_percent else "-")
    return in_bundle, server


def _print_versions(versions: Any) -> None:
    print(f"{'bundle':<12} {'ver':>4} {'in bundle':<14} {'sessions':>8} {'resum.':>6} {'canary%':>7} "
          f"{'text':<11} {'rate':>5} {'for no-bundle':<20} "
          f"{'held-out F1 (language, always-help), false alarms':<50}  path")
    for v in versions:
        in_bundle, server = version_roles(v)
        print(f"{v.bundle_name:<12} {v.bundle_version:>4} {in_bundle:<14} {v.active_sessions:>8} "
              f"{v.resumable_sessions:>6} {v.canary_percent:>7.2f} {v.text_model_kind:<11} {v.fusion_rate_hz:>5g} "
              f"{server:<20} {heldout_summary(v.metrics):<50}  {v.path}")
    for line in LIST_LEGEND:
        print(line)
    for v in versions:
        table = scenario_table(v.metrics)
        if table:
            print(f"\n{v.bundle_name} {v.bundle_version}: held-out figures per scenario kind (with the collar)")
            for line in table:
                print(line)


def scenario_table(metrics: Any) -> list[str]:
    """The per-scenario table of a version (its manifest's ``metrics.scenarios``, as flat
    ``scenarios.<set>.<kind>.<figure>`` keys), one line a kind; empty when it has none."""
    rows: dict[tuple[str, str], dict[str, float]] = {}
    for key, value in metrics.items():
        parts = key.split(".")
        if len(parts) == 4 and parts[0] == "scenarios":
            rows.setdefault((parts[1], parts[2]), {})[parts[3]] = value
    if not rows:
        return []

    def f(r: dict[str, float], k: str, pct: bool = False) -> str:
        v = r.get(k)
        return "n/a" if v is None else (f"{100 * v:.1f} %" if pct else f"{v:.2f}")

    def delay(r: dict[str, float], k: str) -> str:
        events = int(r.get(f"{k}_events", 0))
        if not events:
            return "-"
        return f"{f(r, f'{k}_median_s')} s ({int(r.get(f'{k}_missed', 0))}/{events} missed)"

    lines = [f"  {'set':<11} {'scenario':<22} {'fusion F1':>9} {'language':>8} {'always':>6} {'false alarms':>12}"
             f"  {'flag':<18} clear"]
    for (name, kind), r in rows.items():
        lines.append(f"  {name:<11} {kind:<22} {f(r, 'fusion_f1'):>9} {f(r, 'language_f1'):>8} "
                     f"{f(r, 'always_help_f1'):>6} {f(r, 'false_alarm_rate', True):>12}  {delay(r, 'flag'):<18} "
                     f"{delay(r, 'clear')}")
    return lines


def heldout_summary(metrics: Any) -> str:
    """``F1 0.812 (language 0.780, always-help 0.550), 8.1 % false alarms`` from a
    version's flat metrics (its manifest's ``metrics.headline``), ``-`` when absent."""
    f1 = metrics.get("headline.fusion_f1")
    if f1 is None:
        return "-"

    def g(key: str) -> str:
        v = metrics.get(key)
        return "n/a" if v is None else f"{v:.3f}"

    fa = metrics.get("headline.false_alarm_rate")
    return (f"F1 {f1:.3f} (language {g('headline.language_f1')}, always-help {g('headline.always_help_f1')})"
            + ("" if fa is None else f", {100 * fa:.1f} % false alarms"))


def _validate_local(args: argparse.Namespace) -> int:
    from helpcue.bundle import resolve_bundle
    from helpcue.server.models.validation import load_version

    if args.path:
        folder = Path(args.path)
    else:
        if not args.bundle:
            raise ParameterError("name a bundle (and version) or give --path", field="bundle")
        folder = resolve_bundle(args.bundle, args.version or None, models_dir=args.models_dir)
    try:
        loaded = load_version(folder, name=args.bundle or None, version=args.version or None)
    except (BundleError, ParameterError) as exc:
        print(f"invalid: {exc}")
        return 1
    for c in loaded.checks:
        print(f"ok  {c.name:<14} {c.detail}")
    print(f"valid: {loaded.engine.name} version {loaded.engine.version} ({folder})")
    return 0


def run(args: argparse.Namespace) -> int:
    if getattr(args, "bundle", ""):  # the server checks too; a bad name is a usage error here (exit 2)
        check_bundle_name(args.bundle, field="bundle")
    if args.action == "validate" and args.local:
        return _validate_local(args)
    import grpc
    from google.protobuf import json_format

    from helpcue.proto import model_admin_pb2 as apb
    from helpcue.proto import model_admin_pb2_grpc as apb_grpc

    token = _token(args)
    kw: dict[str, Any] = {"timeout": args.timeout_s,
                          "metadata": (("authorization", f"Bearer {token}"),) if token else ()}
    channel = _channel(args)
    stub = apb_grpc.ModelAdminStub(channel)  # type: ignore[no-untyped-call]
    source = apb.BundleSource(bundle_name=getattr(args, "bundle", ""), bundle_version=getattr(args, "version", 0),
                              path=getattr(args, "path", ""))
    try:
        if args.action == "list":
            resp: Any = stub.List(apb.ListRequest(bundle_name=args.bundle), **kw)
        elif args.action == "load":
            resp = stub.Load(apb.LoadRequest(source=source), **kw)
        elif args.action == "validate":
            resp = stub.Validate(apb.ValidateRequest(source=source), **kw)
        elif args.action == "set-default":
            resp = stub.SetDefault(apb.SetDefaultRequest(bundle_name=args.bundle, bundle_version=args.version,
                                                         server_default=args.server_default), **kw)
        elif args.action == "unload":
            resp = stub.Unload(apb.UnloadRequest(bundle_name=args.bundle, bundle_version=args.version,
                                                 force=args.force), **kw)
        elif args.action == "rollback":
            resp = stub.Rollback(apb.RollbackRequest(bundle_name=args.bundle, server_default=args.server_default),
                                 **kw)
        else:
            resp = stub.SetCanary(apb.SetCanaryRequest(bundle_name=args.bundle, bundle_version=args.version,
                                                       canary_percent=args.percent,
                                                       server_default=args.server_default), **kw)
    except grpc.RpcError as exc:
        print(f"helpcue models {args.action}: {call_error(exc, args.target)}", file=sys.stderr)
        return 1
    finally:
        channel.close()
    if args.json:
        print(json.dumps(json_format.MessageToDict(resp, preserving_proto_field_name=True), indent=2))
        return 0 if args.action != "validate" or resp.valid else 1
    return _print(args, resp)


def call_error(exc: Any, target: str) -> str:
    """What a failed call to the server at ``target`` says: its status and details, and
    for a server that does not answer, the address tried and how to start one."""
    import grpc

    from helpcue.commands.served_bundle import unavailable_message

    code = exc.code() if isinstance(exc, grpc.Call) else None
    details = (exc.details() if isinstance(exc, grpc.Call) else None) or str(exc)
    if code == grpc.StatusCode.UNAVAILABLE and "shutting down" not in details:  # not a drain
        return unavailable_message(target, details, "--target")
    return f"{getattr(code, 'name', 'ERROR')}: {details}"


def _server_line(sd: Any) -> str:
    line = f"server default: {sd.bundle_name} version {sd.bundle_version} (sessions that name no bundle)"
    if sd.HasField("canary"):
        line += f"; canary {sd.canary.bundle_name} version {sd.canary.bundle_version} at {sd.canary_percent:g} %"
    if sd.history:
        line += "; before: " + ", ".join(f"{h.bundle_name}:{h.bundle_version}" for h in sd.history)
    return line


def _print_workers(resp: Any) -> None:
    """A server of several workers: whether their registries agree (sessions above are all
    of theirs), each one's sessions, and each one's own table when they differ."""
    if not resp.workers:
        return
    counts = ", ".join(f"worker {w.worker} (pid {w.pid}): {sum(v.active_sessions for v in w.versions)} attached"
                       if w.reachable else f"worker {w.worker}: not answering ({w.problem})" for w in resp.workers)
    if not resp.workers_differ:
        print(f"workers: {len(resp.workers)}, their registries agree; {counts}")
        return
    print(f"workers: {len(resp.workers)}, THEIR REGISTRIES DIFFER (a change reached some workers only, or one was "
          f"restarted from an older state); {counts}")
    for w in resp.workers:
        if w.reachable:
            print(f"-- worker {w.worker} (pid {w.pid}): {_server_line(w.server_default)}")
            _print_versions(w.versions)


def _print(args: argparse.Namespace, resp: Any) -> int:
    action = args.action
    if action == "list":
        print(_server_line(resp.server_default))
        _print_versions(resp.versions)
        _print_workers(resp)
    elif action == "load":
        v = resp.version
        for c in resp.checks:
            print(f"ok  {c.name:<14} {c.detail}")
        state = "already loaded" if resp.already_loaded else f"loaded in {v.load_time_s:.2f} s + warm-up " \
                f"{v.warm_time_s:.2f} s"
        print(f"{v.bundle_name} version {v.bundle_version}: {state} (not the bundle's default version until "
              "set-default)" if v.status != 2 else
              f"{v.bundle_name} version {v.bundle_version}: {state}, the bundle's default version")
    elif action == "validate":
        if not resp.valid:
            print(f"invalid: {resp.problem}")
            return 1
        for c in resp.checks:
            print(f"ok  {c.name:<14} {c.detail}")
        print(f"valid: {resp.bundle_name} version {resp.bundle_version}")
    elif action == "set-default":
        print(f"{args.bundle}: default version {resp.previous_version} -> {args.version}")
        before, after = resp.previous_server_default, resp.server_default
        if (before.bundle_name, before.bundle_version) != (after.bundle_name, after.bundle_version):
            print(f"server default: {before.bundle_name} version {before.bundle_version} -> {after.bundle_name} "
                  f"version {after.bundle_version}")
    elif action == "unload":
        print(f"{args.bundle} version {args.version} unloaded ({resp.sessions_migrated} session(s) migrated)")
    elif action == "rollback":
        if args.server_default:
            print(f"server default: {resp.from_bundle_name} version {resp.from_version} -> {resp.to_bundle_name} "
                  f"version {resp.to_version}")
        else:
            print(f"{resp.to_bundle_name}: default version {resp.from_version} -> {resp.to_version}")
    else:
        if args.server_default:
            what = ("server-wide canary ended" if args.percent == 0 else
                    f"{args.percent:g} % of the sessions that name no bundle -> {args.bundle} version {args.version}")
            print(f"{what} (assignment: {resp.assignment_rule})")
        else:
            what = ("canary ended" if args.percent == 0 else
                    f"{args.percent:g} % of new sessions -> version {args.version}")
            print(f"{args.bundle}: {what} (assignment: {resp.assignment_rule})")
    return 0
