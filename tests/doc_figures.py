"""Every measured figure the docs quote, and the saved result it comes from.

A :class:`Figure` names a doc, a template of a piece of its text with a ``{}`` for each
figure, the result file a script in the repository saved (``source``, under
``benchmarks/results/`` or ``reports/``), where in that file each value is (a dotted path,
list items by index, ``other.json#path`` for a second file, or a function of the whole
file for a value derived from it, such as an always-help F1 from the class counts) and how
the doc prints it. ``tests/test_doc_figures.py`` checks that each filled-in template is in
its doc, that the files record how they were measured, and that every measurement-like
figure in the docs' measurement sections (:data:`doc_figure_registry.MEASURED_SECTIONS`) is registered here
or on the short :data:`doc_figure_registry.NOT_MEASURED` list (definitions, limits, targets and
configuration, not measurements). After a benchmark is run again, the doc's figures are
those the test asks for.

The figures come in blocks, one per result file, each headed by the script that writes it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

__all__ = ["Figure", "adder", "always_help_f1", "lookup"]

Format = Callable[[Any], str]


def f0(x: float) -> str:
    return f"{x:.0f}"


def f1(x: float) -> str:
    return f"{x:.1f}"


def f2(x: float) -> str:
    return f"{x:.2f}"


def f3(x: float) -> str:
    return f"{x:.3f}"


def dot2(x: float) -> str:
    """0.83 → ".83" (the docs' style for F1, precision and recall)."""
    return f"{x:.2f}".replace("0.", ".", 1) if 0 <= x < 1 else f"{x:.2f}"


def dot3(x: float) -> str:
    """0.873 → ".873"."""
    return f"{x:.3f}".replace("0.", ".", 1) if 0 <= x < 1 else f"{x:.3f}"


def pct0(x: float) -> str:
    return f"{100 * x:.0f} %"


def pct1(x: float) -> str:
    return f"{100 * x:.1f} %"


def thousands(x: float) -> str:
    """15650 → "15,650"."""
    return f"{x:,.0f}"


def runs(xs: list[float]) -> str:
    """Values of several runs or rounds: "2.91, 1.60, 0.96"."""
    return ", ".join(f"{x:.2f}" for x in xs)


def ms0(x: float) -> str:
    """Seconds → whole milliseconds."""
    return f"{1000 * x:.0f}"


Key = str | Callable[[Any], Any]
Item = Key | tuple[Key, Format]


@dataclasses.dataclass(frozen=True)
class Figure:
    """``template.format(*values)`` is in ``doc``: each ``{}`` is a key's value as printed.

    An item of ``keys`` is a key (printed with ``fmt``) or a ``(key, format)`` pair.
    """

    doc: str
    template: str
    source: str
    keys: tuple[Item, ...]
    fmt: Format = f2

    def text(self, load: Callable[[str], Any]) -> str:
        """The text as the doc must have it; ``load`` reads a saved result by its path.

        A key ``"other/file.json#a.b"`` reads ``a.b`` of that file instead of ``source``.
        """
        printed = []
        for item in self.keys:
            key, fmt = item if isinstance(item, tuple) else (item, self.fmt)
            if isinstance(key, str) and "#" in key:
                other, path = key.split("#", 1)
                printed.append(fmt(lookup(load(other), path)))
            else:
                printed.append(fmt(lookup(load(self.source), key)))
        return self.template.format(*printed)

    def sources(self) -> set[str]:
        return {self.source} | {k.split("#", 1)[0] for k in self.keys if isinstance(k, str) and "#" in k}


def lookup(data: Any, key: Key) -> Any:
    if callable(key):
        return key(data)
    for part in key.split("."):
        data = data[int(part)] if isinstance(data, list) else data[part]
    return data


def always_help_f1(counts: dict[str, int]) -> float:
    """F1 of answering "help" every time: recall 1, precision the positive share."""
    p = counts["1"] / (counts["0"] + counts["1"])
    return 2 * p / (1 + p)


def adder(figures: list[Figure]) -> Callable[..., None]:
    """``add(doc, source, fmt, template, *keys)``: register one figure in ``figures``."""

    def add(doc: str, source: str, fmt: Format, template: str, *keys: Item) -> None:
        figures.append(Figure(doc, template, source, keys, fmt))

    return add
