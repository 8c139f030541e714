"""What ``tkcli sim`` does to a bench: init, set, inject, power-cycle, advance the clock."""

from __future__ import annotations

import math
from dataclasses import dataclass

from tkcli.device.model import DeviceModel, Fault
from tkcli.device.nodes import format_nodes
from tkcli.errors import UsageError
from tkcli.sim import causes, drive
from tkcli.sim.actuator import power_cycle_state
from tkcli.sim.bench import wall_time
from tkcli.sim.knobs import FALSE_WORDS, KNOBS, SAVED, TRUE_WORDS
from tkcli.sim.state import (
    FACTORY_NODE_ID,
    UNCONFIGURED,
    ActuatorState,
    BenchState,
    new_actuator,
    new_bench,
)

DEFAULT_NODES = list(range(1, 7))
DEFAULT_BITRATE = 1_000_000

Setting = tuple[str, float | bool | str]  # a validated `key=value` of `sim set`


def init_bench(model: DeviceModel, nodes: list[int], bitrate: int, factory: int | None,
               generic: list[int], duplicate: list[int], clock: str = "session", *,
               factory_id: int | None = FACTORY_NODE_ID, unplugged: bool = False,
               lss: bool = False) -> BenchState:
    """A fresh bench. A factory batch (``factory`` actuators) sits at ``factory_id``, or
    is unconfigured (None: node ID 0xFF, reachable by LSS only), plugged in or not.
    ``generic`` IDs of 0xFF are unconfigured devices of another vendor (LSS only)."""
    fid = UNCONFIGURED if factory_id is None else factory_id
    ids = [fid] * factory if factory else list(nodes)
    configured = [g for g in generic if g != UNCONFIGURED]
    check_init([i for i in ids if i != UNCONFIGURED], configured, duplicate)
    bench = new_bench(model, ids, bitrate, configured)
    baud = next(i for i, r in model.baud_table.items() if r == bitrate)
    for nid in duplicate:
        bench.actuators.append(new_actuator(model, len(bench.actuators), nid, baud))
    for _ in (g for g in generic if g == UNCONFIGURED):
        bench.actuators.append(new_actuator(model, len(bench.actuators), UNCONFIGURED, baud,
                                            kind="generic"))
    for a in bench.actuators:
        a.lss = lss
        if factory and a.kind == "tk" and a.uid < factory:
            a.plugged = not unplugged
    bench.clock = clock
    bench.sim_time = wall_time() if clock == "wall" else 0.0
    return bench


def check_init(ids: list[int], generic: list[int], duplicate: list[int]) -> None:
    """A generic device needs a free ID; a duplicate an ID the bench has (UsageError)."""
    taken = sorted(set(ids) & set(generic))
    if taken:
        raise UsageError(f"--generic {', '.join(map(str, taken))}: the ID is already an "
                         "actuator's; give a free ID (a second device at a used ID is "
                         "--duplicate)")
    if len(set(generic)) != len(generic):
        raise UsageError("--generic names one ID twice; give each generic device its own ID")
    missing = sorted(set(duplicate) - set(ids))
    if missing:
        raise UsageError(f"--duplicate {', '.join(map(str, missing))}: no actuator of the "
                         f"bench has that ID; allowed: {format_nodes(sorted(set(ids)))}")


def default_bench(model: DeviceModel) -> BenchState:
    """What ``sim reset`` brings back: 6 actuators at IDs 1-6, 1 Mbit/s, factory settings."""
    return init_bench(model, DEFAULT_NODES, DEFAULT_BITRATE, None, [], [])


def select(bench: BenchState, nodes: list[int] | None,
           serials: list[int] | None = None) -> list[ActuatorState]:
    """Actuators by active node ID (None = all) or, given ``serials``, by serial number;
    an ID or serial nobody has is an error."""
    if serials:
        return by_serial(bench, serials)
    if nodes is None:
        return list(bench.actuators)
    chosen = [a for a in bench.actuators if a.node_id in nodes]
    missing = sorted(set(nodes) - {a.node_id for a in chosen})
    if missing:
        have = sorted({a.node_id for a in bench.actuators})
        raise UsageError(f"no simulated actuator at node ID {', '.join(map(str, missing))}; "
                         f"the bench has {', '.join(map(str, have)) or 'none'}")
    return chosen


def by_serial(bench: BenchState, serials: list[int]) -> list[ActuatorState]:
    chosen = [a for a in bench.actuators if a.serial in serials]
    missing = [s for s in serials if s not in {a.serial for a in chosen}]
    if missing:
        have = ", ".join(str(a.serial) for a in bench.actuators) or "none"
        raise UsageError(f"no simulated actuator has serial {', '.join(map(str, missing))}; "
                         f"the bench has {have}")
    return chosen


@dataclass(frozen=True)
class Plug:
    """An actuator connected to or disconnected from the bench's cable."""

    serial: int
    node_id: int  # its active node ID (0xFF: unconfigured)
    changed: bool  # False: it already was (un)plugged


def plug(model: DeviceModel, bench: BenchState, serial: int | None) -> Plug:
    """Connect ``serial`` (None: the next unplugged actuator, in bench order): it powers up,
    RAM from EEPROM, as a real actuator does when its cable goes in."""
    if serial is None:
        waiting = [a for a in bench.actuators if not a.plugged]
        if not waiting:
            raise UsageError("every simulated actuator is plugged in already",
                             hint="`tkcli sim init --factory N --unplugged` starts a bench "
                                  "of unplugged actuators")
        a = waiting[0]
    else:
        a = by_serial(bench, [serial])[0]
        if a.plugged:
            return Plug(a.serial, a.node_id, False)
    a.plugged = True
    power_cycle_state(a, model)
    a.last_command = bench.sim_time
    drive.latch_causes(a, model)
    return Plug(a.serial, a.node_id, True)


