"""The robot file of DESIGN §12 (``tkcli-robot: 1``): what a commissioned robot is.

Read with the safe loader and validated whole before the first frame, like the profiles of
§9: every error names the file, the line and the key (``joints.elbow.kp``)::

    tkcli-robot: 1
    name: arm-01
    bus: {interface: socketcan, channel: can0, bitrate: 500k}  # or buses: {arm: {...}, ...}
    factory: {node_id: 1, bitrate: 1M}     # how fresh actuators arrive: an ID, or unconfigured
    defaults: {profile: default, mode: impedance, heartbeat: 100, firmware: ">=2.4.0"}
    joints:
      shoulder_pan:  {node_id: 1, model: TK-A80}
      shoulder_lift: {node_id: 2, model: TK-A80, kp: 35, kd: 2.0, tau_sat: 60}
      elbow:         {node_id: 3, model: TK-A80, serial: 24110079}   # pinned
    devices:
      gripper: {node_id: 20}                 # another vendor's device expected on the bus

The factory assumption is stated, not guessed: the reference's ROS 2 default node ID 0 is
not a valid CANopen ID, so fresh actuators arrive either at a vendor default ID or
unconfigured (CiA 305: reachable by LSS only).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tkcli.device.model import DeviceModel, format_bitrate, format_firmware
from tkcli.errors import ProfileError, UsageError
from tkcli.ops.profiles import (
    GAIN_KEYS,
    GainProfile,
    NodeSpec,
    _checked,
    _Doc,
    _error,
    _line,
    _mode,
    _read,
    _text,
    _unknown,
    load_gain_profile,
)

MARKER = "tkcli-robot"
VERSION = 1
TOP_KEYS = (MARKER, "name", "description", "bus", "buses", "factory", "defaults", "joints",
            "devices")
BUS_KEYS = ("interface", "channel", "bitrate")
FACTORY_KEYS = ("node_id", "bitrate")
SETTING_KEYS = ("profile", "mode", "heartbeat", "firmware", *GAIN_KEYS)
JOINT_KEYS = ("node_id", "model", "serial", "bus", *SETTING_KEYS)
DEVICE_KEYS = ("node_id", "bus", "description")
UNCONFIGURED = "unconfigured"
MAX_JOINT_ID = 63  # 0x2001 of the TK firmware
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")  # robot names become file names
DEFAULT_BUS = "default"


# -- firmware ranges -------------------------------------------------------------------------

_CLAUSE = re.compile(r"^(>=|<=|==|!=|>|<)?\s*(\d+)(?:\.(\d+))?(?:\.(\d+))?$")


@dataclass(frozen=True)
class FirmwareRange:
    """``>=2.4.0``, ``>=2.3.0,<3``, ``2.4.1``: clauses that all must hold."""

    text: str
    clauses: tuple[tuple[str, tuple[int, int, int]], ...]

    def allows(self, firmware: int) -> bool:
        v = ((firmware >> 16) & 0xFF, (firmware >> 8) & 0xFF, firmware & 0xFF)
        ops = {">=": v.__ge__, "<=": v.__le__, "==": v.__eq__, "!=": v.__ne__,
               ">": v.__gt__, "<": v.__lt__}
        return all(ops[op](ver) for op, ver in self.clauses)


def parse_firmware_range(text: str) -> FirmwareRange:
    clauses = []
    for part in text.split(","):
        m = _CLAUSE.match(part.strip())
        if m is None:
            raise ValueError(f"{text!r} is not a firmware range; use e.g. '>=2.4.0', "
                             "'>=2.3.0,<3' or '2.4.1'")
        op = m.group(1) or "=="
        clauses.append((op, (int(m.group(2)), int(m.group(3) or 0), int(m.group(4) or 0))))
    return FirmwareRange(text.strip(), tuple(clauses))


# -- the robot -------------------------------------------------------------------------------


@dataclass(frozen=True)
class BusSpec:
    name: str
    interface: str | None
    channel: str | None
    bitrate: int  # the robot's bitrate on this bus
    line: int | None = None


@dataclass(frozen=True)
class Factory:
    """How fresh actuators arrive: at ``node_id`` (None: unconfigured, LSS only)."""

    node_id: int | None
    bitrate: int

    def text(self) -> str:
        where = f"node ID {self.node_id}" if self.node_id is not None else \
            "unconfigured (LSS only)"
        return f"{where} at {format_bitrate(self.bitrate)}bit/s"


@dataclass(frozen=True)
class Settings:
    """What the robot holds on a joint: gains, mode, heartbeat (None: leave as it is)."""

    gains: dict[str, float] = field(default_factory=dict)
    mode: int | None = None
    heartbeat: int | None = None
    firmware: FirmwareRange | None = None
    profile: str | None = None
    lines: dict[str, int] = field(default_factory=dict, compare=False)


@dataclass(frozen=True)
class Joint:
    name: str
    node_id: int
    model: str  # the actuator model's name (TK-A80)
    product_code: int
    bus: str
    serial: int | None  # pinned
    settings: Settings  # defaults, profile and the joint's own values, resolved
    line: int | None = None

    @property
    def key(self) -> str:
        return f"joints.{self.name}"

    def spec(self) -> NodeSpec:
        """The bus-file entry the configure stage applies (and stage 5 compares)."""
        s = self.settings
        spec = NodeSpec(self.node_id, serial=None, mode=s.mode, heartbeat=s.heartbeat,
                        impedance=dict(s.gains), line=self.line, key_prefix=self.key)
        spec.lines.update(s.lines)
        return spec


@dataclass(frozen=True)
class Device:
    """Another device expected on a bus (commissioning goes around it)."""

    name: str
    node_id: int
    bus: str
    description: str | None = None
    line: int | None = None


@dataclass(frozen=True)
class Robot:
    source: str
    name: str
    buses: dict[str, BusSpec]
    factory: Factory
    joints: tuple[Joint, ...]
    devices: tuple[Device, ...] = ()
    description: str | None = None
    several_buses: bool = False  # the file used ``buses:``

    def joint(self, name: str) -> Joint:
        return next(j for j in self.joints if j.name == name)

    def joints_on(self, bus: str) -> list[Joint]:
        return [j for j in self.joints if j.bus == bus]

    def devices_on(self, bus: str) -> list[Device]:
        return [d for d in self.devices if d.bus == bus]

    def parking_id(self, bus: str) -> int | None:
        """Where the joint whose target is the factory ID waits while others are assigned
        (it would block the factory ID): the highest ID 1-63 nothing of the robot uses;
        None when the robot uses them all (or fresh actuators arrive unconfigured)."""
        if self.factory.node_id is None:
            return None
        used = {j.node_id for j in self.joints_on(bus)} | \
            {d.node_id for d in self.devices_on(bus)} | {self.factory.node_id}
        free = [n for n in range(1, MAX_JOINT_ID + 1) if n not in used]
        return max(free) if free else None


def load_robot(path: str | Path, model: DeviceModel) -> Robot:
    p = Path(path)
    return parse_robot(_read(p), str(p), model, base=p.parent)


def parse_robot(text: str, source: str, model: DeviceModel, *, base: Path | None = None) \
        -> Robot:
    doc = _Doc(text, source)
    top = {k: (kn, vn) for k, kn, vn in doc.mapping(doc.root, None)}
    if MARKER not in top:
        raise _error(source, _line(doc.root), MARKER,
                     f"missing; the first line of a robot file is '{MARKER}: {VERSION}'")
    ver = doc.scalar(top[MARKER][1], MARKER)
    if isinstance(ver, bool) or ver != VERSION:
        raise _error(source, _line(top[MARKER][1]), MARKER,
                     f"{ver!r} is not supported; this tkcli reads version {VERSION}")
    for k, (kn, _) in top.items():
        if k not in TOP_KEYS:
            raise _unknown(doc, kn, str(k), TOP_KEYS)
    for key in ("name", "factory", "joints"):
        if key not in top:
            raise _error(source, _line(doc.root), key, f"missing; a robot file has {key}")
    name = _text(doc, top["name"][1], "name")
    if not NAME.match(name):
        raise _error(source, _line(top["name"][1]), "name",
                     f"{name!r}: use letters, digits, '.', '_' and '-' (it names the "
                     "record files)")
    description = _text(doc, top["description"][1], "description") \
        if "description" in top else None
    if ("bus" in top) == ("buses" in top):
        raise _error(source, _line(doc.root), "bus",
                     "give the robot's bus as 'bus: {...}', or several as 'buses: {name: "
                     "{...}}' (one of the two)")
    if "bus" in top:
        buses = {DEFAULT_BUS: _bus(doc, top["bus"][1], "bus", DEFAULT_BUS, model)}
    else:
        buses = {}
        for k, _kn, vn in doc.mapping(top["buses"][1], "buses"):
            buses[str(k)] = _bus(doc, vn, f"buses.{k}", str(k), model)
        if not buses:
            raise _error(source, _line(top["buses"][1]), "buses", "no bus listed")
    factory = _factory(doc, top["factory"][1], model)
    defaults = _settings(doc, top["defaults"][1], "defaults", model, base) \
        if "defaults" in top else Settings()
    joints = _joints(doc, top["joints"][1], model, buses, defaults, base)
    devices = _devices(doc, top["devices"][1], buses) if "devices" in top else ()
    robot = Robot(source, name, buses, factory, joints, devices, description,
                  several_buses="buses" in top)
    _check_ids(doc, robot)
    return robot


def _bus(doc: _Doc, node: yaml.Node, key: str, name: str, model: DeviceModel) -> BusSpec:
    values: dict[str, Any] = {}
    for k, kn, vn in doc.mapping(node, key):
        if k not in BUS_KEYS:
            raise _unknown(doc, kn, f"{key}.{k}", BUS_KEYS)
        values[str(k)] = (vn, doc.scalar(vn, f"{key}.{k}"))
    if "bitrate" not in values:
        raise _error(doc.source, _line(node), f"{key}.bitrate",
                     "missing; the robot's bitrate (250k, 500k or 1M)")
    text = {k: (None if v is None else str(v)) for k, (_, v) in values.items()}
    return BusSpec(name, text.get("interface"), text.get("channel"),
                   _rate(doc, values["bitrate"][0], f"{key}.bitrate", values["bitrate"][1],
                         model), _line(node))


def _rate(doc: _Doc, node: yaml.Node, key: str, value: Any, model: DeviceModel) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise _error(doc.source, _line(node), key, f"expected a bitrate like 500k, found "
                     f"{value!r}")
    try:
        index = model.baud_index(str(value))
    except UsageError as exc:
        raise _error(doc.source, _line(node), key, exc.message) from None
    return model.baud_table[index]


def _factory(doc: _Doc, node: yaml.Node, model: DeviceModel) -> Factory:
    values = {}
    for k, kn, vn in doc.mapping(node, "factory"):
        if k not in FACTORY_KEYS:
            raise _unknown(doc, kn, f"factory.{k}", FACTORY_KEYS)
        values[str(k)] = (vn, doc.scalar(vn, f"factory.{k}"))
    for k in FACTORY_KEYS:
        if k not in values:
            raise _error(doc.source, _line(node), f"factory.{k}",
                         "missing; the robot file states how fresh actuators arrive: "
                         "'factory: {node_id: 1, bitrate: 1M}' (or node_id: unconfigured)")
    vn, raw = values["node_id"]
    if isinstance(raw, str) and raw.strip().lower() == UNCONFIGURED:
        node_id = None
    elif isinstance(raw, int) and not isinstance(raw, bool) and 1 <= raw <= 127:
        node_id = raw
    else:
        hint = " (node ID 0 is the ROS 2 namespace default, not a CANopen node ID)" \
            if raw == 0 else ""
        raise _error(doc.source, _line(vn), "factory.node_id",
                     f"{raw!r} is not a node ID 1-127 or 'unconfigured'{hint}")
    bn, braw = values["bitrate"]
    return Factory(node_id, _rate(doc, bn, "factory.bitrate", braw, model))


def _settings(doc: _Doc, node: yaml.Node, key: str, model: DeviceModel, base: Path | None,
              inherited: Settings | None = None, rated: float | None = None,
              extra: tuple[str, ...] = ()) -> Settings:
    """Defaults, or a joint's own values over the defaults: the profile first, then the
    explicit gains; keys of ``extra`` (the joint's identity) are the caller's."""
    inherited = inherited or Settings()
    gains = dict(inherited.gains)
    lines = dict(inherited.lines)
    mode, heartbeat, firmware = inherited.mode, inherited.heartbeat, inherited.firmware
    profile = inherited.profile
    own: dict[str, float] = {}
    for k, kn, vn in doc.mapping(node, key):
        full = f"{key}.{k}"
        if k in extra:
            continue
        if k not in SETTING_KEYS:
            raise _unknown(doc, kn, full, (*extra, *SETTING_KEYS))
        value = doc.scalar(vn, full)
        if k == "profile":
            profile = _text(doc, vn, full)
            prof = _profile(doc, vn, full, profile, model, base)
            gains.update(prof.values)
            lines.update({g: _line(vn) for g in prof.values})
        elif k == "mode":
            mode = _mode(doc, vn, full, value, model)
            lines["control_mode"] = _line(vn)
        elif k == "heartbeat":
            if isinstance(value, bool) or not isinstance(value, int):
                raise _error(doc.source, _line(vn), full,
                             f"expected a whole number of milliseconds, found {value!r}")
            heartbeat = int(_checked(doc, vn, full, model, "heartbeat", value))
            lines["heartbeat"] = _line(vn)
        elif k == "firmware":
            try:
                firmware = parse_firmware_range(_text(doc, vn, full))
            except ValueError as exc:
                raise _error(doc.source, _line(vn), full, str(exc)) from None
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise _error(doc.source, _line(vn), full,
                             f"expected a number, found {value!r}; allowed: "
                             f"{model.param(str(k)).range_text()}")
            own[str(k)] = float(_checked(doc, vn, full, model, str(k), value))
            lines[str(k)] = _line(vn)
    gains.update(own)  # the file's own values over any profile
    tau = gains.get("tau_sat")
    if rated is not None and tau is not None and tau > rated:
        line = lines.get("tau_sat")
        raise _error(doc.source, line, f"{key}.tau_sat",
                     f"tau_sat={tau:g} is above the rated torque of the joint's model "
                     f"({rated:g} Nm); allowed: 0 to {rated:g} Nm")
    return Settings(gains, mode, heartbeat, firmware, profile, lines)


def _profile(doc: _Doc, node: yaml.Node, key: str, name: str, model: DeviceModel,
             base: Path | None) -> GainProfile:
    ref = name
    if base is not None and ("/" in name or name.endswith((".yaml", ".yml"))):
        candidate = Path(name)
        ref = str(candidate if candidate.is_absolute() else base / candidate)
    try:
        return load_gain_profile(ref, model)
    except ProfileError as exc:
        raise _error(doc.source, _line(node), key, exc.message) from None


def _joints(doc: _Doc, node: yaml.Node, model: DeviceModel, buses: dict[str, BusSpec],
            defaults: Settings, base: Path | None) -> tuple[Joint, ...]:
    by_name = {m.name.lower(): m for m in model.models.values()}
    out: list[Joint] = []
    pins: dict[int, str] = {}
    for name, kn, vn in doc.mapping(node, "joints"):
        key = f"joints.{name}"
        values = {k: (n, doc.scalar(n, f"{key}.{k}")) for k, _, n in doc.mapping(vn, key)
                  if k in ("node_id", "model", "serial", "bus")}
        for need in ("node_id", "model"):
            if need not in values:
                raise _error(doc.source, _line(kn), f"{key}.{need}",
                             "missing; every joint has a node_id and a model")
        idn, nid = values["node_id"]
        if isinstance(nid, bool) or not isinstance(nid, int) or not 1 <= nid <= MAX_JOINT_ID:
            raise _error(doc.source, _line(idn), f"{key}.node_id",
                         f"{nid!r} is not a node ID for a TK actuator; allowed: 1 to "
                         f"{MAX_JOINT_ID}")
        mn, mname = values["model"]
        actuator = by_name.get(str(mname).strip().lower())
        if actuator is None:
            known = ", ".join(sorted(m.name for m in model.models.values()))
            raise _error(doc.source, _line(mn), f"{key}.model",
                         f"unknown actuator model {mname!r}; known: {known} (add a model "
                         "file to $XDG_CONFIG_HOME/tkcli/models for others)")
        serial = None
        if "serial" in values:
            sn, raw = values["serial"]
            if isinstance(raw, bool) or not isinstance(raw, int) or \
                    not 0 <= raw <= 0xFFFFFFFF:
                raise _error(doc.source, _line(sn), f"{key}.serial",
                             f"expected the serial number (0 to 4294967295), found {raw!r}")
            if raw in pins:
                raise _error(doc.source, _line(sn), f"{key}.serial",
                             f"serial {raw} is already pinned to joint {pins[raw]}")
            serial, pins[raw] = raw, str(name)
        bus = _bus_of(doc, values.get("bus"), f"{key}.bus", buses, _line(kn))
        settings = _settings(doc, vn, key, model, base, defaults, actuator.rated_torque_nm,
                             extra=("node_id", "model", "serial", "bus"))
        out.append(Joint(str(name), nid, actuator.name, actuator.product_code, bus, serial,
                         settings, _line(kn)))
    if not out:
        raise _error(doc.source, _line(node), "joints", "no joints listed")
    return tuple(out)


def _bus_of(doc: _Doc, value: tuple[yaml.Node, Any] | None, key: str,
            buses: dict[str, BusSpec], line: int) -> str:
    if value is None:
        if len(buses) == 1:
            return next(iter(buses))
        raise _error(doc.source, line, key, f"missing; the robot has several buses: "
                     f"{', '.join(buses)}")
    vn, raw = value
    if str(raw) not in buses:
        raise _error(doc.source, _line(vn), key,
                     f"unknown bus {raw!r}; the robot's buses: {', '.join(buses)}")
    return str(raw)


def _devices(doc: _Doc, node: yaml.Node, buses: dict[str, BusSpec]) -> tuple[Device, ...]:
    out = []
    for name, kn, vn in doc.mapping(node, "devices"):
        key = f"devices.{name}"
        values: dict[str, tuple[yaml.Node, Any]] = {}
        for k, kkn, n in doc.mapping(vn, key):
            if k not in DEVICE_KEYS:
                raise _unknown(doc, kkn, f"{key}.{k}", DEVICE_KEYS)
            values[str(k)] = (n, doc.scalar(n, f"{key}.{k}"))
        if "node_id" not in values:
            raise _error(doc.source, _line(kn), f"{key}.node_id", "missing")
        idn, nid = values["node_id"]
        if isinstance(nid, bool) or not isinstance(nid, int) or not 1 <= nid <= 127:
            raise _error(doc.source, _line(idn), f"{key}.node_id",
                         f"{nid!r} is not a node ID; allowed: 1 to 127")
        bus = _bus_of(doc, values.get("bus"), f"{key}.bus", buses, _line(kn))
        text = values.get("description")
        desc = None if text is None or text[1] is None else str(text[1])
        out.append(Device(str(name), nid, bus, desc, _line(kn)))
    return tuple(out)


def _check_ids(doc: _Doc, robot: Robot) -> None:
    """One node ID per thing on a bus; the factory ID is no device's."""
    for bus in robot.buses:
        seen: dict[int, str] = {}
        for thing, nid, line, key in (
                [(f"joint {j.name}", j.node_id, j.line, f"{j.key}.node_id")
                 for j in robot.joints_on(bus)]
                + [(f"device {d.name}", d.node_id, d.line, f"devices.{d.name}.node_id")
                   for d in robot.devices_on(bus)]):
            if nid in seen:
                raise _error(doc.source, line, key, f"node ID {nid} is already {seen[nid]}'s")
            seen[nid] = thing
            if thing.startswith("device") and nid == robot.factory.node_id:
                raise _error(doc.source, line, key,
                             f"node ID {nid} is the factory ID: fresh actuators arrive there "
                             "and would collide with the device")


def firmware_text(firmware: int | None) -> str:
    return "?" if firmware is None else format_firmware(firmware)
