"""Writing results: JSON documents, plain tables off a TTY, rich tables on one."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from typing import Any, TextIO


def dump_json(doc: Any, stream: TextIO | None = None, *, compact: bool = False) -> None:
    out = stream or sys.stdout
    if compact:
        out.write(json.dumps(doc, separators=(",", ":"), default=_default) + "\n")
    else:
        out.write(json.dumps(doc, indent=2, default=_default) + "\n")
    out.flush()


def _default(o: Any) -> Any:
    if isinstance(o, bytes):
        return o.hex()
    if hasattr(o, "as_dict"):
        return o.as_dict()
    if hasattr(o, "__fspath__"):
        return str(o)
    raise TypeError(f"cannot encode {type(o).__name__}")


def plain_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Aligned columns, two spaces apart; stable for scripts and tests."""
    cells = [[str(h) for h in headers]] + [["" if c is None else str(c) for c in r]
                                          for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in cells]
    return "\n".join(lines)


class Out:
    """Where a human rendering goes: lines and tables on stdout, notes on stderr."""

    def __init__(self, *, rich: bool = False, stream: TextIO | None = None,
                 err: TextIO | None = None) -> None:
        self.rich = rich
        self._stream = stream
        self._err = err

    @property
    def stream(self) -> TextIO:
        return self._stream or sys.stdout

    def line(self, text: str = "") -> None:
        self.stream.write(text + "\n")
        self.stream.flush()

    def note(self, text: str) -> None:
        err = self._err or sys.stderr
        err.write(text + "\n")
        err.flush()

    def table(self, headers: Sequence[str], rows: Sequence[Sequence[Any]], *,
              title: str | None = None) -> None:
        if self.rich:
            from tkcli.render.fancy import rich_table

            rich_table(headers, rows, title=title, stream=self.stream)
            return
        if title:
            self.line(title)
        self.line(plain_table(headers, rows))
