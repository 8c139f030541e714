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
    from tkcli.ops.tune import TuneResult


@click.command("tune", epilog="""\b
Examples:
  tkcli -i sim tune 3 --step 0.1 --enable-motion            # confirm, move, measure, chart
  tkcli -i sim tune 3 --step 0.1 --enable-motion --kp 35 --kd 2 --plot step.png
  tkcli -i sim tune 3 --step 0.1 --enable-motion --compare soft,default,stiff --yes
  tkcli -i sim tune 3 --step -0.05 --enable-motion --yes --json --csv step.csv
  tkcli -i sim tune 3 --step 0.1 --dry-run                  # every frame, nothing moves
  tkcli -i sim tune 3 --recover                             # after a killed tune

\b
The joint MOVES: --enable-motion is required, a terminal asks first (off a terminal
--yes as well). Before anything is written: no fault, drive not enabled, the model
known, the step at most --max-step (default 0.25 rad) and the target within ±pi.
Then: NMT operational, impedance mode, theta_ref at the present angle, enable
(Shutdown, Switch On, Enable Operation), hold 50 ms, step, sample for --duration,
step back, sample again, disable; theta_ref, gains, mode and NMT state put back.
Every cycle sends theta_ref (and the controlword, which feeds the drive's watchdog,
at least every 50 ms) and samples position, velocity and torque (SYNC + TPDO where
the node's TPDOs carry them, else SDO). A fault, an EMCY, a missed sample deadline
(3 periods), a bus error or Ctrl-C ends it with a quick stop, then disable. If the
bus is lost the drive's own fieldbus timeout (no command for 500 ms) is the backstop.
A journal of what to put back is kept while tune runs: if tune is killed, the next
tune of that actuator refuses to start until `tkcli tune NODE --recover` has put
its configuration back.
Exit 8 when a fault ended the step, 4 a missed deadline, 3 the bus lost (the drive
not confirmed disabled), 9 an unfinished earlier tune (run --recover), 130 Ctrl-C.""")
@click.argument("node", type=NODE)
@click.option("--step", "step", type=Finite(-math.pi, math.pi, unit="rad"),
              metavar="RAD", help="Step of theta_ref, rad (sign = direction); required.")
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
@click.option("--recover", is_flag=True,
              help="Put back what an unfinished tune of NODE (killed, bus lost) recorded "
                   "before it moved the joint; disable the drive if it is still enabled.")
@dry_run_option
@yes_option
@json_option
def tune(node: int, step: float | None, enable_motion: bool, max_step: float, duration: float,
         rate: float, kp: float | None, kd: float | None, tau_sat: float | None,
         profile: str | None, compare: str | None, keep: bool, plot_file: Path | None,
         csv_file: Path | None, recover: bool, dry_run: bool, yes: bool) -> None:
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
    if recover:
        _recover(node, dry_run, yes, step, kp, kd, tau_sat, profile, compare, plot_file,
                 csv_file)
        return
    if step is None:
        raise click.UsageError("--step RAD is required (e.g. --step 0.1)")
    try:
        job.check_request(step, max_step, duration, rate)
        names = [n.strip() for n in compare.split(",") if n.strip()] if compare else []
        if compare is not None and not names:
            raise UsageError("--compare needs profile names or files, e.g. "
                             "soft,default,stiff")
        specs = job.gain_specs(rt.model, {"kp": kp, "kd": kd, "tau_sat": tau_sat}, profile,
                               names)
        if keep and not specs:
            raise UsageError("--keep keeps trial gains: give --kp, --kd, --tau-sat or "
                             "--profile")
    except TkError as exc:
        raise click.UsageError(exc.message) from None
    if not enable_motion and not rt.dry(dry_run):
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
                        rate=rate, keep=keep, journal_dir=_journal_dir())
        if rt.dry(dry_run):
            rt.show_plan("tune", plan)
            return
        with link.meter.paused():  # a person's time is no bus time
            rt.confirm(render.question(plan), yes)
        ctx = rt.job_context()
        ctx.stop = ctx.stop or threading.Event()  # Ctrl-C during planning: stopped
        with ctrl_c_stops(ctx.stop):
            result = job.run(link, plan, ctx)
    file_error = _files(result, plot_file, csv_file)
    rt.finish(result, render)
    if file_error is not None:
        raise file_error


def _journal_dir() -> Path:
    import os

    from tkcli import paths

    return paths.tune_dir(os.environ)


def _recover(node: int, dry_run: bool, yes: bool, *others: object) -> None:
    """tune NODE --recover: the journal of an unfinished tune, put back."""
    from tkcli.ops import tune_journal as job
    from tkcli.render import tune_recover as render

    if any(o is not None for o in others):
        raise click.UsageError("--recover takes no step, gains, --compare, --plot or --csv")
    rt = runtime()
    rt.gate(True, yes, dry_run)
    with rt.link() as link:
        plan = job.plan_recover(link, node, _journal_dir())
        rt.execute(link, "tune-recover", plan, job.run_recover, render, dry_run=dry_run,
                   yes=yes, question=f"put back node {node}'s configuration from the "
                                     "unfinished tune's journal?")


def _check_output(path: Path, option: str) -> None:
    if not path.parent.is_dir():
        raise UsageError(f"{option} {path}: the directory {path.parent} does not exist")
    if path.exists() and not path.is_file():
        raise UsageError(f"{option} {path}: not a regular file")


def _files(result: TuneResult, plot_file: Path | None, csv_file: Path | None) \
        -> UsageError | None:
    """The picture and the CSV, written even when the motion ended early (its samples are
    what a diagnosis needs)."""
    from tkcli.files import write_atomic
    from tkcli.render import tune as render
    from tkcli.render.plot import tune_picture

    try:
        if csv_file is not None:
            write_atomic(csv_file, render.csv_text(result))
        if plot_file is not None:
            tune_picture(result, plot_file)
    except OSError as exc:
        return UsageError(f"cannot write {exc.filename or 'the output file'}: "
                          f"{exc.strerror or exc}")
    return None
