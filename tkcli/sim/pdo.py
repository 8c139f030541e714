"""PDOs and SYNC of the virtual actuator, as a CiA 402 drive has them for the cyclic
synchronous modes 8/9/10 (DESIGN §8; CiA 301 PDO and SYNC services).

The objects and their defaults are in the shipped EDS: 0x1005 COB-ID SYNC, 0x1400-0x1403
RPDO communication (COB-ID, transmission type), 0x1600-0x1603 RPDO mapping, 0x1800-0x1803
TPDO communication (COB-ID, transmission type, inhibit time, event timer, SYNC start
value), 0x1A00-0x1A03 TPDO mapping. The default mapping (one pair for the state machine,
one per cyclic-sync mode):

    RPDO1 0x200+id  255 (at once)      controlword 0x6040, modes of operation 0x6060
    RPDO2 0x300+id    1 (at next SYNC) controlword, target position 0x607A    (CSP)
    RPDO3 0x400+id    1                controlword, target velocity 0x60FF    (CSV)
    RPDO4 0x500+id    1                controlword, target torque 0x6071      (CST)
    TPDO1 0x180+id  255 (on change,    statusword 0x6041, modes of operation display 0x6061
                        and every 100 ms)
    TPDO2 0x280+id    1 (every SYNC)   statusword, position actual value 0x6064
    TPDO3 0x380+id    1                statusword, velocity actual value 0x606C
    TPDO4 0x480+id    1                statusword, torque actual value 0x6077

Rules, as CiA 301 gives them and CANopenNode implements them:
- PDOs and SYNC are exchanged only in NMT OPERATIONAL; the configuration is written only
  outside it (in OPERATIONAL: abort 0x08000022, "because of the present device state").
- A mapping changes only while its PDO is not valid (COB-ID bit 31 set) and its count
  (sub 0) is 0, else 0x06010000; an entry must name an existing object (0x06020000,
  0x06090011) that is PDO-mappable in the PDO's direction with its own length
  (0x06040041); more than 8 entries or 64 bits is 0x06040042.
- A valid PDO's CAN-ID cannot change (0x06090030), nor can it become a restricted CAN-ID
  or a 29-bit one; transmission types 241-253 are refused (no RTR); the inhibit time and
  the SYNC start value change only while the PDO is not valid.
- TPDO type 0: at a SYNC when its data changed; 1-240: every n-th SYNC; 254/255: on a
  change of its data (not closer than the inhibit time) and every event-timer period.
  RPDO type 0-240: taken at the next SYNC; 254/255: at once. A received RPDO counts as a
  command for the fieldbus watchdog (DESIGN §8). An RPDO shorter than its mapping is not
  taken (EMCY 0x8210); a longer one is taken (EMCY 0x8220).
- 0x1010 ``save`` stores the configuration, 0x1011 ``load`` brings the defaults back at
  the next reset, a reset (node or communication) reloads the stored configuration.

The configuration lives in the actuator state (``pdo``: active; ``pdo_saved``: EEPROM) as
the entries that differ from the EDS defaults. A COB-ID whose CAN-ID is the pre-defined one
(the EDS's ``$NODEID+base``) is kept with CAN-ID 0 (a restricted ID no PDO can have), so
it follows a change of the node ID, as CANopenNode keeps it.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from tkcli.sim import drive
from tkcli.sim.cia301 import Refused

if TYPE_CHECKING:
    from tkcli.sim.actuator import SimActuator
    from tkcli.sim.bench import Bench
    from tkcli.sim.state import ActuatorState

RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP, PDOS = 0x1400, 0x1600, 0x1800, 0x1A00, 4
SYNC_OBJECT = 0x1005
NOT_VALID, SYNC_GENERATE, EXTENDED, CAN_ID = 0x8000_0000, 0x4000_0000, 0x2000_0000, 0x7FF
MAX_ENTRIES, MAX_BITS = 8, 64
# CAN-IDs no PDO may use (CiA 301: NMT, SYNC/EMCY, TIME, SDO, NMT error control, LSS)
RESTRICTED = ((0x000, 0x07F), (0x101, 0x180), (0x581, 0x5FF), (0x601, 0x67F),
              (0x6E0, 0x6FF), (0x701, 0x7FF))

UNSUPPORTED_ACCESS = 0x06010000
NO_OBJECT, NO_SUB = 0x06020000, 0x06090011
NOT_MAPPABLE, TOO_LONG = 0x06040041, 0x06040042
INVALID_VALUE = 0x06090030
DEVICE_STATE = 0x08000022
PDO_LENGTH_ERROR, PDO_LENGTH_EXCEEDED = 0x8210, 0x8220  # EMCY codes (CiA 301)
COMMUNICATION_BIT = 0x10  # of the error register


# the objects of the PDO configuration (0x1005 and the 16 PDO objects)
CONFIGURABLE = frozenset({SYNC_OBJECT, *(base + n for base in (RPDO_COMM, RPDO_MAP, TPDO_COMM,
                                                               TPDO_MAP) for n in range(PDOS))})


def configurable(index: int) -> bool:
    """An object of the PDO configuration (looked up at every SDO request: a set)."""
    return index in CONFIGURABLE


def _key(index: int, sub: int) -> str:
    return f"{index:04X}:{sub}"


def restricted(can_id: int) -> bool:
    return any(lo <= can_id <= hi for lo, hi in RESTRICTED)


@dataclass(frozen=True)
class Pdo:
    """One PDO as configured now."""

    tx: bool  # a TPDO (the drive sends it); else an RPDO
    number: int  # 1-4
    cob_id: int  # the CAN-ID
    valid: bool
    trans_type: int
    inhibit_s: float
    event_timer_s: float
    entries: tuple[tuple[int, int, int], ...]  # (index, sub-index, bits)

    @property
    def length(self) -> int:
        return sum(bits for _, _, bits in self.entries) // 8

    @property
    def synchronous(self) -> bool:
        return self.trans_type <= 240


class PdoTable:
    """The PDO objects of the shipped EDS (defaults, mapping rules) and the configuration
    of one actuator read and written through them."""

    def __init__(self, od: Any) -> None:
        self.od = od
        # per actuator: the configuration dict and node ID it was resolved for, and the
        # RPDOs and TPDOs (the bench looks at them at every frame, SYNC and tick)
        self._resolved: dict[int, tuple[dict[str, int], int, list[Pdo], list[Pdo]]] = {}
        self._defaults: dict[str, int] = {}  # stored form
        self._bases: dict[int, int] = {}  # communication object -> pre-defined base CAN-ID
        for index in [SYNC_OBJECT, *(base + n for base in (RPDO_COMM, RPDO_MAP, TPDO_COMM,
                                                           TPDO_MAP) for n in range(PDOS))]:
            obj = od[index]
            subs = obj.subindices.values() if hasattr(obj, "subindices") else [obj]
            for var in subs:
                raw = str(var.default_raw or "0").replace(" ", "").upper()
                if "$NODEID" in raw:
                    self._bases[index] = int(re.sub(r"\+?\$NODEID\+?", "", raw), 0) & CAN_ID
                    value = int(re.sub(r"\+?\$NODEID\+?", "", raw), 0) & ~CAN_ID
                else:
                    value = int(raw, 0)
                self._defaults[_key(index, var.subindex)] = value

    # -- values ----------------------------------------------------------------------------

    def get(self, a: ActuatorState, index: int, sub: int) -> int:
        """The value of a configuration object now (a COB-ID with its CAN-ID resolved)."""
        key = _key(index, sub)
        stored = a.pdo.get(key, self._defaults.get(key, 0))
        base = self._bases.get(index)
        if base is not None and sub == 1 and stored & CAN_ID == 0:
            return stored | (base + a.node_id)
        return stored

    def _put(self, a: ActuatorState, index: int, sub: int, value: int) -> None:
        key = _key(index, sub)
        base = self._bases.get(index)
        if base is not None and sub == 1 and value & CAN_ID == base + a.node_id:
            value &= ~CAN_ID
        if value == self._defaults.get(key):
            a.pdo.pop(key, None)
        else:
            a.pdo[key] = value
        self._resolved.pop(a.uid, None)

    def pdo(self, a: ActuatorState, tx: bool, number: int) -> Pdo:
        comm = (TPDO_COMM if tx else RPDO_COMM) + number - 1
        mapping = (TPDO_MAP if tx else RPDO_MAP) + number - 1
        cob = self.get(a, comm, 1)
        count = min(self.get(a, mapping, 0), MAX_ENTRIES)
        entries = []
        for sub in range(1, count + 1):
            e = self.get(a, mapping, sub)
            entries.append((e >> 16, e >> 8 & 0xFF, e & 0xFF))
        inhibit = self.get(a, comm, 3) / 10_000 if tx else 0.0
        timer = self.get(a, comm, 5) / 1000 if tx else 0.0
        return Pdo(tx, number, cob & CAN_ID, not cob & NOT_VALID, self.get(a, comm, 2),
                   inhibit, timer, tuple(entries))

    def pdos(self, a: ActuatorState, tx: bool) -> list[Pdo]:
        """The four TPDOs or RPDOs as configured now."""
        held = self._resolved.get(a.uid)
        # a reset replaces the dict, a node-ID change moves the pre-defined COB-IDs
        if held is None or held[0] is not a.pdo or held[1] != a.node_id:
            held = (a.pdo, a.node_id, [self.pdo(a, False, n) for n in range(1, PDOS + 1)],
                    [self.pdo(a, True, n) for n in range(1, PDOS + 1)])
            self._resolved[a.uid] = held
        return held[3] if tx else held[2]

    def sync_cob(self, a: ActuatorState) -> int:
        return self.get(a, SYNC_OBJECT, 0) & CAN_ID

    # -- SDO writes --------------------------------------------------------------------------

    def write(self, a: ActuatorState, index: int, sub: int, value: int) -> None:
        """A configuration write from a master, checked as CiA 301 says (Refused)."""
        if a.nmt == "operational":
            raise Refused(DEVICE_STATE)
        if index == SYNC_OBJECT:
            if value & (SYNC_GENERATE | EXTENDED) or restricted(value & CAN_ID):
                raise Refused(INVALID_VALUE)  # a SYNC consumer only, 11-bit IDs only
        elif index < RPDO_MAP or TPDO_COMM <= index < TPDO_MAP:
            self._write_comm(a, index, sub, value)
        else:
            self._write_map(a, index, sub, value)
        self._put(a, index, sub, value)

    def _write_comm(self, a: ActuatorState, index: int, sub: int, value: int) -> None:
        valid = not self.get(a, index, 1) & NOT_VALID
        if sub == 1:
            if value & EXTENDED:
                raise Refused(INVALID_VALUE)
            now = self.get(a, index, 1)
            if not value & NOT_VALID and (restricted(value & CAN_ID) or
                                          (valid and value & CAN_ID != now & CAN_ID)):
                raise Refused(INVALID_VALUE)
        elif sub == 2:
            if 241 <= value <= 253:
                raise Refused(INVALID_VALUE)
        elif sub in (3, 6) and (valid or (sub == 6 and value > 240)):
            raise Refused(INVALID_VALUE)

    def _write_map(self, a: ActuatorState, index: int, sub: int, value: int) -> None:
        tx = index >= TPDO_MAP
        comm = index - RPDO_MAP + RPDO_COMM if not tx else index - TPDO_MAP + TPDO_COMM
        if not self.get(a, comm, 1) & NOT_VALID:
            raise Refused(UNSUPPORTED_ACCESS)  # a valid PDO's mapping is fixed
        if sub == 0:
            if value > MAX_ENTRIES:
                raise Refused(TOO_LONG)
            bits = 0
            for k in range(1, value + 1):
                entry = self.get(a, index, k)
                self._check_entry(entry, tx)
                bits += entry & 0xFF
            if bits > MAX_BITS:
                raise Refused(TOO_LONG)
            return
        if self.get(a, index, 0) != 0:
            raise Refused(UNSUPPORTED_ACCESS)  # sub 0 first to 0 (CiA 301)
        if value:
            self._check_entry(value, tx)

    def _check_entry(self, entry: int, tx: bool) -> None:
        index, sub, bits = entry >> 16, entry >> 8 & 0xFF, entry & 0xFF
        if index not in self.od:
            raise Refused(NO_OBJECT)
        obj = self.od[index]
        if hasattr(obj, "subindices"):
            if sub not in obj:
                raise Refused(NO_SUB)
            obj = obj[sub]
        elif sub:
            raise Refused(NO_SUB)
        direction = obj.readable if tx else obj.writable
        if not (obj.pdo_mappable and direction and bits == len(obj)):
            raise Refused(NOT_MAPPABLE)


_tables: dict[int, tuple[Any, PdoTable]] = {}


def table_for(od: Any) -> PdoTable:
    """The table of an object dictionary, built once (a bench shares one dictionary)."""
    held = _tables.get(id(od))
    if held is None or held[0] is not od:
        held = (od, PdoTable(od))
        _tables[id(od)] = held
    return held[1]


class PdoEngine:
    """The PDO and SYNC traffic of one bench: receives RPDOs and SYNC, sends TPDOs.

    What a drive keeps only while it runs (no state file): the last data each TPDO sent
    and when, its SYNC counter, and the RPDOs waiting for the next SYNC."""

    def __init__(self) -> None:
        self._last: dict[tuple[int, int], tuple[bytes, float]] = {}
        self._syncs: dict[tuple[int, int], int] = {}
        self._waiting: dict[int, dict[int, tuple[Pdo, bytes]]] = {}

    def forget(self, act: SimActuator) -> None:
        """A reset or a state change out of OPERATIONAL: nothing carries over."""
        uid = act.state.uid
        for n in range(1, PDOS + 1):
            self._last.pop((uid, n), None)
            self._syncs.pop((uid, n), None)
        self._waiting.pop(uid, None)

    # -- from the bus ------------------------------------------------------------------------

    def on_frame(self, bench: Bench, rate: int, cob_id: int, data: bytes) -> None:
        """A frame other than NMT: a SYNC or an RPDO of an OPERATIONAL actuator."""
        if 0x580 < cob_id < 0x680:
            return  # SDO, never a PDO (restricted IDs)
        now = bench.clock()
        for act in bench.actuators:
            a = act.state
            # the bench decides who hears a frame at this bitrate
            if a.nmt != "operational" or a.kind != "tk" or not bench._hears(act, rate):
                continue
            table = table_for(act.od)
            if cob_id == table.sync_cob(a):
                self._sync(bench, act, now)
                continue
            for p in table.pdos(a, tx=False):
                if p.valid and p.cob_id == cob_id:
                    self._receive(bench, act, p, data, now)

    def _receive(self, bench: Bench, act: SimActuator, p: Pdo, data: bytes,
                 now: float) -> None:
        a = act.state
        if len(data) < p.length:
            act._send(0x80 + a.node_id, struct.pack(
                "<HB5x", PDO_LENGTH_ERROR, a.error_register | COMMUNICATION_BIT))
            return
        if len(data) > p.length:
            act._send(0x80 + a.node_id, struct.pack(
                "<HB5x", PDO_LENGTH_EXCEEDED, a.error_register | COMMUNICATION_BIT))
        if p.synchronous:
            self._waiting.setdefault(a.uid, {})[p.number] = (p, bytes(data[:p.length]))
            return
        self._apply(bench, act, p, data, now)

    def _apply(self, bench: Bench, act: SimActuator, p: Pdo, data: bytes, now: float) -> None:
        bench._advance(act, now)  # the joint runs up to now before it takes the command
        offset = 0
        for index, sub, bits in p.entries:
            size = bits // 8
            try:
                act.write(index, sub, bytes(data[offset:offset + size]), from_pdo=True)
            except Refused:
                pass  # a value the drive cannot take is dropped, the others are taken
            offset += size
        drive.on_command(act.state, now)
        self.check(bench, act)

    def _sync(self, bench: Bench, act: SimActuator, now: float) -> None:
        a = act.state
        for p, data in self._waiting.pop(a.uid, {}).values():
            self._apply(bench, act, p, data, now)
        bench._advance(act, now)  # sampled at the SYNC
        for p in table_for(act.od).pdos(a, tx=True):
            if not p.valid or not p.synchronous:
                continue
            key = (a.uid, p.number)
            payload = _sample(act, p)
            if payload is None:
                continue
            if p.trans_type == 0:
                last = self._last.get(key)
                if last is not None and last[0] == payload:
                    continue
            else:
                count = self._syncs.get(key, 0) + 1
                self._syncs[key] = count
                if count < p.trans_type:
                    continue
                self._syncs[key] = 0
            self._send(act, p, payload, now)

    # -- event-driven TPDOs ------------------------------------------------------------------

    def started(self, bench: Bench, act: SimActuator) -> None:
        """Entered OPERATIONAL: every event-driven TPDO sends its data once."""
        self.forget(act)
        self.check(bench, act)

    def check(self, bench: Bench, act: SimActuator) -> None:
        """Send the event-driven TPDOs whose data changed or whose event timer is due."""
        a = act.state
        if a.nmt != "operational" or a.kind != "tk" or not a.powered:
            return
        now = bench.clock()
        for p in table_for(act.od).pdos(a, tx=True):
            if not p.valid or p.synchronous:
                continue
            payload = _sample(act, p)
            if payload is None:
                continue
            last = self._last.get((a.uid, p.number))
            if last is not None:
                data, t = last
                if now - t < p.inhibit_s:
                    continue
                due = p.event_timer_s > 0 and now - t >= p.event_timer_s
                if data == payload and not due:
                    continue
            self._send(act, p, payload, now)

    def tick(self, bench: Bench) -> None:
        for act in bench.actuators:
            if act.state.nmt == "operational":
                self.check(bench, act)

    def _send(self, act: SimActuator, p: Pdo, payload: bytes, now: float) -> None:
        self._last[(act.state.uid, p.number)] = (payload, now)
        act._send(p.cob_id, payload)


def _sample(act: SimActuator, p: Pdo) -> bytes | None:
    """The TPDO's data now, each object as an SDO upload would give it."""
    out = bytearray()
    try:
        for index, sub, bits in p.entries:
            out += bytes(act.node.get_data(index, sub))[:bits // 8]
    except Exception:  # an object the node cannot serve now: no TPDO this time
        return None
    return bytes(out)
