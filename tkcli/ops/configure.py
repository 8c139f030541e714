"""Verified writes of named parameters, EEPROM save, restore of factory defaults.

The building blocks of every configuration command: a write is always followed by a
read-back, a save (0x1010) and a restore (0x1011) are sent exactly once and never retried,
and multi-node jobs run one transaction per node at a time, several nodes in parallel.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TypeVar

from tkcli.device import codec
from tkcli.device.model import DeviceModel, Param, Value
from tkcli.errors import NoResponse, PartialFailure, TkError, UsageError, VerifyError
from tkcli.link import Link

STORE_INDEX, RESTORE_INDEX = 0x1010, 0x1011
SAVE = b"save"  # 0x65766173 little-endian: wire bytes 73 61 76 65
LOAD = b"load"  # 0x64616F6C: wire bytes 6C 6F 61 64
BOOT_TIMEOUT = 3.0
WORKERS = 8
# 0x6040 is a command, not a setting; node ID and bitrate need their own transactions
NOT_SETTABLE = {
    "node_id": "use `tkcli set-node-id NODE NEW_ID` (a verified transaction)",
    "baud": "use `tkcli set-baud NODES RATE` (a coordinated, verified change)",
    "controlword": "the controlword is a command: use `tkcli faults --clear`, or `tkcli sdo "
                   "write` if you really mean it",
}

T = TypeVar("T")


# -- plans (--dry-run) -------------------------------------------------------------------------


def download_frame(node_id: int, index: int, subindex: int, data: bytes) -> str:
    """The expedited SDO download request as candump-style text, e.g. ``603#2F01200009000000``."""
    if len(data) > 4:
        return f"{0x600 + node_id:03X}#(segmented download, {len(data)} bytes)"
    cmd = 0x23 | ((4 - len(data)) << 2)
    frame = struct.pack("<BHB", cmd, index, subindex) + data + b"\0" * (4 - len(data))
    return f"{0x600 + node_id:03X}#{frame.hex().upper()}"


def upload_frame(node_id: int, index: int, subindex: int) -> str:
    frame = struct.pack("<BHB", 0x40, index, subindex) + b"\0" * 4
    return f"{0x600 + node_id:03X}#{frame.hex().upper()}"


def nmt_frame(node_id: int, command: int) -> str:
    return f"000#{command:02X}{node_id:02X}"


def plan_read(node_id: int, param: Param, why: str = "") -> str:
    tail = f" ({why})" if why else ""
    return (f"SDO read  node {node_id} {param.name} ({param.object}){tail}: "
            f"frame {upload_frame(node_id, param.index, param.subindex)}")


def plan_write(model: DeviceModel, node_id: int, param: Param, value: Value) -> list[str]:
    data = codec.encode(param.dtype, value)
    shown = model.display(param, value)
    return [f"SDO write node {node_id} {param.name} ({param.object}) = {shown}: "
            f"frame {download_frame(node_id, param.index, param.subindex, data)}",
            plan_read(node_id, param, "read back, verify")]


def plan_save(node_id: int) -> str:
    return (f"SDO write node {node_id} 0x1010:1 = 'save' (store to EEPROM, once): "
            f"frame {download_frame(node_id, STORE_INDEX, 1, SAVE)}")


def plan_load(node_id: int) -> str:
    return (f"SDO write node {node_id} 0x1011:1 = 'load' (restore defaults, once): "
            f"frame {download_frame(node_id, RESTORE_INDEX, 1, LOAD)}")


def plan_reset(node_id: int) -> str:
    return f"NMT reset node {node_id}: frame {nmt_frame(node_id, 0x81)}"


def plan_backup(node_id: int) -> str:
    return (f"SDO read  node {node_id} serial, baud, mode, heartbeat, kp, kd, theta_ref, "
            "tau_sat (backup file in the state directory)")


# -- values ----------------------------------------------------------------------------------


def as_sent(param: Param, value: Value) -> Value:
    """The value as the device stores it (REAL32 rounding), for read-back comparison."""
    return codec.decode(param.dtype, codec.encode(param.dtype, value))


def same(param: Param, written: Value, read: Value) -> bool:
    expected = as_sent(param, written)
    if isinstance(expected, float) and isinstance(read, float):
        return expected == read or (math.isnan(expected) and math.isnan(read))
    return expected == read


def tidy(value: Value | None) -> Value | None:
    """A REAL32 value without float64 noise (35.099998474121094 -> 35.1)."""
    if isinstance(value, float) and math.isfinite(value):
        return float(f"{value:.7g}")
    return value


