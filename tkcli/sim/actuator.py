"""One simulated actuator: a canopen LocalNode whose object values live in ActuatorState.

LocalNode answers the SDO protocol; the read and write callbacks here supply what it
lacks (canopen-notes §4.6, §7.2): range checks with the right abort codes, store/restore
signatures, EEPROM semantics, the drive objects and the error history.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from tkcli.device import codec
from tkcli.device.model import ActuatorModel, DeviceModel, Param, format_firmware
from tkcli.sim import cia301, drive, pdo
from tkcli.sim.lss import LssSlave
from tkcli.sim.state import (
    EEPROM_KEYS,
    FACTORY_BAUD,
    FACTORY_NODE_ID,
    RESTORE_KEYS,
    ActuatorState,
    factory_eeprom,
    rated_torque,
)

SAVE = 0x65766173  # "save"
LOAD = 0x64616F6C  # "load"

GENERIC_OBJECTS = {0x1000, 0x1001, 0x1008, 0x1009, 0x100A, 0x1017, 0x1018}


_Abort = cia301.Refused

TARGETS = {0x607A: "<i", 0x60FF: "<i", 0x6071: "<h"}  # CiA 402 targets of modes 8, 9, 10


class SimActuator:
    """The object dictionary behaviour of one actuator; frames are the bench's business."""

    def __init__(self, state: ActuatorState, model: DeviceModel, od: Any,
                 send: Callable[[int, bytes], None], clock: Callable[[], float]) -> None:
        self.state = state
        self.model = model
        self.od = od
        self._send = send
        self._clock = clock
        self.node: Any = None
        self.lss: LssSlave | None = LssSlave(state, model, send) if state.lss else None
        self._by_object: dict[tuple[int, int], Param] = {
            (p.index, p.subindex): p for p in model.params.values()}
        self.build_node()

    # -- canopen plumbing ----------------------------------------------------------------

    def build_node(self) -> None:
        """(Re)create the LocalNode at the active node ID (IDs are fixed per LocalNode)."""
        import canopen
        from canopen.sdo.exceptions import SdoAbortedError

        node: Any = canopen.LocalNode(self.state.node_id, self.od)
        # LocalNode's heartbeat would use bus.send_periodic; the bench sends its own
        node._write_callbacks.clear()

        def read_cb(index: int, subindex: int, od: Any) -> Any:
            try:
                return self.read(index, subindex)
            except _Abort as exc:
                raise SdoAbortedError(exc.code) from None

        def write_cb(index: int, subindex: int, od: Any, data: bytes) -> None:
            try:
                self.write(index, subindex, bytes(data))
            except _Abort as exc:
                raise SdoAbortedError(exc.code) from None

        node.add_read_callback(read_cb)
        node.add_write_callback(write_cb)
        shim = _Shim(self._send)
        node.network = shim
        node.sdo.network = shim
        node.emcy.network = shim
        self.node = node

    def on_sdo_request(self, data: bytes) -> None:
        refused = cia301.protocol_abort(self.od, data)
        if refused is not None:
            self._send(0x580 + self.state.node_id, refused)
            return
        self.node.sdo.on_request(0x600 + self.state.node_id, bytearray(data), 0.0)

    # -- object values -------------------------------------------------------------------

    def read(self, index: int, subindex: int) -> Any:
        a = self.state
        if a.kind == "generic":
            if index not in GENERIC_OBJECTS:
                raise _Abort(0x06020000)
            if index == 0x1000:
                return 0x00000191  # CiA 401 I/O device
        p = self._by_object.get((index, subindex))
        if index == 0x1003:
            if not a.has_history_object:
                raise _Abort(0x06020000)
            if subindex == 0:
                return len(a.history)
            if subindex > 8:
                raise _Abort(0x06090011)
            if subindex > len(a.history):
                raise _Abort(0x08000024)
            return cia301.history_entry(self.model, a.history[subindex - 1], a.emcy_form)
        if index == 0x603F:
            return cia301.emcy_code(self.model, a.fault, a.emcy_form)
        if pdo.configurable(index):
            return pdo.table_for(self.od).get(a, index, subindex)
        if index in TARGETS:
            return _target(a, self.model.model_for(a.product_code), index)
        if index in (0x1010, 0x1011) and subindex == 1:
            return 1  # capability: saves/restores on command
        if p is None:
            return None  # LocalNode serves the EDS default
        if p.name in a.ram:
            return _as_type(p, a.ram[p.name])
        getter = _GETTERS.get(p.name)
        if getter is None:
            return None
        return getter(a, self.model.model_for(a.product_code))

    def write(self, index: int, subindex: int, data: bytes, from_pdo: bool = False) -> None:
        """A write from a master: an SDO download, or (``from_pdo``) one object of a
        received RPDO (mapped objects only, so never a save, restore or configuration)."""
        a = self.state
        if a.kind == "generic" and index not in GENERIC_OBJECTS:
            raise _Abort(0x06020000)
        now = self._clock()
        if index == 0x1010 and subindex == 1:
            if struct.unpack("<I", data)[0] != SAVE:
                raise _Abort(0x08000020)
            if a.refuse_next_save is True:
                a.refuse_next_save = False
                raise _Abort(0x06060000)  # the store failed (CiA 301)
            for key in EEPROM_KEYS:
                a.eeprom[key] = a.ram[key]
            a.pdo_saved = dict(a.pdo)
            return
        if index == 0x1011 and subindex == 1:
            if struct.unpack("<I", data)[0] != LOAD:
                raise _Abort(0x08000020)
            a.restore_pending = True
            return
        if a.ignore_next_write and not from_pdo:
            a.ignore_next_write = False
            return  # confirmed, not taken: the read-back shows the old value
        if pdo.configurable(index):
            pdo.table_for(self.od).write(a, index, subindex, int.from_bytes(data, "little"))
            return
        if index in TARGETS:
            _set_target(a, self.model.model_for(a.product_code), index,
                        struct.unpack(TARGETS[index], data)[0])
            return
        if index == 0x1003:
            if not a.has_history_object:
                raise _Abort(0x06020000)
            if subindex != 0 or data[0] != 0:
                raise _Abort(0x06090030)
            a.history.clear()
            return
        p = self._by_object.get((index, subindex))
        if p is None:
            return
        value = codec.decode(p.dtype, data)
        if p.name in a.ram:
            assert isinstance(value, (int, float))
            self._check(p, float(value))
            a.ram[p.name] = float(value)
        if index == 0x6040:
            assert isinstance(value, int)
            drive.on_controlword(a, self.model, value)
        if index == 0x6060:
            assert isinstance(value, int)
            if value not in self.model.mode_names:
                raise _Abort(0x06090030)
            a.ram["control_mode"] = float(value)
        if index in drive.COMMAND_OBJECTS:
            drive.on_command(a, now)

    def _check(self, p: Param, value: float) -> None:
        if value != value:  # NaN
            raise _Abort(0x06090030)
        if p.enum == "modes" and int(value) not in self.model.mode_names:
            raise _Abort(0x06090030)
        hi = p.maximum
        if p.name == "tau_sat":
            hi = rated_torque(self.model, self.state) or hi
        if p.minimum is not None and value < p.minimum:
            raise _Abort(0x06090032)
        if hi is not None and value > hi:
            raise _Abort(0x06090031)

    # -- resets ----------------------------------------------------------------------------

    def reset_node(self) -> None:
        old = self.state.node_id
        reset_node_state(self.state, self.model)
        if self.state.node_id != old:
            self.build_node()

    def reset_communication(self) -> None:
        old = self.state.node_id
        reset_comm_state(self.state)
        if self.state.node_id != old:
            self.build_node()

    def emcy(self, code: int) -> None:
        """The EMCY of TK fault ``code`` (0: the error reset), in the form of DESIGN §3.2
        unless the ``emcy_form`` knob names a firmware variant."""
        a = self.state
        self._send(0x80 + a.node_id,
                   cia301.emcy_payload(self.model, code, a.error_register, a.emcy_form))


