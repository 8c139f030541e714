"""The whole state of a simulated bench (EEPROM and RAM of every actuator), as plain data."""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from tkcli.device import codec
from tkcli.device.cia402 import STATES
from tkcli.device.model import DeviceModel

FORMAT = "tkcli-sim-state"
VERSION = 1
# a bench with named buses (``buses`` and each actuator's ``bus``) is written as version 2,
# so a tkcli without them refuses it instead of putting every bus on one wire; a bench of
# one bus stays version 1, as before
BUSES_VERSION = 2
DEFAULT_BUS = "default"  # the one bus of a bench without named buses (as in robot files)
BUS_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,31}$")

# what `save` (0x1010) stores and a reset reloads
EEPROM_KEYS = ("node_id", "baud", "kp", "kd", "theta_ref", "tau_sat", "control_mode", "heartbeat")
# what `load` (0x1011) restores; node ID and bitrate stay so the node remains reachable
RESTORE_KEYS = ("kp", "kd", "theta_ref", "tau_sat", "control_mode", "heartbeat")

DEFAULT_BITRATE = 1_000_000
FACTORY_NODE_ID = 1
FACTORY_BAUD = 2  # index of 1 Mbit/s
UNCONFIGURED = 0xFF  # CiA 305: no node ID yet (reachable by LSS only)


@dataclass
class ActuatorState:
    uid: int
    serial: int
    kind: str = "tk"  # "tk" or "generic" (a CiA 301 device that is not a TK actuator)
    model: str = "TK-A80"
    vendor_id: int = 0x0000054B
    product_code: int = 0x0000A080
    revision: int = 0x00010002
    firmware: int = 0x00020401
    device_name: str = "TK-A80 actuator"
    hardware_version: str = "A2"
    powered: bool = True
    node_id: int = FACTORY_NODE_ID  # active node ID (a written one waits for a reset)
    baud: int = 2  # active bitrate index
    eeprom: dict[str, float] = field(default_factory=dict)
    ram: dict[str, float] = field(default_factory=dict)
    restore_pending: bool = False
    nmt: str = "pre-operational"
    # CiA 402 drive
    drive_state: str = "switch_on_disabled"
    controlword: int = 0
    fault: int = 0
    history: list[int] = field(default_factory=list)
    error_register: int = 0
    # physics and causes
    position: float = 0.0
    velocity: float = 0.0
    torque: float = 0.0
    hold_position: float = 0.0  # position mode: the profile's setpoint, rad
    # the drive's own loop state (the CiA 402 targets are below)
    setpoint_velocity: float = 0.0  # position mode: the profile's velocity, rad/s
    applied_torque: float = 0.0  # torque mode: the FOC loop's present command, Nm
    torque_tick: float = 0.0  # torque mode: the FOC loop period it was taken in
    winding_temp: float = 25.0
    housing_temp: float = 25.0
    ambient_temp: float = 25.0
    supply_voltage: float = 48.0
    # True; False: encoder broken or unplugged; "lost": its link lost until a power-cycle
    encoder_ok: bool | str = True
    overcurrent: bool = False
    load_torque: float = 0.0  # external torque on the output (gravity, a held load), Nm
    last_command: float = 0.0
    # an external master commands the enabled drive every cycle (its watchdog stays fed)
    controller: bool = False
    # CiA 402 targets of the cyclic-sync modes (0x607A, 0x60FF, 0x6071), SI units
    target_position: float = 0.0
    target_velocity: float = 0.0
    target_torque: float = 0.0
    # PDO configuration where it differs from the EDS defaults (tkcli.sim.pdo): active, saved
    pdo: dict[str, int] = field(default_factory=dict)
    pdo_saved: dict[str, int] = field(default_factory=dict)
    pending_faults: list[list[float]] = field(default_factory=list)  # [due sim time, code]
    # test and reliability knobs
    latency_ms: float = 0.0
    mute: bool | str = False  # True, False or "on-reset"
    garble: bool = False
    has_history_object: bool = True
    emcy_form: str = "standard"  # standard, tk or bare (tkcli.sim.cia301)
    # a firmware variant whose 0x1011 'load' restores node ID and bitrate too (factory ID 1,
    # 1 Mbit/s) at the next reset, where the TK firmware keeps them
    load_resets_id: bool = False
    # one-shot switches for reliability tests (DESIGN §8): each acts once, then clears
    # the next 0x1010 'save': True aborts 0x06060000; "silent": stores, answer lost
    refuse_next_save: bool | str = False
    ignore_next_write: bool = False  # the next write is confirmed but not taken
    drop_next_nmt: bool = False  # the next NMT command to this node is lost
    malformed: bool | str = False  # True: every SDO answer is 2 bytes; "next": one answer
    reboot_mid_transfer: bool = False  # the next segmented transfer: reboot after 1 frame
    # factory benches (DESIGN §8): on the bench's cable or not; a CiA 305 LSS slave or not
    plugged: bool = True
    lss: bool = False
    # what a test asks afterwards: transitions into Operation Enabled, and what the LSS
    # slave was made to do (entries into configuration state, configure services, stores)
    enable_count: int = 0
    lss_selected: int = 0
    lss_configured: int = 0
    lss_stored: int = 0
    bus: str = DEFAULT_BUS  # the named bus it is wired to (tkcli.sim.buses)

    @property
    def enabled(self) -> bool:
        return self.drive_state == "operation_enabled"

    @property
    def configured(self) -> bool:
        """It has a node ID (an unconfigured LSS node answers nothing but LSS)."""
        return self.node_id != UNCONFIGURED

    @property
    def on_bus(self) -> bool:
        """Plugged in and switched on: it hears and sends."""
        return self.powered and self.plugged


