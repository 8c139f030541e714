"""Frames in, events out: the CANopen services of CiA 301/305 and the TK objects.

``feed`` takes frames in trace order; events come out of ``out`` in time order: an event
that happens while an SDO transfer is open waits until that transfer's own event (timed
at its request) is out, so lines never go back in time.
"""

from __future__ import annotations

import datetime
import heapq
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

from tkcli.device.emcy import TK_FORM, decode_emcy, error_class, error_register_bits
from tkcli.device.model import DeviceModel
from tkcli.link.frames import NMT_NAMES, NMT_STATES
from tkcli.trace import events as ev
from tkcli.trace.events import Event, Fields
from tkcli.trace.objects import TK, NodeBook
from tkcli.trace.pdo import PdoBook
from tkcli.trace.source import ERROR, EXTENDED, REMOTE, RawFrame
from tkcli.trace.transfers import NO_ANSWER, SdoTracker

LSS_MASTER, LSS_SLAVE = 0x7E5, 0x7E4
FASTSCAN, FASTSCAN_CONFIRM = 0x51, 0x80  # CiA 305: a fastscan request; its bit check "all"
TIME_COB = 0x100
_EXPIRY_STEP = 0.01  # s of trace time between checks for unanswered SDO requests
_SWEEP_WAIT = 0.2  # s (+ the SDO timeout): a sweep whose last miss is this old is over
_AFTER_MAX = 256  # events of other kinds held behind an open sweep, at most
_BATCH = 32  # events handed on together (few: they die young, before the GC looks)
_TIME_EPOCH = datetime.datetime(1984, 1, 1, tzinfo=datetime.timezone.utc)  # CiA 301 TIME

# CiA 305 command specifiers (canopen-notes §2.2)
_LSS_MASTER = {
    0x04: "switch state global", 0x40: "switch state selective: vendor",
    0x41: "switch state selective: product", 0x42: "switch state selective: revision",
    0x43: "switch state selective: serial", 0x11: "configure node-ID",
    0x13: "configure bit timing", 0x15: "activate bit timing",
    0x17: "store configuration", 0x5A: "inquire vendor", 0x5B: "inquire product",
    0x5C: "inquire revision", 0x5D: "inquire serial", 0x5E: "inquire node-ID",
    0x46: "identify remote slave: vendor", 0x47: "identify remote slave: product",
    0x48: "identify remote slave: revision low", 0x49: "identify remote slave: revision high",
    0x4A: "identify remote slave: serial low", 0x4B: "identify remote slave: serial high",
    0x4C: "identify non-configured remote slave", 0x51: "fastscan",
}
_LSS_SLAVE = {
    0x44: "switch state selective: confirmed", 0x11: "configure node-ID: answer",
    0x13: "configure bit timing: answer", 0x17: "store configuration: answer",
    0x5A: "vendor", 0x5B: "product", 0x5C: "revision", 0x5D: "serial", 0x5E: "node-ID",
    0x4F: "identify: a slave answers", 0x50: "identify non-configured: a slave answers",
}
# services whose byte 1-4 is a U32 (identity parts) or byte 1 a value (mode, node-ID,
# an answer's error code)
_LSS_WORD_MASTER = {0x40, 0x41, 0x42, 0x43, 0x46, 0x47, 0x48, 0x49, 0x4A, 0x4B}
_LSS_WORD_SLAVE = {0x5A, 0x5B, 0x5C, 0x5D}
_LSS_BYTE_MASTER = {0x04, 0x11}
_LSS_BYTE_SLAVE = {0x5E, 0x11, 0x13, 0x17}


def _kinds() -> tuple[list[str], list[int | None]]:
    """The kind and the node of each 11-bit COB-ID (CiA 301's pre-defined connection set)."""
    kind: list[str] = []
    node: list[int | None] = []
    for cob in range(2048):
        n: int | None = cob & 0x7F
        if cob == 0:
            k, n = ev.NMT, None
        elif cob == 0x80:
            k, n = ev.SYNC, None
        elif 0x81 <= cob <= 0xFF:
            k = ev.EMCY
        elif cob == TIME_COB:
            k, n = ev.TIME, None
        elif 0x181 <= cob <= 0x57F and n:
            k = ev.PDO
        elif 0x581 <= cob <= 0x5FF or 0x601 <= cob <= 0x67F:
            k = ev.SDO
        elif 0x701 <= cob <= 0x77F:
            k = ev.HB
        elif cob in (LSS_MASTER, LSS_SLAVE):
            k, n = ev.LSS, None
        else:
            k, n = ev.RAW, None
        kind.append(k)
        node.append(n)
    return kind, node


