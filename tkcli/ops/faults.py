"""Faults: read and decode the active fault and the history, clear it (DESIGN §7), watch.

The active fault comes from 0x2040 and the statusword (0x6041); the history from 0x1003
where the device has it. Every code is decoded against the fault table of the device
model; a code the table does not know is kept and shown as unknown with its hex value.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from tkcli.device import cia402
from tkcli.device.cia402 import is_faulted
from tkcli.device.model import DeviceModel, Fault, ObjectRef, Param, Value
from tkcli.errors import DeviceRefused, Interrupted, TkError
from tkcli.link import Link
from tkcli.ops.values import to_si

# what `faults` reads of every node in one pipelined batch
FAULT_PARAMS = ("statusword", "last_fault", "error_code", "error_register", "winding_temp",
                "housing_temp", "supply_voltage", "position", "product_code")
HISTORY_MAX = 254  # 0x1003 sub-indices 1..254 (CiA 301)
NO_OBJECT = 0x06020000
RESET_TIMEOUT = 1.0  # s, how long a fault reset may take (canopen-notes §3.5: ~1 s)
RESET_POLL = 0.02  # s between statusword polls while a reset is pending
REACTION_TIMEOUT = 2.0  # s to wait for FAULT REACTION ACTIVE to become FAULT

VOLTAGE_FAULTS = (0x2000, 0x2001)
OVER_TEMPERATURE = 0x1000
POSITION_LIMIT = 0x6000

# 0x1001 error register bits (CiA 301; canopen-notes §1.6)
ERROR_REGISTER_BITS = ("generic", "current", "voltage", "temperature", "communication",
                       "device profile", "reserved", "manufacturer")


def fault_doc(f: Fault) -> dict[str, Any]:
    return {"code": f.code, "hex": f.hex, "name": f.name, "known": f.known, "slug": f.slug,
            "cause": f.cause, "recovery": f.recovery}


def error_register_bits(value: int) -> list[str]:
    return [name for bit, name in enumerate(ERROR_REGISTER_BITS) if value & (1 << bit)]


@dataclass
class Live:
    """The measured values shown beside a fault: temperatures, supply, position."""

    winding_temp: float | None = None
    housing_temp: float | None = None
    supply_voltage: float | None = None
    position: float | None = None

    def as_dict(self) -> dict[str, float | None]:
        return {"winding_temp_c": self.winding_temp, "housing_temp_c": self.housing_temp,
                "supply_voltage_v": self.supply_voltage, "position_rad": self.position}


@dataclass
class NodeFaults:
    node_id: int
    statusword: int | None = None
    drive_state: str = "unknown"
    last_fault: int | None = None  # 0x2040
    error_code: int | None = None  # 0x603F
    error_register: int | None = None  # 0x1001
    history: list[int] | None = None  # None: the device has no 0x1003
    history_note: str | None = None
    live: Live = field(default_factory=Live)
    error: TkError | None = None  # the node could not be read at all

    @property
    def fault_bit(self) -> bool:
        return self.statusword is not None and bool(self.statusword & cia402.FAULT_BIT)

    @property
    def active_code(self) -> int:
        """The active fault code; 0 = healthy. With the fault bit set and 0x2040 zero,
        0x603F names it (or the code is unknown 0x0000)."""
        if not self.faulted:
            return 0
        return self.last_fault or self.error_code or 0

    @property
    def faulted(self) -> bool:
        return self.error is None and is_faulted(self.statusword, self.last_fault)

    @property
    def stale_code(self) -> int:
        """A code 0x2040 still shows although the statusword says no fault (firmware that
        keeps the last code after a reset); 0 if none."""
        if self.faulted or not self.last_fault:
            return 0
        return self.last_fault


def _values(model: DeviceModel, names: Sequence[str]) -> list[Param]:
    return [model.param(n) for n in names]


def _int(v: Value | TkError | None) -> int | None:
    return v if isinstance(v, int) else None


def _float(v: Value | TkError | None) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return round(float(v), 3)


def _apply(model: DeviceModel, nf: NodeFaults, named: dict[str, Value | TkError]) -> None:
    sw = _int(named.get("statusword"))
    nf.statusword = sw
    nf.drive_state = cia402.decode_state(sw) if sw is not None else "unknown"
    nf.last_fault = _int(named.get("last_fault"))
    nf.error_code = _int(named.get("error_code"))
    nf.error_register = _int(named.get("error_register"))
    nf.live.winding_temp = _float(named.get("winding_temp"))
    nf.live.housing_temp = _float(named.get("housing_temp"))
    nf.live.supply_voltage = _float(named.get("supply_voltage"))
    pos = named.get("position")
    am = model.model_for(_int(named.get("product_code")))
    if isinstance(pos, int) and am is not None:
        nf.live.position = _float(to_si(model.param("position"), pos, am))


def read_faults(link: Link, nodes: Sequence[int]) -> list[NodeFaults]:
    """Active fault, statusword, live values and 0x1003 history of every node."""
    model = link.model
    params = _values(model, FAULT_PARAMS)
    count_ref = ObjectRef(0x1003, 0, "u8", "Number of errors", "rw", None)
    raw = link.read_many(list(nodes), [*params, count_ref])
    out: dict[int, NodeFaults] = {}
    counts: dict[int, int] = {}
    for n in nodes:
        values = raw[n]
        nf = NodeFaults(n)
        named = {p.name: v for p, v in zip(params, values)}
        essential = [named["statusword"], named["last_fault"]]
        errors = [v for v in essential if isinstance(v, TkError)]
        if len(errors) == len(essential):
            nf.error = errors[0]
        else:
            _apply(model, nf, named)
        count = values[-1]
        if isinstance(count, int):
            counts[n] = min(count, HISTORY_MAX)
            nf.history = []
        elif isinstance(count, DeviceRefused) and count.details.get("abort_code") == NO_OBJECT:
            nf.history_note = "no history object (0x1003) on this device"
        elif isinstance(count, TkError) and nf.error is None:
            nf.history_note = f"history not readable: {count.message}"
        out[n] = nf
    _read_history(link, out, counts)
    return [out[n] for n in nodes]


def _history_refs(count: int) -> list[ObjectRef]:
    return [ObjectRef(0x1003, i, "u32", f"Standard error field {i}", "ro", None)
            for i in range(1, count + 1)]


def _read_history(link: Link, out: dict[int, NodeFaults], counts: dict[int, int]) -> None:
    """sub1.. of 0x1003, newest first; nodes with different counts share one batch each."""
    by_count: dict[int, list[int]] = {}
    for n, c in counts.items():
        if c > 0:
            by_count.setdefault(c, []).append(n)
    for c, ns in by_count.items():
        res = link.read_many(ns, _history_refs(c))
        for n in ns:
            entries: list[int] = []
            for v in res[n]:
                if isinstance(v, TkError):
                    out[n].history_note = f"history incomplete: {v.message}"
                    break
                assert isinstance(v, int)
                # low 16 bits = error code; high 16 bits are manufacturer info (CiA 301)
                entries.append(v & 0xFFFF)
            out[n].history = entries


# -- why a fault is still present ----------------------------------------------------------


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
        if code == 0x2000:
            limit, rel = lim["over_voltage_v"], ">" if live.supply_voltage > \
                lim["over_voltage_v"] else "<="
        else:
            limit, rel = lim["under_voltage_v"], "<" if live.supply_voltage < \
                lim["under_voltage_v"] else ">="
        return f"supply {live.supply_voltage:.1f} V {rel} {limit:g} V: {recovery}"
    if code == POSITION_LIMIT and live.position is not None:
        return f"position {live.position:.3f} rad beyond ±π rad: {recovery}"
    return f"{_lower_first(f.cause)}: {recovery}"


# -- clear -----------------------------------------------------------------------------


@dataclass
class ClearResult:
    node_id: int
    before: NodeFaults
    outcome: str  # "cleared", "still_present", "not_faulted", "failed"
    message: str = ""
    code: int = 0  # the fault that was (or still is) active
    drive_state: str | None = None  # after the sequence
    polls: int = 0
    elapsed_s: float = 0.0
    error: TkError | None = None
    after: NodeFaults | None = None

    @property
    def ok(self) -> bool:
        return self.outcome in ("cleared", "not_faulted")


def clear_plan(nodes: Sequence[int] | None, timeout: float = RESET_TIMEOUT) -> list[str]:
    """The exact sequence ``faults --clear`` sends, per node (for --dry-run)."""
    targets = [str(n) for n in nodes] if nodes is not None else ["N (every TK node a scan "
                                                                 "finds)"]
    steps: list[str] = []
    if nodes is None:
        steps.append("scan: SDO read 0x1000 of IDs 1-127 (paced), then 0x1018:1 of each "
                     "node found")
    for n in targets:
        cob = f"{0x600 + int(n):03X}" if n.isdigit() else "6NN"
        steps += [
            f"node {n}: SDO read 0x6041, 0x2040, 0x603F, 0x1001, 0x2030, 0x2031, 0x2032, "
            "0x6064, 0x1018:2, 0x1003:0 and 0x1003:1.. (the history is kept before the "
            "reset); a node without a fault gets nothing more",
            f"node {n}: SDO write 0x6040 = 0x0000 (bit 7 low): frame {cob}#2B40600000000000",
            f"node {n}: SDO write 0x6040 = 0x009B (rising edge of bit 7): "
            f"frame {cob}#2B4060009B000000",
            f"node {n}: SDO read 0x6041 and 0x2040 every {RESET_POLL * 1000:g} ms until the "
            f"fault bit clears, at most {timeout:g} s",
            f"node {n}: SDO write 0x6040 = 0x0000: frame {cob}#2B40600000000000",
            f"node {n}: SDO read 0x6040 (verify) and 0x6041 (final state); the drive is never "
            "enabled",
        ]
    return steps


def clear_faults(link: Link, nodes: Sequence[int], timeout: float = RESET_TIMEOUT,
                 before: Sequence[NodeFaults] | None = None) -> list[ClearResult]:
    """The fault-reset sequence of DESIGN §7 on every node, nodes in parallel."""
    snapshot = list(before) if before is not None else read_faults(link, nodes)
    by_node = {nf.node_id: nf for nf in snapshot}
    # worker threads even for one node: Ctrl-C lands in this thread, and a sequence that
    # has begun always runs to its final 0x0000 (the safe point) before we report
    cond = threading.Condition()
    started: set[int] = set()
    finished: dict[int, ClearResult] = {}
    stop = False

    def job(n: int) -> ClearResult | None:
        with cond:
            if stop:
                return None
            started.add(n)
        r = clear_one(link, by_node[n], timeout)
        with cond:
            finished[n] = r
            cond.notify_all()
        return r

    pool = ThreadPoolExecutor(max_workers=max(1, min(16, len(nodes))))
    try:
        futures = [pool.submit(job, n) for n in nodes]
        results = [f.result() for f in futures]
    except KeyboardInterrupt:
        with cond:
            stop = True
            while started - set(finished):
                cond.wait(0.1)
        pool.shutdown(wait=False, cancel_futures=True)
        parts = [f"node {n} {finished[n].outcome.replace('_', ' ')}" for n in nodes
                 if n in finished]
        skipped = [n for n in nodes if n not in finished]
        if skipped:
            parts.append(f"not started: {', '.join(map(str, skipped))}")
        raise Interrupted("interrupted; " + "; ".join(parts),
                          done=sorted(finished), not_started=skipped) from None
    pool.shutdown(wait=True)
    return [r for r in results if r is not None]


def clear_one(link: Link, nf: NodeFaults, timeout: float = RESET_TIMEOUT,
              clock: Callable[[], float] = time.monotonic,
              sleep: Callable[[float], None] = time.sleep) -> ClearResult:
    """Reset one node's fault; never commands Operation Enabled; never retries a write."""
    model = link.model
    n = nf.node_id
    if nf.error is not None:
        return ClearResult(n, nf, "failed", nf.error.message, error=nf.error)
    sw_p, lf_p, cw_p = (model.param(x) for x in ("statusword", "last_fault", "controlword"))
    start = clock()
    try:
        state = nf.drive_state
        if state == "fault_reaction_active":
            # FAULT REACTION ACTIVE -> FAULT is automatic and cannot be commanded
            deadline = start + REACTION_TIMEOUT
            while state == "fault_reaction_active" and clock() < deadline:
                sleep(RESET_POLL)
                sw = link.read(n, sw_p)
                assert isinstance(sw, int)
                nf.statusword, state = sw, cia402.decode_state(sw)
        if not nf.faulted:
            return ClearResult(n, nf, "not_faulted", "no fault: nothing to clear",
                               drive_state=state)
        code = nf.active_code
        link.write(n, cw_p, cia402.CW_CLEAR)
        link.write(n, cw_p, cia402.CW_FAULT_RESET)
        deadline = clock() + timeout
        polls = 0
        sw_v: int = 0
        lf_v: int = code
        while True:
            values = link.read_many([n], [sw_p, lf_p])[n]
            polls += 1
            for v in values:
                if isinstance(v, TkError):
                    raise v
            sw_v, lf_v = int(values[0]), int(values[1])  # type: ignore[arg-type]
            if not sw_v & cia402.FAULT_BIT and lf_v == 0:
                break
            if clock() >= deadline:
                break
            sleep(RESET_POLL)
        link.write(n, cw_p, cia402.CW_CLEAR)
        final = link.read_many([n], [cw_p, sw_p])[n]
        for v in final:
            if isinstance(v, TkError):
                raise v
        cw_back, sw_final = int(final[0]), int(final[1])  # type: ignore[arg-type]
        elapsed = clock() - start
        end_state = cia402.decode_state(sw_final)
        if cw_back != cia402.CW_CLEAR:
            from tkcli.errors import VerifyError

            raise VerifyError(f"node {n}: controlword reads back 0x{cw_back:04X} after "
                              "writing 0x0000", node=n)
        if not sw_final & cia402.FAULT_BIT and lf_v == 0:
            f = model.fault(code)
            return ClearResult(n, nf, "cleared", f"cleared {f.hex} {f.name}", code=code,
                               drive_state=end_state, polls=polls, elapsed_s=elapsed)
        if not sw_final & cia402.FAULT_BIT:
            # the drive left FAULT but 0x2040 keeps a code: firmware that keeps the last one
            f = model.fault(code)
            return ClearResult(n, nf, "cleared", f"cleared {f.hex} {f.name} (0x2040 still "
                               f"reads 0x{lf_v:04X})", code=code, drive_state=end_state,
                               polls=polls, elapsed_s=elapsed)
        after = read_faults(link, [n])[0]
        still = after.active_code or code
        why = reason(model, still, after.live if after.error is None else nf.live)
        f = model.fault(still)
        return ClearResult(n, nf, "still_present", f"{f.hex} {f.name} still present: {why}",
                           code=still, drive_state=end_state, polls=polls,
                           elapsed_s=elapsed, after=after)
    except TkError as exc:
        return ClearResult(n, nf, "failed", exc.message, code=nf.active_code, error=exc,
                           elapsed_s=clock() - start)