@dataclass
class SimBus:
    """A named bus of the bench: its own wire (channel) and bitrate."""

    name: str
    bitrate: int = DEFAULT_BITRATE


@dataclass
class BenchState:
    bitrate: int = DEFAULT_BITRATE
    # "session": simulated time runs only while a tool talks to the bench (and with
    # `sim advance`), so scripts are deterministic; "wall": it follows the wall clock
    clock: str = "session"
    clock_offset: float = 0.0
    sim_time: float = 0.0
    # "timed": frames take their bit time on the simulated wire (DESIGN §8); "instant"
    wire: str = "timed"
    actuators: list[ActuatorState] = field(default_factory=list)
    # named buses; empty: the one bus DEFAULT_BUS at ``bitrate`` (every file before 0.2)
    buses: list[SimBus] = field(default_factory=list)

    def at(self, node_id: int) -> list[ActuatorState]:
        return [a for a in self.actuators if a.node_id == node_id]

    def to_dict(self) -> dict[str, Any]:
        # the fields are plain values, dicts of floats and lists of numbers: a shallow copy
        # of each is enough (dataclasses.asdict deep-copies and costs ~10 ms per 63 nodes)
        d = {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)
             if f.name not in ("actuators", "buses")}
        if self.buses:
            d["actuators"] = [{f.name: _plain(getattr(a, f.name)) for f in _ACTUATOR_FIELDS}
                              for a in self.actuators]
            d["buses"] = [{"name": b.name, "bitrate": b.bitrate} for b in self.buses]
            d["format"], d["version"] = FORMAT, BUSES_VERSION
            return d
        d["actuators"] = [{f.name: _plain(getattr(a, f.name)) for f in _ACTUATOR_FIELDS
                           if f.name != "bus"} for a in self.actuators]
        d["format"], d["version"] = FORMAT, VERSION
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BenchState:
        """The bench of a state file; ValueError naming the key of anything that is not
        a possible value (a wrong type, NaN, a code out of range)."""
        if not isinstance(d, dict) or d.get("format") != FORMAT \
                or d.get("version") not in (VERSION, BUSES_VERSION):
            raise ValueError(f"not a {FORMAT} v{VERSION} file (nor v{BUSES_VERSION}, the "
                             "bench of several buses)")
        acts = d.get("actuators", [])
        if not isinstance(acts, list):
            raise ValueError("actuators: not a list")
        names = {f.name for f in dataclasses.fields(ActuatorState)}
        actuators = []
        for i, a in enumerate(acts):
            if not isinstance(a, dict):
                raise ValueError(f"actuators[{i}]: not an object")
            values = {k: _checked(f"actuators[{i}].{k}", k, v)
                      for k, v in a.items() if k in names}
            for key in ("uid", "serial"):
                if key not in values:
                    raise ValueError(f"actuators[{i}].{key}: missing")
            actuator = ActuatorState(**values)
            for part in ("ram", "eeprom"):
                missing = [k for k in EEPROM_KEYS if k not in getattr(actuator, part)]
                if missing:
                    raise ValueError(f"actuators[{i}].{part}: missing {', '.join(missing)}")
            actuators.append(actuator)
        top = {k: _checked(k, k, d[k]) for k in ("bitrate", "clock", "clock_offset", "sim_time",
                                                 "wire") if k in d}
        buses = _buses(d.get("buses", [])) if d.get("version") == BUSES_VERSION else []
        names = {b.name for b in buses} or {DEFAULT_BUS}
        for i, a in enumerate(actuators):
            if a.bus not in names:
                raise ValueError(f"actuators[{i}].bus: {a.bus!r} is not a bus of the bench; "
                                 f"allowed: {', '.join(sorted(names))}")
        return cls(actuators=actuators, buses=buses, **top)


