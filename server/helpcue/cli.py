"""The ``helpcue`` console script: one sub-command per module in ``helpcue.commands``.

Help texts come from the command modules' docstrings, written in reStructuredText;
:class:`PlainHelpFormatter` shows them as plain text (``code`` and :func:`role` markup
removed) so ``--help`` reads cleanly in a terminal.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import sys
from collections.abc import Sequence
from typing import Any

from helpcue.errors import HelpcueError

#: Sub-command modules under ``helpcue.commands``, in the order ``--help`` lists them.
COMMANDS: tuple[str, ...] = (
    "evaluate",
    "classify_text",
    "transcribe",
    "gaze",
    "serve",
    "score",
    "view",
    "models",
)


#: What ``helpcue --help`` says before the list of commands.
DESCRIPTION = """\
helpcue tells a social robot when its user needs help, from the user's eye gaze and
speech. Run it as a gRPC server for live sessions, or score recordings and single
inputs from the command line. "helpcue COMMAND --help" explains each command.

examples:
  helpcue serve --port 50051                    serve live sessions (gRPC)
  helpcue score p07.mp4 --out results           need timeline and scores of a video
  helpcue score p07.csv+p07_transcript.csv --labels p07_labels.csv --out results
  helpcue view session.mcap                     a recorded session in the Rerun viewer
  helpcue gaze clip.mp4 > gaze.jsonl            gaze angles per frame
  helpcue transcribe speech.wav                 timed utterances of an audio file
  echo "can you help me" | helpcue classify-text
  helpcue evaluate --out reports                the paper's table on held-out data
"""

_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`(~?)([^`]+)`")
_LITERAL = re.compile(r"``(.+?)``", re.DOTALL)


def plain_text(text: str) -> str:
    """reStructuredText inline markup as plain text.

    ````x```` becomes ``x``; a role :func:`~a.b.c` becomes ``c`` (the ``~`` form keeps the
    last name, as Sphinx shows it) and :func:`a.b` becomes ``a.b``.
    """

    def role(m: re.Match[str]) -> str:
        target = m.group(2)
        return target.rsplit(".", 1)[-1] if m.group(1) else target

    return _LITERAL.sub(r"\1", _ROLE.sub(role, text))


class PlainHelpFormatter(argparse.HelpFormatter):
    """Shows descriptions, epilogs and option help through :func:`plain_text`.

    Mixed in before a command's own formatter class (e.g. ``RawDescriptionHelpFormatter``)
    by :func:`build_parser`, so the command keeps its layout.
    """

    def _format_text(self, text: str) -> str:
        return super()._format_text(plain_text(text))

    def _expand_help(self, action: argparse.Action) -> str:
        return plain_text(super()._expand_help(action))


def _plain(formatter: Any) -> Any:
    """``formatter`` (a HelpFormatter class) with :class:`PlainHelpFormatter` mixed in."""
    if isinstance(formatter, type) and issubclass(formatter, PlainHelpFormatter):
        return formatter
    return type(f"Plain{formatter.__name__}", (PlainHelpFormatter, formatter), {})


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="helpcue", description=DESCRIPTION, formatter_class=_plain(argparse.RawDescriptionHelpFormatter)
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"helpcue.commands.{name}").add_parser(sub)
    for command in sub.choices.values():  # without editing each command module
        command.formatter_class = _plain(command.formatter_class)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        code: int = args.func(args)
    except HelpcueError as exc:
        print(f"helpcue {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 1
    return code


if __name__ == "__main__":
    sys.exit(main())
