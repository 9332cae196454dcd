"""Reading a config's sources: a TOML file's table, and one value from a string (an
environment variable, a flag) or a TOML value as a field's type. Knows no config class:
:mod:`helpcue.server.config` says which option has which type."""

from __future__ import annotations

import os
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal

from helpcue.errors import ParameterError

__all__ = ["read_table", "read_value"]


def read_table(path: Path, name: str) -> dict[str, Any]:
    """The ``[name]`` table of the TOML file ``path``, or its top level when it has none;
    errors name ``config`` (the flag that gave the file)."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ParameterError(f"config file not found: {path}", field="config") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: {exc}", field="config") from None
    table = data.get(name, data)
    if not isinstance(table, dict):
        raise ParameterError(f"expected a [{name}] table", field="config")
    return table


def read_value(tp: Any, value: Any, *, field: str, source: str) -> Any:
    """``value`` (a string from the environment or a flag, or a TOML value) as type ``tp``:
    bool (1/true/yes/on, 0/false/no/off), int, float, Path (``~`` expanded), a tuple of
    strings (comma-separated), str or a Literal of strings; ``X | None`` also takes None,
    "", "none" or "off". An error names ``field`` and says where the value came from."""
    optional = False
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional, tp = True, args[0]
    if value is None or (optional and isinstance(value, str) and value.lower() in ("", "none", "off")):
        if optional:
            return None
        raise ParameterError(f"a value is required ({source})", field=field)
    try:
        if tp is bool:
            if isinstance(value, bool):
                return value
            if str(value).lower() in ("1", "true", "yes", "on"):
                return True
            if str(value).lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(value)
        if tp is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError(value)
            return int(value)
        if tp is float:
            if isinstance(value, bool):
                raise ValueError(value)
            return float(value)
        if tp is Path:
            return Path(os.path.expanduser(str(value)))
        if typing.get_origin(tp) is tuple:
            items = value.split(",") if isinstance(value, str) else list(value)
            return tuple(str(v).strip() for v in items if str(v).strip())
        if typing.get_origin(tp) is Literal or tp is str:
            return str(value)
    except (TypeError, ValueError):
        raise ParameterError(f"cannot read {value!r} as {getattr(tp, '__name__', tp)} ({source})",
                             field=field) from None
    raise ParameterError(f"unsupported option type {tp!r}", field=field)  # pragma: no cover
