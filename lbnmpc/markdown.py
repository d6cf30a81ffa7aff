"""Markdown tables for reports: cells escaped, rows checked (no plotting needed)."""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from typing import Any


def md_escape(text: Any) -> str:
    """Cell text safe inside a markdown table: ``|`` escaped, line breaks as spaces.

    Parameters
    ----------
    text : any
        Converted with ``str``.

    Returns
    -------
    str
    """
    return re.sub(r"\s*[\r\n]+\s*", " ", str(text)).replace("|", r"\|")


def markdown_table(header: Sequence[Any], rows: Iterable[Sequence[Any]]) -> str:
    """A markdown table with every cell escaped by :func:`md_escape`.

    Parameters
    ----------
    header : sequence
        Column titles.
    rows : iterable of sequences
        One sequence of cells per row, as long as ``header``.

    Returns
    -------
    str
        The table's lines joined with newlines (no trailing newline).

    Raises
    ------
    ValueError
        If a row's length differs from the header's.
    """
    header = list(header)
    lines = ["| " + " | ".join(md_escape(h) for h in header) + " |",
             "|" + "---|" * len(header)]
    for row in rows:
        row = list(row)
        if len(row) != len(header):
            raise ValueError(f"a row has {len(row)} cells, the header {len(header)}")
        lines.append("| " + " | ".join(md_escape(c) for c in row) + " |")
    return "\n".join(lines)


__all__ = ["markdown_table", "md_escape"]
