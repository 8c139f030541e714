"""scan: paced SDO probes plus passive listening, then who every node is (DESIGN §3.1, §5).

Every ID of the range gets one probe (an upload of 0x1000) while boot-ups, heartbeats and
EMCYs are listened for. The nodes that answered are identified, all at once (every answer
to the serial request is kept, so two devices on one ID are seen), and only then read:
a TK actuator its firmware, control mode, last fault and statusword; any other device its
CiA 301 name alone (its 0x2000-0x2040 mean something else); a shared ID nothing more (its
answers cannot be told apart).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.device.model import DeviceModel, Param, format_firmware
from tkcli.device.nodes import format_nodes
from tkcli.device.versions import VersionSpec
from tkcli.errors import Mismatch, NoResponse, PartialFailure, SharedId, TkError
from tkcli.link import Frame as LinkFrame
from tkcli.link import Link, frames
from tkcli.ops import bus_time, job
from tkcli.ops.bus_time import BusTime
from tkcli.ops.identity import Identity, discover
from tkcli.ops.values import Reading, read_per_node, readings

TK_DETAILS = ("device_name", "firmware_version", "control_mode", "last_fault", "statusword")
FOREIGN_DETAILS = ("device_name",)  # 0x1008: CiA 301, the same on every device


def _heard_frame(cob: int, data: bytes) -> bool:
    boot_or_heartbeat = frames.HEARTBEAT < cob <= frames.HEARTBEAT + 127 and len(data) >= 1
    return boot_or_heartbeat or frames.EMCY < cob <= frames.EMCY + 127


@dataclass(frozen=True)
class ScanPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    ids: tuple[int, ...]
    expect: tuple[int, ...] | None
    steps: tuple[job.Step, ...]
    expect_firmware: VersionSpec | None = None


def plan(link: Link, ids: Sequence[int], expect: Sequence[int] | None = None,
         expect_firmware: VersionSpec | None = None) -> ScanPlan:
    """The scan of ``ids`` (``expect``: the set that must be found, else exit 9;
    ``expect_firmware``: the firmware every TK actuator must have, else exit 9)."""
    rng = format_nodes(list(ids))
    steps = (
        job.Step(None, job.LISTEN, "listen for boot-up, heartbeat and EMCY frames while "
                                   "probing"),
        job.Step(None, job.READ, f"SDO probe: read 0x1000 of node IDs {rng} (paced; every "
                                 "answer kept: two answers are two devices)",
                 tuple(frames.sdo_upload(n, 0x1000, 0) for n in ids)),
        job.Step(None, job.READ, "identity of every node that answered: 0x1018:4 (every "
                                 "answer), 0x1018:1-3, 0x1000"),
        job.Step(None, job.READ, "TK actuators: " + ", ".join(TK_DETAILS) + "; other devices: "
                                 "device_name (0x1008) only; a shared ID: nothing more"),
        job.Step(None, job.READ, "nodes only heard (heartbeat, boot-up, EMCY) and not "
                                 "STOPPED: probed once more (SDO timeout), else listed as "
                                 "heard only"),
    )
    return ScanPlan(link.describe(), link.simulated, link.model, tuple(ids),
                    None if expect is None else tuple(expect), steps, expect_firmware)


@dataclass
class ScanNode:
    """What the scan learnt about one node ID."""

    node_id: int
    heard: list[str] = field(default_factory=list)  # sdo, boot-up, heartbeat, emcy
    answers: int = 0  # answers to the probe (2+: devices sharing the ID)
    identity: Identity | None = None
    nmt_state: str | None = None  # from a heartbeat or boot-up heard
    details: dict[str, Reading] = field(default_factory=dict)
    bitrate: int | None = None  # set when several bitrates were scanned

    @property
    def shared(self) -> bool:
        return self.answers > 1 or (self.identity is not None and self.identity.shared)

    @property
    def kind(self) -> str:
        """tk, foreign (a device of another vendor), shared, or unidentified."""
        if self.shared:
            return "shared"
        return "unidentified" if self.identity is None else self.identity.kind

    @property
    def heard_only(self) -> bool:
        """Heard on the bus, but never answered an SDO probe, and not STOPPED (which would
        explain the silence): not counted as found (a spoofed heartbeat is no node)."""
        return "sdo" not in self.heard and self.nmt_state != "stopped"

    @property
    def firmware(self) -> int | None:
        v = self.raw("firmware_version") if self.kind == "tk" else None
        return v if isinstance(v, int) and not isinstance(v, bool) else None

    @property
    def serials(self) -> list[int]:
        if self.identity is None:
            return []
        return sorted(set(self.identity.serials))

    @property
    def error(self) -> TkError | None:
        """Why the node could not be identified or read (None: it was, or it is STOPPED
        and said so by its heartbeat)."""
        if self.kind == "unidentified":
            if "sdo" not in self.heard:
                if self.nmt_state == "stopped":
                    return None
                return NoResponse(f"node {self.node_id} was heard ({', '.join(self.heard)}) "
                                  "but did not answer the SDO probe", node=self.node_id)
            if self.identity is not None and self.identity.error is not None:
                return self.identity.error
            return NoResponse(f"node {self.node_id} could not be identified",
                              node=self.node_id)
        return next((r.error for r in self.details.values() if r.error is not None), None)

    def value(self, name: str) -> object:
        r = self.details.get(name)
        return None if r is None else r.value

    def raw(self, name: str) -> object:
        r = self.details.get(name)
        return None if r is None else r.raw


@dataclass
class ScanResult:
    plan: ScanPlan
    nodes: list[ScanNode]  # answered an SDO probe, or STOPPED by its heartbeat
    duration_s: float
    heard_only: list[ScanNode] = field(default_factory=list)
    error_frames: int = 0  # seen while scanning: a node at another bitrate?
    bus: BusTime | None = None
    # scan --all-bitrates / -b auto: what finding the rates saw, and each rate's scan
    autobaud: dict[str, object] | None = None
    per_rate: list[tuple[int, list[int], BusTime | None]] = field(default_factory=list)

    @property
    def found(self) -> list[int]:
        return [n.node_id for n in self.nodes]

    @property
    def missing(self) -> list[int]:
        if self.plan.expect is None:
            return []
        return sorted(set(self.plan.expect) - set(self.found))

    @property
    def unexpected(self) -> list[int]:
        if self.plan.expect is None:
            return []
        return sorted(set(self.found) - set(self.plan.expect))

    @property
    def firmware_versions(self) -> dict[str, list[int]]:
        """Firmware version -> the TK actuators that run it."""
        out: dict[str, list[int]] = {}
        for n in self.nodes:
            if n.firmware is not None and not n.shared:
                out.setdefault(format_firmware(n.firmware), []).append(n.node_id)
        return dict(sorted(out.items(), reverse=True))

    @property
    def firmware_outside(self) -> list[ScanNode]:
        """TK actuators whose firmware is outside ``--expect-firmware``."""
        spec = self.plan.expect_firmware
        if spec is None:
            return []
        return [n for n in self.nodes if n.firmware is not None and not n.shared
                and not spec.contains(n.firmware)]

    def failure(self) -> TkError | None:
        """Exit 0 only when every node found was identified, one device per ID, nothing
        was only heard, and the found set (and firmware) is the expected one (DESIGN §6)."""
        heard = self._heard_text()
        if not self.nodes:
            found = f" ({heard})" if heard else ""
            if self.error_frames:
                return NoResponse(
                    f"no node answered on {self.plan.bus} (IDs "
                    f"{format_nodes(list(self.plan.ids))}){found}; {self.error_frames} error "
                    "frames were seen: the nodes run at another bitrate",
                    hint="`tkcli -b auto scan` finds the bitrate (listen-only first)")
            return NoResponse(
                f"no node answered on {self.plan.bus} (IDs {format_nodes(list(self.plan.ids))})"
                f"{found}", hint="check power, wiring, termination and the bitrate (-b); "
                                 "`tkcli -b auto scan` tries every bitrate")
        parts: list[str] = []
        shared = [n for n in self.nodes if n.shared]
        for n in shared:
            serials = n.serials
            named = f" (serials {', '.join(map(str, serials))})" if len(serials) > 1 else ""
            parts.append(f"node ID {n.node_id} is answered by "
                         f"{max(n.answers, len(serials))} devices{named}")
        if self.missing:
            parts.append(f"missing: {format_nodes(self.missing)}")
        if self.unexpected:
            parts.append(f"unexpected: {format_nodes(self.unexpected)}")
        outside = self.firmware_outside
        if outside:
            spec = self.plan.expect_firmware
            parts.append(f"firmware outside {spec}: " + ", ".join(
                f"node {n.node_id} ({format_firmware(n.firmware or 0)})" for n in outside))
        unread = [n for n in self.nodes if not n.shared and n.error is not None]
        for n in unread:
            assert n.error is not None
            parts.append(f"node {n.node_id}: {n.error.message}")
        if heard:
            parts.append(heard)
        if not parts:
            return None
        shared_ids = [{"node_id": n.node_id, "serials": n.serials} for n in shared]
        text = "; ".join(parts)
        if unread or self.heard_only:
            failed = [n.node_id for n in unread] + [n.node_id for n in self.heard_only]
            return PartialFailure(f"scan found {len(self.nodes)} node(s), but: {text}",
                                  node=failed[0], failed=failed,
                                  missing=self.missing, unexpected=self.unexpected,
                                  hint="`tkcli info NODE` reads one node in detail; a node "
                                       "heard only may be STOPPED without a heartbeat "
                                       "state, or the frames were not a node's")
        if shared and not self.missing and not self.unexpected and not outside:
            return SharedId(text, node=shared[0].node_id, shared_ids=shared_ids,
                            hint="connect the actuators one at a time and give each its own "
                                 "ID (tkcli set-node-id), or commission the batch")
        if outside and not self.missing and not self.unexpected and not shared:
            return Mismatch(text, node=outside[0].node_id,
                            outside=[n.node_id for n in outside],
                            hint="update the firmware of the nodes listed, or widen "
                                 "--expect-firmware")
        what = "found nodes differ from --expect: " if self.missing or self.unexpected else ""
        return Mismatch(what + text, missing=self.missing, unexpected=self.unexpected,
                        hint="check wiring, power, node IDs and bitrate of the missing nodes")

    def _heard_text(self) -> str:
        if not self.heard_only:
            return ""
        how = sorted({h for n in self.heard_only for h in n.heard})
        return (f"heard only ({', '.join(how)}; no answer to two SDO probes): node(s) "
                f"{format_nodes([n.node_id for n in self.heard_only])}")


def run(link: Link, plan: ScanPlan, ctx: job.JobContext) -> ScanResult:
    clock = link.clock
    start = clock.now()
    errors_before = link.error_frames
    wanted_ids = set(plan.ids)
    reports: dict[int, ScanNode] = {}
    with link.capture(_heard_frame) as heard:
        _survey(link, plan.ids, reports, ctx)
        ctx.tell("progress", f"{len(reports)} node(s) answered and were identified")
        _take_heard(heard.snapshot(), wanted_ids, reports)
        # heard, silent and not STOPPED: a late answer, or no node at all? ask once more
        again = [n for n, r in sorted(reports.items()) if r.heard_only]
        if again:
            _survey(link, again, reports, ctx)
    return ScanResult(plan, [r for _, r in sorted(reports.items()) if not r.heard_only],
                      clock.now() - start,
                      [r for _, r in sorted(reports.items()) if r.heard_only],
                      link.error_frames - errors_before, bus_time.of(link))


def run_rates(link: Link, plan: ScanPlan, rates: Sequence[int], ctx: job.JobContext,
              autobaud: dict[str, object] | None = None) -> ScanResult:
    """The scan at each of ``rates`` in turn (``scan --all-bitrates``): one result, each
    node marked with its bitrate."""
    results: list[tuple[int, ScanResult]] = []
    for rate in rates:
        link.reopen(rate)
        link.meter.reset()
        r = run(link, plan, ctx)
        for n in [*r.nodes, *r.heard_only]:
            n.bitrate = rate
        results.append((rate, r))
    nodes = [n for _, r in results for n in r.nodes]
    out = ScanResult(plan, nodes, sum(r.duration_s for _, r in results),
                     [n for _, r in results for n in r.heard_only],
                     sum(r.error_frames for _, r in results),
                     results[0][1].bus if len(results) == 1 else None, autobaud)
    out.per_rate = [(rate, r.found, r.bus) for rate, r in results]
    return out


def _survey(link: Link, ids: Sequence[int], reports: dict[int, ScanNode],
            ctx: job.JobContext) -> None:
    """Probe ``ids``, identify who answered, read each one's details (by kind)."""
    model = link.model
    answers, idents = discover(link, ids)
    wanted: dict[int, list[Param]] = {}
    for nid in sorted(answers):
        r = reports.setdefault(nid, ScanNode(nid))
        if "sdo" not in r.heard:
            r.heard.insert(0, "sdo")
        r.answers, r.identity = answers[nid], idents[nid]
        if r.shared or not r.identity or not r.identity.identified:
            continue
        names = TK_DETAILS if idents[nid].tk else FOREIGN_DETAILS
        wanted[nid] = [model.param(n) for n in names]
    got = read_per_node(link, wanted, ctx.stop)
    for nid, params in wanted.items():
        reports[nid].details = {r.param.name: r for r in readings(
            model, params, got[nid], idents[nid].model)}


def _take_heard(heard: Sequence[LinkFrame], wanted_ids: set[int],
                reports: dict[int, ScanNode]) -> None:
    for f in heard:
        if f.cob_id > frames.HEARTBEAT:
            nid = f.cob_id - frames.HEARTBEAT
            src = "boot-up" if f.data[0] == 0 else "heartbeat"
        else:
            nid, src = f.cob_id - frames.EMCY, "emcy"
        if nid not in wanted_ids:
            continue
        r = reports.setdefault(nid, ScanNode(nid))
        if src not in r.heard:
            r.heard.append(src)
        if src == "boot-up":
            r.nmt_state = "pre-operational"  # a boot-up is followed by PRE-OPERATIONAL
        elif src == "heartbeat":
            byte = f.data[0] & 0x7F
            r.nmt_state = frames.NMT_STATES.get(byte, f"0x{byte:02X}")
