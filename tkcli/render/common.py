"""Pieces every rendering shares: the bus line, the schema key, fault and value forms."""

from __future__ import annotations

from typing import Any

from tkcli.device.model import DeviceModel, Fault

SCHEMA_MAJOR = 1


def schema(command: str, major: int = SCHEMA_MAJOR) -> str:
    """``tkcli.set-impedance/1``: the JSON contract of one command (DESIGN §6)."""
    return f"tkcli.{command}/{major}"


def head(command: str, bus: str, simulated: bool) -> dict[str, Any]:
    return {"schema": schema(command), "bus": bus, "simulated": simulated}


def bus_line(bus: str, simulated: bool) -> str:
    """The line naming the bus a result came from; the sim always says it is simulated."""
    return f"bus: {bus}" + (" -- SIMULATED actuators" if simulated else "")


def hex_or_none(value: int | None, width: int = 4) -> str | None:
    return None if value is None else f"0x{value:0{width}X}"


def fault_doc(f: Fault) -> dict[str, Any]:
    """One form of a fault everywhere: code, hex, name, known, slug, cause, recovery."""
    return {"code": f.code, "hex": f.hex, "name": f.name, "known": f.known, "slug": f.slug,
            "cause": f.cause, "recovery": f.recovery}


def fault_or_none(model: DeviceModel, code: int | None) -> dict[str, Any] | None:
    """``fault``: the decoded fault, or null for none (code 0) and unknown (not read)."""
    if not code:
        return None
    return fault_doc(model.fault(code))


def fault_text(model: DeviceModel, code: int) -> str:
    f = model.fault(code)
    return f"{f.hex} {f.name}" if f.known else f"{f.hex} unknown fault"


def mode_fields(model: DeviceModel, value: int | None) -> dict[str, Any]:
    """``control_mode`` (the name) and ``control_mode_value`` (0x2020) everywhere."""
    if value is None:
        return {"control_mode": None, "control_mode_value": None}
    return {"control_mode": model.mode_names.get(value, "unknown"),
            "control_mode_value": value}


def error_doc(err: Any) -> dict[str, Any] | None:
    return None if err is None else err.as_dict()
