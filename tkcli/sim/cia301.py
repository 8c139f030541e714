"""Where the virtual actuator answers as CiA 301 says and canopen's LocalNode does not.

- Emergency codes (DESIGN §3.2): the EMCY error code, 0x603F and the low half of a 0x1003
  entry carry the standard CiA 301/402 code of the cause (the ``emcy`` of the fault table
  in ``tk.json``); the TK fault code travels in the manufacturer field (EMCY bytes 3-4,
  little endian) and in the high half of the 0x1003 entry.
- SDO protocol answers LocalNode gets wrong (canopen-notes §4.6): a sub-index other than
  0 of a plain variable is abort 0x06090011 (LocalNode ignores the sub-index and answers
  the variable); a block upload or block download request is abort 0x05040001 (LocalNode
  falls back to a normal upload answer, which a block client cannot take).
"""

from __future__ import annotations

import struct
from typing import Any

from tkcli.device.model import DeviceModel

SUB_INDEX_DOES_NOT_EXIST = 0x06090011
COMMAND_SPECIFIER_NOT_VALID = 0x05040001
BLOCK_UPLOAD, BLOCK_DOWNLOAD = 0xA0, 0xC0  # client command specifiers (bits 5-7)
INITIATE_DOWNLOAD, INITIATE_UPLOAD = 0x20, 0x40


class Refused(Exception):
    """A request the device refuses: the SDO abort code it answers with."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


# the forms a firmware may use (the `emcy_form` knob): the standard one of DESIGN §3.2;
# "tk", the TK code itself as the error code; "bare", the standard code without the TK one
STANDARD, TK_FORM, BARE = "standard", "tk", "bare"


def emcy_code(model: DeviceModel, tk_code: int, form: str = STANDARD) -> int:
    """The error code of a TK fault in EMCY and 0x603F (0 stays 0: no error)."""
    if not tk_code or form == TK_FORM:
        return tk_code
    return model.fault(tk_code).emcy


def emcy_payload(model: DeviceModel, tk_code: int, error_register: int,
                 form: str = STANDARD) -> bytes:
    """The 8 bytes of the EMCY of ``tk_code``; 0 is the error reset (all zeros but the
    error register)."""
    beside = tk_code if form == STANDARD else 0
    return struct.pack("<HBH3x", emcy_code(model, tk_code, form), error_register, beside)


def history_entry(model: DeviceModel, tk_code: int, form: str = STANDARD) -> int:
    """One 0x1003 entry: the TK code in the high half, its error code in the low half.
    A value that is already a whole entry (above 16 bits) is kept."""
    if tk_code > 0xFFFF:
        return tk_code
    high = tk_code << 16 if form == STANDARD else 0
    return high | emcy_code(model, tk_code, form)


def abort_frame(index: int, sub: int, code: int) -> bytes:
    return struct.pack("<BHBI", 0x80, index, sub, code)


def protocol_abort(od: Any, request: bytes) -> bytes | None:
    """The abort frame for a request LocalNode would answer wrongly, else None."""
    if len(request) < 4:
        return None
    ccs, sub = request[0] & 0xE0, request[3]
    if ccs in (BLOCK_UPLOAD, BLOCK_DOWNLOAD):
        return abort_frame(request[1] | request[2] << 8, sub, COMMAND_SPECIFIER_NOT_VALID)
    # (checked at every request: the common case, sub-index 0, costs one comparison)
    if sub and ccs in (INITIATE_UPLOAD, INITIATE_DOWNLOAD):
        index = request[1] | request[2] << 8
        if _is_variable(od, index):
            return abort_frame(index, sub, SUB_INDEX_DOES_NOT_EXIST)
    return None


def _is_variable(od: Any, index: int) -> bool:
    import canopen.objectdictionary as odmod

    return index in od and isinstance(od[index], odmod.ODVariable)