def reset_node_state(a: ActuatorState, model: DeviceModel) -> None:
    """NMT reset node / power-on: reload EEPROM; pending node ID and bitrate take effect."""
    if a.restore_pending:
        a.pdo_saved = {}  # the PDO defaults of the EDS
        factory = factory_eeprom(model, rated_torque(model, a) or 80.0,
                                 FACTORY_NODE_ID if a.load_resets_id
                                 else int(a.eeprom["node_id"]),
                                 FACTORY_BAUD if a.load_resets_id else int(a.eeprom["baud"]))
        for key in (*RESTORE_KEYS, "node_id", "baud"):
            a.eeprom[key] = factory[key]
        a.restore_pending = False
    a.ram = dict(a.eeprom)
    a.controlword = 0
    if a.drive_state == "fault" and not drive.cause_present(a, model, a.fault):
        drive.clear_fault(a)
    elif a.drive_state != "fault":
        a.drive_state = "switch_on_disabled"
    a.velocity = a.torque = 0.0
    reset_comm_state(a)


def reset_comm_state(a: ActuatorState) -> None:
    """NMT reset communication: a written node ID and bitrate become active."""
    a.nmt = "pre-operational"
    a.node_id, a.baud = int(a.ram["node_id"]), int(a.ram["baud"])
    a.pdo = dict(a.pdo_saved)  # the communication parameters as stored
    if a.mute == "on-reset":
        a.mute = True


