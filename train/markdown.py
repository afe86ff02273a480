"""The one Markdown table writer of every ``train/`` report (``report.md``, ablations, uncertainty, transfer,
sensitivity, real logs): GitHub-flavoured pipe tables."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

RULERS = {"l": "---", "r": "---:"}  # column alignment -> its ruler cell


def row(cells: Iterable) -> str:
    """One table line: ``| a | b |`` (every cell through ``str``)."""
    return "| " + " | ".join(str(c) for c in cells) + " |"


def ruler(columns: int, align: str | None = None) -> str:
    """The line under the header of a table of ``columns`` columns; ``align``: one letter per column, ``l`` (the
    default) or ``r`` (right-aligned numbers)."""
    align = align or "l" * columns
    if len(align) != columns:
        raise ValueError(f"align {align!r} names {len(align)} columns, the table has {columns}")
    return "|" + "|".join(RULERS[a] for a in align) + "|"


def table(header: Sequence, rows: Iterable[Sequence] = (), align: str | None = None) -> list[str]:
    """The lines of a table: the header, its ruler, then one line per row (cells through ``str``)."""
    return [row(header), ruler(len(header), align), *(row(r) for r in rows)]
