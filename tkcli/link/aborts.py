"""SDO abort codes (CiA 301) and what they usually mean for a TK actuator."""

from __future__ import annotations

ABORT_TEXT: dict[int, str] = {
    0x05030000: "Toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "Client/server command specifier not valid or unknown",
    0x05040005: "Out of memory",
    0x06010000: "Unsupported access to an object",
    0x06010001: "Attempt to read a write-only object",
    0x06010002: "Attempt to write a read-only object",
    0x06020000: "Object does not exist in the object dictionary",
    0x06040043: "General parameter incompatibility reason",
    0x06040047: "General internal incompatibility in the device",
    0x06060000: "Access failed due to a hardware error",
    0x06070010: "Data type does not match, length of service parameter does not match",
    0x06070012: "Data type does not match, length of service parameter too high",
    0x06070013: "Data type does not match, length of service parameter too low",
    0x06090011: "Sub-index does not exist",
    0x06090030: "Invalid value for parameter / value range exceeded",
    0x06090031: "Value of parameter written too high",
    0x06090032: "Value of parameter written too low",
    0x06090036: "Maximum value is less than minimum value",
    0x060A0023: "Resource not available: SDO connection",
    0x08000000: "General error",
    0x08000020: "Data cannot be transferred or stored to the application",
    0x08000021: "Data cannot be transferred or stored because of local control",
    0x08000022: "Data cannot be transferred or stored because of the present device state",
    0x08000023: "Object dictionary dynamic generation fails or no object dictionary",
    0x08000024: "No data available",
}

ABORT_HINT: dict[int, str] = {
    0x06010002: "the object is read-only; nothing was changed",
    0x06020000: "this device does not have that object (older firmware or not a TK actuator)",
    0x06090011: "this device does not have that sub-index",
    0x06090030: "the device rejected the value; check the allowed range with `tkcli info`",
    0x06090031: "the value is above what this device accepts (e.g. tau_sat above the model's "
                "rated torque)",
    0x06090032: "the value is below what this device accepts",
    0x08000020: "a store/restore needs the signature 'save'/'load'; or the device cannot "
                "store now",
    0x08000022: "the device refuses this in its present state (e.g. drive enabled or faulted)",
    0x06060000: "hardware error on the device (EEPROM?); power-cycle and retry once",
}


def abort_text(code: int) -> str:
    return ABORT_TEXT.get(code, "Unknown abort code")
