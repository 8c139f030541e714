"""tkcli sim: manage the virtual actuators through their state file (no -i needed)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import click

from tkcli.cli.cmd_sim_serve import sim_serve, tk_bitrate
from tkcli.cli.complete import complete_faults
from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NODE, NODES, RATE, Finite, Group, NodeList, NodesType
from tkcli.errors import TkError, UsageError
from tkcli.sim.knobs import help_text as knob_help

if TYPE_CHECKING:
    from click.shell_completion import CompletionItem

    from tkcli.device.model import Fault
    from tkcli.sim.control import Setting
    from tkcli.sim.state import ActuatorState, BenchState

@click.group(cls=Group, epilog="""\b
Examples:
  tkcli sim init                      # 6 actuators at IDs 1-6, 1 Mbit/s
  tkcli sim init --factory 4          # a factory batch: 4 actuators all at ID 1
  tkcli sim init --factory 6 --unplugged
  tkcli sim plug --next               # connect the next one
  tkcli sim set 3 winding_temp=91
  tkcli sim set --serial 24110005 mute=true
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


def runtime_begin() -> None:
    """The state file is about to change: Ctrl-C no longer ends the process at once."""
    from tkcli.cli import interrupt

    interrupt.begin()


@contextlib.contextmanager
def _bench(write: bool = True) -> Iterator[BenchState]:
    """The bench of the state file, caught up to now, under the file's lock."""
    from tkcli.sim import store
    from tkcli.sim.control import catch_up

    rt = runtime()
    path = rt.sim_state_path
    runtime_begin()
    with store.locked(path):
        bench = store.load(path, rt.model)
        catch_up(rt.model, bench)
        yield bench
        if write:  # an explicit change (a heated winding, advanced time): always written
            store.save(path, bench)


def _settings(ctx: click.Context, param: click.Parameter,
              value: tuple[str, ...]) -> list[Setting]:
    from tkcli.sim.control import parse_setting

    try:
        return [parse_setting(runtime().model, item) for item in value]
    except TkError as exc:
        raise click.BadParameter(exc.message, ctx, param) from None


def serial_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("--serial", "serials", type=click.IntRange(0, 0xFFFFFFFF),
                        multiple=True, metavar="S",
                        help="Select by serial number (0x1018:4) instead of NODES; "
                             "repeat for several.")(f)


def _split(ctx: click.Context, args: tuple[str, ...], serials: tuple[int, ...],
           what: str) -> tuple[NodeList | None, list[str]]:
    """NODES then the rest, or with --serial only the rest (NODES is left out)."""
    if serials:
        return None, list(args)
    if not args:
        raise click.UsageError(f"give NODES (3, 1-6, all) or --serial S, then {what}", ctx)
    return NODES.convert(args[0], None, ctx), list(args[1:])


def _targets(bench: BenchState, nodes: NodeList | None,
             serials: tuple[int, ...]) -> list[ActuatorState]:
    """By NODES or --serial, on the buses --bus names; with several buses NODES needs
    --bus (node 3 is on each of them)."""
    from tkcli.cli.buses import selection
    from tkcli.sim import buses
    from tkcli.sim.control import select

    wanted = selection(runtime())
    if wanted is None and nodes is not None and len(buses.names(bench)) > 1:
        raise UsageError(f"the sim bench has several buses ({', '.join(buses.names(bench))})"
                         ": say which with --bus NAME (several: a,b or all), or select by "
                         "--serial")
    return select(buses.sub(bench, wanted), nodes.as_list() if nodes is not None else None,
                  list(serials))


def sim_bus_option(f: Callable[..., Any]) -> Callable[..., Any]:
    from tkcli.cli.buses import set_bus

    return click.option("--bus", "bus_", metavar="NAME[,NAME]|all", expose_value=False,
                        callback=set_bus,
                        help="On a bench of several buses (sim init --bus): the bus(es) "
                             "whose actuators NODES selects.")(f)


