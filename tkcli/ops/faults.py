"""faults NODES: read and decode the active fault and the history of each TK actuator.

The active fault comes from the statusword (0x6041, which decides) and 0x2040 (the most
recent TK code); the history from 0x1003 where the device has it, newest first. Every code
is decoded against the fault table of the device model; a code the table does not know is
kept and shown as unknown with its hex value. ``faults --clear`` is
:mod:`tkcli.ops.fault_reset`, ``faults --watch`` :mod:`tkcli.ops.fault_watch`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.device import cia402
from tkcli.device.emcy import history_code
from tkcli.device.model import ActuatorModel, DeviceModel, ObjectRef, Param, Value
from tkcli.errors import (
    DeviceRefused,
    FaultActive,
    Interrupted,
    NoResponse,
    PartialFailure,
    TkError,
)
from tkcli.link import Link, sdo
from tkcli.link.link import decode
from tkcli.ops import identity, job
from tkcli.ops.identity import Identity
from tkcli.ops.read_guard import readable
from tkcli.ops.values import to_si
from tkcli.ops.write import Skip

# what is read of every TK node, in this order, before the history
READ_PARAMS = ("statusword", "last_fault", "error_code", "error_register", "winding_temp",
               "housing_temp", "supply_voltage", "position")
HISTORY_INDEX = 0x1003
HISTORY_MAX = 254  # 0x1003 sub-indices 1..254 (CiA 301)
NO_OBJECT = 0x06020000
READ_ONLY_TK = "TK objects are read only on TK actuators"

OVER_TEMPERATURE = 0x1000
VOLTAGE_FAULTS = (0x2000, 0x2001)
POSITION_LIMIT = 0x6000
FIELDBUS_TIMEOUT = 0x5000

HISTORY_COUNT = ObjectRef(HISTORY_INDEX, 0, "u8", "Number of errors", "rw", None)


def history_ref(sub: int) -> ObjectRef:
    return ObjectRef(HISTORY_INDEX, sub, "u32", f"Standard error field {sub}", "ro", None)


@dataclass(frozen=True)
class Live:
    """The measured values shown beside a fault: temperatures, supply, position."""

    winding_temp: float | None = None  # °C
    housing_temp: float | None = None  # °C
    supply_voltage: float | None = None  # V
    position: float | None = None  # rad


@dataclass(frozen=True)
class NodeFaults:
    """What one node says about its faults."""

    node_id: int
    serial: int | None = None
    model: str | None = None
    statusword: int | None = None
    last_fault: int | None = None  # 0x2040
    error_code: int | None = None  # 0x603F
    error_register: int | None = None  # 0x1001
    history: tuple[int, ...] | None = None  # TK codes, newest first; None: no 0x1003
    history_note: str | None = None
    live: Live = field(default_factory=Live)
    error: TkError | None = None  # the node could not be read at all
    # the TK fault 0x603F names: its standard CiA code mapped back through the fault
    # table, or the TK code itself (firmware in the TK form); None when not read
    error_code_tk: int | None = None

    @property
    def drive_state(self) -> str | None:
        return None if self.statusword is None else cia402.decode_state(self.statusword)

    @property
    def faulted(self) -> bool:
        return self.error is None and cia402.is_faulted(self.statusword, self.last_fault)

    @property
    def active_code(self) -> int:
        """The active TK fault; 0 = none. With the fault bit set and 0x2040 zero, 0x603F
        names it (or the code is the unknown 0x0000)."""
        if not self.faulted:
            return 0
        return self.last_fault or self.error_code_tk or 0

    @property
    def stale_code(self) -> int:
        """A code 0x2040 still shows although the statusword says no fault (firmware that
        keeps the most recent code after a reset); 0 if none."""
        if self.faulted or self.error is not None or not self.last_fault:
            return 0
        return self.last_fault


def _int(v: Value | TkError | None) -> int | None:
    return v if isinstance(v, int) else None


def _float(v: Value | TkError | None, digits: int = 3) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return round(float(v), digits)


def upload(p: Param | ObjectRef, critical: bool = False) -> sdo.Upload:
    """The request for one object, named in messages as ``statusword (0x6041)``."""
    where = p.object if isinstance(p, Param) else p.text
    return sdo.Upload(p.index, p.subindex, critical=critical, label=f"{p.name} ({where})")


def live_of(model: DeviceModel, got: dict[str, Value | TkError],
            am: ActuatorModel | None) -> Live:
    pos = got.get("position")
    position = None
    if isinstance(pos, int) and am is not None:
        position = _float(to_si(model.param("position"), pos, am))
    return Live(_float(got.get("winding_temp")), _float(got.get("housing_temp")),
                _float(got.get("supply_voltage")), position)


def read_program(model: DeviceModel, ident: Identity) -> sdo.Program[NodeFaults]:
    """One node's reads: state, codes, live values, then 0x1003 (count, entries)."""
    n = ident.node_id
    got: dict[str, Value | TkError] = {}
    silent: TkError | None = None
    for name in READ_PARAMS:
        p = model.param(name)
        if silent is not None:
            got[name] = silent
            continue
        raw = yield upload(p)
        if isinstance(raw, TkError):
            got[name] = raw
            if isinstance(raw, NoResponse):
                silent = raw  # the rest would time out the same way
            continue
        got[name] = decode(n, p, raw or b"")
    essential = [got["statusword"], got["last_fault"]]
    errors = [v for v in essential if isinstance(v, TkError)]
    if len(errors) == len(essential):
        return NodeFaults(n, ident.serial, ident.model_name, error=errors[0])
    history, note = yield from _history_program(model, n)
    error_code = _int(got["error_code"])
    return NodeFaults(
        n, ident.serial, ident.model_name, _int(got["statusword"]), _int(got["last_fault"]),
        error_code, _int(got["error_register"]), history, note,
        live_of(model, got, ident.model),
        error_code_tk=None if error_code is None else model.fault_of_code(error_code).code)


