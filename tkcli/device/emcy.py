"""Emergency messages and the CiA 301 error objects, decoded (DESIGN §3.2).

The TK fault code (the fault table of the device model) travels in two forms:
- standard: the EMCY error code (and 0x603F, 0x1003 low 16 bits) is the CiA 301/402 code
  of the cause, and the TK code sits in the manufacturer-specific field (EMCY bytes 3-4,
  little endian; 0x1003 high 16 bits);
- TK form, of firmware that puts the TK code itself in the EMCY error code: taken only
  when the manufacturer bytes are zero and the code is in the TK table.
A standard code of the table without the TK code beside it (firmware that leaves the
manufacturer field empty) is mapped back to its TK fault through the table.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from tkcli.device.model import DeviceModel

STANDARD, TK_FORM, RESET, OTHER = "standard", "tk", "reset", "other"

# 0x1001 error register bits (CiA 301)
ERROR_REGISTER_BITS = ("generic", "current", "voltage", "temperature", "communication",
                       "device profile", "reserved", "manufacturer")

# CiA 301 error code classes: (mask, value, text), the most specific first
_CLASSES = (
    (0xFF00, 0x0000, "error reset / no error"),
    (0xFF00, 0x1000, "generic error"),
    (0xF000, 0x2000, "current"),
    (0xF000, 0x3000, "voltage"),
    (0xF000, 0x4000, "temperature"),
    (0xF000, 0x5000, "device hardware"),
    (0xF000, 0x6000, "device software"),
    (0xF000, 0x7000, "additional modules"),
    (0xF000, 0x8000, "monitoring / communication"),
    (0xFF00, 0x9000, "external error"),
    (0xFF00, 0xF000, "additional functions"),
    (0xFF00, 0xFF00, "device specific"),
)


def error_class(code: int) -> str:
    """The CiA 301 class of an emergency error code, in words."""
    for mask, value, text in _CLASSES:
        if code & mask == value:
            return text
    return "unknown class"


def code_class(model: DeviceModel, code: int | None) -> str | None:
    """What kind of code 0x603F (or a 0x1003 low half) holds: the CiA 301 class of a
    standard code, ``TK code`` for firmware that puts the TK code itself there, None for
    0 or nothing read."""
    if not code:
        return None
    if code in model.faults:
        return "TK code"
    return error_class(code)


def error_register_bits(value: int) -> list[str]:
    return [name for bit, name in enumerate(ERROR_REGISTER_BITS) if value & (1 << bit)]


@dataclass(frozen=True)
class Emcy:
    """One decoded EMCY frame."""

    code: int  # the EMCY error code as sent (bytes 0-1)
    error_register: int  # byte 2, a copy of 0x1001
    manufacturer: bytes  # bytes 3-7
    tk_code: int  # the TK fault it names; 0: none (a reset) or not a TK fault
    form: str  # standard, tk, reset, other

    @property
    def reset(self) -> bool:
        return self.form == RESET


def decode_emcy(model: DeviceModel, data: bytes) -> Emcy | None:
    """An EMCY frame decoded, or None when it is too short to be one."""
    if len(data) < 3:
        return None
    code, reg = struct.unpack_from("<HB", data)
    extra = bytes(data[3:8]).ljust(5, b"\0")
    if code == 0:
        return Emcy(code, reg, extra, 0, RESET)
    tk = int.from_bytes(extra[0:2], "little")
    if tk:
        return Emcy(code, reg, extra, tk, STANDARD)
    if not any(extra) and code in model.faults:
        return Emcy(code, reg, extra, code, TK_FORM)
    if code in model.fault_of_emcy:
        return Emcy(code, reg, extra, model.fault_of_emcy[code].code, STANDARD)
    return Emcy(code, reg, extra, 0, OTHER)


def history_code(entry: int, model: DeviceModel | None = None) -> int:
    """The TK fault code of one 0x1003 entry: the manufacturer half (high 16 bits) where
    the device fills it, else the error code (low 16 bits): a TK code of firmware in the
    TK form, or (given the model) a standard code of the table mapped back."""
    high, low = entry >> 16 & 0xFFFF, entry & 0xFFFF
    if high:
        return high
    return model.fault_of_code(low).code if model is not None else low
