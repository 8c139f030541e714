"""scan: paced SDO probes plus passive listening; then the details of every node found."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from tkcli.device.cia402 import decode_state
from tkcli.errors import TkError
from tkcli.link import Link
from tkcli.link.link import NMT_STATES
from tkcli.ops.identity import Identity, fill_identity, identity_params


@dataclass
class NodeReport:
    node_id: int
    kind: str = "unknown"  # "tk", "canopen" (a CiA 301 device that is not a TK), "unknown"
    heard: list[str] = field(default_factory=list)  # sdo, heartbeat, boot-up, emcy
    answers: int = 0
    serials: list[int] = field(default_factory=list)  # of every device answering (duplicates)
    identity: Identity | None = None
    control_mode: int | None = None
    control_mode_name: str | None = None
    last_fault: int | None = None
    fault_name: str | None = None
    nmt_state: str | None = None
    drive_state: str | None = None
    errors: list[str] = field(default_factory=list)

    @property
    def duplicate(self) -> bool:
        return self.answers > 1 or len(set(self.serials)) > 1


@dataclass
class ScanResult:
    bus: str
    simulated: bool
    probed: list[int]
    nodes: list[NodeReport]
    duration_s: float

    @property
    def found(self) -> list[int]:
        return [n.node_id for n in self.nodes]


DETAIL_PARAMS = ("firmware_version", "control_mode", "last_fault", "statusword")


def scan(link: Link, ids: list[int]) -> ScanResult:
    model = link.model
    start = time.monotonic()

    def passive(cob: int, data: bytes) -> bool:
        return (0x701 <= cob <= 0x77F and len(data) >= 1) or (0x81 <= cob <= 0xFF)

    with link.capture(passive) as heard:
        answers = link.probe(ids)
        reports: dict[int, NodeReport] = {}
        for nid, frames in answers.items():
            r = reports.setdefault(nid, NodeReport(nid))
            r.heard.append("sdo")
            r.answers = len(frames)
        refs = identity_params(model) + [model.param(n) for n in DETAIL_PARAMS]
        sdo_nodes = sorted(reports)
        details = link.read_many(sdo_nodes, refs) if sdo_nodes else {}
        dups = [n for n, r in reports.items() if r.answers > 1]
        serials = {n: link.collect_serials(n) for n in dups}
    for f in heard.snapshot():
        if 0x701 <= f.cob_id <= 0x77F:
            nid, src = f.cob_id - 0x700, "boot-up" if f.data[0] == 0 else "heartbeat"
        else:
            nid, src = f.cob_id - 0x80, "emcy"
        if nid not in ids:
            continue
        r = reports.setdefault(nid, NodeReport(nid))
        if src not in r.heard:
            r.heard.append(src)
        if src != "emcy":
            r.nmt_state = NMT_STATES.get(f.data[0] & 0x7F, f"0x{f.data[0]:02X}")
    for nid, values in details.items():
        r = reports[nid]
        named = {ref.name: v for ref, v in zip(refs, values)}
        ident = Identity(nid)
        fill_identity(model, ident, named)
        r.identity = ident
        r.serials = serials.get(nid, [ident.serial] if ident.serial is not None else [])
        if ident.is_tk(model):
            r.kind = "tk"
        elif ident.vendor_id is not None:
            r.kind = "canopen"
        if r.kind == "tk":
            cm, lf, sw = named["control_mode"], named["last_fault"], named["statusword"]
            if isinstance(cm, int):
                r.control_mode = cm
                r.control_mode_name = model.mode_names.get(cm, "unknown")
            if isinstance(lf, int):
                r.last_fault = lf
                r.fault_name = None if lf == 0 else model.fault(lf).name
            if isinstance(sw, int):
                r.drive_state = decode_state(sw)
        errs = [v for k, v in named.items() if isinstance(v, TkError)
                and (r.kind == "tk" or k in ("vendor_id", "serial"))]
        r.errors = [str(e) for e in errs[:1]]
    nodes = [reports[n] for n in sorted(reports)]
    return ScanResult(link.describe(), link.simulated, ids, nodes, time.monotonic() - start)
