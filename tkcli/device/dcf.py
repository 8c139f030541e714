"""CiA 306 DCF of one TK actuator: the TK EDS with its commissioning and configured values.

A DCF (device configuration file) is the EDS of one configured device: ``[FileInfo]`` names
the DCF and the EDS it came from (``LastEDS``), ``[DeviceComissioning]`` (CiA 306 spells it
with one m) holds ``NodeID``, ``NodeName``, ``Baudrate`` in kbit/s (CiA 306 §4.6.2; canopen
2.4.1 multiplies it by 1000 into ``od.bitrate``), ``NetNumber``, ``NetworkName``,
``CANopenManager`` and ``LSS_SerialNumber``, and each configured object carries
``ParameterValue=`` next to its ``DefaultValue=`` (canopen 2.4.1 reads it into ``.value``;
a value it cannot parse is silently dropped, so REAL32 values are written as plain
decimals and integers in decimal or 0x hex, both of which it parses).

The EDS text is kept line for line (its comments included): only the named objects gain a
``ParameterValue`` line and the file information is that of the DCF. Written without
canopen: the writer is text in, text out.
"""

from __future__ import annotations

import datetime
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from tkcli.device.codec import real32
from tkcli.device.model import DeviceModel, Value

SECTION = re.compile(r"^\s*\[([^\]]+)\]\s*$")
COMMISSIONING = "DeviceComissioning"  # CiA 306's spelling
REAL_TYPES = ("REAL32", "REAL64")


@dataclass(frozen=True)
class DcfNode:
    """What one DCF says about its device.

    ``values`` are by tkcli parameter name (``kp``, ``control_mode``, ``heartbeat``,
    ``baud``...); ``node_id`` also becomes 0x2001's value and ``bitrate`` 0x2002's index."""

    node_id: int
    bitrate: int  # bit/s
    values: Mapping[str, Value] = field(default_factory=dict)
    name: str | None = None  # NodeName: the joint (or "node N")
    network: str | None = None  # NetworkName: the bus
    net_number: int = 1
    serial: int | None = None  # LSS_SerialNumber (0x1018:4 is read-only: not a value)
    product_code: int | None = None
    product_name: str | None = None
    description: str | None = None
    # per object, EDS keys whose value this device's model sets (tau_sat's HighLimit and
    # DefaultValue are the model's rated torque: "0 – rated torque", "model max")
    entries: Mapping[tuple[int, int], Mapping[str, str]] = field(default_factory=dict)


def rated_torque_entries(model: DeviceModel, rated_nm: float) -> dict[tuple[int, int],
                                                                      dict[str, str]]:
    """tau_sat's range and default for an actuator model of ``rated_nm``."""
    p = model.param("tau_sat")
    text = repr(real32(rated_nm))
    return {(p.index, p.subindex): {"HighLimit": text, "DefaultValue": text}}


def file_name(node: DcfNode) -> str:
    """``tk-node-3.dcf``, or ``elbow-node-3.dcf`` for a named joint."""
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", node.name) if node.name else "tk"
    return f"{stem}-node-{node.node_id}.dcf"


def object_values(model: DeviceModel, node: DcfNode) -> dict[tuple[int, int], str]:
    """(index, sub) -> ParameterValue text of every configured object of ``node``."""
    values: dict[str, Value] = dict(node.values)
    values["node_id"] = node.node_id
    index = {rate: i for i, rate in model.baud_table.items()}.get(node.bitrate)
    if index is None:
        raise ValueError(f"{node.bitrate} bit/s is not a TK bitrate")
    values["baud"] = index
    out: dict[tuple[int, int], str] = {}
    for name, value in values.items():
        param = model.param(name)
        if not param.writable:
            raise ValueError(f"{name} ({param.object}) is read-only: not a configured value")
        out[(param.index, param.subindex)] = _text(param.dtype, value, param.hex)
    return out


def _text(dtype: str, value: Value, hex_: bool) -> str:
    if dtype.upper() in REAL_TYPES:
        if isinstance(value, (bytes, str)):
            raise ValueError(f"{value!r} is not a number")
        return repr(real32(float(value))) if dtype.upper() == "REAL32" else repr(float(value))
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{value!r} is not a whole number")
    return f"0x{value:X}" if hex_ else str(value)


