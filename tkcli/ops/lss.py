"""lss scan|assign|identify|store: the CiA 305 LSS services for firmware that has them.

Only TK actuators are ever switched to configuration state, and only selectively (by
their full LSS address, vendor = the TK vendor ID) or by a fastscan whose vendor part is
the TK vendor ID: another vendor's LSS slave drops out at the first request after the scan
reset and is never selected, configured or stored. The one global service sent is switch
state *waiting*, which ends every sequence (CiA 305) and changes nothing for a slave that
is already waiting. Timeouts come from the bitrate (:func:`tkcli.link.lss.lss_timeout`).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.device.model import DeviceModel
from tkcli.errors import (
    Interrupted,
    NoResponse,
    TkError,
    UsageError,
    VerifyError,
)
from tkcli.link import Link, frames, sdo
from tkcli.link import lss as wire
from tkcli.link.link import decode
from tkcli.link.lss import LssAddress, LssMaster
from tkcli.ops import identity, job, resets

MAX_NODE_ID = 63


def model_name(model: DeviceModel, address: LssAddress) -> str | None:
    m = model.model_for(address.product_code)
    return m.name if m is not None else None


def tk_address(model: DeviceModel, product: int, revision: int, serial: int) -> LssAddress:
    """Selective switching is by a TK identity only: the vendor part is always TK's."""
    return LssAddress(model.vendor_id, product, revision, serial)


# -- scan --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScanPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    timeout: float
    steps: tuple[job.Step, ...]


def plan_scan(link: Link, timeout: float | None = None) -> ScanPlan:
    t = wire.lss_timeout(link.bitrate) if timeout is None else timeout
    vendor = link.model.vendor_id
    steps = (
        job.Step(None, job.READ, "LSS fastscan reset (every unconfigured slave answers)",
                 (wire.fastscan(0, wire.CONFIRM, 0, 0),)),
        job.Step(None, job.READ, f"LSS fastscan with the vendor part fixed to the TK vendor "
                                 f"0x{vendor:08X} (other vendors drop out here)",
                 (wire.fastscan(vendor, 0, 0, 1),)),
        job.Step(None, job.READ, "LSS fastscan of product, revision and serial, bit by bit, "
                                 f"each answer awaited {t * 1000:.1f} ms; no slave is selected"),
        job.Step(None, job.NOTE, "if none is found: identify remote slave (TK vendor, each "
                                 "known product, every revision and serial) tells whether "
                                 "TK actuators with LSS but a node ID are there"),
    )
    return ScanPlan(link.describe(), link.simulated, link.model, t, steps)


@dataclass
class ScanResult:
    plan: ScanPlan
    found: list[LssAddress]
    other_unconfigured: bool = False  # an unconfigured slave answered, none of them TK
    configured_tk: list[int] = field(default_factory=list)  # products answering identify
    requests: int = 0
    interrupted: bool = False

    @property
    def command(self) -> str:
        return "lss-scan"

    def failure(self) -> TkError | None:
        if self.interrupted:
            return Interrupted("lss scan interrupted; nothing was changed")
        if self.found:
            return None
        bus = self.plan.bus
        if self.configured_tk:
            hint = ("TK actuators with LSS answer, but every one has a node ID (fastscan "
                    "finds only unconfigured ones, CiA 305); `tkcli scan` lists them")
        elif self.other_unconfigured:
            hint = ("an unconfigured LSS slave of another vendor answered; tkcli never "
                    "configures it")
        else:
            hint = ("the nodes do not answer LSS: firmware without CiA 305 (the shipped EDS "
                    "says LSS_Supported=0), or a bus at another bitrate (-b); `tkcli scan` "
                    "finds nodes that have a node ID")
        return NoResponse(f"no unconfigured TK actuator answered LSS fastscan on {bus}",
                          hint=hint)


