"""The keys of one node's state that scan, info and status share (DESIGN §6, one key per
meaning): firmware, drive state from the statusword, and a reading of a named parameter."""

from __future__ import annotations

from typing import Any

from tkcli.device import cia402, codec
from tkcli.device.model import Value, format_firmware
from tkcli.ops.values import Reading
from tkcli.render.common import error_doc, fault_doc, hex_or_none


def _int(v: object) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def firmware_fields(raw: object) -> dict[str, Any]:
    """``firmware_version`` (MM.mm.pp) and ``firmware_hex`` from 0x2000 (TK only)."""
    v = _int(raw)
    return {"firmware_version": None if v is None else format_firmware(v),
            "firmware_hex": hex_or_none(v, 8)}


def drive_fields(raw: object) -> dict[str, Any]:
    """``statusword`` (+ hex), ``drive_state`` (+ name) and ``faulted`` from 0x6041."""
    sw = _int(raw)
    state = None if sw is None else cia402.decode_state(sw)
    return {"statusword": sw, "statusword_hex": hex_or_none(sw, 4), "drive_state": state,
            "drive_state_name": None if state is None else cia402.NAMES[state],
            "faulted": None if sw is None else cia402.is_faulted(sw, None)}


def _json_value(v: Value | None) -> Value | None:
    if isinstance(v, bytes):
        return v.hex()
    if isinstance(v, float):
        return codec.real32(v)
    return v


def reading_doc(r: Reading) -> dict[str, Any]:
    """One parameter: ``value`` as a script wants it, ``raw`` as on the wire, its unit."""
    d: dict[str, Any] = {"param": r.param.name, "object": r.param.object,
                         "type": codec.user_type(r.param.dtype), "unit": r.unit,
                         "value": _json_value(r.value), "raw": _json_value(r.raw),
                         "error": error_doc(r.error)}
    if r.param.enum == "faults":
        d["fault"] = None if r.fault is None else fault_doc(r.fault)
    return d