def _buses(v: Any) -> list[SimBus]:
    if not isinstance(v, list) or not v:
        raise ValueError("buses: not a list of buses")
    out: list[SimBus] = []
    for i, b in enumerate(v):
        if not isinstance(b, dict) or set(b) != {"name", "bitrate"}:
            raise ValueError(f"buses[{i}]: not a {{name, bitrate}} object")
        name = _bus_name(f"buses[{i}].name", b["name"])
        if name in {x.name for x in out}:
            raise ValueError(f"buses[{i}].name: {name!r} is listed twice")
        out.append(SimBus(name, _integer(1, 1_000_000)(f"buses[{i}].bitrate", b["bitrate"])))
    return out


def _bus_name(where: str, v: Any) -> str:
    if not isinstance(v, str) or not BUS_NAME.match(v):
        raise ValueError(f"{where}: {v!r} is not a bus name (a letter, then letters, digits, "
                         "- or _; at most 32)")
    return v


# what a state file may hold: per key, a check that returns the value as the bench uses it
def _integer(lo: int, hi: int) -> Callable[[str, Any], int]:
    def check(where: str, v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"{where}: {v!r} is not an integer")
        if not lo <= v <= hi:
            raise ValueError(f"{where}: {v} is out of range; allowed: {lo} to {hi}")
        return v
    return check


def _number(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}: {v!r} is not a finite number")
    return float(v)


def _number_in(lo: float, hi: float) -> Callable[[str, Any], float]:
    def check(where: str, v: Any) -> float:
        x = _number(where, v)
        if not lo <= x <= hi:
            raise ValueError(f"{where}: {v} is out of range; allowed: {lo:g} to {hi:g}")
        return x
    return check


def _flag(*words: str) -> Callable[[str, Any], bool | str]:
    def check(where: str, v: Any) -> bool | str:
        if isinstance(v, bool) or v in words:
            return v  # type: ignore[no-any-return]
        allowed = ", ".join(("true", "false", *map(repr, words)))
        raise ValueError(f"{where}: {v!r} is not one of {allowed}")
    return check


def _text(where: str, v: Any) -> str:
    if not isinstance(v, str):
        raise ValueError(f"{where}: {v!r} is not a string")
    return v


def _one_of(*allowed: str) -> Callable[[str, Any], str]:
    def check(where: str, v: Any) -> str:
        if v not in allowed:
            raise ValueError(f"{where}: {v!r} is not one of {', '.join(allowed)}")
        return str(v)
    return check


def _values(where: str, v: Any) -> dict[str, float]:
    if not isinstance(v, dict):
        raise ValueError(f"{where}: not an object")
    return {str(k): _number(f"{where}.{k}", x) for k, x in v.items()}


def _codes(where: str, v: Any) -> list[int]:
    if not isinstance(v, list):
        raise ValueError(f"{where}: not a list")
    code = _integer(0, 0xFFFFFFFF)
    return [code(f"{where}[{i}]", x) for i, x in enumerate(v)]


def _pending(where: str, v: Any) -> list[list[float]]:
    """[due time, fault code] (latch the bare code) or [due time, fault code, 1] (set the
    fault's physical cause, which latches it)."""
    if not isinstance(v, list):
        raise ValueError(f"{where}: not a list")
    code = _integer(0, 0xFFFF)
    flag = _integer(0, 1)
    out: list[list[float]] = []
    for i, item in enumerate(v):
        if not isinstance(item, list) or len(item) not in (2, 3):
            raise ValueError(f"{where}[{i}]: not a [due time, fault code, cause] entry")
        entry: list[float] = [_number(f"{where}[{i}][0]", item[0]),
                              code(f"{where}[{i}][1]", item[1])]
        if len(item) == 3:
            entry.append(flag(f"{where}[{i}][2]", item[2]))
        out.append(entry)
    return out


_PDO_KEY = re.compile(r"^(1005|1[468A]0[0-3]):[0-8]$")


def _pdo_values(where: str, v: Any) -> dict[str, int]:
    if not isinstance(v, dict):
        raise ValueError(f"{where}: not an object")
    value = _integer(0, 0xFFFFFFFF)
    out: dict[str, int] = {}
    for k, x in v.items():
        if not isinstance(k, str) or not _PDO_KEY.match(k.upper()):
            raise ValueError(f"{where}: {k!r} is not a PDO configuration object "
                             "(INDEX:SUB of 0x1005, 0x1400-0x1603, 0x1800-0x1A03)")
        out[k.upper()] = value(f"{where}.{k}", x)
    return out