def power_cycle_state(a: ActuatorState, model: DeviceModel) -> None:
    """Off and on: RAM from EEPROM; a latched fault is gone unless its cause remains."""
    a.powered = True
    if a.encoder_ok == "lost":
        a.encoder_ok = True  # the link comes back at power-on (a broken encoder does not)
    a.controller = False
    if a.drive_state == "fault":
        drive.clear_fault(a)
    reset_node_state(a, model)


class _Shim:
    """What LocalNode's services need of a network: a way to send."""

    def __init__(self, send: Callable[[int, bytes], None]) -> None:
        self.send_message = send

    def subscribe(self, *args: Any) -> None:
        pass

    def unsubscribe(self, *args: Any) -> None:
        pass


_Getter = Callable[[ActuatorState, Any], Any]
_GETTERS: dict[str, _Getter] = {
    "firmware_version": lambda a, m: a.firmware,
    "vendor_id": lambda a, m: a.vendor_id,
    "product_code": lambda a, m: a.product_code,
    "revision": lambda a, m: a.revision,
    "serial": lambda a, m: a.serial,
    "device_name": lambda a, m: a.device_name,
    "hardware_version": lambda a, m: a.hardware_version,
    "software_version": lambda a, m: format_firmware(a.firmware),
    # the sensors resolve 0.1 °C
    "winding_temp": lambda a, m: round(a.winding_temp, 1),
    "housing_temp": lambda a, m: round(a.housing_temp, 1),
    "supply_voltage": lambda a, m: round(a.supply_voltage, 1),
    "last_fault": lambda a, m: a.fault,
    "error_register": lambda a, m: a.error_register,
    "controlword": lambda a, m: a.controlword,
    "statusword": lambda a, m: drive.statusword(a),
    "op_mode": lambda a, m: _op_mode(a),
    "op_mode_display": lambda a, m: _op_mode(a),
    "position": lambda a, m: m.position_from_si(a.position) if m else 0,
    "velocity": lambda a, m: m.velocity_from_si(a.velocity) if m else 0,
    "torque": lambda a, m: max(-32768, min(32767, m.torque_from_si(a.torque))) if m else 0,
}


def _target(a: ActuatorState, m: ActuatorModel | None, index: int) -> int:
    if m is None:
        return 0
    if index == 0x607A:
        return max(-2**31, min(2**31 - 1, m.position_from_si(a.target_position)))
    if index == 0x60FF:
        return max(-2**31, min(2**31 - 1, m.velocity_from_si(a.target_velocity)))
    return max(-32768, min(32767, m.torque_from_si(a.target_torque)))


def _set_target(a: ActuatorState, m: ActuatorModel | None, index: int, raw: int) -> None:
    """A target of a cyclic-sync mode (by RPDO or SDO); CSP holds the new position."""
    if m is None:
        return
    if index == 0x607A:
        a.target_position = m.position_to_si(raw)
        if a.enabled and int(a.ram.get("control_mode", 8)) == 8:
            a.hold_position = a.target_position
    elif index == 0x60FF:
        a.target_velocity = m.velocity_to_si(raw)
    else:
        a.target_torque = m.torque_to_si(raw)


def _as_type(p: Param, value: float) -> int | float:
    return float(value) if codec.is_float(p.dtype) else int(value)


def _op_mode(a: ActuatorState) -> int:
    mode = int(a.ram.get("control_mode", 8))
    return mode if mode < 128 else 0