KIND_OF, NODE_OF = _kinds()


@dataclass
class _LssState:
    """What the LSS frames so far say about the slave in configuration state."""

    parts: dict[int, int] = field(default_factory=dict)  # 0 vendor .. 3 serial
    fastscan: tuple[int, int, int, int] | None = None  # the last request (id, check, sub, next)
    selected: tuple[int, int, int, int] | None = None  # its whole LSS address
    node_id: int | None = None  # the node-ID last configured


def _swept(sweep: list[Event]) -> Event:
    """One event for the unanswered reads of one object on several nodes."""
    first = sweep[0]
    if len(sweep) == 1:
        return first
    nodes = sorted(e.node for e in sweep if e.node is not None)
    fields = dict(first.fields)
    fields["nodes"] = list(nodes)
    fields["detail"] = f"{len(nodes)} nodes: free IDs, or silent"
    frames = [f for e in sweep for f in e.frames]
    return Event(first.t, ev.SDO, None, fields, frames, first.seq)


def frame_kind(cob: int, flags: int, data: bytes) -> tuple[str, int | None]:
    """The kind and node a frame counts under in the statistics (an NMT command under
    the node it addresses; a broadcast under the bus)."""
    if flags & ERROR:
        return ev.ERROR, None
    if flags & EXTENDED or cob > 0x7FF:
        return ev.RAW, None
    if cob == 0 and len(data) == 2 and 1 <= data[1] <= 127:
        return ev.NMT, data[1]
    return KIND_OF[cob], NODE_OF[cob]