def _node_id(where: str, v: Any) -> int:
    if v == UNCONFIGURED and not isinstance(v, bool):
        return UNCONFIGURED
    return _integer(1, 127)(where, v)


NMT_STATES = ("pre-operational", "operational", "stopped")
_U32 = _integer(0, 0xFFFFFFFF)
_COUNT = _integer(0, 2**31)
_CHECKS: dict[str, Callable[[str, Any], Any]] = {
    "uid": _integer(0, 1_000_000), "serial": _U32, "vendor_id": _U32, "product_code": _U32,
    "revision": _U32, "firmware": _U32, "kind": _one_of("tk", "generic"), "model": _text,
    "device_name": _text, "hardware_version": _text, "node_id": _node_id,
    "baud": _integer(0, 255), "eeprom": _values, "ram": _values, "nmt": _one_of(*NMT_STATES),
    "drive_state": _one_of(*STATES), "controlword": _integer(0, 0xFFFF),
    "fault": _integer(0, 0xFFFF), "history": _codes, "error_register": _integer(0, 0xFF),
    "pending_faults": _pending, "last_command": _number, "mute": _flag("on-reset"),
    "refuse_next_save": _flag("silent"), "malformed": _flag("next"),
    "latency_ms": _number_in(0, 1000), "supply_voltage": _number_in(0, 100),
    "ambient_temp": _number_in(-40, 80), "load_torque": _number_in(-200, 200),
    # physics: anything finite a joint can reach (a bound keeps nonsense like 1e308 out)
    "winding_temp": _number_in(-273.15, 1000), "housing_temp": _number_in(-273.15, 1000),
    "position": _number_in(-1e6, 1e6), "hold_position": _number_in(-1e6, 1e6),
    "velocity": _number_in(-1e6, 1e6), "torque": _number_in(-1e6, 1e6),
    "encoder_ok": _flag("lost"), "pdo": _pdo_values,
    "emcy_form": _one_of("standard", "tk", "bare"),
    "pdo_saved": _pdo_values, "enable_count": _COUNT, "lss_selected": _COUNT,
    "lss_configured": _COUNT, "lss_stored": _COUNT, "bus": _bus_name,
    # top level
    "bitrate": _integer(1, 1_000_000), "clock": _one_of("session", "wall"),
    "clock_offset": _number, "sim_time": _number, "wire": _one_of("timed", "instant"),
}
_BOOLS = {"powered", "restore_pending", "overcurrent", "garble", "controller",
          "has_history_object", "ignore_next_write", "drop_next_nmt", "reboot_mid_transfer",
          "plugged", "lss", "load_resets_id"}


def _checked(where: str, key: str, v: Any) -> Any:
    check = _CHECKS.get(key)
    if check is not None:
        return check(where, v)
    if key in _BOOLS:
        if not isinstance(v, bool):
            raise ValueError(f"{where}: {v!r} is not true or false")
        return v
    return _number(where, v)  # the physical quantities


def check_against(bench: BenchState, model: DeviceModel) -> None:
    """What only the device model can judge: the saved parameters of every actuator in
    their ranges (node ID, bitrate index, mode, gains, heartbeat), the bench's bitrate one
    the actuators run at, each uid once. ValueError naming the key."""
    rates = sorted(model.baud_table.values())
    if bench.bitrate not in rates:
        raise ValueError(f"bitrate: {bench.bitrate} is not one of "
                         f"{', '.join(map(str, rates))}")
    for i, b in enumerate(bench.buses):
        if b.bitrate not in rates:
            raise ValueError(f"buses[{i}].bitrate: {b.bitrate} is not one of "
                             f"{', '.join(map(str, rates))}")
    seen: dict[int, int] = {}
    for i, a in enumerate(bench.actuators):
        if a.uid in seen:
            raise ValueError(f"actuators[{i}].uid: {a.uid} is also actuators[{seen[a.uid]}]'s")
        seen[a.uid] = i
        if a.baud not in model.baud_table:
            raise ValueError(f"actuators[{i}].baud: {a.baud} is not a bitrate index; "
                             f"allowed: {', '.join(map(str, sorted(model.baud_table)))}")
        for part in ("ram", "eeprom"):
            values = getattr(a, part)
            for key in EEPROM_KEYS:
                _check_saved(f"actuators[{i}].{part}.{key}", model, key, values[key])


