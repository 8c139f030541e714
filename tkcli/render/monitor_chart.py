"""monitor --plot: chosen signals charted live on a terminal, and as a picture at the end.

The live chart (rich Live, refreshed at most ten times a second) shows the last
``WINDOW`` seconds of each chosen signal of each node, one chart per signal; the picture
(``--plot-file``, through matplotlib) shows the whole run.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tkcli.errors import UsageError
from tkcli.ops.monitor import MonitorPlan, Sample

WINDOW = 10.0  # s of history in the live chart
# signal name -> (JointState attribute, unit)
SIGNALS = {"position": ("position", "rad"), "velocity": ("velocity", "rad/s"),
           "torque": ("torque", "Nm"), "winding_temp": ("winding_temp", "°C"),
           "housing_temp": ("housing_temp", "°C")}


def parse_signals(text: str) -> list[str]:
    """``position,torque`` -> the signal names; UsageError naming the allowed ones."""
    names = [t.strip().lower().replace("-", "_") for t in text.split(",") if t.strip()]
    aliases = {"position_rad": "position", "velocity_rad_s": "velocity",
               "torque_nm": "torque", "winding_temp_c": "winding_temp",
               "housing_temp_c": "housing_temp"}
    names = [aliases.get(n, n) for n in names]
    bad = [n for n in names if n not in SIGNALS]
    if bad or not names:
        raise UsageError(f"--plot {text!r}: unknown signal {', '.join(bad) or '(none)'}; "
                         f"allowed: {', '.join(SIGNALS)} (comma-separated)")
    return list(dict.fromkeys(names))


@dataclass
class History:
    """The samples of the chosen signals: (t, value) per (signal, node)."""

    signals: Sequence[str]
    window: float | None = None  # None: keep everything (for the picture)
    series: dict[tuple[str, int], deque[tuple[float, float]]] = field(default_factory=dict)

    def add(self, sample: Sample) -> None:
        for js in sample.joints:
            for name in self.signals:
                value = getattr(js, SIGNALS[name][0])
                if value is None:
                    continue
                q = self.series.setdefault((name, js.node_id), deque())
                q.append((sample.t, float(value)))
                if self.window is not None:
                    while q and sample.t - q[0][0] > self.window:
                        q.popleft()


class LiveChart:
    """On a terminal: one braille chart per chosen signal, every node in its colour,
    redrawn live (rich); with NO_COLOR (``live`` False: no live display, DESIGN §6) the
    chart of the last ``WINDOW`` seconds is drawn once, in plain text, at the end."""

    def __init__(self, plan: MonitorPlan, signals: Sequence[str], live: bool) -> None:
        self.plan = plan
        self.history = History(signals, WINDOW)
        self.live = live
        self._last: Sample | None = None
        self._live = None
        if live:
            from rich.console import Console
            from rich.live import Live

            self._live = Live(console=Console(), refresh_per_second=min(plan.rate, 10.0),
                              auto_refresh=True, transient=False)

    def __enter__(self) -> LiveChart:
        if self._live is not None:
            self._live.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.stop()
        elif self._last is not None:
            import sys

            sys.stdout.write("\n".join(self._lines(self._last)) + "\n")
            sys.stdout.flush()

    def _lines(self, sample: Sample) -> list[str]:
        return [f"t = {sample.t:.2f} s, sample {sample.seq}",
                *chart_lines(self.history, self.plan, markup=self.live)]

    def update(self, sample: Sample) -> None:
        self.history.add(sample)
        self._last = sample
        if self._live is not None:
            from rich.text import Text

            self._live.update(Text.from_markup("\n".join(self._lines(sample))))


def chart_lines(history: History, plan: MonitorPlan, *, markup: bool,
                width: int = 64, height: int = 8) -> list[str]:
    from tkcli.render.chart import Series, chart

    out: list[str] = []
    ids = [t.node_id for t in plan.targets]
    for name in history.signals:
        series = [Series(f"node {n}", list(history.series.get((name, n), ())))
                  for n in ids]
        out += chart(series, width=width, height=height, x_label="s",
                     y_label=f"{name} {SIGNALS[name][1]}", markup=markup)
    return out


def picture(history: History, plan: MonitorPlan, path: Path) -> None:
    """The whole run of the chosen signals, one axis per unit (matplotlib)."""
    from tkcli.render.plot import series_picture

    series = []
    for (name, node), q in sorted(history.series.items()):
        ts = [t for t, _ in q]
        vs = [v for _, v in q]
        series.append((f"node {node} {name}", SIGNALS[name][1], ts, vs))
    sim = " (SIMULATED)" if plan.simulated else ""
    series_picture(f"monitor {plan.bus}{sim}, {plan.rate:g} Hz", series, path)