def run_scan(link: Link, plan: ScanPlan, ctx: job.JobContext) -> ScanResult:
    model = link.model
    master = LssMaster(link, plan.timeout)
    res = ScanResult(plan, [])
    with resets.stop_on_sigint(ctx) as stop, master.session():
        ctx.tell("progress", "LSS fastscan", None, phase="fastscan")
        if master.any_unconfigured():
            res.found = master.scan(model.vendor_id)
            res.other_unconfigured = not res.found
        if not res.found and not stop.is_set():
            res.configured_tk = [p for p in sorted(model.models)
                                 if master.identified(model.vendor_id, p)]
        res.interrupted = stop.is_set()
    res.requests = master.requests
    return res


# -- assign, store, identify: one selected TK actuator ---------------------------------------


def _select_steps(address: LssAddress, why: str) -> list[job.Step]:
    return [job.Step(None, job.WRITE, f"LSS switch state selective to serial {address.serial} "
                                      f"({why}); it answers 0x44",
                     wire.switch_selective(address))]


def _waiting_step(note: str) -> job.Step:
    return job.Step(None, job.WRITE, f"LSS switch state global: waiting ({note})",
                    (wire.switch_global(wire.WAITING),))


@dataclass(frozen=True)
class AssignPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    address: LssAddress
    node_id: int
    store: bool
    timeout: float
    boot_timeout: float
    reads: tuple[job.Step, ...]

    @property
    def steps(self) -> tuple[job.Step, ...]:
        a, n = self.address, self.node_id
        out = [*self.reads, *_select_steps(a, model_name(self.model, a) or "TK")]
        out.append(job.Step(None, job.READ, "LSS inquire node ID (its active one: 0xFF = "
                                            "unconfigured)", (wire.inquire(
                                                wire.INQUIRE_NODE_ID),)))
        out.append(job.Step(None, job.WRITE, f"LSS configure node ID {n}",
                            (wire.configure_node_id(n),)))
        if self.store:
            out.append(job.Step(None, job.SAVE, "LSS store configuration (node ID and bit "
                                                "timing, kept at power-up)",
                                (wire.store(),)))
        out.append(job.Step(n, job.LISTEN, f"listen for the boot-up {resets.boot_up_frame(n)}"
                                           " (before the switch to waiting)"))
        out.append(_waiting_step("an unconfigured node takes its new ID now"))
        out.append(job.Step(None, job.NOTE, "a node that had a node ID X takes the new one at "
                                            "its next reset communication: NMT reset-comm "
                                            "to X when X is answered by this serial alone"))
        out.append(job.Step(n, job.WAIT, f"wait up to {self.boot_timeout:g} s for the "
                                         f"boot-up {resets.boot_up_frame(n)}"))
        out.append(job.read_step(n, "serial (0x1018:4)", 0x1018, 4, f"verify: {a.serial}"))
        out.append(job.read_step(n, "node_id (0x2001)", 0x2001, 0, f"verify: {n}"))
        return tuple(out)


def check_node_id(node_id: int) -> None:
    if not 1 <= node_id <= MAX_NODE_ID:
        raise UsageError(f"node ID {node_id} is out of range; allowed: 1-{MAX_NODE_ID} "
                         "(0x2001 of the TK firmware)")


def plan_assign(link: Link, address: LssAddress, node_id: int, *, store: bool = True,
                timeout: float | None = None, boot_timeout: float = resets.BOOT_TIMEOUT) \
        -> AssignPlan:
    """``node_id`` must be free: nothing answers an SDO probe there (full SDO timeout)."""
    check_node_id(node_id)
    if address.vendor_id != link.model.vendor_id:
        raise UsageError(f"vendor 0x{address.vendor_id:08X} is not the TK vendor: tkcli "
                         "configures TK actuators only")
    answers = link.collect([node_id], 0x1000, 0, window=0.0, until_all=True)
    if answers:
        raise UsageError(f"node ID {node_id} is already in use on {link.describe()}; "
                         "nothing was sent to the LSS slave", node=node_id,
                         hint="pick a free ID; `tkcli scan` lists the IDs in use")
    t = wire.lss_timeout(link.bitrate) if timeout is None else timeout
    reads = (job.read_step(node_id, "0x1000", 0x1000, 0,
                           "SDO probe: the new ID must not answer within the SDO timeout"),)
    return AssignPlan(link.describe(), link.simulated, link.model, address, node_id, store,
                      t, boot_timeout, reads)


