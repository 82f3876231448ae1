"""The one Markdown table writer of the reports (every results table in ``docs/results/``)."""

from __future__ import annotations

from typing import Iterable, Sequence

__all__ = ["markdown_table"]

_RULES = {"": "---", "l": ":---", "r": "---:", "c": ":---:"}


def markdown_table(header: Sequence[str], rows: Iterable[Sequence], align: str | None = None) -> list[str]:
    """Lines of a Markdown table: the header, the rule, one line per row (cells as given, ``str``-ed).

    align: one letter per column, ``l`` / ``r`` / ``c``, or ``.`` for the default (None: all default).
    A row with another number of cells than the header is an error (a shifted column is easy to miss).
    """
    header = [str(h) for h in header]
    align = "." * len(header) if align is None else align
    if len(align) != len(header):
        raise ValueError(f"markdown_table: {len(align)} alignments for {len(header)} columns")
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(_RULES[a.strip(".")] for a in align) + "|"]
    for i, row in enumerate(rows):
        cells = [str(c) for c in row]
        if len(cells) != len(header):
            raise ValueError(f"markdown_table: row {i} has {len(cells)} cells, the header {len(header)}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines
