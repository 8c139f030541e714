"""tkcli sim: manage the virtual actuators through their state file (no -i needed)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import TYPE_CHECKING

import click

from tkcli.cli.cmd_sim_serve import sim_serve, tk_bitrate
from tkcli.cli.complete import complete_faults
from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NODE, NODES, RATE, Finite, Group, NodeList, NodesType
from tkcli.errors import TkError
from tkcli.sim.knobs import help_text as knob_help

if TYPE_CHECKING:
    from tkcli.device.model import Fault
    from tkcli.sim.control import Setting
    from tkcli.sim.state import BenchState

@click.group(cls=Group, epilog="""\b
Examples:
  tkcli sim init                      # 6 actuators at IDs 1-6, 1 Mbit/s
  tkcli sim init --factory 4          # a factory batch: 4 actuators all at ID 1
  tkcli sim set 3 winding_temp=91
  tkcli sim inject 3 over-current
  tkcli sim power-cycle 3
  tkcli sim status""")
def sim() -> None:
    """Manage the virtual actuators used with -i sim.

    These commands work on the sim state file directly (--sim-state or TKCLI_SIM_STATE;
    default under $XDG_STATE_HOME/tkcli), so a script of many tkcli calls sees one
    consistent set of actuators.
    """


sim.add_command(sim_serve)


@contextlib.contextmanager
def _bench(write: bool = True) -> Iterator[BenchState]:
    """The bench of the state file, caught up to now, under the file's lock."""
    from tkcli.sim import store
    from tkcli.sim.control import catch_up

    rt = runtime()
    path = rt.sim_state_path
    with store.locked(path):
        bench = store.load(path, rt.model)
        catch_up(rt.model, bench)
        yield bench
        if write:
            store.save(path, bench)


def _settings(ctx: click.Context, param: click.Parameter,
              value: tuple[str, ...]) -> list[Setting]:
    from tkcli.sim.control import parse_setting

    try:
        return [parse_setting(runtime().model, item) for item in value]
    except TkError as exc:
        raise click.BadParameter(exc.message, ctx, param) from None


def _fault(ctx: click.Context, param: click.Parameter, value: str) -> Fault:
    try:
        return runtime().model.fault_by_name(value)
    except TkError as exc:
        raise click.BadParameter(exc.message, ctx, param) from None


@sim.command("init", epilog="""\b
Examples:
  tkcli sim init --nodes 1-63
  tkcli sim init --bitrate 500k
  tkcli sim init --factory 8
  tkcli sim init --generic 20 --duplicate 3
  tkcli sim init --nodes 1-63 --wire instant""")
@click.option("--nodes", type=NodesType(allow_all=False), default="1-6", show_default=True,
              metavar="NODES", help="Node IDs of the simulated actuators.")
@click.option("--bitrate", type=RATE, default="1M", show_default=True, metavar="RATE",
              callback=tk_bitrate, help="Bitrate of the bench: 250k, 500k or 1M.")
@click.option("--factory", type=click.IntRange(1, 127), metavar="N",
              help="A factory batch: N actuators all at node ID 1 (instead of --nodes).")
@click.option("--generic", type=NODE, multiple=True, metavar="ID",
              help="Add a generic CiA 301 device (not a TK actuator) at ID.")
@click.option("--duplicate", type=NODE, multiple=True, metavar="ID",
              help="Add a second actuator at an ID that is already used.")
@click.option("--clock", type=click.Choice(["session", "wall"]), default="session",
              show_default=True,
              help="session: simulated time runs only while a tool talks to the bench "
                   "(deterministic scripts); wall: it follows the wall clock.")
@click.option("--wire", type=click.Choice(["timed", "instant"]), default="timed",
              show_default=True,
              help="timed: every frame takes its bit time on the simulated bus, frames "
                   "arbitrate and collide as on a real bus; instant: no bus time (fast "
                   "tests).")
@json_option
def sim_init(nodes: NodeList, bitrate: int, factory: int | None, generic: tuple[int, ...],
             duplicate: tuple[int, ...], clock: str, wire: str) -> None:
    """Start a fresh bench (replaces the state file)."""
    from tkcli.render import sim as render_sim
    from tkcli.sim import store
    from tkcli.sim.control import init_bench, now

    rt = runtime()
    bench = init_bench(rt.model, nodes.as_list() or [], bitrate, factory, list(generic),
                       list(duplicate), clock)
    bench.wire = wire
    path = rt.sim_state_path
    with store.locked(path):
        store.save(path, bench)
    t = now(bench)
    rt.report(render_sim.bench_document("init", rt.model, path, bench, t),
              lambda out: render_sim.init_human(path, bench, out))


@sim.command("status", epilog="""\b
Examples:
  tkcli sim status
  tkcli sim status --json""")
