"""tkcli tune: the bounded, measured, plotted impedance step response (the one motion)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import click

from tkcli.cli.runtime import dry_run_option, json_option, runtime, yes_option
from tkcli.cli.types import NODE, Finite
from tkcli.errors import TkError, UsageError

if TYPE_CHECKING:
    from tkcli.cli.runtime import Runtime
    from tkcli.ops.job import Event
    from tkcli.ops.tune import GainSpec, TuneResult


@click.command("tune", epilog="""\b
Examples:
  tkcli -i sim tune 3 --step 0.1 --enable-motion            # confirm, move, measure, chart
  tkcli -i sim tune 3 --step 0.1 --enable-motion --kp 35 --kd 2 --plot step.png
  tkcli -i sim tune 3 --step 0.1 --enable-motion --compare soft,default,stiff --yes
  tkcli -i sim tune 3 --step -0.05 --enable-motion --yes --json --csv step.csv
  tkcli -i sim tune 3 --step 0.1 --dry-run                  # every frame, nothing moves

\b
The joint MOVES: --enable-motion is required, a terminal asks first (off a terminal
--yes as well). Before anything is written: no fault, drive not enabled, the model
known, the step at most --max-step (default 0.25 rad) and the target within ±pi.
Then: NMT operational, impedance mode, theta_ref at the present angle, enable
(Shutdown, Switch On, Enable Operation), hold 50 ms, step, sample for --duration,
step back, sample again, disable; theta_ref, gains, mode and NMT state put back.
Every cycle sends theta_ref and the controlword and reads position, velocity and
torque. A fault, an EMCY, a missed sample deadline (3 periods), a bus error or
Ctrl-C ends it with a quick stop, then disable. If the bus is lost the drive's
own fieldbus timeout (no command for 500 ms) is the backstop.
Exit 8 when a fault ended the step, 4 a missed deadline, 130 Ctrl-C.""")
@click.argument("node", type=NODE)
@click.option("--step", "step", type=Finite(-math.pi, math.pi, unit="rad"), required=True,
              metavar="RAD", help="Step of theta_ref, rad (sign = direction).")
@click.option("--enable-motion", is_flag=True,
              help="Allow tune to enable the drive and move the joint (required).")
@click.option("--max-step", type=Finite(0, math.pi, unit="rad", low_open=True),
              default=0.25, show_default=True, metavar="RAD",
              help="The largest --step accepted.")
@click.option("--duration", type=Finite(0.05, 10, unit="s"), default=1.0, show_default=True,
              metavar="S", help="Seconds sampled after the step, and after the step back.")
@click.option("--rate", type=Finite(10, 1000, unit="Hz"), default=500.0, show_default=True,
              metavar="HZ", help="Sample (and command) cycles per second.")
@click.option("--kp", type=Finite(0, 500, unit="Nm/rad"), metavar="NM_PER_RAD",
              help="Trial stiffness (put back afterwards unless --keep).")
@click.option("--kd", type=Finite(0, 50, unit="Nm·s/rad"), metavar="NMS_PER_RAD",
              help="Trial damping (put back afterwards unless --keep).")
@click.option("--tau-sat", type=Finite(0, 500, unit="Nm"), metavar="NM",
              help="Trial torque saturation, up to the rated torque.")
@click.option("--profile", metavar="NAME|FILE",
              help="Trial gains from a profile (soft, default, stiff, or a file).")
@click.option("--compare", metavar="A,B,...",
              help="Run each gain profile in turn and show them side by side.")
@click.option("--keep", is_flag=True,
              help="Keep the trial gains in RAM afterwards (not saved).")
@click.option("--plot", "plot_file", type=click.Path(dir_okay=False, path_type=Path),
              metavar="FILE", help='Write a PNG or SVG picture (pip install "tkcli[plot]").')
@click.option("--csv", "csv_file", type=click.Path(dir_okay=False, path_type=Path),
              metavar="FILE", help="Write every sample to a CSV file.")
@dry_run_option
@yes_option
@json_option
def tune(node: int, step: float, enable_motion: bool, max_step: float, duration: float,
         rate: float, kp: float | None, kd: float | None, tau_sat: float | None,
         profile: str | None, compare: str | None, keep: bool, plot_file: Path | None,
         csv_file: Path | None, dry_run: bool, yes: bool) -> None:
    """Step a joint's impedance reference and measure the response.

    Rise time, overshoot, settling time, steady-state error, peak torque and whether
    tau_sat was reached, beside the natural frequency and damping ratio the gains
    predict from the actuator model's inertia and friction.
    """
    import threading

    from tkcli.cli.streams import ctrl_c_stops
    from tkcli.ops import tune as job
    from tkcli.render import tune as render

    rt = runtime()
    try:
        job.check_request(step, max_step, duration, rate)
        specs = _specs(rt, kp, kd, tau_sat, profile, compare)
        if keep and not specs:
            raise UsageError("--keep keeps trial gains: give --kp, --kd, --tau-sat or "
                             "--profile")
    except TkError as exc:
        raise click.UsageError(exc.message) from None
    if not enable_motion and not dry_run:
        raise click.UsageError("tune enables the drive and moves the joint: pass "
                               "--enable-motion to allow it (or --dry-run to see the plan)")
    if csv_file is not None:
        _check_output(csv_file, "--csv")
    if plot_file is not None:
        from tkcli.render.plot import check_plot_file

        check_plot_file(plot_file)
    rt.gate(True, yes, dry_run)
    with rt.link() as link:
        plan = job.plan(link, node, step, specs=specs, max_step=max_step, duration=duration,
                        rate=rate, keep=keep)
        if dry_run:
            rt.show_plan("tune", plan)
            return
        rt.confirm(render.question(plan), yes)
        ctx = rt.job_context()
        ctx.stop = threading.Event()
        tell = ctx.events

        def events(event: Event) -> None:
            if event.kind == "motion":  # the drive's power: said even off a terminal
                click.echo(event.text, err=True)
            else:
                tell(event)

        ctx.events = events
        with ctrl_c_stops(ctx.stop):
            result = job.run(link, plan, ctx)
    file_error = _files(result, plot_file, csv_file)
    rt.finish(result, render)
    if file_error is not None:
        raise file_error


def _check_output(path: Path, option: str) -> None:
    if not path.parent.is_dir():
        raise UsageError(f"{option} {path}: the directory {path.parent} does not exist")
    if path.exists() and not path.is_file():
        raise UsageError(f"{option} {path}: not a regular file")


def _specs(rt: Runtime, kp: float | None, kd: float | None, tau_sat: float | None,
           profile: str | None, compare: str | None) -> list[GainSpec]:
    from tkcli.ops.profiles import load_gain_profile
    from tkcli.ops.tune import GainSpec

    model = rt.model
    options = {k: v for k, v in (("kp", kp), ("kd", kd), ("tau_sat", tau_sat)) if v is not None}
    if compare is not None:
        if options or profile:
            raise UsageError("--compare runs its own gain sets: it does not combine with "
                             "--kp, --kd, --tau-sat or --profile")
        names = [n.strip() for n in compare.split(",") if n.strip()]
        if not names:
            raise UsageError("--compare needs profile names or files, e.g. soft,default,stiff")
        specs = []
        for name in names:
            prof = load_gain_profile(name, model)
            specs.append(GainSpec(prof.name, {k: v for k, v in prof.values.items()
                                             if k in ("kp", "kd", "tau_sat")}))
        return specs
    if profile is None and not options:
        return []
    values: dict[str, float] = {}
    name = "trial"
    if profile is not None:
        prof = load_gain_profile(profile, model)
        values.update({k: v for k, v in prof.values.items() if k in ("kp", "kd", "tau_sat")})
        name = prof.name if not options else f"{prof.name}+options"
    values.update(options)
    return [GainSpec(name, values)]


def _files(result: TuneResult, plot_file: Path | None, csv_file: Path | None) \
        -> UsageError | None:
    """The picture and the CSV, written even when the motion ended early (its samples are
    what a diagnosis needs)."""
    from tkcli.files import replace_file
    from tkcli.render import tune as render
    from tkcli.render.plot import tune_picture

    try:
        if csv_file is not None:
            replace_file(csv_file, render.csv_text(result))
        if plot_file is not None:
            tune_picture(result, plot_file)
    except OSError as exc:
        return UsageError(f"cannot write {exc.filename or 'the output file'}: "
                          f"{exc.strerror or exc}")
    return None
