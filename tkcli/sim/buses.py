"""Several buses in one bench (DESIGN §8): each named bus its own wire and bitrate.

The state file holds every actuator with the name of its bus (``ActuatorState.bus``) and
the list of buses (``BenchState.buses``; empty: the one bus ``default``, as every state
file before named buses). A running :class:`~tkcli.sim.bench.Bench` simulates one bus: it
is given :func:`view` of the bench, a BenchState that shares the actuators of that bus
(so what the bench changes lands in the whole bench, which is what is saved).

Channels: the in-process medium of a bus is named ``BASE`` for the default bus and
``BASE/NAME`` for a named bus (``BASE`` is ``-c`` or a name unique to the process), so
each bus's virtual taps are ``sim_channel(channel_of(BASE, NAME), rate)``.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from tkcli.device.model import DeviceModel
from tkcli.errors import TkError, UsageError
from tkcli.sim.state import (
    BUS_NAME,
    DEFAULT_BUS,
    ActuatorState,
    BenchState,
    SimBus,
    new_actuator,
)

if TYPE_CHECKING:
    from tkcli.clock import Clock
    from tkcli.sim.actuator import SimActuator
    from tkcli.sim.bench import Bench


def names(bench: BenchState) -> list[str]:
    """The bench's buses, in the order of ``sim init``."""
    return [b.name for b in bench.buses] or [DEFAULT_BUS]


def bitrate_of(bench: BenchState, name: str) -> int:
    for b in bench.buses:
        if b.name == name:
            return b.bitrate
    return bench.bitrate


def view(bench: BenchState, name: str) -> BenchState:
    """The bench of one bus: its bitrate, the shared clock, and its actuators (the same
    objects, so a change made through the view is a change of ``bench``)."""
    return BenchState(bitrate=bitrate_of(bench, name), clock=bench.clock,
                      clock_offset=bench.clock_offset, sim_time=bench.sim_time,
                      wire=bench.wire,
                      actuators=[a for a in bench.actuators if a.bus == name])


def channel_of(base: str, name: str) -> str:
    """The in-process channel of bus ``name`` of the bench opened on channel ``base``."""
    return base if name == DEFAULT_BUS else f"{base}/{name}"


def pick(bench: BenchState, wanted: str | None) -> str:
    """The bus a single-bus command (``-i sim [--bus NAME]``) runs on: the one named, or
    the only one; several buses and no name is a usage error naming them."""
    have = names(bench)
    if wanted is None:
        if len(have) == 1:
            return have[0]
        raise UsageError(f"the sim bench has several buses ({', '.join(have)}): name one "
                         "with --bus NAME", hint="e.g. -i sim --bus " + have[0])
    return check(bench, [wanted])[0]


def check(bench: BenchState, wanted: list[str]) -> list[str]:
    """``wanted`` (``all`` = every bus), each a bus of the bench (UsageError otherwise)."""
    have = names(bench)
    if wanted == ["all"]:
        return have
    unknown = [w for w in wanted if w not in have]
    if unknown:
        raise UsageError(f"the sim bench has no bus {', '.join(map(repr, unknown))}; its "
                         f"buses: {', '.join(have)}")
    return list(dict.fromkeys(wanted))


def sub(bench: BenchState, wanted: list[str] | None) -> BenchState:
    """The bench restricted to the buses ``wanted`` (None: all), sharing the actuators:
    what ``sim set/inject/power-cycle --bus`` select from."""
    if wanted is None:
        return bench
    chosen = set(check(bench, wanted))
    out = view(bench, DEFAULT_BUS)
    out.actuators = [a for a in bench.actuators if a.bus in chosen]
    return out


def settle_time(bench: BenchState, views: list[BenchState]) -> None:
    """The whole bench's clock after its buses ran (each bench advanced its own view)."""
    if views:
        bench.sim_time = max(v.sim_time for v in views)


# -- sim init --bus NAME:SPEC[@RATE] ---------------------------------------------------------


@dataclass(frozen=True)
class BusPlan:
    """One ``--bus`` of ``sim init``: NAME, node IDs or a factory batch, bitrate."""

    name: str
    nodes: tuple[int, ...] = ()
    factory: int | None = None
    bitrate: int | None = None


_SPEC = re.compile(r"^(?P<name>[^:@]+):(?P<spec>[^@]+)(?:@(?P<rate>.+))?$")
SYNTAX = "NAME:NODES[@RATE] or NAME:factory=N[@RATE] (e.g. arm:1-6, hand:1-3@500k)"