@json_option
def sim_status() -> None:
    """Show every simulated device, hidden state and switches included.

    Read-only: the state file is not rewritten. The knobs column lists what `tkcli sim
    set` changed from a fresh actuator's state, spelled as `sim set` takes it.
    """
    from tkcli.render import sim as render_sim

    rt = runtime()
    path = rt.sim_state_path
    with _bench(write=False) as bench:
        t = bench.sim_time
    rt.report(render_sim.bench_document("status", rt.model, path, bench, t),
              lambda out: render_sim.status_human(rt.model, path, bench, t, out))


SET_HELP = f"""Change hidden state: temperatures, supply, fault causes, bus behaviour, switches.

NODES (3, 1-6, 1,3,5-7 or all) selects by active node ID: every actuator at that ID.
All values are checked first; when one is wrong nothing changes. A cause set here
(winding_temp=91, supply_voltage=30, overcurrent=true, encoder_ok=false, position=4)
latches its fault at once, as the drive would.

{knob_help()}
"""


@sim.command("set", help=SET_HELP, epilog="""\b
Examples:
  tkcli sim set 3 winding_temp=91
  tkcli sim set 2 enabled=true
  tkcli sim set 4 latency_ms=5 mute=on-reset
  tkcli sim set 3 refuse_next_save=true      # the next save aborts 0x06060000
  tkcli sim set all supply_voltage=30""")
@click.argument("nodes", type=NODES)
@click.argument("settings", nargs=-1, required=True, metavar="KEY=VALUE...",
                callback=_settings)
@json_option
def sim_set(nodes: NodeList, settings: list[Setting]) -> None:
    from tkcli.render import sim as render_sim
    from tkcli.sim.control import apply_settings, select

    rt = runtime()
    with _bench() as bench:
        targets = select(bench, nodes.as_list())
        apply_settings(rt.model, targets, settings, bench.sim_time)
    path = rt.sim_state_path
    rt.report(render_sim.set_document(path, targets, settings),
              lambda out: render_sim.set_human(targets, settings, out))


@sim.command("inject", epilog="""\b
Examples:
  tkcli sim inject 3 over-temperature
  tkcli sim inject 1-6 0x5000
  tkcli sim inject 3 encoder --after 0.5     # latches 0.5 s later, while a tool runs""")
@click.argument("nodes", type=NODES)
@click.argument("fault", callback=_fault, shell_complete=complete_faults)
@click.option("--after", type=Finite(0, 3600, unit="s"), default=0.0, metavar="S",
              help="Latch the fault S seconds of simulated time from now (so a running "
                   "tool sees the EMCY).")
@json_option
def sim_inject(nodes: NodeList, fault: Fault, after: float) -> None:
    """Latch a fault: over-temperature, over-voltage, under-voltage, over-current,
    encoder, fieldbus-timeout, position-limit, or a code like 0x1000."""
    from tkcli.render import sim as render_sim
    from tkcli.sim.control import inject, select

    rt = runtime()
    with _bench() as bench:
        targets = select(bench, nodes.as_list())
        inject(rt.model, bench, targets, fault, after)
    rt.report(render_sim.inject_document(rt.sim_state_path, targets, fault, after),
              lambda out: render_sim.inject_human(targets, fault, after, out))


@sim.command("power-cycle", epilog="""\b
Example:
  tkcli sim power-cycle 3""")
@click.argument("nodes", type=NODES)
@json_option
def sim_power_cycle(nodes: NodeList) -> None:
    """Switch actuators off and on: RAM reloads from EEPROM, saved node ID/bitrate apply."""
    from tkcli.render import sim as render_sim
    from tkcli.sim.control import power_cycle, select

    rt = runtime()
    with _bench() as bench:
        moves = power_cycle(rt.model, bench, select(bench, nodes.as_list()))
    rt.report(render_sim.power_cycle_document(rt.sim_state_path, moves),
              lambda out: render_sim.power_cycle_human(moves, out))


@sim.command("reset", epilog="""\b
Example:
  tkcli sim reset""")
@json_option
def sim_reset() -> None:
    """Back to the default bench: 6 actuators at IDs 1-6, 1 Mbit/s, factory settings."""
    from tkcli.render import sim as render_sim
    from tkcli.sim import store
    from tkcli.sim.control import default_bench, now

    rt = runtime()
    path = rt.sim_state_path
    bench = default_bench(rt.model)
    with store.locked(path):
        store.save(path, bench)
    t = now(bench)
    rt.report(render_sim.bench_document("reset", rt.model, path, bench, t),
              lambda out: render_sim.reset_human(path, bench, out))


@sim.command("advance", epilog="""\b
Example:
  tkcli sim advance 300     # five minutes pass: windings cool""")
@click.argument("seconds", type=Finite(0, 86400 * 365, unit="s"))
@json_option
def sim_advance(seconds: float) -> None:
    """Move the simulated clock forward (physics, cooling, timeouts) without waiting."""
    from tkcli.render import sim as render_sim
    from tkcli.sim.control import advance

    rt = runtime()
    with _bench() as bench:
        advance(rt.model, bench, seconds)
    rt.report(render_sim.advance_document(rt.sim_state_path, seconds, bench.sim_time),
              lambda out: render_sim.advance_human(seconds, out))