def text(model: DeviceModel, param: Param, value: Value | None) -> str:
    if value is None:
        return "?"
    if isinstance(value, float):
        return f"{value:.6g}"
    return model.display(param, value)


def check_tau_sat(value: float, rated_torque_nm: float | None, node_id: int,
                  model_name: str | None) -> None:
    """τ_sat above the rated torque of the identified model is a usage error (exit 2)."""
    if rated_torque_nm is None or value <= rated_torque_nm:
        return
    raise UsageError(
        f"tau_sat={value:g} is above the rated torque of node {node_id} "
        f"({model_name}, {rated_torque_nm:g} Nm); allowed: 0 to {rated_torque_nm:g} Nm",
        node=node_id, hint="nothing was written")


def parse_assignments(model: DeviceModel, items: Sequence[str]) -> list[tuple[Param, Value]]:
    """``PARAM=VALUE`` pairs, each validated against the device model (UsageError, exit 2)."""
    out: list[tuple[Param, Value]] = []
    seen: set[str] = set()
    for item in items:
        name, sep, raw = item.partition("=")
        if not sep or not name.strip() or not raw.strip():
            raise UsageError(f"{item!r} is not PARAM=VALUE (e.g. kp=35)")
        param = model.param(name)
        if param.name in NOT_SETTABLE:
            raise UsageError(f"{param.name} cannot be set with `set`: "
                             f"{NOT_SETTABLE[param.name]}")
        if not param.writable:
            raise UsageError(f"{param.name} ({param.object}) is read-only; writable: "
                             f"{', '.join(settable_names(model))}")
        if param.name in seen:
            raise UsageError(f"{param.name} is given twice")
        seen.add(param.name)
        # τ_sat: the EDS maximum is the largest model's; the node's own model is checked
        # once it is identified, and an unknown model's own range check speaks for it
        hi = math.inf if param.name == "tau_sat" else None
        out.append((param, model.parse_value(param, raw.strip(), maximum=hi)))
    return out


def settable_names(model: DeviceModel) -> list[str]:
    return sorted(p.name for p in model.writable_params() if p.name not in NOT_SETTABLE)


# -- results ---------------------------------------------------------------------------------


@dataclass
class Change:
    param: Param
    value: Value
    before: Value | None = None
    read_back: Value | None = None
    written: bool = False

    def as_dict(self, model: DeviceModel) -> dict[str, object]:
        return {"param": self.param.name, "object": self.param.object,
                "before": tidy(self.before), "value": tidy(self.value),
                "read_back": tidy(self.read_back), "written": self.written,
                "verified": self.written and self.read_back is not None,
                "unit": self.param.unit or None}


@dataclass
class NodeResult:
    node_id: int
    changes: list[Change] = field(default_factory=list)
    save: bool = False
    saved: bool = False
    backup: str | None = None
    error: TkError | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def as_dict(self, model: DeviceModel) -> dict[str, object]:
        d: dict[str, object] = {"node_id": self.node_id, "ok": self.ok,
                                "changes": [c.as_dict(model) for c in self.changes],
                                "saved": self.saved, "backup": self.backup}
        if self.error is not None:
            d["error"] = self.error.as_dict()
        return d

    def done_text(self) -> str:
        written = [c.param.name for c in self.changes if c.written]
        parts = [f"written and verified: {', '.join(written)}" if written else "nothing written"]
        if self.save:
            parts.append("saved to EEPROM" if self.saved else "NOT saved to EEPROM")
        return "; ".join(parts)


# -- transactions ----------------------------------------------------------------------------


def write_verified(link: Link, node_id: int, param: Param, value: Value) -> Value:
    """Write, read back, compare; VerifyError (exit 6) when the device holds something else."""
    link.write(node_id, param, value)
    got = link.read(node_id, param)
    if not same(param, value, got):
        raise VerifyError(
            f"node {node_id} {param.name} ({param.object}): wrote "
            f"{text(link.model, param, as_sent(param, value))} but read back "
            f"{text(link.model, param, got)}", node=node_id, param=param.name,
            written=tidy(as_sent(param, value)), read_back=tidy(got),
            hint="the device did not take the value; nothing was saved")
    return got


def save(link: Link, node_id: int) -> None:
    """0x1010:1 ``save``, sent once: an unconfirmed save is reported, never repeated."""
    try:
        link.download(node_id, STORE_INDEX, 1, SAVE)
    except NoResponse as exc:
        raise NoResponse(f"node {node_id} did not confirm the save to EEPROM (0x1010:1); the "
                         "values may or may not be stored, and the save was not repeated",
                         node=node_id, hint=f"check with `tkcli info {node_id}` and run "
                         f"`tkcli save {node_id}` if needed") from exc