@dataclass
class AssignResult:
    plan: AssignPlan
    selected: bool = False
    old_id: int | None = None  # the active node ID before (0xFF: unconfigured)
    configured: bool = False
    stored: bool = False
    reset_sent: bool = False  # NMT reset-comm to the old ID (a node that had one)
    pending: bool = False  # configured, not active yet (the old ID was not reset)
    boot_up_heard: bool = False
    verified: bool = False
    error: TkError | None = None
    interrupted: bool = False

    @property
    def command(self) -> str:
        return "lss-assign"

    def state_text(self) -> str:
        p = self.plan
        if self.verified:
            return f"serial {p.address.serial} is node {p.node_id}" + \
                (" (stored)" if self.stored else " (not stored: lost at power-off)")
        if self.pending:
            return (f"node ID {p.node_id} is pending on serial {p.address.serial} (active at "
                    f"its next reset communication" + (", stored" if self.stored else "") +
                    ")")
        if not self.configured:
            return f"nothing was configured on serial {p.address.serial}"
        return f"node ID {p.node_id} configured on serial {p.address.serial}, not verified"

    def failure(self) -> TkError | None:
        if self.interrupted and not self.verified:
            return Interrupted(f"lss assign interrupted; {self.state_text()}")
        return self.error


def run_assign(link: Link, plan: AssignPlan, ctx: job.JobContext) -> AssignResult:
    res = AssignResult(plan)
    master = LssMaster(link, plan.timeout)
    with resets.stop_on_sigint(ctx) as stop, master.session():
        ctx.tell("progress", f"LSS: selecting serial {plan.address.serial}", None,
                 phase="select")
        try:
            assign(link, master, plan.address, plan.node_id, plan.store, plan.boot_timeout,
                   stop, res)
        except TkError as exc:
            res.error = exc
        res.interrupted = stop.is_set()
    return res


def assign(link: Link, master: LssMaster, address: LssAddress, node_id: int, store: bool,
           boot_timeout: float, stop: threading.Event, res: AssignResult) -> None:
    """Select, configure, store, back to waiting, boot-up, verify: one TK actuator.

    Once started this runs to its end (a few frames and the boot-up, bounded by
    ``boot_timeout``), so Ctrl-C never leaves a slave selected or a new ID unverified;
    ``stop`` is honoured by the caller between actuators."""
    del stop  # the sequence is short and bounded: it is finished, not torn apart
    done = threading.Event()  # never set: the waits below end by themselves
    with resets.listening(link) as cap:
        if not master.select(address):
            raise NoResponse(f"no LSS slave answered the selective switch to serial "
                             f"{address.serial} ({address.text()})",
                             hint="check that it is connected; `tkcli lss scan` lists the "
                                  "unconfigured TK actuators")
        res.selected = True
        try:
            res.old_id = master.inquire(wire.INQUIRE_NODE_ID)
            master.configure_node_id(node_id)
            res.configured = True
            if store:
                master.store()
                res.stored = True
        finally:
            master.switch_waiting()
        if res.old_id is not None and res.old_id != wire.UNCONFIGURED and \
                res.old_id != node_id:
            if not _reset_old(link, address, res.old_id):
                res.pending = True
                return
            res.reset_sent = True
        resets.wait_boot_ups(cap, {node_id}, boot_timeout, link.clock, done)
        res.boot_up_heard = node_id in resets.booted(cap)
    verify(link, address, node_id, done)
    res.verified = True


def _reset_old(link: Link, address: LssAddress, old: int) -> bool:
    """A node that had an ID takes the new one at its reset communication: sent to the
    old ID only when that ID is answered by this actuator alone (identity before action)."""
    ident = identity.identify(link, [old])[old]
    if ident.shared or ident.serial != address.serial or not ident.tk:
        return False
    link.nmt(old, "reset-comm")
    return True