def parse_plan(text: str, model: DeviceModel) -> BusPlan:
    """``arm:1-6``, ``hand:1-3@500k``, ``hand:factory=4@1M``; UsageError naming the part."""
    from tkcli.device.nodes import parse_nodes

    m = _SPEC.match(text.strip())
    if m is None:
        raise UsageError(f"--bus {text!r}: expected {SYNTAX}")
    name, spec, rate_text = m["name"].strip(), m["spec"].strip(), m["rate"]
    if not BUS_NAME.match(name) or name == "all":
        raise UsageError(f"--bus {text!r}: {name!r} is not a bus name (a letter, then "
                         "letters, digits, - or _; at most 32; not 'all')")
    rate = None
    if rate_text is not None:
        index = model.baud_index(rate_text.strip())
        rate = model.baud_table[index]
    if spec.lower().startswith("factory="):
        try:
            n = int(spec.split("=", 1)[1])
        except ValueError:
            n = 0
        if not 1 <= n <= 127:
            raise UsageError(f"--bus {text!r}: factory=N needs N from 1 to 127")
        return BusPlan(name, factory=n, bitrate=rate)
    try:
        ids = parse_nodes(spec, allow_all=False)
    except TkError as exc:
        raise UsageError(f"--bus {text!r}: {exc.message}; expected {SYNTAX}") from None
    if ids is None:
        raise UsageError(f"--bus {text!r}: give the node IDs (1-6), not all")
    return BusPlan(name, nodes=tuple(ids), bitrate=rate)


def merge_buses(model: DeviceModel, parts: list[tuple[BusPlan, BenchState]]) -> BenchState:
    """One bench of the benches built per bus: actuators renumbered so every one has its
    own uid and serial, each wired to its bus; the first bus's bitrate is the bench's."""
    seen: set[str] = set()
    for plan, _ in parts:
        if plan.name in seen:
            raise UsageError(f"--bus {plan.name}: the bus is given twice; give each bus once")
        seen.add(plan.name)
    first = parts[0][1]
    bench = BenchState(bitrate=first.bitrate, clock=first.clock, sim_time=first.sim_time,
                       buses=[SimBus(p.name, b.bitrate) for p, b in parts])
    for plan, part in parts:
        for a in part.actuators:
            bench.actuators.append(_renumbered(model, a, len(bench.actuators), plan.name))
    return bench


def _renumbered(model: DeviceModel, a: ActuatorState, uid: int, bus: str) -> ActuatorState:
    new = new_actuator(model, uid, a.node_id, a.baud, kind=a.kind)
    new.lss, new.plugged, new.bus = a.lss, a.plugged, bus
    return new


# -- sim serve: every bus of the bench at once ----------------------------------------------


class _AllLocks:
    """Every bus's bench lock, taken in one order (what the server holds to merge)."""

    def __init__(self, benches: list[Bench]) -> None:
        self._benches = benches

    def __enter__(self) -> None:
        for b in self._benches:
            b.lock.acquire()

    def __exit__(self, *exc: object) -> None:
        for b in reversed(self._benches):
            b.lock.release()


class BusBenches:
    """A running bench per bus of ``state``, with the face of one Bench that ``sim serve``
    uses (``state`` is the whole bench; ``lock``, ``catch_up``, ``replace``, ...). Bus
    NAME's medium is ``channel_of(name, NAME)``."""

    def __init__(self, state: BenchState, model: DeviceModel, *, name: str, clock: Clock,
                 sim_time: Callable[[], float]) -> None:
        from tkcli.sim.bench import Bench

        self.state = state
        self.name = name
        self.benches = {n: Bench(view(state, n), model, name=channel_of(name, n),
                                 clock=clock, sim_time=sim_time) for n in names(state)}
        self.lock = _AllLocks(list(self.benches.values()))

    @property
    def actuators(self) -> list[SimActuator]:
        return [a for b in self.benches.values() for a in b.actuators]

    def start(self) -> None:
        for b in self.benches.values():
            b.start()

    def stop(self) -> None:
        for b in self.benches.values():
            b.stop()
        settle_time(self.state, [b.state for b in self.benches.values()])

    def catch_up(self) -> None:
        for b in self.benches.values():
            b.catch_up()
        settle_time(self.state, [b.state for b in self.benches.values()])

    def replace(self, state: BenchState) -> None:
        """Run ``state`` instead; a bus it no longer has goes quiet (a bus it adds is
        served after a restart of ``sim serve``)."""
        self.state = state
        for n, b in self.benches.items():
            b.replace(view(state, n))
