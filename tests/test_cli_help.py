"""``helpcue --help`` and each command's help read as plain text for a user."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

import pytest
from helpcue.cli import COMMANDS, build_parser, plain_text

_MARKUP = re.compile(r"``|:(func|class|mod|meth|data|attr):`")


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_top_level_help_is_for_users() -> None:
    out = subprocess.run([sys.executable, "-m", "helpcue.cli", "--help"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "helpcue.commands" not in out.stdout and "console script" not in out.stdout
    assert "examples:" in out.stdout and "helpcue serve" in out.stdout
    assert not _MARKUP.search(out.stdout)
    # every command named in an example exists
    named = set(re.findall(r"^ +(?:echo .*\| )?helpcue ([a-z-]+)", out.stdout, flags=re.MULTILINE))
    assert named and named <= set(_commands())


def test_every_command_help_is_plain_text() -> None:
    commands = _commands()
    assert len(commands) == len(COMMANDS)
    for name, parser in commands.items():
        text = parser.format_help()
        assert not _MARKUP.search(text), f"{name}: {_MARKUP.search(text)}"
        assert text.startswith(f"usage: helpcue {name}")


def test_a_command_keeps_its_raw_layout() -> None:
    """gaze's docstring is shown line for line (RawDescriptionHelpFormatter), minus markup."""
    text = _commands()["gaze"].format_help()
    assert 'Each line is {"t": s, "face": bool,' in text


@pytest.mark.parametrize(
    ("rst", "plain"),
    [
        ("``helpcue gaze PATH``: gaze", "helpcue gaze PATH: gaze"),
        ("see :func:`~helpcue.recordings.mcap.read_session_recording`", "see read_session_recording"),
        ("a :class:`helpcue.inputs.GazeSample` each", "a helpcue.inputs.GazeSample each"),
        ("the :py:func:`~a.b` call", "the b call"),
        ('``{"text": ..., "p_help": float}``', '{"text": ..., "p_help": float}'),
        ("no markup, 50% of `x`", "no markup, 50% of `x`"),
    ],
)
def test_plain_text(rst: str, plain: str) -> None:
    assert plain_text(rst) == plain