def verify(link: Link, address: LssAddress, node_id: int, stop: threading.Event) -> None:
    """Serial and 0x2001 read at the new ID (polled while the node boots)."""
    model = link.model
    serial_p, id_p = model.param("serial"), model.param("node_id")
    deadline = link.clock.now() + resets.BOOT_TIMEOUT

    def program() -> sdo.Program[None]:
        got = yield sdo.Upload(serial_p.index, serial_p.subindex, label="serial (0x1018:4)")
        while isinstance(got, NoResponse) and link.clock.now() < deadline:
            yield sdo.Pause(0.02)
            got = yield sdo.Upload(serial_p.index, serial_p.subindex, label="serial (0x1018:4)")
        if isinstance(got, TkError):
            raise got
        serial = decode(node_id, serial_p, got or b"")
        if serial != address.serial:
            raise VerifyError(f"node ID {node_id} answers with serial {serial!s}, expected "
                              f"{address.serial}", node=node_id)
        got = yield sdo.Upload(id_p.index, id_p.subindex, label="node_id (0x2001)")
        if isinstance(got, TkError):
            raise got
        value = decode(node_id, id_p, got or b"")
        if value != node_id:
            raise VerifyError(f"node {node_id} (serial {address.serial}) reads 0x2001 = "
                              f"{value!s}, expected {node_id}", node=node_id)
        return None

    err = resets.run_programs(link, {node_id: program()}, stop)[node_id]
    if err is not None:
        raise err


@dataclass(frozen=True)
class SelectedPlan:
    """lss store / lss identify: one selected TK actuator, one service, back to waiting."""

    command: str
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    address: LssAddress
    timeout: float

    @property
    def steps(self) -> tuple[job.Step, ...]:
        a = self.address
        out = _select_steps(a, model_name(self.model, a) or "TK")
        if self.command == "lss-store":
            out.append(job.Step(None, job.SAVE, "LSS store configuration (the pending node "
                                                "ID and bit timing)", (wire.store(),)))
        else:
            out.append(job.Step(None, job.READ, "LSS inquire vendor, product, revision, "
                                                "serial and node ID",
                                tuple(wire.inquire(cs) for cs in (
                                    wire.INQUIRE_VENDOR, wire.INQUIRE_PRODUCT,
                                    wire.INQUIRE_REVISION, wire.INQUIRE_SERIAL,
                                    wire.INQUIRE_NODE_ID))))
        out.append(_waiting_step("ends the sequence"))
        return tuple(out)


def plan_selected(link: Link, command: str, address: LssAddress,
                  timeout: float | None = None) -> SelectedPlan:
    t = wire.lss_timeout(link.bitrate) if timeout is None else timeout
    return SelectedPlan(command, link.describe(), link.simulated, link.model, address, t)


@dataclass
class SelectedResult:
    plan: SelectedPlan
    selected: bool = False
    stored: bool = False
    read: LssAddress | None = None
    node_id: int | None = None  # active node ID (0xFF: unconfigured)
    error: TkError | None = None

    @property
    def command(self) -> str:
        return self.plan.command

    def failure(self) -> TkError | None:
        return self.error


def run_selected(link: Link, plan: SelectedPlan, ctx: job.JobContext) -> SelectedResult:
    res = SelectedResult(plan)
    master = LssMaster(link, plan.timeout)
    a = plan.address
    with master.session():
        if not master.select(a):
            res.error = NoResponse(f"no LSS slave answered the selective switch to serial "
                                   f"{a.serial} ({a.text()})",
                                   hint="check that it is connected; `tkcli lss scan` lists "
                                        "the unconfigured TK actuators")
            return res
        res.selected = True
        try:
            if plan.command == "lss-store":
                master.store()
                res.stored = True
            else:
                res.read = master.inquire_address()
                res.node_id = master.inquire(wire.INQUIRE_NODE_ID)
        except TkError as exc:
            res.error = exc
        finally:
            master.switch_waiting()
    return res


def boot_up_text(node_id: int) -> str:
    return f"0x{frames.HEARTBEAT + node_id:03X}"


def addresses_text(addresses: Sequence[LssAddress]) -> str:
    return ", ".join(str(a.serial) for a in addresses)
