"""``helpcue evaluate``: the paper's table for a bundle, on its held-out participants.

Runs the deployed engine (ONNX) over the bundle's held-out sessions (regenerated from
the seeds in its manifest, or re-read from the recordings it was trained with), prints
the table as markdown and writes ``evaluation.json`` and ``evaluation.md``. Needs the
``train`` extra (the session simulator lives in ``helpcue_export``).

The bundle: ``--bundle``/``--version``, a folder (``--bundle-path``), or the version a
running server gives new sessions (``--from-server HOST:PORT``; with ``--bundle NAME``,
that bundle's default there). The first line printed says which version and why.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from helpcue.bundle import resolve_bundle
from helpcue.commands.served_bundle import add_server_arguments, served_bundle
from helpcue.engine import NeedEngine
from helpcue.errors import BackendError, ParameterError


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "evaluate",
        help="precision/recall/F1 of each model on held-out participants",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--bundle", default=None, help="bundle name (default: default)")
    p.add_argument("--version", type=int, default=None, help="bundle version (default: highest)")
    p.add_argument("--bundle-path", type=Path, default=None, help="a bundle folder, instead of name/version")
    p.add_argument("--models-dir", type=Path, default=None, help="models folder (default: the repository's)")
    add_server_arguments(p)
    p.add_argument(
        "--out", type=Path, default=Path("reports"), help="folder for evaluation.json/.md (default: %(default)s)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        from helpcue_export import evaluate
        from helpcue_export.build_bundle import heldout_recordings
    except ImportError as exc:  # pragma: no cover - depends on the installed extras
        raise BackendError(f"helpcue evaluate needs the training extra (pip install 'helpcue[train]'): {exc}") from exc
    if args.from_server:
        if args.version is not None or args.bundle_path is not None:
            raise ParameterError("--from-server says the version: leave out --version and --bundle-path",
                                 field="--from-server")
        served = served_bundle(args.from_server, bundle=args.bundle or "", token_file=args.token_file,
                               tls_ca=args.tls_ca, models_dir=args.models_dir)
        folder, how = served.folder, served.describe()
    elif args.bundle_path is not None:
        folder, how = args.bundle_path, "--bundle-path"
    else:
        folder = resolve_bundle(args.bundle or "default", args.version, models_dir=args.models_dir, field="--bundle")
        how = "--version" if args.version is not None else "its highest version in the models folder"
    engine = NeedEngine.load(folder)
    sys.stdout.write(f"bundle: {engine.name} v{engine.version} ({folder}), {how}\n\n")
    manifest = dict(engine.ref.manifest)
    held = evaluate.evaluate_engine(engine, heldout_recordings(manifest), seed=int(manifest["training"]["seed"]))
    kind = manifest["training"]["sessions"]["kind"]
    held["source"] = "simulated sessions" if kind == "simulated" else "held-out recordings"
    metrics = manifest.get("metrics", {})
    report = {
        "bundle": engine.name,
        "version": engine.version,
        "rate_hz": engine.params.fusion.rate_hz,
        "heldout": held,
        "fusion_cv": metrics.get("fusion_cv", {}),
        "text": metrics.get("text", {}),
        "paper": evaluate.PAPER_TABLE,
    }
    jpath, mpath = evaluate.write_report(report, args.out)
    sys.stdout.write(evaluate.render_markdown(report))
    sys.stdout.write(f"\nwritten: {jpath} {mpath}\n")
    return 0