def _complete_inject(ctx: click.Context, param: click.Parameter, incomplete: str) \
        -> list[CompletionItem]:
    """FAULT once NODES is typed (or --serial given): NODES itself is not completed."""
    if not ctx.params.get("args") and not ctx.params.get("serials"):
        return []
    return complete_faults(ctx, param, incomplete)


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
  tkcli sim init --factory 6 --unplugged      # then `sim plug --next`, one by one
  tkcli sim init --factory 63 --lss           # unconfigured, reachable by LSS only
  tkcli sim init --generic 20 --duplicate 3
  tkcli sim init --nodes 1-63 --wire instant
  tkcli sim init --bus arm:1-6 --bus hand:1-3@500k   # two buses: -i sim --bus hand
  tkcli sim init --bus arm:factory=6 --bus hand:factory=3""")
@click.option("--nodes", type=NodesType(allow_all=False), default="1-6", show_default=True,
              metavar="NODES", help="Node IDs of the simulated actuators.")
@click.option("--bitrate", type=RATE, default="1M", show_default=True, metavar="RATE",
              callback=tk_bitrate, help="Bitrate of the bench: 250k, 500k or 1M.")
@click.option("--factory", type=click.IntRange(1, 127), metavar="N",
              help="A factory batch: N actuators all at one node ID (instead of --nodes).")
@click.option("--factory-id", "factory_id", metavar="ID|unconfigured",
              help="Where the factory batch arrives: a node ID (default 1), or "
                   "'unconfigured' (node ID 0xFF, LSS only; the default with --lss).")
@click.option("--unplugged", is_flag=True,
              help="The factory batch starts unplugged: `sim plug` connects each.")
@click.option("--lss", is_flag=True,
              help="Give every device a CiA 305 LSS slave (without it they ignore LSS, "
                   "as the shipped EDS says).")
@click.option("--generic", "generic", multiple=True, metavar="ID|unconfigured",
              help="Add a generic CiA 301 device (not a TK actuator) at ID; "
                   "'unconfigured' (with --lss): one without a node ID.")
@click.option("--duplicate", type=NODE, multiple=True, metavar="ID",
              help="Add a second actuator at an ID an actuator of the bench already has.")
@click.option("--clock", type=click.Choice(["session", "wall"]), default="session",
              show_default=True,
              help="session: simulated time runs only while a tool talks to the bench "
                   "(deterministic scripts); wall: it follows the wall clock.")
@click.option("--wire", type=click.Choice(["timed", "instant"]), default="timed",
              show_default=True,
              help="timed: every frame takes its bit time on the simulated bus, frames "
                   "arbitrate and collide as on a real bus; instant: no bus time (fast "
                   "tests).")
@click.option("--bus", "bus_specs", multiple=True, metavar="NAME:NODES[@RATE]",
              help="A named bus of its own (channel and bitrate): NAME:NODES[@RATE] or "
                   "NAME:factory=N[@RATE] (default RATE: --bitrate); repeat for several. "
                   "--generic and --duplicate go on the first bus.")
@json_option
def sim_init(nodes: NodeList, bitrate: int, factory: int | None, factory_id: str | None,
             unplugged: bool, lss: bool, generic: tuple[str, ...], duplicate: tuple[int, ...],
             clock: str, wire: str, bus_specs: tuple[str, ...]) -> None:
    """Start a fresh bench (replaces the state file).

    With --bus the bench has several buses, each its own wire and bitrate: a command
    reaches one with -i sim --bus NAME (or several with --bus a,b / all)."""
    from tkcli.render import sim as render_sim
    from tkcli.sim import store
    from tkcli.sim.control import init_bench, now

    ctx = click.get_current_context()
    rt = runtime()
    batch = factory or (1 if any(":factory=" in b.lower() for b in bus_specs) else None)
    fid = _factory_id(ctx, batch, factory_id, unplugged, lss)
    generics = [_generic(ctx, g, lss) for g in generic]
    try:
        if bus_specs:
            bench = _init_buses(ctx, bus_specs, bitrate, factory, generics, list(duplicate),
                                clock, fid, unplugged, lss)
        else:
            bench = init_bench(rt.model, nodes.as_list() or [], bitrate, factory, generics,
                               list(duplicate), clock, factory_id=fid, unplugged=unplugged,
                               lss=lss)
    except TkError as exc:  # IDs that do not fit together: bad input
        raise click.UsageError(exc.message, click.get_current_context()) from None
    bench.wire = wire
    path = rt.sim_state_path
    runtime_begin()
    with store.locked(path):
        store.save(path, bench)
    t = now(bench)
    rt.report(render_sim.bench_document("init", rt.model, path, bench, t),
              lambda out: render_sim.init_human(path, bench, out))


def _init_buses(ctx: click.Context, specs: tuple[str, ...], bitrate: int,
                factory: int | None, generics: list[int], duplicate: list[int], clock: str,
                fid: int | None, unplugged: bool, lss: bool) -> BenchState:
    """A bench of several named buses (``sim init --bus NAME:SPEC[@RATE]``)."""
    from click.core import ParameterSource

    from tkcli.sim.buses import merge_buses, parse_plan
    from tkcli.sim.control import init_bench

    for flag, given in (("--nodes", ctx.get_parameter_source("nodes")
                         not in (ParameterSource.DEFAULT, None)),
                        ("--factory", factory is not None)):
        if given:
            raise click.UsageError(f"{flag} and --bus: give each bus its nodes "
                                   "(--bus NAME:NODES or NAME:factory=N)", ctx)
    model = runtime().model
    plans = [parse_plan(text, model) for text in specs]
    parts = []
    for i, p in enumerate(plans):
        parts.append((p, init_bench(model, list(p.nodes), p.bitrate or bitrate, p.factory,
                                    generics if i == 0 else [],
                                    duplicate if i == 0 else [], clock,
                                    factory_id=fid, unplugged=unplugged, lss=lss)))
    return merge_buses(model, parts)


def _factory_id(ctx: click.Context, factory: int | None, text: str | None, unplugged: bool,
                lss: bool) -> int | None:
    """The factory batch's node ID; None: unconfigured (LSS only)."""
    from tkcli.sim.state import FACTORY_NODE_ID

    if factory is None:
        for flag, given in (("--factory-id", text is not None), ("--unplugged", unplugged)):
            if given:
                raise click.UsageError(f"{flag} describes a factory batch: add --factory N",
                                       ctx)
        return FACTORY_NODE_ID
    if text is None:
        return None if lss else FACTORY_NODE_ID
    if text.strip().lower() == "unconfigured":
        if not lss:
            raise click.UsageError("--factory-id unconfigured needs --lss: an actuator "
                                   "without a node ID is reachable by LSS only", ctx)
        return None
    try:
        return NODE.convert(text, None, ctx)
    except click.BadParameter as exc:
        raise click.UsageError(f"--factory-id: {exc.message}; or 'unconfigured'", ctx) \
            from None