def _history_program(model: DeviceModel, n: int) \
        -> sdo.Program[tuple[tuple[int, ...] | None, str | None]]:
    raw = yield upload(HISTORY_COUNT)
    if isinstance(raw, DeviceRefused) and raw.details.get("abort_code") == NO_OBJECT:
        return None, "no history object (0x1003) on this device"
    count = raw if isinstance(raw, TkError) else decode(n, HISTORY_COUNT, raw or b"")
    if not isinstance(count, int):
        why = count.message if isinstance(count, TkError) else "not a number"
        return None, f"history not readable: {why}"
    entries: list[int] = []
    for sub in range(1, min(count, HISTORY_MAX) + 1):
        ref = history_ref(sub)
        got = yield upload(ref)
        value = got if isinstance(got, TkError) else decode(n, ref, got or b"")
        if not isinstance(value, int):
            why = value.message if isinstance(value, TkError) else "not a number"
            return tuple(entries), f"history incomplete: {why}"
        entries.append(history_code(value, model))
    return tuple(entries), None


def read_all(link: Link, targets: Sequence[Identity]) -> dict[int, NodeFaults]:
    """Every target read at once; Ctrl-C raises :class:`Interrupted` (nothing changed)."""
    model = link.model
    done = link.run({t.node_id: read_program(model, t) for t in targets})
    if done.interrupted:
        raise Interrupted("interrupted while reading; nothing was changed")
    out: dict[int, NodeFaults] = {}
    for t in targets:
        res = done.results[t.node_id]
        out[t.node_id] = res if isinstance(res, NodeFaults) else \
            NodeFaults(t.node_id, t.serial, t.model_name, error=res)
    return out


def read_step(node: int) -> job.Step:
    return job.reads_step(node, "0x6041, 0x2040, 0x603F, 0x1001, 0x2030, 0x2031, 0x2032, "
                                "0x6064, 0x1003:0 and 0x1003:1.. (the history)",
                          "fault state, newest history first")


def unread(ident: Identity) -> NodeFaults:
    return NodeFaults(ident.node_id, ident.serial, ident.model_name,
                      error=ident.error or NoResponse(f"node {ident.node_id} could not be "
                                                      "identified", node=ident.node_id))


# -- why a fault stays ---------------------------------------------------------------------


def fault_text(model: DeviceModel, code: int) -> str:
    """``0x3000 Over-current``; ``0x7777 unknown fault`` for a code outside the table."""
    f = model.fault(code)
    return f"{f.hex} {f.name}" if f.known else f"{f.hex} unknown fault"


