"""``helpcue-client``: stream a recording (or a webcam) to a helpcue server.

Examples::

    helpcue-client stream --target 127.0.0.1:50051 --openface run.csv --utterances run.tsv --fast
    helpcue-client stream --target robot-lab:50051 --tls-ca ca.pem --token-file token \\
        --video session.mp4 --audio-from-video --out estimates.jsonl
    helpcue-client score "where does this piece go"

Output: one JSON object per server message (``--all``) or per estimate, on stdout or
``--out``. ``--fast`` sends as fast as the server takes them (backpressure, nothing
dropped); the default paces the inputs in real time by their originating times. Both give
the same estimates (the originating-time rule). The stream resumes after a broken
connection unless ``--no-resume``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TextIO

import grpc
from google.protobuf import json_format

from helpcue_client import messages as m
from helpcue_client import sources
from helpcue_client.client import Client, ConnectOptions
from helpcue_client.proto import helpcue_pb2 as pb

__all__ = ["build_parser", "main"]


def _connect_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", default="127.0.0.1:50051", help="HOST:PORT of the server")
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
    s.add_argument("--utterances", type=Path, help="start_s<TAB>end_s<TAB>text lines from the robot's own ASR")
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
        streams.append(sources.utterances_tsv(args.utterances))
    merged = m.batched_gaze(sources.merge(*streams), args.gaze_per_message)
    live = args.webcam is not None
    return merged if (args.fast or live) else m.paced(merged)


def _write(out: TextIO, msg: pb.ServerMessage, everything: bool) -> None:
    if everything or msg.HasField("estimate"):
        body = json_format.MessageToDict(msg, preserving_proto_field_name=True)
        out.write(json.dumps(body) + "\n")
        out.flush()


def _stream(args: argparse.Namespace) -> int:
    outputs = ["estimate", "transcript"] + (["frame_gaze"] if args.all and args.openface is None else [])
    config = m.session_config(session_id=args.session_id, bundle_name=args.bundle,
                              bundle_version=args.bundle_version, outputs=outputs,
                              estimate_decimation=args.decimation, lateness_budget_s=args.lateness_budget_s,
                              backpressure=args.fast)
    out = args.out.open("w", encoding="utf-8") if args.out else sys.stdout
    try:
        with Client(args.target, _options(args)) as client:
            run = client.session if args.no_resume else client.session_with_resume
            for msg in run(config, _inputs(args)):
                _write(out, msg, args.all)
                if msg.HasField("input_rejected"):
                    r = msg.input_rejected
                    print(f"helpcue-client: rejected {r.input_kind} #{r.message_index}: {r.field}: {r.message}",
                          file=sys.stderr)
    finally:
        if out is not sys.stdout:
            out.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "score":
            with Client(args.target, _options(args)) as client:
                print(f"{client.score_utterance(args.text, bundle_name=args.bundle):.6f}")
            return 0
        return _stream(args)
    except grpc.RpcError as exc:
        code = exc.code() if isinstance(exc, grpc.Call) else None
        details = exc.details() if isinstance(exc, grpc.Call) else str(exc)
        print(f"helpcue-client: {getattr(code, 'name', code)}: {details}", file=sys.stderr)
        return 1
    except (OSError, ValueError, RuntimeError) as exc:
        print(f"helpcue-client: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