def _generic(ctx: click.Context, text: str, lss: bool) -> int:
    from tkcli.sim.state import UNCONFIGURED

    if text.strip().lower() == "unconfigured":
        if not lss:
            raise click.UsageError("--generic unconfigured needs --lss", ctx)
        return UNCONFIGURED
    try:
        return NODE.convert(text, None, ctx)
    except click.BadParameter as exc:
        raise click.UsageError(f"--generic: {exc.message}; or 'unconfigured'", ctx) from None


@sim.command("status", epilog="""\b
Examples:
  tkcli sim status
  tkcli sim status --serial 24110005
  tkcli sim status --json""")
@serial_option
@sim_bus_option
@json_option
def sim_status(serials: tuple[int, ...]) -> None:
    """Show every simulated device, hidden state and switches included.

    Read-only: the state file is not rewritten. The knobs column lists what `tkcli sim
    set` changed from a fresh actuator's state, spelled as `sim set` takes it.
    """
    from tkcli.render import sim as render_sim

    rt = runtime()
    path = rt.sim_state_path
    with _bench(write=False) as bench:
        t = bench.sim_time
        if serials or runtime().bus:
            bench.actuators = _targets(bench, None, serials)
    rt.report(render_sim.bench_document("status", rt.model, path, bench, t),
              lambda out: render_sim.status_human(rt.model, path, bench, t, out))


