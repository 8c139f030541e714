"""A terminal line chart in Unicode braille (2 × 4 dots per character), for a TTY.

``chart`` draws one or more series of (x, y) points on one pair of axes and returns the
lines as rich markup (each series in its own colour, where cells are shared the later
series wins) or plain text. ``tune`` shows its step response with it, ``monitor --plot``
its live signals.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TextIO

BRAILLE = 0x2800
# dot bit of (column 0-1, row 0-3) inside one braille cell
_DOTS = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))
COLOURS = ("cyan", "yellow", "magenta", "green", "red", "blue", "white")


@dataclass(frozen=True)
class Series:
    name: str
    points: Sequence[tuple[float, float]]
    colour: str = ""


def _tick(value: float) -> str:
    return f"{value:.4g}".rjust(9)


def _span(values: list[float]) -> tuple[float, float]:
    lo, hi = min(values), max(values)
    if hi - lo < 1e-12:
        pad = abs(hi) * 0.05 or 1.0
        return lo - pad, hi + pad
    pad = (hi - lo) * 0.05
    return lo - pad, hi + pad


def chart(series: Sequence[Series], *, width: int = 64, height: int = 12,
          x_label: str = "", y_label: str = "", markup: bool = True,
          y_range: tuple[float, float] | None = None) -> list[str]:
    """The chart's lines: a y axis with its range, the braille plot, the x range, a legend."""
    pts = [(x, y) for s in series for x, y in s.points if math.isfinite(x) and math.isfinite(y)]
    if not pts:
        return ["(no samples to chart)"]
    x0, x1 = min(p[0] for p in pts), max(p[0] for p in pts)
    if x1 - x0 < 1e-12:
        x1 = x0 + 1.0
    y0, y1 = y_range if y_range is not None else _span([p[1] for p in pts])
    cols, rows = width * 2, height * 4
    cells: list[list[int]] = [[0] * width for _ in range(height)]
    owner: list[list[int]] = [[-1] * width for _ in range(height)]

    def dot(cx: int, cy: int, k: int) -> None:
        if 0 <= cx < cols and 0 <= cy < rows:
            r, c = cy // 4, cx // 2
            cells[r][c] |= _DOTS[cy % 4][cx % 2]
            owner[r][c] = k

    def to_dot(x: float, y: float) -> tuple[int, int]:
        cx = round((x - x0) / (x1 - x0) * (cols - 1))
        cy = round((y1 - y) / (y1 - y0) * (rows - 1))
        return cx, cy

    for k, s in enumerate(series):
        def plot(cx: int, cy: int, k: int = k) -> None:
            dot(cx, cy, k)

        prev: tuple[int, int] | None = None
        for x, y in s.points:
            if not (math.isfinite(x) and math.isfinite(y)):
                prev = None
                continue
            cur = to_dot(x, y)
            if prev is None:
                dot(*cur, k)
            else:
                _line(prev, cur, plot)
            prev = cur
    colours = [s.colour or COLOURS[k % len(COLOURS)] for k, s in enumerate(series)]
    out = []
    for r in range(height):
        label = _tick(y1) if r == 0 else _tick(y0) if r == height - 1 else " " * 9
        text = ""
        for c in range(width):
            ch = chr(BRAILLE + cells[r][c]) if cells[r][c] else " "
            k = owner[r][c]
            if markup and k >= 0:
                text += f"[{colours[k]}]{ch}[/]"
            else:
                text += ch
        out.append(f"{label} ┤{text}")
    out.append(" " * 10 + "└" + "─" * width)
    left, right = f"{x0:.4g}", f"{x1:.4g} {x_label}".rstrip()
    out.append(" " * 11 + left + right.rjust(width - len(left)))
    legend = []
    for k, s in enumerate(series):
        mark = f"[{colours[k]}]━━[/]" if markup else "──" if k == 0 else "··"
        legend.append(f"{mark} {_escape(s.name) if markup else s.name}")
    head = f"{y_label}: " if y_label else ""
    out.append(" " * 11 + head + "   ".join(legend))
    return out


def _escape(text: str) -> str:
    return text.replace("[", r"\[")


def _line(a: tuple[int, int], b: tuple[int, int], plot: Callable[[int, int], None]) -> None:
    """Bresenham between two dots."""
    (xa, ya), (xb, yb) = a, b
    dx, dy = abs(xb - xa), -abs(yb - ya)
    sx, sy = (1 if xa < xb else -1), (1 if ya < yb else -1)
    err = dx + dy
    while True:
        plot(xa, ya)
        if xa == xb and ya == yb:
            return
        e2 = 2 * err
        if e2 >= dy:
            err += dy
            xa += sx
        if e2 <= dx:
            err += dx
            ya += sy


def show(lines: Sequence[str], stream: TextIO, markup: bool) -> None:
    """Print chart lines: rich markup on a colour terminal, plain text otherwise."""
    if not markup:
        for line in lines:
            stream.write(line + "\n")
        stream.flush()
        return
    from rich.console import Console

    console = Console(file=stream, highlight=False, soft_wrap=True)
    for line in lines:
        console.print(line)