def unplug(bench: BenchState, serial: int) -> Plug:
    a = by_serial(bench, [serial])[0]
    changed = a.plugged
    a.plugged = False
    return Plug(a.serial, a.node_id, changed)


def _bool(key: str, text: str, words: tuple[str, ...]) -> bool | str:
    t = text.strip().lower()
    if t in words:
        return t
    if t in TRUE_WORDS:
        return True
    if t in FALSE_WORDS:
        return False
    allowed = ", ".join(("true", "false", *words))
    raise UsageError(f"{key}={text!r}: allowed: {allowed}")


def _float(key: str, text: str, lo: float, hi: float) -> float:
    try:
        v = float(text)
    except ValueError:
        raise UsageError(f"{key}={text!r} is not a number; allowed: {lo:g} to {hi:g}") from None
    if not math.isfinite(v):
        raise UsageError(f"{key}={text} is not a finite number; allowed: {lo:g} to {hi:g}")
    if not lo <= v <= hi:
        raise UsageError(f"{key}={text} is out of range; allowed: {lo:g} to {hi:g}")
    return v


def parse_setting(model: DeviceModel, item: str) -> Setting:
    """One ``key=value`` of ``sim set``, validated (UsageError naming what is allowed)."""
    key, sep, text = item.partition("=")
    key = key.strip().lower().replace("-", "_")
    if not sep:
        raise UsageError(f"{item!r} is not key=value")
    knob = KNOBS.get(key)
    if knob is not None:
        if knob.kind == "float":
            return key, _float(key, text, knob.lo, knob.hi)
        if knob.kind == "choice":
            word = text.strip().lower()
            if word not in knob.words:
                raise UsageError(f"{key}={text!r}: allowed: {', '.join(knob.words)}")
            return key, word
        return key, _bool(key, text, knob.words)
    if key in SAVED:
        value = model.parse_value(model.param(key), text)
        if not isinstance(value, (int, float)):
            raise UsageError(f"{key}={text!r} is not a number")
        return key, float(value)
    known = ", ".join(sorted([*KNOBS, *SAVED]))
    raise UsageError(f"unknown sim key {key!r}; known: {known}")


def apply_settings(model: DeviceModel, targets: list[ActuatorState],
                   settings: list[Setting], now: float) -> None:
    """Apply validated settings; a fault whose cause they create latches at once."""
    explicit = {key for key, _ in settings}
    for a in targets:
        for key, value in settings:
            if key == "enabled":
                if value and a.drive_state != "fault":
                    drive.enable_drive(a)
                    a.last_command = now
                    # a controller that enables a drive keeps commanding it
                    a.controller = a.controller or "controller" not in explicit
                elif not value:
                    drive.disable_drive(a)
                    a.controller = False
            elif key == "controller":
                a.controller = bool(value)
                a.last_command = now  # its last command was just now
            elif key in KNOBS:
                setattr(a, key, value)
            else:
                number = float(value)
                a.ram[key] = number
                a.eeprom[key] = number
                if key == "node_id":
                    a.node_id = int(number)
                if key == "baud":
                    a.baud = int(number)
        drive.latch_causes(a, model)


def inject(model: DeviceModel, bench: BenchState, targets: list[ActuatorState], fault: Fault,
           after: float = 0.0, latch_only: bool = False) -> None:
    """Set the physical cause of ``fault``, which latches it (tkcli.sim.causes), now or
    ``after`` seconds of simulated time from now; ``latch_only``: the bare code."""
    cause = not latch_only and causes.has_cause(fault.code)
    for a in targets:
        if after > 0:
            a.pending_faults.append([bench.sim_time + after, fault.code, int(cause)])
            continue
        if cause:
            causes.set_cause(a, model, fault.code)
        drive.latch(a, model, fault.code)


@dataclass(frozen=True)
class Move:
    """A power-cycled actuator: its node ID before and after (a saved new ID applies)."""

    serial: int
    before: int
    after: int


def power_cycle(model: DeviceModel, bench: BenchState, targets: list[ActuatorState]) \
        -> list[Move]:
    moves = []
    for a in targets:
        before = a.node_id
        power_cycle_state(a, model)
        a.last_command = bench.sim_time
        drive.latch_causes(a, model)  # a cause that remains is found again at power-on
        moves.append(Move(a.serial, before, a.node_id))
    return moves


def now(bench: BenchState) -> float:
    """Simulated time now, outside a running bench."""
    return wall_time() + bench.clock_offset if bench.clock == "wall" else bench.sim_time


def catch_up(model: DeviceModel, bench: BenchState, until: float | None = None) -> None:
    """Let simulated time pass up to ``until`` (default: now): cooling, timeouts, faults."""
    t1 = now(bench) if until is None else until
    # a session clock starts at 0.0, which is a real time (not "unset" as on a wall clock)
    t0 = bench.sim_time if bench.sim_time or bench.clock == "session" else t1
    for a in bench.actuators:
        drive.advance(a, model, t0, t1)
    bench.sim_time = t1


def advance(model: DeviceModel, bench: BenchState, seconds: float) -> None:
    catch_up(model, bench)
    if bench.clock == "wall":
        bench.clock_offset += seconds
    catch_up(model, bench, bench.sim_time + seconds)
