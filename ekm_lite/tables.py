"""Markdown tables for chapters and benchmarks, written in one place.

Every table the book or a benchmark prints goes through :func:`markdown_table`, which escapes
the characters that would split or break a cell (a task named ``|u| <= 1`` stays one cell) and
checks that every row has as many cells as the header.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def _cell(value) -> str:
    """One cell's text: ``|`` escaped, line breaks folded, floats left as formatted by caller."""
    return str(value).replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")


def markdown_table(header: Sequence, rows: Iterable[Sequence]) -> str:
    """A GitHub-flavoured Markdown table.

    Args:
        header: the column titles.
        rows: one sequence of cells a row (anything ``str`` accepts), as long as ``header``.

    Raises:
        ValueError: a row with another number of cells than the header.

    Example:
        >>> print(markdown_table(["task", "cost"], [["A: |u| <= 1", "89.1"]]))
        | task | cost |
        |---|---|
        | A: \\|u\\| <= 1 | 89.1 |
    """
    header = list(header)
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    for i, row in enumerate(rows):
        row = list(row)
        if len(row) != len(header):
            raise ValueError(f"row {i} has {len(row)} cells, the header {len(header)}: {row}")
        lines.append("| " + " | ".join(_cell(c) for c in row) + " |")
    return "\n".join(lines)
