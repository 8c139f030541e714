"""The CiA 305 LSS slave of a simulated actuator (``sim init --lss``), after CANopenNode's
CO_LSSslave (canopen-notes §2.2): switch state global and selective, configure node ID and
bit timing, store, activate bit timing, inquire, identify, fastscan.

Its configuration-state bookkeeping is RAM that no tool sees across invocations, so it
lives here and not in the state file; what a test asks afterwards (how often the slave was
selected, configured, stored) is counted in :class:`ActuatorState`. Without ``--lss`` an
actuator has no LSS slave and ignores 0x7E5, as the shipped EDS (``LSS_Supported=0``) says.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from tkcli.device.model import DeviceModel
from tkcli.sim.state import UNCONFIGURED, ActuatorState

MASTER = 0x7E5  # master -> slaves
SLAVE = 0x7E4  # slave -> master

WAITING, CONFIGURATION = 0, 1
# command specifiers (CANopenNode 305/CO_LSS.h)
SWITCH_GLOBAL = 0x04
SELECT = (0x40, 0x41, 0x42, 0x43)  # vendor, product, revision, serial
SELECTED = 0x44
CONFIGURE_NODE_ID, CONFIGURE_BIT_TIMING, ACTIVATE_BIT_TIMING, STORE = 0x11, 0x13, 0x15, 0x17
IDENTIFY = (0x46, 0x47, 0x48, 0x49, 0x4A, 0x4B)  # vendor, product, rev lo/hi, serial lo/hi
IDENTIFY_NON_CONFIGURED = 0x4C
IDENTIFIED, NON_CONFIGURED = 0x4F, 0x50
FASTSCAN = 0x51
FASTSCAN_CONFIRM = 0x80
INQUIRE = {0x5A: 0, 0x5B: 1, 0x5C: 2, 0x5D: 3}  # -> index into the LSS address
INQUIRE_NODE_ID = 0x5E
# CiA 305 bit timing table (selector 0): index -> bit/s; 5 is reserved, 9 auto-detect
BIT_TIMING = {0: 1_000_000, 1: 800_000, 2: 500_000, 3: 250_000, 4: 125_000, 6: 50_000,
              7: 20_000, 8: 10_000}
MAX_NODE_ID = 63  # 0x2001 of the TK firmware


class LssSlave:
    """One actuator's LSS slave; ``on_request`` returns ``"reset-comm"`` when the node must
    reset its communication (an unconfigured node that got an ID, switched to waiting)."""

    def __init__(self, state: ActuatorState, model: DeviceModel,
                 send: Callable[[int, bytes], None]) -> None:
        self.state = state
        self.model = model
        self._send = send
        self.reset()

    def reset(self) -> None:
        """Power-on and reset communication: waiting state, nothing selected."""
        self.mode = WAITING
        self._select: list[int | None] = [None] * 4
        self._identify: list[int | None] = [None] * 6
        self._fastscan_pos = 0

    @property
    def address(self) -> tuple[int, int, int, int]:
        a = self.state
        return a.vendor_id, a.product_code, a.revision, a.serial

    @property
    def pending_id(self) -> int:
        return int(self.state.ram.get("node_id", self.state.node_id))

    def _answer(self, cs: int, *payload: int) -> None:
        data = bytes([cs, *payload])
        self._send(SLAVE, data + b"\0" * (8 - len(data)))

    def _enter_configuration(self) -> None:
        if self.mode != CONFIGURATION:
            self.state.lss_selected += 1
        self.mode = CONFIGURATION

    def on_request(self, data: bytes) -> str | None:
        if len(data) != 8:
            return None
        cs = data[0]
        value = struct.unpack_from("<I", data, 1)[0]
        if cs == SWITCH_GLOBAL:
            return self._switch_global(data[1])
        if self.mode == CONFIGURATION and cs in (CONFIGURE_NODE_ID, CONFIGURE_BIT_TIMING,
                                                 ACTIVATE_BIT_TIMING, STORE,
                                                 INQUIRE_NODE_ID, *INQUIRE):
            return self._configure(cs, data)
        if cs in SELECT and self.mode == WAITING:
            i = SELECT.index(cs)
            self._select[i] = value
            if i == 3 and tuple(self._select) == self.address:
                self._enter_configuration()
                self._answer(SELECTED)
            return None
        if cs in IDENTIFY:
            self._identify_remote(IDENTIFY.index(cs), value)
        elif cs == IDENTIFY_NON_CONFIGURED:
            if self.state.node_id == UNCONFIGURED and self.pending_id == UNCONFIGURED:
                self._answer(NON_CONFIGURED)
        elif cs == FASTSCAN and self.mode == WAITING:
            self._fastscan(value, data[5], data[6], data[7])
        return None

    def _switch_global(self, mode: int) -> str | None:
        if mode == CONFIGURATION:
            self._enter_configuration()
            return None
        if mode != WAITING:
            return None
        was = self.mode
        self.reset()
        if was == CONFIGURATION and self.state.node_id == UNCONFIGURED \
                and self.pending_id != UNCONFIGURED:
            return "reset-comm"  # CiA 305: an unconfigured node takes its new ID at once
        return None

    def _configure(self, cs: int, data: bytes) -> str | None:
        a = self.state
        if cs == CONFIGURE_NODE_ID:
            nid = data[1]
            if 1 <= nid <= MAX_NODE_ID or nid == UNCONFIGURED:
                a.ram["node_id"] = float(nid)
                a.lss_configured += 1
                self._answer(CONFIGURE_NODE_ID, 0, 0)
            else:
                self._answer(CONFIGURE_NODE_ID, 1, 0)  # node-ID out of range
        elif cs == CONFIGURE_BIT_TIMING:
            rate = BIT_TIMING.get(data[2]) if data[1] == 0 else None
            index = next((i for i, r in self.model.baud_table.items() if r == rate), None)
            if index is None:
                self._answer(CONFIGURE_BIT_TIMING, 1, 0)  # bit rate not supported
            else:
                a.ram["baud"] = float(index)
                a.lss_configured += 1
                self._answer(CONFIGURE_BIT_TIMING, 0, 0)
        elif cs == ACTIVATE_BIT_TIMING:
            # the switch-over delay of CiA 305 is not modelled: the new rate is active now
            a.baud = int(a.ram["baud"])
        elif cs == STORE:
            a.eeprom["node_id"] = a.ram["node_id"]
            a.eeprom["baud"] = a.ram["baud"]
            a.lss_stored += 1
            self._answer(STORE, 0, 0)
        elif cs == INQUIRE_NODE_ID:
            self._answer(INQUIRE_NODE_ID, a.node_id)
        else:
            self._answer(cs, *struct.pack("<I", self.address[INQUIRE[cs]]))
        return None

    def _identify_remote(self, i: int, value: int) -> None:
        self._identify[i] = value
        got = [x for x in self._identify if x is not None]
        if i != 5 or len(got) != 6:
            return
        vendor, product, rev_lo, rev_hi, ser_lo, ser_hi = got
        v, p, r, s = self.address
        if v == vendor and p == product and rev_lo <= r <= rev_hi and ser_lo <= s <= ser_hi:
            self._answer(IDENTIFIED)

    def _fastscan(self, id_number: int, bit_check: int, sub: int, nxt: int) -> None:
        """Only unconfigured nodes take part; each request names the bits to compare."""
        if self.state.node_id != UNCONFIGURED or self.pending_id != UNCONFIGURED:
            return
        if not (bit_check <= 31 or bit_check == FASTSCAN_CONFIRM) or sub > 3 or nxt > 3:
            return
        if bit_check == FASTSCAN_CONFIRM:
            self._fastscan_pos = 0
            self._answer(IDENTIFIED)
            return
        if self._fastscan_pos != sub:
            return
        mask = (0xFFFFFFFF << bit_check) & 0xFFFFFFFF
        if self.address[sub] & mask != id_number & mask:
            return
        self._fastscan_pos = nxt
        if bit_check == 0 and nxt < sub:
            self._enter_configuration()  # the whole address matched
        self._answer(IDENTIFIED)