class Decoder:
    """Decodes one trace; see the module docstring."""

    def __init__(self, model: DeviceModel, *, tk_nodes: frozenset[int] = frozenset(),
                 tk_all: bool = False, all_heartbeats: bool = False,
                 sdo_timeout: float = 1.0) -> None:
        self.model = model
        self.book = NodeBook(model, tk_nodes, tk_all)
        self.pdos = PdoBook(self.book)
        self._fast_pdos = self.pdos.fast
        self.out: list[Event] = []
        self._held: list[Event] = []
        self._sweep: list[Event] = []  # unanswered reads of one object, node after node
        self._after: list[Event] = []  # other events while a sweep is open: they follow it
        self._sweep_due = False
        self._seq = 0
        self.sdo = SdoTracker(self.book, self.pdos, self._emit, self._next_seq, sdo_timeout)
        self.all_heartbeats = all_heartbeats
        self._states: dict[int, int] = {}
        self._lss_at = _LssState()
        self._checked = 0.0
        self.frames = 0  # read by run()
        self.last_t = 0.0  # the time of the last frame run() read
        handlers: list[Callable[[float, int, bytes], None]] = []
        for cob in range(2048):
            k = KIND_OF[cob]
            handlers.append({ev.NMT: self._nmt, ev.SYNC: self._sync, ev.EMCY: self._emcy,
                             ev.TIME: self._time, ev.PDO: self._pdo, ev.HB: self._hb,
                             ev.LSS: self._lss}.get(k, self._raw))
        for cob in range(0x581, 0x600):
            handlers[cob] = self._sdo_answer
        for cob in range(0x601, 0x680):
            handlers[cob] = self._sdo_request
        self._handlers = handlers

    # -- the stream --------------------------------------------------------------------------

    def feed(self, t: float, cob: int, data: bytes, flags: int) -> None:
        if flags:
            self._special(t, cob, data, flags)
        elif cob < 2048:
            self._handlers[cob](t, cob, data)
        else:
            self._raw(t, cob, data)
        if self.sdo.open and t - self._checked > _EXPIRY_STEP:
            self._checked = t
            self.sdo.expire(t)

    def run(self, frames: Iterable[RawFrame], *, until: float | None = None,
            on_frame: Callable[[float, int, bytes, int], None] | None = None) \
            -> Iterator[list[Event]]:
        """Decode a whole trace: lists of events in time order, the held ones at its end.

        Times are seconds since the first frame; frames after ``until`` are not read.
        ``on_frame`` sees every frame read (the statistics). The hot path of a log: one
        loop with every lookup bound once, the events handed on in batches."""
        handlers = self._handlers
        special, raw = self._special, self._raw
        out = self.out
        pending = self.sdo.open
        t0: float | None = None
        t = 0.0
        count = 0
        for ts, cob, data, flags in frames:
            if t0 is None:
                t0 = ts
            t = ts - t0
            if until is not None and t > until:
                break
            count += 1
            if flags:
                special(t, cob, data, flags)
            elif cob < 2048:
                handlers[cob](t, cob, data)
            else:
                raw(t, cob, data)
            if on_frame is not None:
                on_frame(t, cob, data, flags)
            if pending and t - self._checked > _EXPIRY_STEP:
                self._checked = t
                self.sdo.expire(t)
            if len(out) >= _BATCH:
                yield self.take()
        self.frames, self.last_t = count, t
        self.finish()
        yield self.take(final=True)

    def advance(self, t: float) -> None:
        """Trace time has moved on with no frame (live): unanswered requests expire, and
        a sweep of unanswered reads that stopped growing comes out at the next take."""
        if self.sdo.open:
            self.sdo.expire(t)
        if self._sweep and t - self._sweep[-1].t > _SWEEP_WAIT + self.sdo.timeout:
            self._sweep_due = True

    def finish(self) -> None:
        """The trace ended: open transfers are unanswered; every held event comes out
        (through :meth:`take` with ``final``)."""
        self.sdo.finish()
        self._release()

    def take(self, final: bool = False) -> list[Event]:
        """The events ready now (in time order); ``final``: the trace has ended."""
        out = list(self.out)
        self.out.clear()
        if self.sdo.misses or self._sweep:
            self.sdo.misses = 0
            out = self._sweeps(out, final or self._sweep_due)
            self._sweep_due = False
        return out

    def _sweeps(self, events: list[Event], final: bool) -> list[Event]:
        """Consecutive unanswered reads of one object on several nodes (a scan's probes of
        the free IDs) become one event; a sweep is held until an SDO event that is not
        part of it (or the end) closes it. Other kinds of event meanwhile (a heartbeat
        between two probes) follow it."""
        out: list[Event] = []
        sweep, after = self._sweep, self._after
        for e in events:
            if e.kind != ev.SDO:
                if sweep and (len(after) >= _AFTER_MAX or
                              e.t - sweep[-1].t > _SWEEP_WAIT + self.sdo.timeout):
                    out.append(_swept(sweep))  # the probes are long over
                    out += after
                    sweep, after = [], []
                (after if sweep else out).append(e)
                continue
            miss = e.fields.get("result") == NO_ANSWER and e.fields.get("action") == "read"
            if miss and sweep and e.fields["object"] == sweep[0].fields["object"] and \
                    all(e.node != x.node for x in sweep):
                sweep.append(e)
                continue
            if sweep:
                out.append(_swept(sweep))
                out += after
                sweep, after = [], []
            if miss:
                sweep = [e]
            else:
                out.append(e)
        if final and sweep:
            out.append(_swept(sweep))
            out += after
            sweep, after = [], []
        self._sweep, self._after = sweep, after
        return out

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _emit(self, event: Event) -> None:
        if self.sdo.open or self._held:
            heapq.heappush(self._held, event)
            self._release()
        else:
            self.out.append(event)

    def _release(self) -> None:
        held = self._held
        oldest = self.sdo.oldest()
        if oldest is None:
            while held:
                self.out.append(heapq.heappop(held))
            return
        while held and (held[0].t, held[0].seq) < oldest:
            self.out.append(heapq.heappop(held))

    def _event(self, t: float, kind: str, node: int | None, fields: Fields, cob: int,
               data: bytes) -> None:
        self._seq += 1
        self._emit(Event(t, kind, node, fields, [(cob, data)], self._seq))

    # -- services ----------------------------------------------------------------------------

    def _special(self, t: float, cob: int, data: bytes, flags: int) -> None:
        if flags & ERROR:
            self._event(t, ev.ERROR, None, {}, cob, data)
            return
        if flags & REMOTE and not flags & EXTENDED and 0x701 <= cob <= 0x77F:
            if self.all_heartbeats:
                self._event(t, ev.HB, cob - 0x700, {"guard_request": True, "nmt_state": None,
                                                    "nmt_state_value": None,
                                                    "previous": None, "boot_up": False},
                            cob, data)
            return
        self._raw(t, cob, data, flags)

    def _raw(self, t: float, cob: int, data: bytes, flags: int = 0) -> None:
        self._event(t, ev.RAW, None, {"data_hex": data.hex().upper(),
                                      "extended": bool(flags & EXTENDED),
                                      "remote": bool(flags & REMOTE)}, cob, data)

    def _nmt(self, t: float, cob: int, data: bytes) -> None:
        if len(data) != 2:
            self._raw(t, cob, data)
            return
        cs, target = data[0], data[1]
        self._event(t, ev.NMT, target if 1 <= target <= 127 else None,
                    {"command": NMT_NAMES.get(cs, "unknown"), "command_value": cs,
                     "command_hex": f"0x{cs:02X}", "target": target,
                     "broadcast": target == 0},
                    cob, data)

    def _sync(self, t: float, cob: int, data: bytes) -> None:
        if len(data) > 1:
            self._raw(t, cob, data)
            return
        self._event(t, ev.SYNC, None, {"counter": data[0] if data else None}, cob, data)

    def _time(self, t: float, cob: int, data: bytes) -> None:
        if len(data) != 6:
            self._raw(t, cob, data)
            return
        ms = struct.unpack_from("<I", data)[0] & 0x0FFFFFFF
        days = struct.unpack_from("<H", data, 4)[0]
        at = _TIME_EPOCH + datetime.timedelta(days=days, milliseconds=ms)
        self._event(t, ev.TIME, None, {"ms_after_midnight": ms, "days_since_1984": days,
                                       "time": at.isoformat().replace("+00:00", "Z")},
                    cob, data)

    def _hb(self, t: float, cob: int, data: bytes) -> None:
        node = cob - 0x700
        if len(data) != 1:
            self._raw(t, cob, data)
            return
        state = data[0] & 0x7F
        previous = self._states.get(node)
        if state == previous and not self.all_heartbeats:
            return
        self._states[node] = state
        fields: Fields = {"guard_request": False,
                          "nmt_state": NMT_STATES.get(state, "unknown"),
                          "nmt_state_value": state,
                          "previous": None if previous is None or state == 0 else
                          NMT_STATES.get(previous, "unknown"),
                          "boot_up": state == 0}
        if data[0] & 0x80:
            fields["toggle"] = True
        self._event(t, ev.HB, node, fields, cob, data)

    def _emcy(self, t: float, cob: int, data: bytes) -> None:
        node = cob - 0x80
        em = decode_emcy(self.model, data)
        if em is None:
            self._raw(t, cob, data)
            return
        tk = self.book.info(node).kind == TK
        fields: Fields = {
            "error_code": em.code, "error_code_hex": f"0x{em.code:04X}",
            "error_class": error_class(em.code),
            "error_register": em.error_register,
            "error_register_hex": f"0x{em.error_register:02X}",
            "error_register_bits": list(error_register_bits(em.error_register)),
            "manufacturer_hex": em.manufacturer.hex().upper(),
            "reset": em.reset, "form": em.form if tk else "cia301"}
        fault = None
        fields["error_name"] = None
        if tk and em.tk_code:
            fault = self.model.fault(em.tk_code)
            if em.form == TK_FORM:
                fields["error_class"] = None  # the code is the TK code itself, no CiA class
            elif fault.known and fault.emcy == em.code:
                fields["error_name"] = fault.emcy_name
        elif not tk and em.tk_code and self.book.info(node).kind != "foreign":
            fields["note"] = (f"node {node} not identified as a TK actuator: the "
                              f"manufacturer field is not read as a TK fault (--tk {node} "
                              "if it is one)")
        self._seq += 1
        self._emit(Event(t, ev.EMCY, node, fields, [(cob, data)], self._seq, fault))

    def _pdo(self, t: float, cob: int, data: bytes) -> None:
        # the hot path of a running robot's trace: a PDO whose mapping is compiled
        fast = self._fast_pdos.get(cob)
        if fast is not None and fast[1].version == self.book.version:
            node = fast[0]
            try:
                fields: Fields = {"pdo": fast[1].name, "values": fast[2](data)}
            except struct.error:
                fields = self.pdos.decode(node, fast[3], fast[4], data)
        else:
            got = self.pdos.decode_frame(cob, data)
            if got is None:
                self._raw(t, cob, data)
                return
            node, fields = got
        self._seq += 1
        e = Event(t, ev.PDO, node, fields, [(cob, data)], self._seq)
        if self.sdo.open or self._held:
            self._emit(e)
        else:
            self.out.append(e)

    def _lss(self, t: float, cob: int, data: bytes) -> None:
        if not data:
            self._raw(t, cob, data)
            return
        cs = data[0]
        master = cob == LSS_MASTER
        service = (_LSS_MASTER if master else _LSS_SLAVE).get(cs)
        fields: Fields = {"from": "master" if master else "slave", "cs": cs,
                          "cs_hex": f"0x{cs:02X}",
                          "service": service or f"command 0x{cs:02X}",
                          "data_hex": data.hex().upper(), "value": None}
        words = _LSS_WORD_MASTER if master else _LSS_WORD_SLAVE
        octets = _LSS_BYTE_MASTER if master else _LSS_BYTE_SLAVE
        if cs in words and len(data) >= 5:
            fields["value"] = struct.unpack_from("<I", data, 1)[0]
        elif cs in octets and len(data) >= 2:
            fields["value"] = data[1]
        news = self._lss_identity(master, cs, data)
        if news is not None:
            fields["identity"] = news
        self._event(t, ev.LSS, None, fields, cob, data)

    def _lss_identity(self, master: bool, cs: int, data: bytes) -> str | None:
        """Follow which slave LSS selected (its whole address, by switch state selective
        or fastscan) so the node-ID it is configured with is known to be that device:
        the trace then knows a TK actuator there with no 0x1018 read (an `lss assign`,
        a commissioning). The news, when a node-ID was confirmed."""
        lss = self._lss_at
        if master:
            if 0x40 <= cs <= 0x43 and len(data) >= 5:  # vendor, product, revision, serial
                if cs == 0x40:
                    lss.parts.clear()
                lss.parts[cs - 0x40] = struct.unpack_from("<I", data, 1)[0]
            elif cs == FASTSCAN and len(data) >= 8:
                lss.fastscan = (struct.unpack_from("<I", data, 1)[0], data[5], data[6],
                                data[7])
                if data[5] == FASTSCAN_CONFIRM:
                    lss.parts.clear()
            elif cs == 0x04:  # switch state global: nobody (waiting) or everybody
                lss.selected = None
            elif cs == 0x11 and len(data) >= 2:
                lss.node_id = data[1]
            return None
        if cs == 0x44 and len(lss.parts) == 4:  # selective: the addressed slave confirms
            lss.selected = (lss.parts[0], lss.parts[1], lss.parts[2], lss.parts[3])
        elif cs == 0x4F and lss.fastscan is not None:
            value, bit_check, sub, nxt = lss.fastscan
            lss.fastscan = None
            if bit_check == 0 and sub <= 3:  # a slave matched this part in full
                lss.parts[sub] = value
                if nxt < sub and len(lss.parts) == 4:  # ...and the last: it is selected
                    lss.selected = (lss.parts[0], lss.parts[1], lss.parts[2], lss.parts[3])
        elif cs == 0x11 and len(data) >= 2 and data[1] == 0 and lss.selected is not None \
                and lss.node_id is not None and 1 <= lss.node_id <= 127:
            vendor, product, _, serial = lss.selected
            return self.book.learn_lss(lss.node_id, vendor, product, serial)
        return None

    def _sdo_request(self, t: float, cob: int, data: bytes) -> None:
        self.sdo.request(t, cob - 0x600, data)

    def _sdo_answer(self, t: float, cob: int, data: bytes) -> None:
        self.sdo.answer(t, cob - 0x580, data)
