"""``helpcue-client``: stream a recording (or a webcam) to a helpcue server.

Examples::

    helpcue-client stream --target 127.0.0.1:50051 --openface run.csv --utterances run.tsv --fast
    helpcue-client stream --target robot-lab:50051 --tls-ca ca.pem --token-file token \\
        --video session.mp4 --audio-from-video --out estimates.jsonl
    helpcue-client score "where does this piece go"

Output: one JSON object per server message (``--all``) or per estimate, on stdout or
``--out``, in the vocabulary of ``helpcue score`` (:mod:`helpcue_client.output`): every
field printed, zeros and false included, numbers as numbers, directions as ``Down``,
``Center``, ... An estimate line has the keys of ``helpcue score``'s ``timeline.jsonl``,
and ``server_latency_s`` beside it. ``--fast`` sends as fast as the server takes them (backpressure, nothing
dropped); the default paces the inputs in real time by their originating times. Both give
the same estimates (the originating-time rule). The stream resumes after a broken
connection unless ``--no-resume``.

The session clock starts at ``--start-s``; unset, at the first input's time rounded down
to a whole second (0 for a recording that starts near 0; 1000 for one whose timestamps
start at 1000.02 s), so a recording's clock may start anywhere. ``--utterances`` reads
``start_s<TAB>end_s<TAB>text`` lines (``.tsv``) or the ``start_s,end_s,text`` CSV with a
header that ``helpcue score`` and recording folders use (``.csv``; other names: by the first
line). ``--record`` asks the server to record the session (it needs ``--record-dir``).
``--vocabulary FILE`` sends task words for the server's speech recognition (UTF-8, one word
or phrase a line, ``#`` comments; the format of ``helpcue score --vocabulary`` and of a
recording folder's ``vocabulary.txt``).

A call that fails is reported on one line that says which error of
:mod:`helpcue_client.errors` it is, its status and the server's details, which name the
field and what was expected: ``helpcue-client: the server refused the call:
INVALID_ARGUMENT: config.audio_stall_s: expected ...``.

Exit status: 0 done; 1 the call failed (refused, the server failed, the stream broke and
could not be resumed), or the server rejected every input; 2 a local
problem (a file that cannot be read, a source that is not what it claims), reported as
``helpcue-client: error: ...`` before a session is opened whenever it can be found then.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TextIO

from helpcue_client import messages as m
from helpcue_client import sources
from helpcue_client.client import Client, ConnectOptions
from helpcue_client.errors import BrokenStreamError, CallError, RefusedError, ResumeTimeoutError, ServerError
from helpcue_client.output import message_json
from helpcue_client.proto import helpcue_pb2 as pb

__all__ = ["build_parser", "describe", "main"]


def _connect_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", default="127.0.0.1:50051",
                   help="HOST:PORT of the server, or HOST:PORT,HOST:PORT,... of several: each session id stays on "
                        "one of them (gRPC ring_hash on the session-id header) and moves to the next when it fails")
    p.add_argument("--token", help="bearer token (prefer --token-file)")
    p.add_argument("--token-file", type=Path, help="file whose first line is the bearer token")
    p.add_argument("--tls", action="store_true", help="use TLS with the system's CA certificates")
    p.add_argument("--tls-ca", type=Path, help="CA certificate (PEM) of the server")
    p.add_argument("--client-cert", type=Path, help="client certificate (PEM) for mutual TLS")
    p.add_argument("--client-key", type=Path, help="client key (PEM) for mutual TLS")
    p.add_argument("--server-name", help="expected TLS server name, if not the target host")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="helpcue-client", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("stream", help="stream inputs, print estimates")
    _connect_args(s)
    src = s.add_mutually_exclusive_group(required=True)
    src.add_argument("--openface", type=Path, help="OpenFace CSV of gaze samples")
    src.add_argument("--video", type=Path, help="video file (needs the 'video' extra)")
    src.add_argument("--webcam", type=int, metavar="INDEX", help="camera index (needs the 'live' extra)")
    s.add_argument("--utterances", type=Path, help="the robot's own ASR: start_s<TAB>end_s<TAB>text lines (.tsv) "
                   "or a start_s,end_s,text CSV with header (.csv; other names: by the first line)")
    s.add_argument("--audio", type=Path, help="16-bit PCM WAV file for the server's ASR")
    s.add_argument("--audio-from-video", action="store_true", help="send the video's sound track (ffmpeg)")
    s.add_argument("--mic", action="store_true", help="with --webcam: send the default microphone (extra 'live')")
    s.add_argument("--fps", type=float, help="send at most this many video frames per second")
    s.add_argument("--fast", action="store_true", help="as fast as possible (lossless backpressure)")
    s.add_argument("--gaze-per-message", type=int, default=1, help="send gaze samples N per message")
    s.add_argument("--session-id", default="")
    s.add_argument("--bundle", default="", help="bundle name (default: the server's)")
    s.add_argument("--bundle-version", type=int, default=0)
    s.add_argument("--decimation", type=int, default=0, help="every Nth estimate of the fusion rate")
    s.add_argument("--lateness-budget-s", type=float, help="server default when unset")
    s.add_argument("--audio-stall-s", type=float,
                   help="how far the audio may lag the gaze before estimates stop waiting for it "
                        "(server default 2 s; 0: never wait)")
    s.add_argument("--start-s", type=float, help="start of the session clock (default 0; when the first input "
                   "comes 600 s or more after 0, its time rounded down to a whole second)")
    s.add_argument("--record", action="store_true", help="ask the server to record this session (MCAP) under its "
                   "--record-dir; a server without one refuses with UNIMPLEMENTED")
    s.add_argument("--calibration", choices=("auto", "fixed"), default=None,
                   help="how the server finds Center: from the user's gaze (auto, the default unless an offset "
                        "is given) or fixed at the bundle's robot position plus --center-offset")
    s.add_argument("--center-offset", type=_pair, default=(0.0, 0.0), metavar="X,Y",
                   help="Center's offset from the bundle's robot position (rad; the default bundle's robot is at "
                        "0,0, so this is where Center is in gaze angles)")
    s.add_argument("--vocabulary", type=Path, metavar="FILE",
                   help="task words for the server's speech recognition: one word or phrase a line (at most 50)")
    s.add_argument("--out", type=Path, help="write JSON lines here instead of stdout")
    s.add_argument("--all", action="store_true", help="write every server message, not only estimates")
    s.add_argument("--no-resume", action="store_true", help="do not reconnect when the stream breaks")
    c = sub.add_parser("score", help="P(help) of a text")
    _connect_args(c)
    c.add_argument("text")
    c.add_argument("--bundle", default="")
    return parser


def _options(args: argparse.Namespace) -> ConnectOptions:
    token = args.token
    if args.token_file is not None:
        token = args.token_file.read_text(encoding="utf-8").splitlines()[0].strip()
    return ConnectOptions(token=token, tls=args.tls, ca_file=args.tls_ca, client_cert_file=args.client_cert,
                          client_key_file=args.client_key, server_name=args.server_name)


def _inputs(args: argparse.Namespace) -> Iterator[pb.ClientMessage]:
    streams: list[Iterable[pb.ClientMessage]] = []
    if args.openface is not None:
        streams.append(sources.openface_gaze(args.openface))
    elif args.video is not None:
        streams.append(sources.video_frames(args.video, fps=args.fps))
        if args.audio_from_video:
            streams.append(sources.video_audio(args.video))
    else:
        streams.append(sources.video_frames(args.webcam, fps=args.fps))
        if args.mic:
            streams.append(sources.microphone_audio())
    if args.audio is not None:
        streams.append(sources.wav_audio(args.audio))
    if args.utterances is not None:
        streams.append(sources.utterances_file(args.utterances))
    merged = m.batched_gaze(sources.merge(*streams), args.gaze_per_message)
    live = args.webcam is not None
    return merged if (args.fast or live) else m.paced(merged)


class _Counted:
    """The inputs as sent: counts them (a ``gaze_samples`` message counts its samples, as
    the server rejects them one by one) and keeps a source's own error instead of letting
    gRPC hide it: the stream then ends cleanly and :func:`_stream` reports the error."""

    def __init__(self, messages: Iterable[pb.ClientMessage]) -> None:
        self.messages = messages
        self.sent = 0
        self.error: Exception | None = None

    def __iter__(self) -> Iterator[pb.ClientMessage]:
        try:
            for msg in self.messages:
                self.sent += len(msg.gaze_samples.samples) if msg.HasField("gaze_samples") else 1
                yield msg
        except Exception as exc:  # a file that breaks off mid-way, a device error
            self.error = exc


#: A recording whose first input is this late (the server's default ``max_input_gap_s``)
#: would have every input refused with the session clock at 0.
_LATE_START_S = 600.0


def _earliest_time(msg: pb.ClientMessage) -> float | None:
    """The earliest originating time in ``msg`` (its first sample, an utterance's start)."""
    kind = msg.WhichOneof("kind")
    if kind == "gaze_samples":
        return min((s.capture_time_s for s in msg.gaze_samples.samples), default=None)
    if kind in ("utterance", "robot_speech"):
        t: float = getattr(msg, kind).start_s
        return t
    return m.input_time(msg)


def _start_s(args: argparse.Namespace, first: pb.ClientMessage | None) -> float | None:
    """``--start-s``; else, for a recording whose first input comes after ``_LATE_START_S``,
    that input's earliest time rounded down to a whole second; else unset (the clock
    starts at 0, as for ``helpcue score``)."""
    if args.start_s is not None:
        return float(args.start_s)
    t = _earliest_time(first) if first is not None else None
    return float(math.floor(t)) if t is not None and t >= _LATE_START_S else None


def _write(out: TextIO, msg: pb.ServerMessage, everything: bool) -> None:
    if everything or msg.HasField("estimate"):
        out.write(json.dumps(message_json(msg), allow_nan=False) + "\n")
        out.flush()


def _pair(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in radians, got {text!r}") from None
    if not all(math.isfinite(v) and abs(v) <= 1.0 for v in (x, y)):
        raise argparse.ArgumentTypeError(f"expected radians in [-1, 1], got {text!r}")
    return x, y


def _stream(args: argparse.Namespace) -> int:
    # Sources are opened (and their first input read) before the session starts, so a bad
    # file is reported as itself and leaves nothing behind on the server.
    stream = iter(_inputs(args))
    first = next(stream, None)
    inputs = _Counted(stream if first is None else itertools.chain([first], stream))
    outputs = ["estimate", "transcript"] + (["frame_gaze"] if args.all and args.openface is None else [])
    vocabulary = sources.vocabulary_file(args.vocabulary) if args.vocabulary is not None else []
    config = m.session_config(session_id=args.session_id, bundle_name=args.bundle,
                              bundle_version=args.bundle_version, outputs=outputs,
                              estimate_decimation=args.decimation, lateness_budget_s=args.lateness_budget_s,
                              backpressure=args.fast, start_s=_start_s(args, first), record=args.record,
                              audio_stall_s=args.audio_stall_s, calibration=args.calibration or "",
                              center_offset_x_rad=args.center_offset[0], center_offset_y_rad=args.center_offset[1],
                              vocabulary=vocabulary)
    rejected = 0
    out = args.out.open("w", encoding="utf-8") if args.out else sys.stdout
    try:
        with Client(args.target, _options(args)) as client:
            run = client.session if args.no_resume else client.session_with_resume
            for msg in run(config, inputs):
                _write(out, msg, args.all)
                if msg.HasField("input_rejected"):
                    rejected += 1
                    r = msg.input_rejected
                    print(f"helpcue-client: rejected {r.input_kind} #{r.message_index}: {r.field}: {r.message}",
                          file=sys.stderr)
    finally:
        if out is not sys.stdout:
            out.close()
    if inputs.error is not None:
        print(f"helpcue-client: error: {inputs.error}", file=sys.stderr)
        return 2
    if inputs.sent and rejected >= inputs.sent:
        print(f"helpcue-client: the server rejected every input ({rejected} of {inputs.sent})", file=sys.stderr)
        return 1
    return 0


#: What each error of the tree is called on the command line, most specific first.
_FAILURES: tuple[tuple[type[CallError], str], ...] = (
    (RefusedError, "the server refused the call"),
    (ServerError, "the server failed (a bug in it: report it)"),
    (ResumeTimeoutError, "the stream broke and its resume was not started in time"),
    (BrokenStreamError, "the stream broke and was not resumed"),
    (CallError, "the call ended"),
)


def describe(exc: CallError) -> str:
    """The line ``helpcue-client`` prints for ``exc``: what failed, the status, the details
    (``field: what was expected``)."""
    what = next(text for kind, text in _FAILURES if isinstance(exc, kind))
    return f"{what}: {exc.code().name}: {exc.details()}"


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "score":
            with Client(args.target, _options(args)) as client:
                print(f"{client.score_utterance(args.text, bundle_name=args.bundle):.6f}")
            return 0
        return _stream(args)
    except CallError as exc:
        print(f"helpcue-client: {describe(exc)}", file=sys.stderr)
        return 1
    except (OSError, ValueError, RuntimeError) as exc:
        print(f"helpcue-client: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
