"""The one table printer: rows of values under titled columns, as fixed-width text or markdown.

Every table the commands print (the run's per-robot table, the benchmarks', the
experiments') is a tuple of :class:`Column` and rows of values; ``None`` is shown as ``-``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Column", "cell", "format_markdown", "format_records", "format_rows"]


@dataclass(frozen=True)
class Column:
    """A titled column: how its values are formatted and aligned."""

    title: str
    #: format spec of a value (``".3f"``); ``""`` is ``str``
    spec: str = ""
    #: at least the title's length
    width: int = 0
    #: left-aligned (names); numbers are right-aligned
    left: bool = False

    def fit(self, text: str) -> str:
        """``text`` padded to the column's width and alignment."""
        width = max(self.width, len(self.title))
        return text.ljust(width) if self.left else text.rjust(width)


def cell(value: Any, spec: str = "") -> str:
    """One value as text: ``format(value, spec)``, ``-`` for ``None``."""
    return "-" if value is None else format(value, spec)


def format_rows(
    columns: Sequence[Column],
    rows: Iterable[Sequence[Any]],
    *,
    header: bool = True,
    rule: bool = False,
) -> str:
    """Fixed-width text, one space between columns.

    Parameters
    ----------
    columns : the columns, in order
    rows : one sequence of values per row, a value per column
    header : start with the titles
    rule : a line of ``-`` under the titles, as long as they are
    """
    lines = []
    if header:
        titles = " ".join(c.fit(c.title) for c in columns)
        lines.append(titles)
        if rule:
            lines.append("-" * len(titles))
    for row in rows:
        lines.append(" ".join(c.fit(cell(v, c.spec)) for c, v in zip(columns, row, strict=True)))
    return "\n".join(line.rstrip() for line in lines)


def format_records(
    columns: Sequence[tuple[Column, str]],
    records: Iterable[Mapping[str, Any]],
    *,
    header: bool = True,
) -> str:
    """:func:`format_rows` of records (a benchmark's rows): each column shows a key's value."""
    return format_rows(
        [c for c, _ in columns], [[r[key] for _, key in columns] for r in records], header=header
    )


def format_markdown(columns: Sequence[Column], rows: Iterable[Sequence[Any]]) -> str:
    """A markdown table: the titles, the alignment row, one line per row."""
    lines = [
        "| " + " | ".join(c.title for c in columns) + " |",
        "|" + "|".join("---" if c.left else "---:" for c in columns) + "|",
    ]
    for row in rows:
        cells = (cell(v, c.spec) for c, v in zip(columns, row, strict=True))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