def _check_saved(where: str, model: DeviceModel, key: str, v: float) -> None:
    if key == "baud":
        if v not in model.baud_table:
            raise ValueError(f"{where}: {v:g} is not a bitrate index; allowed: "
                             f"{', '.join(map(str, sorted(model.baud_table)))}")
        return
    if key == "control_mode":
        if v not in model.mode_names:
            raise ValueError(f"{where}: {v:g} is not a control mode; allowed: "
                             f"{', '.join(map(str, sorted(model.mode_names)))}")
        return
    param = model.params[key]
    lo = param.minimum if param.minimum is not None else -math.inf
    hi = param.maximum if param.maximum is not None else math.inf
    if key == "node_id":  # 0x2001 holds 1-127 (a TK node answers at 1-63 after set-node-id)
        if v == UNCONFIGURED:  # CiA 305: waiting for an ID by LSS
            return
        lo, hi = 1, 127
    if key == "tau_sat":  # the rated torque of whichever model: the sim checks the rest
        hi = max(m.rated_torque_nm for m in model.models.values()) \
            if model.models else math.inf
    if codec.is_float(param.dtype):  # a REAL32 bound (pi) is held rounded to float32
        slack = 1e-6 * max(1.0, abs(lo) if math.isfinite(lo) else 1.0,
                           abs(hi) if math.isfinite(hi) else 1.0)
        lo, hi = lo - slack, hi + slack
    if not lo <= v <= hi or (codec.is_int(param.dtype) and not float(v).is_integer()):
        raise ValueError(f"{where}: {v:g} is out of range; allowed: {lo:g} to {hi:g}")


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return dict(value)
    if isinstance(value, list):
        return [list(v) if isinstance(v, list) else v for v in value]
    return value


_ACTUATOR_FIELDS = dataclasses.fields(ActuatorState)


def factory_eeprom(model: DeviceModel, rated_torque: float, node_id: int, baud: int) \
        -> dict[str, float]:
    values: dict[str, float] = {}
    for key in EEPROM_KEYS:
        default = model.params[key].default
        values[key] = float(default) if isinstance(default, (int, float)) else 0.0
    values["tau_sat"] = rated_torque
    values["node_id"] = node_id
    values["baud"] = baud
    return values


_FLEET = [
    # model, product code, rated torque, firmware, revision
    ("TK-A80", 0x0000A080, 80.0, 0x00020401, 0x00010002),
    ("TK-A80", 0x0000A080, 80.0, 0x00020401, 0x00010002),
    ("TK-A80", 0x0000A080, 80.0, 0x00020400, 0x00010001),
    ("TK-A40", 0x0000A040, 40.0, 0x00020401, 0x00010002),
    ("TK-A40", 0x0000A040, 40.0, 0x00020401, 0x00010002),
    ("TK-A40", 0x0000A040, 40.0, 0x00020302, 0x00010001),
]


def new_actuator(model: DeviceModel, uid: int, node_id: int, baud: int, *,
                 kind: str = "tk") -> ActuatorState:
    """A realistic actuator; serials and variants differ per unit."""
    name, product, rated, firmware, revision = _FLEET[uid % len(_FLEET)]
    serial = 24_110_000 + uid * 37 + 5
    a = ActuatorState(uid=uid, serial=serial, model=name, product_code=product,
                      firmware=firmware, revision=revision, device_name=f"{name} actuator",
                      node_id=node_id, baud=baud, kind=kind)
    if kind == "generic":
        a.vendor_id, a.product_code, a.revision = 0x000000A5, 0x00000401, 0x00000001
        a.model, a.device_name, a.firmware = "IO-16", "Generic DS401 I/O", 0
    a.eeprom = factory_eeprom(model, rated, node_id, baud)
    a.ram = dict(a.eeprom)
    return a


def new_bench(model: DeviceModel, node_ids: list[int], bitrate: int = DEFAULT_BITRATE,
              generic: list[int] | None = None) -> BenchState:
    baud = next((i for i, r in model.baud_table.items() if r == bitrate), 2)
    bench = BenchState(bitrate=bitrate)
    for uid, nid in enumerate(node_ids):
        bench.actuators.append(new_actuator(model, uid, nid, baud))
    for nid in generic or []:
        bench.actuators.append(new_actuator(model, len(bench.actuators), nid, baud,
                                            kind="generic"))
    return bench


def rated_torque(model: DeviceModel, a: ActuatorState) -> float:
    m = model.model_for(a.product_code)
    return m.rated_torque_nm if m else 0.0