def _section_key(index: int, sub: int, subbed: bool) -> str:
    return f"{index:04X}sub{sub:X}" if subbed else f"{index:04X}"


def dcf_text(model: DeviceModel, eds_text: str, node: DcfNode, *, dcf_name: str,
             now: datetime.datetime | None = None) -> str:
    """The DCF of ``node`` from the TK EDS ``eds_text``."""
    now = now or datetime.datetime.now(datetime.timezone.utc)
    wanted = object_values(model, node)
    sections = {_section_key(i, s, model.objects[i].kind != "var"): v
                for (i, s), v in wanted.items()}
    own = {_section_key(i, s, model.objects[i].kind != "var"): dict(e)
           for (i, s), e in node.entries.items()}
    info = {
        "FileName": dcf_name,
        "LastEDS": Path(model.eds_path).name,
        "Description": node.description or "Tendonkindle TK robot actuator (configured)",
        "ModificationTime": now.strftime("%I:%M%p"),
        "ModificationDate": now.strftime("%m-%d-%Y"),
        "ModifiedBy": "tkcli",
    }
    device = {}
    if node.product_code is not None:
        device["ProductNumber"] = f"0x{node.product_code:08X}"
    if node.product_name is not None:
        device["ProductName"] = node.product_name
    out: list[str] = []
    current: str | None = None
    seen_info: set[str] = set()
    pending: dict[str, str] = {}

    def close_section() -> None:
        # keys the section did not have yet go at its end, before the blank line
        at = len(out)
        while at > 0 and not out[at - 1].strip():
            at -= 1
        extra = [f"{k}={v}" for k, v in pending.items() if k not in seen_info]
        out[at:at] = extra
        pending.clear()
        seen_info.clear()

    for line in eds_text.splitlines():
        m = SECTION.match(line)
        if m:
            if current is not None:
                close_section()
            current = m.group(1).strip()
            if current == COMMISSIONING:  # an EDS should have none; ours replaces it
                current = "<skip>"
                continue
            if current == "FileInfo":
                pending.update(info)
            elif current == "DeviceInfo":
                pending.update(device)
            else:
                pending.update(own.get(current.upper(), {}))
                if current.upper() in sections:
                    pending["ParameterValue"] = sections[current.upper()]
            out.append(line)
            continue
        if current == "<skip>":
            continue
        key, sep, _ = line.partition("=")
        k = key.strip()
        if sep and k in pending:
            out.append(f"{k}={pending[k]}")
            seen_info.add(k)
            continue
        out.append(line)
    if current is not None:
        close_section()
    missing = (set(sections) | set(own)) - {s.upper() for s in _sections(eds_text)}
    if missing:
        raise ValueError(f"the EDS has no object {', '.join(sorted(missing))}")
    while out and not out[-1].strip():
        out.pop()
    out += ["", f"[{COMMISSIONING}]", *(f"{k}={v}" for k, v in commissioning(node).items()),
            ""]
    return "\n".join(out)


def commissioning(node: DcfNode) -> dict[str, str]:
    """The ``[DeviceComissioning]`` entries of CiA 306 (Baudrate in kbit/s)."""
    entries = {
        "NodeID": str(node.node_id),
        "NodeName": node.name or f"node {node.node_id}",
        "Baudrate": str(node.bitrate // 1000),
        "NetNumber": str(node.net_number),
        "NetworkName": node.network or "CAN",
        "CANopenManager": "0",
    }
    if node.serial is not None:
        entries["LSS_SerialNumber"] = f"0x{node.serial:08X}"
    return entries


def _sections(text: str) -> list[str]:
    return [m.group(1).strip() for m in map(SECTION.match, text.splitlines()) if m]


def read_eds_text(model: DeviceModel) -> str:
    """The TK EDS the model was read from (package data or the user's copy)."""
    from tkcli.files import read_text

    return read_text(Path(model.eds_path))