def write_node(link: Link, result: NodeResult) -> NodeResult:
    """Write every change of one node in order, then save once if asked; stop at a failure."""
    try:
        for c in result.changes:
            c.read_back = write_verified(link, result.node_id, c.param, c.value)
            c.written = True
        if result.save:
            save(link, result.node_id)
            result.saved = True
    except TkError as exc:
        result.error = exc
    return result


def parallel(items: Sequence[T], fn: Callable[[T], T], workers: int = WORKERS) -> list[T]:
    """``fn`` over ``items`` on a small pool; one node per worker, results in order."""
    if len(items) <= 1:
        return [fn(i) for i in items]
    with ThreadPoolExecutor(max_workers=min(workers, len(items)),
                            thread_name_prefix="tkcli-write") as pool:
        return list(pool.map(fn, items))


def failure(results: Sequence[NodeResult], what: str) -> TkError | None:
    """The error that ends a job: the node's own for one node, else a partial failure."""
    failed = [r for r in results if r.error is not None]
    if not failed:
        return None
    if len(results) == 1:
        r = failed[0]
        assert r.error is not None
        return annotate(r.error, r.done_text())
    ok = [r.node_id for r in results if r.error is None]
    lines = "; ".join(f"node {r.node_id}: {r.error.message if r.error else ''} "
                      f"({r.done_text()})" for r in failed)
    return PartialFailure(
        f"{what} failed on {len(failed)} of {len(results)} nodes: {lines}"
        + (f"; done on node(s) {', '.join(map(str, ok))}" if ok else ""),
        failed=[r.node_id for r in failed], node=failed[0].node_id)


def annotate(err: TkError, done: str) -> TkError:
    """The same error (same exit code and details) with what was done before it."""
    new = type(err)(f"{err.message} ({done})", hint=err.hint, node=err.node, **err.details)
    return new


# -- restore defaults ------------------------------------------------------------------------


@dataclass
class RestoreResult:
    node_id: int
    loaded: bool = False
    booted: bool = False
    values: dict[str, Value] = field(default_factory=dict)
    backup: str | None = None
    error: TkError | None = None


RESTORED_PARAMS = ("control_mode", "heartbeat", "kp", "kd", "theta_ref", "tau_sat")


def restore_defaults(link: Link, nodes: list[int],
                     boot_timeout: float = BOOT_TIMEOUT) -> list[RestoreResult]:
    """0x1011:1 ``load`` on each node, then NMT reset node, boot-up, the values now in force.

    The defaults become valid only at the reset (CiA 301), so the reset is part of the job.
    """
    results = {n: RestoreResult(n) for n in nodes}

    def load(r: RestoreResult) -> RestoreResult:
        try:
            link.download(r.node_id, RESTORE_INDEX, 1, LOAD)
            r.loaded = True
        except TkError as exc:
            r.error = exc
        return r

    parallel(list(results.values()), load)
    loaded = [n for n, r in results.items() if r.loaded]
    wanted = {0x700 + n for n in loaded}
    with link.capture(lambda cob, data: cob in wanted and data[:1] == b"\x00") as cap:
        for n in loaded:
            link.nmt(n, "reset")
        deadline = time.monotonic() + boot_timeout
        while time.monotonic() < deadline:
            if {f.cob_id for f in cap.snapshot()} >= wanted:
                break
            cap.wait_for(lambda f: False, 0.01)
        booted = {f.cob_id - 0x700 for f in cap.snapshot()}
    for n in loaded:
        results[n].booted = n in booted
    params = [link.model.param(p) for p in RESTORED_PARAMS]
    if loaded:
        values = link.read_many(loaded, params)
        for n in loaded:
            r = results[n]
            errs = [v for v in values[n] if isinstance(v, TkError)]
            if errs:
                where = "no boot-up was heard and " if not r.booted else ""
                r.error = NoResponse(f"node {n} restored defaults (0x1011 'load') and was "
                                     f"reset, but {where}it does not answer now: "
                                     f"{errs[0].message}", node=n,
                                     hint="run `tkcli scan`; the node may be rebooting")
                continue
            r.values = {p.name: v for p, v in zip(params, values[n]) if not
                        isinstance(v, TkError)}
    return [results[n] for n in nodes]