def _lower_first(text: str) -> str:
    return text[:1].lower() + text[1:] if text else text


def reason(model: DeviceModel, code: int, live: Live) -> str:
    """Why a fault stays, with the live value where there is one, and the recovery."""
    f = model.fault(code)
    lim = model.limits
    recovery = _lower_first(f.recovery)
    if not f.known:
        return f"unknown fault {f.hex}: {recovery}"
    if code == OVER_TEMPERATURE and live.winding_temp is not None:
        limit = lim["over_temperature_c"]
        rel = ">" if live.winding_temp > limit else "<="
        return f"winding {live.winding_temp:.1f} °C {rel} {limit:g} °C: {recovery}"
    if code in VOLTAGE_FAULTS and live.supply_voltage is not None:
        v = live.supply_voltage
        if code == 0x2000:
            limit = lim["over_voltage_v"]
            rel = ">" if v > limit else "<="
        else:
            limit = lim["under_voltage_v"]
            rel = "<" if v < limit else ">="
        return f"supply {v:.1f} V {rel} {limit:g} V: {recovery}"
    if code == POSITION_LIMIT and live.position is not None:
        return f"position {live.position:.3f} rad beyond ±π rad: {recovery}"
    return f"{_lower_first(f.cause)}: {recovery}"


# -- the job ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class FaultsPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    targets: tuple[Identity, ...]
    unidentified: tuple[Identity, ...]
    skipped: tuple[Skip, ...]
    steps: tuple[job.Step, ...]


@dataclass(frozen=True)
class FaultsResult:
    plan: FaultsPlan
    nodes: tuple[NodeFaults, ...]

    def failure(self) -> TkError | None:
        return read_failure(self.plan.model, self.nodes)


def read_failure(model: DeviceModel, nodes: Sequence[NodeFaults]) -> TkError | None:
    """Exit 8 when a fault is active (the unread nodes named too); else 4/5/7 for the
    nodes that could not be read; None when every node was read and none is faulted."""
    faulted = [nf for nf in nodes if nf.faulted]
    failed = [nf for nf in nodes if nf.error is not None]
    unread_ids = ", ".join(str(nf.node_id) for nf in failed)
    if faulted:
        codes = ", ".join(f"node {nf.node_id} {fault_text(model, nf.active_code)}"
                          for nf in faulted)
        tail = f"; not read: {unread_ids}" if failed else ""
        ids = [nf.node_id for nf in faulted]
        return FaultActive(f"fault active: {codes}{tail}", node=ids[0], nodes=ids,
                           hint=f"`tkcli faults {','.join(map(str, ids))} --clear` once the "
                                "cause is gone")
    if not failed:
        return None
    errors = [nf.error for nf in failed if nf.error is not None]
    if len(nodes) == 1:
        return errors[0]
    text = "; ".join(f"node {nf.node_id}: {nf.error.message}" for nf in failed
                     if nf.error is not None)
    ids = [nf.node_id for nf in failed]
    if len(failed) == len(nodes) and len({type(e) for e in errors}) == 1:
        return type(errors[0])(f"no node could be read: {text}", node=ids[0], failed=ids,
                               hint=errors[0].hint)
    return PartialFailure(f"node(s) {unread_ids} could not be read: {text}; the others are "
                          "shown", node=ids[0], failed=ids,
                          hint="`tkcli scan` lists the nodes that answer")


def plan(link: Link, nodes: Sequence[int] | None) -> FaultsPlan:
    """Identity first; the reads of every TK actuator found or named."""
    selection = identity.select(link, nodes)
    ok = readable(selection, READ_ONLY_TK)
    steps = [*identity.identify_steps(nodes)]
    steps += [read_step(t.node_id) for t in ok.targets]
    return FaultsPlan(link.describe(), link.simulated, link.model, ok.targets,
                      ok.unidentified, ok.skipped, tuple(steps))


def run(link: Link, plan: FaultsPlan, ctx: job.JobContext) -> FaultsResult:
    every = read_all(link, plan.targets)
    for ident in plan.unidentified:
        every[ident.node_id] = unread(ident)
    return FaultsResult(plan, tuple(every[n] for n in sorted(every)))