SET_HELP = f"""Change hidden state: temperatures, supply, fault causes, bus behaviour, switches.

NODES (3, 1-6, 1,3,5-7 or all) selects by active node ID: every actuator at that ID;
--serial S (instead of NODES) selects one actuator, configured or not.
All values are checked first; when one is wrong nothing changes. A cause set here
(winding_temp=91, supply_voltage=30, overcurrent=true, encoder_ok=false, position=4)
latches its fault at once, as the drive would.

The fieldbus watchdog (0x5000) runs while a drive is enabled, in every NMT state: a
controlword write or a received RPDO is a command and feeds it; SDO parameter writes,
SYNC and heartbeats are not. `enabled=true` stands for a controller that enabled the drive
and keeps commanding it (controller=true); `enabled=true controller=false` is one that
went away: 500 ms later the drive latches 0x5000.

{knob_help()}
"""


@sim.command("set", help=SET_HELP, epilog="""\b
Examples:
  tkcli sim set 3 winding_temp=91
  tkcli sim set 2 enabled=true
  tkcli sim set 4 latency_ms=5 mute=on-reset
  tkcli sim set 3 refuse_next_save=true      # the next save aborts 0x06060000
  tkcli sim set all supply_voltage=30
  tkcli sim set --serial 24110005 latency_ms=2""")
@click.argument("args", nargs=-1, required=True, metavar="NODES KEY=VALUE...")
@serial_option
@sim_bus_option
@json_option
def sim_set(args: tuple[str, ...], serials: tuple[int, ...]) -> None:
    from tkcli.render import sim as render_sim
    from tkcli.sim.control import apply_settings

    ctx = click.get_current_context()
    nodes, rest = _split(ctx, args, serials, "KEY=VALUE...")
    if not rest:
        raise click.UsageError("give at least one KEY=VALUE", ctx)
    settings = _settings(ctx, ctx.command.params[0], tuple(rest))
    rt = runtime()
    with _bench() as bench:
        targets = _targets(bench, nodes, serials)
        apply_settings(rt.model, targets, settings, bench.sim_time)
    path = rt.sim_state_path
    rt.report(render_sim.set_document(path, targets, settings),
              lambda out: render_sim.set_human(targets, settings, out))


@sim.command("inject", epilog="""\b
Examples:
  tkcli sim inject 3 over-temperature        # the winding at 90 °C: cool down to clear
  tkcli sim inject 1-6 0x5000
  tkcli sim inject 3 encoder --after 0.5     # latches 0.5 s later, while a tool runs
  tkcli sim inject 3 over-current --latch-only   # the bare code: a fault reset clears it
  tkcli sim inject --serial 24110005 over-current

\b
What each fault sets, and what removes it again (so that `faults --clear` works):
  over-temperature  winding_temp=90     cools below 85 °C (tkcli sim advance 60)
  over-voltage      supply_voltage=62   tkcli sim set N supply_voltage=48
  under-voltage     supply_voltage=30   tkcli sim set N supply_voltage=48
  over-current      overcurrent=true    tkcli sim set N overcurrent=false
  encoder           encoder_ok=lost     tkcli sim power-cycle N
  position-limit    position=3.242      tkcli sim set N position=0
  fieldbus-timeout  (no lasting cause)  the next command or a fault reset
  a code like 0x7777, or --latch-only: the bare code, which a fault reset clears""")
@click.argument("args", nargs=-1, required=True, metavar="NODES FAULT",
                shell_complete=_complete_inject)
@serial_option
@click.option("--after", type=Finite(0, 3600, unit="s"), default=0.0, metavar="S",
              help="Latch the fault S seconds of simulated time from now (so a running "
                   "tool sees the EMCY).")
@click.option("--latch-only", is_flag=True,
              help="Latch the bare fault code without setting its physical cause.")