# -- watch -----------------------------------------------------------------------------


@dataclass
class WatchEvent:
    t: float  # s since the watch started
    node_id: int
    kind: str  # "active" (at start), "emcy", "change" (seen by polling), "error"
    code: int = 0
    error_register: int | None = None
    drive_state: str | None = None
    previous: int | None = None  # for "change": the code before
    message: str = ""
    manufacturer: bytes = b""
    faulted: bool = False  # the node is (or, for an EMCY, went) into a fault
    latency_ms: float | None = None  # EMCY: from the frame's bus timestamp to its report


def decode_emcy(data: bytes) -> tuple[int, int, bytes] | None:
    """(error code, error register, manufacturer bytes) of an EMCY frame, or None."""
    if len(data) < 3:
        return None
    code, reg = struct.unpack_from("<HB", data)
    return code, reg, bytes(data[3:8])


def watch(link: Link, nodes: Sequence[int], duration: float | None, poll: float,
          clock: Callable[[], float] = time.monotonic,
          start: float | None = None) -> Iterator[WatchEvent]:
    """EMCY frames and polled fault changes of ``nodes`` until ``duration`` (None: forever).

    Listening starts before the first read, so an EMCY is never missed. ``poll`` = 0 reads
    nothing after the start (EMCY only; polling feeds a drive's fieldbus watchdog).
    Event times and ``duration`` count from ``start`` (a ``clock`` value; default: now).
    """
    wanted = {0x80 + n for n in nodes}
    start = clock() if start is None else start
    end = None if duration is None else start + duration
    # per node: (faulted, code), or None while the node does not answer
    known: dict[int, tuple[bool, int] | None] = {}
    with link.capture(lambda cob, data: cob in wanted) as cap:
        seen = 0

        def drain() -> Iterator[WatchEvent]:
            nonlocal seen
            frames = cap.snapshot()
            for f in frames[seen:]:
                decoded = decode_emcy(f.data)
                if decoded is None:
                    continue
                code, reg, extra = decoded
                nid = f.cob_id - 0x80
                known[nid] = (code != 0, code)
                latency = (time.time() - f.timestamp) * 1000.0
                # adapters with hardware clocks stamp in their own time base: drop those
                yield WatchEvent(clock() - start, nid, "emcy", code, reg, manufacturer=extra,
                                 faulted=code != 0,
                                 latency_ms=latency if 0 <= latency < 60_000 else None)
            seen = len(frames)

        for nf in read_faults(link, nodes):
            t = clock() - start
            if nf.error is not None:
                known[nf.node_id] = None
                yield WatchEvent(t, nf.node_id, "error", message=nf.error.message)
                continue
            known[nf.node_id] = (nf.faulted, nf.active_code if nf.faulted else 0)
            if nf.faulted:
                yield WatchEvent(t, nf.node_id, "active", nf.active_code, nf.error_register,
                                 nf.drive_state, faulted=True)
        yield from drain()
        next_poll = start + poll if poll > 0 else None
        state_refs = [link.model.param(x) for x in ("statusword", "last_fault")]
        while end is None or clock() < end:
            yield from drain()
            if next_poll is not None and clock() >= next_poll:
                next_poll += poll
                if next_poll < clock():  # a slow bus: skip the missed polls
                    next_poll = clock() + poll
                res = link.read_many(list(nodes), state_refs)
                yield from drain()  # an EMCY that came with the change explains it first
                for n in nodes:
                    yield from _poll_event(known, n, res[n], clock() - start)
            waits = [0.05]
            if end is not None:
                waits.append(end - clock())
            if next_poll is not None:
                waits.append(next_poll - clock())
            cap.since(seen, max(0.0, min(waits)))


def _poll_event(known: dict[int, tuple[bool, int] | None], n: int,
                values: list[Value | TkError], t: float) -> Iterator[WatchEvent]:
    sw, lf = values
    if isinstance(sw, TkError) or isinstance(lf, TkError):
        err = sw if isinstance(sw, TkError) else lf
        assert isinstance(err, TkError)
        if known.get(n, (False, 0)) is not None:
            known[n] = None
            yield WatchEvent(t, n, "error", message=err.message)
        return
    assert isinstance(sw, int) and isinstance(lf, int)
    faulted = is_faulted(sw, lf)
    now = (faulted, lf if faulted else 0)
    prev = known.get(n)
    if prev != now:
        known[n] = now
        yield WatchEvent(t, n, "change", now[1], drive_state=cia402.decode_state(sw),
                         previous=None if prev is None else prev[1], faulted=faulted)

