"""``helpcue evaluate``: a bundle on real-input sessions, its held-out participants and
any recordings, every result beside its baselines.

Runs the deployed engine (ONNX) over (1) the real-input evaluation sessions — real gaze
tracks of real people with held-out utterances spoken by espeak-ng and heard through the
server's speech recognition (``helpcue_export.real_input``; built on first use, minutes;
the FACSvatar track only where ``../shared`` is present) — the headline; (2) the
bundle's held-out participants (simulated ones regenerated from the seeds in its
manifest, or the recordings it was trained with), with the paper's table; (3)
``--recordings`` folders of your own. Each table shows the fusion beside language alone
and always "needs help", false alarms on calm ticks, mean P(need) in need and calm time,
and the delay from a need's start to its first flag. The real-input and the simulated
sessions are also reported per conversation scenario (``real_input.scenarios``,
``heldout.simulated.scenarios``; ``helpcue_export.evaluate_scenarios``): the same
baselines, the delay to flag a request and to clear after a calm remark, with a 1.5 s
collar around each spoken label change, and pooled with and without it. Prints markdown
and writes ``evaluation.json`` and ``evaluation.md``. Needs the ``train`` extra.

When part of the real-input set is not on this machine (the FACSvatar track without the
shared data folder: ``$HELPCUE_SHARED_DIR``, else ``../shared``), the figures are of the
rest only, and the command says so: a warning on stderr, at the top of the markdown, and
in ``evaluation.json`` (``warnings``; ``real_input.missing_tracks``,
``real_input.sessions_expected``).

The bundle: ``--bundle``/``--version``, a folder (``--bundle-path``), or the version a
running server gives new sessions (``--from-server HOST:PORT``; with ``--bundle NAME``,
that bundle's default there). The first line printed says which version and why.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from helpcue.bundle import bundle_digest, resolve_bundle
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
    p.add_argument("--recordings", type=Path, nargs="*", default=[], help="labelled recording folders to score too")
    p.add_argument("--no-real-input", action="store_true", help="skip the real-input sessions")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        from helpcue_export import evaluate
        from helpcue_export.training_sets import heldout_sets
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
    seed = int(manifest["training"]["seed"])
    metrics = manifest.get("metrics", {})
    report: dict[str, Any] = {
        "bundle": engine.name,
        "version": engine.version,
        "bundle_digest": bundle_digest(engine.ref.manifest),
        "rate_hz": engine.params.fusion.rate_hz,
        "heldout": {name: evaluate.heldout_report(engine, recs, seed=seed)
                    for name, recs in heldout_sets(manifest).items() if recs},
        "fusion_cv": metrics.get("fusion_cv", {}),
        "text": metrics.get("text", {}),
        "paper": evaluate.PAPER_TABLE,
        "warnings": [],
    }
    if not args.no_real_input:
        report["real_input"] = real = evaluate.real_input_report(engine, seed=seed)
        report["warnings"] += real["warnings"] if real else []
    if args.recordings:
        from helpcue.recordings.folders import read_recording_dir

        report["recordings"] = evaluate.evaluate_engine(engine, [read_recording_dir(p) for p in args.recordings],
                                                        seed=seed)
    jpath, mpath = evaluate.write_report(report, args.out)
    for warning in report.get("warnings", []):
        print(f"helpcue evaluate: warning: {warning}", file=sys.stderr)
    sys.stdout.write(evaluate.render_markdown(report))
    sys.stdout.write(f"\nwritten: {jpath} {mpath}\n")
    return 0
