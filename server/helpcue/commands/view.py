"""``helpcue view RECORDING...``: recordings in the Rerun viewer, laid out as live sessions are.

Each RECORDING is an MCAP session recording made by the server (replayed through the
engine: frames through the vision stage, the estimates reproduced and checked against the
recorded ones) or a recording folder scored by ``helpcue score`` (``OUT/<name>/``: its
timeline, utterances, and the video it was scored from when that is still there). Each
becomes one ``.rrd`` file (one Rerun recording named after the recording), then the web
viewer serves them on loopback until Ctrl-C or SIGTERM (``--native``: the native viewer
instead); either way the viewer is stopped and the temporary folder removed.
``--rrd-dir DIR`` keeps the files in DIR; with ``--no-open`` they are only written. Needs
the viewer extra (``pip install 'helpcue[viewer]'``). See docs/viewer.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

from helpcue.errors import ParameterError

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "view", help="show MCAP session recordings or scored recordings in the Rerun viewer",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("recordings", nargs="+", type=Path, metavar="RECORDING",
                   help="an MCAP session recording, or a folder written by helpcue score")
    p.add_argument("--rrd-dir", type=Path, default=None, help="write the .rrd files here (default: a temporary folder)")
    p.add_argument("--no-open", action="store_true", help="only write the files (needs --rrd-dir)")
    p.add_argument("--native", action="store_true", help="open the native viewer instead (needs a display)")
    p.add_argument("--host", default="127.0.0.1", help="address of the web viewer (default: %(default)s)")
    p.add_argument("--web-port", type=int, default=0, help="web viewer port (default: a free one)")
    p.add_argument("--grpc-port", type=int, default=0, help="port for native viewers (default: a free one)")
    p.add_argument("--max-fps", type=float, default=5.0, help="video frames shown per second (default: %(default)g)")
    p.add_argument("--bundle", default="default",
                   help="bundle that replays MCAP recordings: NAME, NAME:VERSION or a folder (default: %(default)s)")
    p.add_argument("--models-dir", type=Path, default=None, help="models folder (default: the repository's)")
    p.add_argument("--vision-models-dir", type=Path, default=None,
                   help="perception models folder (default: the repository's)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from helpcue.viewer.rerun_app import require_rerun

    require_rerun(field="helpcue view")
    if args.no_open and args.rrd_dir is None:
        raise ParameterError("--no-open writes the files only: say where with --rrd-dir", field="--no-open")
    if not 0.1 <= args.max_fps <= 120.0:
        raise ParameterError(f"expected 0.1 to 120, got {args.max_fps:g}", field="--max-fps")
    if args.host not in ("127.0.0.1", "::1", "localhost"):
        print(f"helpcue view: warning: the web viewer on {args.host} shows these recordings to anyone who reaches it",
              file=sys.stderr)
    from helpcue.viewer.offline import open_recordings, sigterm_as_interrupt

    # SIGTERM as Ctrl-C from here on: the temporary folder is removed and the viewer stopped either way.
    with sigterm_as_interrupt(), tempfile.TemporaryDirectory(prefix="helpcue-view-") as tmp:
        folder = args.rrd_dir if args.rrd_dir is not None else Path(tmp)
        files = write_rrd_files(args, folder)
        for f in files:
            print(f"wrote {f}", flush=True)
        if args.no_open:
            return 0
        open_recordings(files, host=args.host, web_port=args.web_port, grpc_port=args.grpc_port, native=args.native,
                        announce=lambda text: print(text, flush=True))
    return 0


def write_rrd_files(args: argparse.Namespace, folder: Path) -> list[Path]:
    from helpcue.viewer.offline import RrdObserver, is_scored_folder, log_scored_folder

    observer = RrdObserver(folder, max_fps=args.max_fps)
    engine: Any = None
    for rec in args.recordings:
        if is_scored_folder(rec):
            log_scored_folder(rec, observer, vision_models_dir=args.vision_models_dir)
            continue
        if not (rec.is_file() and rec.suffix.lower() == ".mcap"):
            raise ParameterError(f"{rec}: expected an MCAP session recording (.mcap) or a folder written by "
                                 "helpcue score (with timeline.jsonl)", field="RECORDING")
        from helpcue.commands.score import load_engine
        from helpcue.perception import PerceptionOptions
        from helpcue.scoring import ScoreOptions, parse_input, score_input

        if engine is None:
            engine = load_engine(args.bundle, args.models_dir)
        opts = ScoreOptions(perception=PerceptionOptions(vision_models_dir=args.vision_models_dir))
        result = score_input(parse_input(str(rec)), engine, opts, observer=observer)
        if result.replay is not None and not result.replay["identical"]:
            print(f"helpcue view: warning: {rec}: the replay's estimates differ from the recorded ones "
                  f"({result.replay['mismatches']} of {result.replay['recorded_estimates']})", file=sys.stderr)
    return observer.paths

