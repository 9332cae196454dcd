"""``helpcue serve``: run the gRPC server (see docs/server.md).

Options come from flags, ``--config FILE`` (TOML) and ``HELPCUE_*`` environment
variables; flags win over the environment, which wins over the file. Every yes/no option
has a ``--no-...`` form (``--no-warm-up-perception``). An address that cannot be bound ends
with ``helpcue serve: error: cannot listen on HOST:PORT: address in use`` (exit 2).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
from pathlib import Path
from typing import Any

from helpcue.audio.asr import BACKENDS
from helpcue.server.config import ServerConfig
from helpcue.server.observability.logs import configure_logging

__all__ = ["add_parser", "run"]

#: Options whose default depends on the machine (its cores).
_PER_MACHINE = frozenset({"perception_threads"})
_HELP = {
    "host": "address to bind (default {default}; any other needs TLS + tokens, or --insecure)",
    "workers": "server processes behind the one port (SO_REUSEPORT), or 'auto' (one per core); default {default} "
               "(docs/deploy.md)",
    "state_store": "redis://HOST:PORT[/DB]: write each session's sealed state there, so that it resumes on another "
                   "server when this one dies (needs --snapshot-keys-file shared by the servers; docs/deploy.md)",
    "port": "gRPC port (0: a free one)",
    "metrics_port": "Prometheus port (0: a free one; 'off': none)",
    "bundles": "comma-separated bundles to load, 'name' or 'name:version'; the first is the default",
    "tokens_file": "bearer tokens: lines 'TOKEN SCOPES [NAME]', scopes robot,admin",
    "insecure": "allow a non-loopback bind without TLS and tokens",
    "warm_up_perception": "load and run the speech recogniser and vision models once before serving "
                          "(default {default}; --no-warm-up-perception serves at once and loads them on first use)",
    "vision_models_dir": "folder of the converted face models (default: perception/ of the models folder)",
    "asr_backend": "speech recogniser for sessions' audio: one of {choices} (default {default}; vosk needs "
                   "--asr-model-dir)",
    "asr_model_dir": "the speech recogniser's model folder (default: the backend's own)",
    "state_file": "keep loaded versions, defaults, history and canaries in this file across restarts",
    "viewer": "stream sessions to a Rerun viewer: the web viewer at http://VIEWER_HOST:VIEWER_WEB_PORT, native "
              "viewers with rerun --connect rerun+http://VIEWER_HOST:VIEWER_GRPC_PORT/proxy (docs/viewer.md)",
    "viewer_sessions": "comma-separated session ids shown in the viewer (default: all)",
    "viewer_rrd_dir": "also write each session shown in the viewer to DIR/<session_id>.rrd",
}


class _Switch(argparse.BooleanOptionalAction):
    """``--name`` / ``--no-name``, stored as ``"true"`` / ``"false"`` like every other flag's
    string (the config coerces them; unset stays None)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        if option_string in self.option_strings:
            setattr(namespace, self.dest, "false" if option_string and option_string.startswith("--no-") else "true")


def add_parser(sub: Any) -> None:
    p = sub.add_parser("serve", help="run the gRPC server", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, help="TOML file with server options ([server] table)")
    p.add_argument("--port-file", type=Path,
                   help="write the bound gRPC, metrics and ops ports here once serving (one a line, 0: none)")
    # Every flag's default is None (unset: the file, the environment, then the config's own
    # default, which its help shows): the config classes hold the one default of each.
    for name in ServerConfig.option_names():
        flag = "--" + name.replace("_", "-")
        default = "(per machine)" if name in _PER_MACHINE else repr(ServerConfig.option_default(name))
        text = _HELP.get(name, "see docs/server.md (default {default})").format(
            default=default, choices=", ".join(BACKENDS))
        if ServerConfig.option_type(name) is bool:  # --name / --no-name
            p.add_argument(flag, dest=name, action=_Switch, default=None, help=text)
        else:
            p.add_argument(flag, dest=name, default=None, metavar=name.upper(), help=text)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    overrides = {name: getattr(args, name) for name in ServerConfig.option_names()
                 if getattr(args, name, None) is not None}
    env = dict(os.environ)
    from helpcue.server.workers import resolve_workers

    if str(overrides.get("workers", "")).strip().lower() == "auto":
        overrides["workers"] = resolve_workers("auto")
    if env.get("HELPCUE_WORKERS", "").strip().lower() == "auto":
        env["HELPCUE_WORKERS"] = str(resolve_workers("auto"))
    config = ServerConfig.from_sources(file=args.config, env=env, overrides=overrides)
    if config.viewer is not None:  # before the models load: a missing viewer is one message, at once
        from helpcue.viewer.rerun_app import require_rerun

        require_rerun()
    level = logging.getLogger().getEffectiveLevel()
    configure_logging(min(level, logging.INFO), config.log_format)
    from helpcue.server.app import serve

    try:
        if config.workers > 1:
            from helpcue.server.workers import serve_workers

            return serve_workers(config, port_file=args.port_file, log_format=config.log_format,
                                 level=min(level, logging.INFO))
        asyncio.run(serve(config, port_file=args.port_file))
    except OSError as exc:  # an address cannot be bound (its message says which), a file not written
        print(f"helpcue serve: error: {exc.strerror if exc.filename is None else exc}", file=sys.stderr)
        return 2
    return 0
