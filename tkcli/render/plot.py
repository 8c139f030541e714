"""Pictures of samples (PNG or SVG) through matplotlib, which is optional: the ``plot``
extra (``pip install "tkcli[plot]"``). Only the object-oriented API with the Agg renderer
is used, so nothing opens a window and no display is needed.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tkcli.errors import UsageError

if TYPE_CHECKING:
    from tkcli.ops.tune import TuneResult

FORMATS = (".png", ".svg")
INSTALL = 'pip install "tkcli[plot]"'
COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")


def check_plot_file(path: Path) -> None:
    """Before the bus: a .png or .svg in a directory that exists, and matplotlib there
    (UsageError, exit 2, nothing sent)."""
    if path.suffix.lower() not in FORMATS:
        raise UsageError(f"--plot {path}: unknown picture format {path.suffix or '(none)'!r};"
                         " allowed: .png, .svg")
    if not path.parent.is_dir():
        raise UsageError(f"--plot {path}: the directory {path.parent} does not exist")
    if path.exists() and not path.is_file():
        raise UsageError(f"--plot {path}: not a regular file")
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise UsageError("--plot needs matplotlib, which is not installed",
                         hint=f"{INSTALL} (or pip install matplotlib); the terminal "
                              "chart and --csv need nothing more") from None


def _figure(rows: int) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(9, 3.2 * rows), dpi=100, layout="constrained")


def save(fig: Any, path: Path) -> None:
    """Write atomically (a half-written picture never replaces a good one)."""
    import io

    from tkcli.files import write_atomic

    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lower().lstrip("."))
    write_atomic(path, buf.getvalue())


def tune_picture(result: TuneResult, path: Path) -> None:
    """Position (measured, θ_ref, predicted) and torque over time, one colour per gain set."""
    from tkcli.ops.step_response import unit_step

    plan = result.plan
    fig = _figure(2)
    ax, axt = fig.subplots(2, 1, sharex=True)
    peaks: list[float] = []
    sats: list[tuple[float, str]] = []
    # several gain sets start where the previous one left the joint: compare displacements
    relative = len(result.runs) > 1
    for k, run in enumerate(result.runs):
        if not run.samples:
            continue
        c = COLOURS[k % len(COLOURS)]
        t = [s.t for s in run.samples]
        base = run.start if relative and run.start is not None else 0.0
        label = f"{run.gains.name}: kp {run.gains.kp:g}, kd {run.gains.kd:g}"
        ax.plot(t, [s.position - base for s in run.samples], color=c, lw=1.6, label=label)
        ax.plot(t, [s.theta_ref - base for s in run.samples], color=c, lw=0.8, ls=":",
                drawstyle="steps-post")
        p = run.prediction
        if run.start is not None and p.omega_n > 0:
            y = unit_step(p.omega_n, p.zeta)
            step_t = [s.t for s in run.samples if s.phase == "step"]
            ax.plot(step_t, [run.start - base + plan.step * y(x) for x in step_t], color=c,
                    lw=1.0, ls="--", alpha=0.7,
                    label="predicted" + (" (approximate)" if p.approximate else ""))
        torques = [s.torque for s in run.samples]
        axt.plot(t, torques, color=c, lw=1.2, label=label)
        peaks.append(max(abs(x) for x in torques))
        sats.append((run.gains.tau_sat, c))
    top = max(peaks, default=1.0) * 1.15 or 1.0
    for sat, c in sats:
        if sat <= top * 1.5:  # τ_sat only where it is in the picture's range
            axt.axhline(sat, color=c, lw=0.7, ls="--", alpha=0.6)
            axt.axhline(-sat, color=c, lw=0.7, ls="--", alpha=0.6)
            top = max(top, sat * 1.1)
    axt.set_ylim(-top, top)
    ident = plan.ident
    sim = " (SIMULATED)" if plan.simulated else ""
    ax.set_title(f"node {plan.node_id} {ident.model_name or ''} serial {ident.serial}{sim}: "
                 f"step {plan.step:+g} rad, {plan.rate:g} Hz")
    ax.set_ylabel("displacement from the start (rad)" if relative else "position (rad)")
    axt.set_ylabel("torque (Nm; dashed: ±τ_sat)" if any(
        sat <= top for sat, _ in sats) else "torque (Nm)")
    axt.set_xlabel("time since the step (s)")
    for a in (ax, axt):
        a.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    if len(result.runs) == 1 and result.runs[0].metrics is not None:
        ax.text(0.99, 0.55, _metrics_text(result.runs[0]), transform=ax.transAxes,
                ha="right", va="center", fontsize="small", family="monospace",
                bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.8})
    save(fig, path)


def _metrics_text(run: Any) -> str:
    m, p = run.metrics, run.prediction

    def ms(v: float | None) -> str:
        return "-" if v is None else f"{v * 1000:.1f} ms"

    return "\n".join([
        "             measured  predicted",
        f"rise       {ms(m.rise_time_s):>9}  {ms(p.rise_time_s):>9}",
        f"overshoot  {m.overshoot * 100:>7.1f} %  {p.overshoot * 100:>7.1f} %",
        f"settling   {ms(m.settling_time_s):>9}  {ms(p.settling_time_s):>9}",
        f"peak τ     {m.peak_torque_nm:>6.2f} Nm  {p.peak_torque_nm:>6.2f} Nm",
    ])


def series_picture(title: str, series: Sequence[tuple[str, str, Sequence[float],
                                                       Sequence[float]]],
                   path: Path) -> None:
    """Signals over time, one axis per unit: (label, unit, times, values) each."""
    units = list(dict.fromkeys(u for _, u, _, _ in series))
    fig = _figure(max(1, len(units)))
    axes = fig.subplots(len(units), 1, sharex=True, squeeze=False)[:, 0]
    for k, (label, unit, ts, vs) in enumerate(series):
        a = axes[units.index(unit)]
        a.plot(ts, vs, color=COLOURS[k % len(COLOURS)], lw=1.2, label=label)
    for a, unit in zip(axes, units):
        a.set_ylabel(unit)
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize="small")
    axes[0].set_title(title)
    axes[-1].set_xlabel("time (s)")
    save(fig, path)
