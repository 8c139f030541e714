"""rich output for terminals (never with --json, NO_COLOR or off a TTY)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TextIO


def rich_table(headers: Sequence[str], rows: Sequence[Sequence[Any]], *,
               title: str | None, stream: TextIO) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(header_style="bold")
    for h in headers:
        t.add_column(str(h))
    for r in rows:
        t.add_row(*["" if c is None else str(c) for c in r])
    console = Console(file=stream)
    if title:
        console.print(title, style="bold", highlight=False, soft_wrap=True)
    console.print(t)