@sim_bus_option
@json_option
def sim_inject(args: tuple[str, ...], serials: tuple[int, ...], after: float,
               latch_only: bool) -> None:
    """Latch a fault by setting its physical cause: over-temperature, over-voltage,
    under-voltage, over-current, encoder, fieldbus-timeout, position-limit, or a TK
    fault code 0x0001-0xFFFF."""
    from tkcli.render import sim as render_sim
    from tkcli.sim.control import inject

    ctx = click.get_current_context()
    nodes, rest = _split(ctx, args, serials, "FAULT")
    if len(rest) != 1:
        raise click.UsageError("give one FAULT (a name like over-current, or a code)", ctx)
    fault = _fault(ctx, ctx.command.params[0], rest[0])
    rt = runtime()
    with _bench() as bench:
        targets = _targets(bench, nodes, serials)
        inject(rt.model, bench, targets, fault, after, latch_only)
    rt.report(render_sim.inject_document(rt.model, rt.sim_state_path, targets, fault, after,
                                         latch_only),
              lambda out: render_sim.inject_human(rt.model, targets, fault, after,
                                                  latch_only, out))


@sim.command("power-cycle", epilog="""\b
Examples:
  tkcli sim power-cycle 3
  tkcli sim power-cycle --serial 24110005""")
@click.argument("nodes", type=NODES, required=False)
@serial_option
@sim_bus_option
@json_option
def sim_power_cycle(nodes: NodeList | None, serials: tuple[int, ...]) -> None:
    """Switch actuators off and on: RAM reloads from EEPROM, saved node ID/bitrate apply."""
    from tkcli.render import sim as render_sim
    from tkcli.sim.control import power_cycle

    ctx = click.get_current_context()
    if (nodes is None) == (not serials):
        raise click.UsageError("give NODES (3, 1-6, all) or --serial S", ctx)
    rt = runtime()
    with _bench() as bench:
        moves = power_cycle(rt.model, bench, _targets(bench, nodes, serials))
    rt.report(render_sim.power_cycle_document(rt.sim_state_path, moves),
              lambda out: render_sim.power_cycle_human(moves, out))


@sim.command("plug", epilog="""\b
Examples:
  tkcli sim init --factory 6 --unplugged
  tkcli sim plug --next            # connect the next unplugged actuator
  tkcli sim plug 24110005          # or one by serial
  tkcli sim plug --next --bus hand # the next one on bus hand""")
@click.argument("serial", type=click.IntRange(0, 0xFFFFFFFF), required=False)
@click.option("--next", "next_", is_flag=True,
              help="The next unplugged actuator, in the order of `sim status`.")
@sim_bus_option
@json_option
def sim_plug(serial: int | None, next_: bool) -> None:
    """Connect an actuator to the bench's cable: it powers up (RAM from EEPROM) and sends
    its boot-up, as a real one does when it is plugged in."""
    from tkcli.render import sim as render_sim
    from tkcli.sim.control import plug

    ctx = click.get_current_context()
    if (serial is None) == (not next_):
        raise click.UsageError("give a SERIAL or --next", ctx)
    from tkcli.cli.buses import selection
    from tkcli.sim.buses import sub

    rt = runtime()
    with _bench() as bench:
        done = plug(rt.model, sub(bench, selection(rt)), serial)
    rt.report(render_sim.plug_document("plug", rt.sim_state_path, done),
              lambda out: render_sim.plug_human("plug", done, out))


@sim.command("unplug", epilog="""\b
Example:
  tkcli sim unplug 24110005""")
@click.argument("serial", type=click.IntRange(0, 0xFFFFFFFF))
@json_option
def sim_unplug(serial: int) -> None:
    """Disconnect an actuator from the bench's cable (it keeps its EEPROM; RAM is lost)."""
    from tkcli.render import sim as render_sim
    from tkcli.sim.control import unplug

    rt = runtime()
    with _bench() as bench:
        done = unplug(bench, serial)
    rt.report(render_sim.plug_document("unplug", rt.sim_state_path, done),
              lambda out: render_sim.plug_human("unplug", done, out))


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
    runtime_begin()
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
