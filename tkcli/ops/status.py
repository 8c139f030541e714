"""status: NMT state, CiA 402 state, mode, temperatures and fault of every node.

CANopen has no SDO object for the NMT state; a node tells it only in its heartbeat
(0x700 + id, the state byte). The heartbeats are listened for from before the first
read, for at most the nodes' own heartbeat period (0x1017) plus a margin; a node whose
heartbeat is off, or not heard, has NMT state None ("?").
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from tkcli.device import cia402
from tkcli.device.model import DeviceModel
from tkcli.errors import TkError
from tkcli.link import Link
from tkcli.link.link import NMT_STATES

STATUS_PARAMS = ("statusword", "control_mode", "winding_temp", "housing_temp", "last_fault",
                 "heartbeat")
MARGIN = 0.05  # s beyond one heartbeat period


@dataclass
class NodeStatus:
    node_id: int
    nmt_state: str | None = None  # from a heartbeat; None = not heard
    nmt_source: str = "none"  # "heartbeat", "boot-up" or "none"
    heartbeat_ms: int | None = None
    statusword: int | None = None
    drive_state: str | None = None
    mode: int | None = None
    winding_temp: float | None = None
    housing_temp: float | None = None
    fault: int | None = None
    error: TkError | None = None

    @property
    def faulted(self) -> bool:
        return cia402.is_faulted(self.statusword, self.fault)

    def as_dict(self, model: DeviceModel) -> dict[str, Any]:
        fault = None
        if self.fault is not None:
            f = model.fault(self.fault)
            fault = {"code": self.fault, "hex": f.hex,
                     "name": None if not self.fault else (f.name if f.known else "unknown")}
        d: dict[str, Any] = {
            "node_id": self.node_id,
            "nmt_state": self.nmt_state,
            "nmt_source": self.nmt_source,
            "heartbeat_ms": self.heartbeat_ms,
            "drive_state": self.drive_state,
            "drive_state_name": (cia402.NAMES.get(self.drive_state, self.drive_state)
                                 if self.drive_state else None),
            "statusword": self.statusword,
            "statusword_hex": None if self.statusword is None else f"0x{self.statusword:04X}",
            "mode": self.mode,
            "mode_name": None if self.mode is None else model.mode_names.get(self.mode,
                                                                             "unknown"),
            "winding_temp_c": self.winding_temp,
            "housing_temp_c": self.housing_temp,
            "fault": fault,
            "faulted": self.faulted if self.error is None else None,
        }
        if self.error is not None:
            d["error"] = self.error.as_dict()
        return d

    def row(self, model: DeviceModel) -> list[str]:
        def temp(v: float | None) -> str:
            return "?" if v is None else f"{v:.1f}"

        if self.error is not None and self.statusword is None:
            drive = "no answer" + (" (no SDO in STOPPED)" if self.nmt_state == "stopped"
                                   else "")
        else:
            drive = cia402.NAMES.get(self.drive_state or "unknown", "?")
        mode = "?" if self.mode is None else model.mode_names.get(self.mode,
                                                                  f"unknown ({self.mode})")
        if self.fault is None:
            fault = "?"
        elif self.fault == 0:
            fault = "fault bit set, code 0x0000" if self.faulted else "none"
        else:
            f = model.fault(self.fault)
            fault = f"{f.hex} {f.name if f.known else 'unknown'}" + (
                "" if self.faulted else " (last; not active)")
        return [str(self.node_id), self.nmt_state or "?", drive, mode,
                temp(self.winding_temp), temp(self.housing_temp), fault]


def read_status(link: Link, nodes: Sequence[int], listen_max: float = 1.5) -> list[NodeStatus]:
    """One status per node; listens for heartbeats while it reads."""
    model = link.model
    params = [model.param(n) for n in STATUS_PARAMS]
    ids = set(nodes)
    start = time.monotonic()

    def heartbeat(cob: int, data: bytes) -> bool:
        return (cob - 0x700) in ids and len(data) >= 1

    with link.capture(heartbeat) as cap:
        raw = link.read_many(list(nodes), params)
        out = {n: NodeStatus(n) for n in nodes}
        for n in nodes:
            s = out[n]
            named = dict(zip(STATUS_PARAMS, raw[n]))
            errs = [v for v in named.values() if isinstance(v, TkError)]
            if len(errs) == len(named):
                s.error = errs[0]
                continue
            sw, mode, lf, hb = (named[k] for k in ("statusword", "control_mode",
                                                   "last_fault", "heartbeat"))
            if isinstance(sw, int):
                s.statusword, s.drive_state = sw, cia402.decode_state(sw)
            s.mode = mode if isinstance(mode, int) else None
            s.fault = lf if isinstance(lf, int) else None
            s.heartbeat_ms = hb if isinstance(hb, int) else None
            for key in ("winding_temp", "housing_temp"):
                v = named[key]
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    setattr(s, key, round(float(v), 2))
        # wait for the heartbeats still due: one period of the slowest producer, capped
        periods = [s.heartbeat_ms / 1000.0 for s in out.values() if s.heartbeat_ms]
        silent = [s for s in out.values() if s.error is not None]
        wait = max(periods, default=0.0) + MARGIN if periods else 0.0
        if silent:
            wait = max(wait, min(listen_max, 1.0 + MARGIN))  # a silent node may be STOPPED
        deadline = start + min(listen_max, wait)
        seen = 0
        heard: dict[int, tuple[str, str]] = {}
        while True:
            fresh = cap.since(seen, max(0.0, min(0.05, deadline - time.monotonic())))
            seen += len(fresh)
            for f in fresh:
                byte = f.data[0] & 0x7F
                src = "boot-up" if byte == 0 else "heartbeat"
                heard[f.cob_id - 0x700] = (NMT_STATES.get(byte, f"0x{byte:02X}"), src)
            expecting = [s for s in out.values()
                         if s.node_id not in heard and (s.heartbeat_ms or s.error is not None)]
            if not expecting or time.monotonic() >= deadline:
                break
    for n, (state, src) in heard.items():
        out[n].nmt_state = "pre-operational" if src == "boot-up" else state
        out[n].nmt_source = src
    return [out[n] for n in nodes]
