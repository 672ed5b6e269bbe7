"""Tables for people: one renderer for the terminal, one for Markdown.

Every table the commands print or write goes through here, so that all of them look alike:
text left-aligned, numbers right-aligned. Cells arrive formatted (each caller keeps its own
number formats); a column is a number column when every cell under its header is a number,
optionally with a unit or a percent sign (``0.0123``, ``-4.2e+03``, ``28.2 us``, ``-2.31%``), or a
placeholder (``-``, ``–``, empty) and at least one is a number. ``align`` overrides that per
column with ``l`` or ``r``. (The TOML tables of scenario files are :mod:`testbed.tables`.)
"""

from __future__ import annotations

import re
from collections.abc import Sequence

__all__ = ["PLACEHOLDERS", "column_alignment", "markdown_table", "text_table"]

PLACEHOLDERS = frozenset({"", "-", "–", "—"})  # no value; aligned as the column is
_NUMBER = re.compile(
    r"[-+]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|NaN|inf|Inf)%?(?: \S+)?", re.ASCII
)


def _is_number(cell: str) -> bool:
    return _NUMBER.fullmatch(cell.strip()) is not None


def column_alignment(rows: Sequence[Sequence[str]], n_columns: int, align: str | None) -> str:
    """``l`` or ``r`` per column: ``align`` when given, else ``r`` for the number columns.

    Raises:
        ValueError: ``align`` is not ``n_columns`` letters from ``l``, ``r``.
    """
    if align is not None:
        if len(align) != n_columns or set(align) - {"l", "r"}:
            raise ValueError(f"align: {n_columns} letters l or r, got {align!r}")
        return align
    out = []
    for i in range(n_columns):
        cells = [r[i].strip() for r in rows if r[i].strip() not in PLACEHOLDERS]
        out.append("r" if cells and all(_is_number(c) for c in cells) else "l")
    return "".join(out)


def _cells(
    rows: Sequence[Sequence[object]], header: Sequence[object] | None
) -> tuple[list[list[str]], list[str] | None, int]:
    body = [[str(c) for c in r] for r in rows]
    head = None if header is None else [str(c) for c in header]
    n = len(head) if head is not None else (len(body[0]) if body else 0)
    for r in body:
        if len(r) != n:
            raise ValueError(f"table row has {len(r)} cells, expected {n}: {r}")
    return body, head, n


def text_table(
    rows: Sequence[Sequence[object]],
    header: Sequence[object] | None = None,
    align: str | None = None,
    rule: bool = True,
    indent: str = "",
) -> str:
    """The rows as aligned plain text, columns two spaces apart, no trailing spaces.

    Args:
        rows: the body, one sequence of cells a row (``str()`` of each is shown).
        header: the column names, shown first and aligned as their columns (None: no header).
        align: ``l`` or ``r`` per column (default: numbers right, the rest left).
        rule: a line of dashes under the header, as wide as each column.
        indent: put before every line.

    Returns:
        The lines joined by newlines, without a final one.
    """
    body, head, n = _cells(rows, header)
    if n == 0:
        return ""
    sides = column_alignment(body, n, align)
    shown = ([head] if head is not None else []) + body
    widths = [max(len(r[i]) for r in shown) for i in range(n)]

    def line(cells: Sequence[str]) -> str:
        parts = [
            c.rjust(w) if side == "r" else c.ljust(w)
            for c, w, side in zip(cells, widths, sides, strict=True)
        ]
        return (indent + "  ".join(parts)).rstrip()

    lines = [line(r) for r in shown]
    if head is not None and rule:
        lines.insert(1, indent + "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _markdown_cell(cell: str) -> str:
    return cell.replace("|", "\\|").replace("\n", " ")


def markdown_table(
    rows: Sequence[Sequence[object]], header: Sequence[object], align: str | None = None
) -> str:
    """The rows as a GitHub Markdown table: ``| a | b |`` lines, number columns right-aligned.

    Args:
        rows: the body, one sequence of cells a row (``str()`` of each is shown; ``|`` escaped).
        header: the column names.
        align: ``l`` or ``r`` per column (default: numbers right, the rest left).

    Returns:
        The header, the delimiter row (``---`` or ``---:``) and the body, each line ending in
        a newline.
    """
    body, head, n = _cells(rows, header)
    sides = column_alignment(body, n, align)

    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(_markdown_cell(c) for c in cells) + " |"

    delimiter = "|" + "".join("---:|" if side == "r" else "---|" for side in sides)
    return "\n".join([line(head or []), delimiter, *(line(r) for r in body)]) + "\n"
