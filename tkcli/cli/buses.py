"""``--bus`` (env ``TKCLI_BUS``): which named bus(es) a command works on (DESIGN §4, §15).

A name is a bus of the buses file (``$XDG_CONFIG_HOME/tkcli/buses.yaml``), or with ``-i
sim`` a bus of the sim bench (``sim init --bus NAME:...``). Like ``--json`` it works before
or after the command name: :func:`add_bus_option` gives every command the option.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import TYPE_CHECKING

import click

from tkcli.errors import TkError, UsageError

if TYPE_CHECKING:
    from tkcli.buses import NamedBus
    from tkcli.cli.runtime import Runtime
    from tkcli.link import BusConfig, Link
    from tkcli.ops.robot import Robot

BUS_HELP = ("Named bus(es) of the buses file ($XDG_CONFIG_HOME/tkcli/buses.yaml) or, with "
            "-i sim, of the sim bench: NAME, a,b or all (several run in parallel). "
            "[env: TKCLI_BUS]")


def set_bus(ctx: click.Context, param: click.Parameter, value: str | None) -> None:
    from tkcli.cli.runtime import Runtime

    if value:
        ctx.ensure_object(Runtime).bus = value


def add_bus_option(cmd: click.Command) -> None:
    """``--bus`` after the command name as well (a command with its own --bus keeps it)."""
    if isinstance(cmd, click.Group) or any("--bus" in getattr(p, "opts", ())
                                           for p in cmd.params):
        return
    cmd.params.append(click.Option(["--bus", "bus_"], metavar="NAME[,NAME]|all",
                                   expose_value=False, callback=set_bus, help=BUS_HELP))


def selection(rt: Runtime) -> list[str] | None:
    """The bus names --bus gives (``["all"]`` for all), or None without --bus."""
    if rt.bus is None:
        return None
    from tkcli.buses import parse_selection

    return parse_selection(rt.bus)


def several(rt: Runtime) -> bool:
    names = selection(rt)
    return names is not None and (len(names) > 1 or names == ["all"])


def refuse_several(rt: Runtime, command: str) -> None:
    """A command that works on one bus only (set-node-id, set-baud, monitor, ...)."""
    if several(rt):
        raise UsageError(f"{command} works on one bus at a time and --bus {rt.bus} names "
                         "several; give one bus (--bus NAME)")


def refuse_in_batch(rt: Runtime) -> None:
    """A batch holds one bus open for all its lines: --bus is not for a batch (yet)."""
    if rt.shared is not None:
        raise UsageError(f"--bus {rt.bus} in a batch: a batch runs every line on the one "
                         "bus it holds open; run the batch with -i/-c/-b instead")


def named(rt: Runtime, names: list[str]) -> list[NamedBus]:
    """The buses ``names`` stand for: with -i sim the sim bench's (``all``: every bus
    the bench has), else the buses file's (UsageError for an unknown one)."""
    from tkcli import buses

    if rt.interface == "sim":
        if names == [buses.ALL]:
            names = _sim_bus_names(rt)
        return [buses.sim_bus(n, rt.channel, rt.bitrate) for n in names]
    from tkcli.ops import buses_file

    known = buses_file.load_default(rt.model)
    if known is None:
        raise UsageError(f"--bus {rt.bus}: there is no buses file "
                         f"({buses_file.default_path()})",
                         hint="write one (README 'Several buses'), or with -i sim --bus "
                              "names a bus of the sim bench")
    if names == [buses.ALL]:
        names = list(known.buses)
    out = [known.get(n) for n in names]
    return [b if rt.bitrate is None else _with_bitrate(b, rt.bitrate) for b in out]


def _with_bitrate(b: NamedBus, bitrate: int) -> NamedBus:
    import dataclasses

    return dataclasses.replace(b, bitrate=bitrate)


def _sim_bus_names(rt: Runtime) -> list[str]:
    from tkcli.sim import buses as sim_buses
    from tkcli.sim import store

    with store.locked(rt.sim_state_path):
        return sim_buses.names(store.load(rt.sim_state_path, rt.model))


def single(rt: Runtime) -> NamedBus:
    """The one bus --bus names, for a command that works on one bus."""
    from tkcli import buses

    names = selection(rt) or []
    if len(names) != 1 or names == [buses.ALL]:
        ctx = click.get_current_context(silent=True)
        command = ctx.command_path if ctx is not None else "this command"
        raise UsageError(f"{command} works on one bus at a time and --bus {rt.bus} names "
                         "several; give one bus (--bus NAME)")
    (bus,) = named(rt, names)
    return bus


def single_config(rt: Runtime, bitrate: int | None) -> BusConfig:
    """The BusConfig of the one bus --bus names (``bitrate`` over the bus's own)."""
    bus = single(rt)
    return bus.config(rt.timeout) if bitrate is None else \
        _with_bitrate(bus, bitrate).config(rt.timeout)


@contextlib.contextmanager
def open_single(rt: Runtime, config: BusConfig, listen_only: bool) -> Iterator[Link]:
    """The one bus --bus names, opened at ``config``'s bitrate (-b, -b auto's, a reopen)."""
    from tkcli import buses

    bus = single(rt)
    if config.bitrate is not None and bus.bitrate != config.bitrate:
        bus = _with_bitrate(bus, config.bitrate)
    with buses.open_bus(bus, rt.model, timeout=rt.timeout, sim_state=rt.sim_state_path,
                        listen_only=listen_only) as link:
        yield link


def of_robot(rt: Runtime, robot: Robot) -> list[NamedBus]:
    """A robot file's buses as this command reaches them: with -i sim (or a bus of
    ``interface: sim``) the sim bench's buses of the same names, on -c's channel (so a test's
    recorder hears them); otherwise the file's interface, channel and bitrate."""
    from tkcli import buses

    out = []
    for name, spec in robot.buses.items():
        bus = buses.from_spec(spec)
        if rt.interface == "sim" or bus.simulated:
            bus = buses.sim_bus(name, rt.channel, spec.bitrate)
        out.append(bus)
    return out


@contextlib.contextmanager
def open_many(rt: Runtime, named_buses: list[NamedBus]) \
        -> Iterator[dict[str, Link | TkError]]:
    """Every bus open at once (by name: its Link, or the error that kept it closed), each
    Link's stop event Ctrl-C's; progress is erased when the block ends."""
    from tkcli import buses
    from tkcli.cli import interrupt
    from tkcli.link import Link as LinkType

    interrupt.begin()
    try:
        with buses.open_buses(named_buses, rt.model, timeout=rt.timeout,
                              sim_state=rt.sim_state_path) as links:
            for link in links.values():
                if isinstance(link, LinkType):
                    link.stop = interrupt.stop_event()
            yield links
    finally:
        rt.quiet()
