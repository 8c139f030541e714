"""CAN frames of the CANopen services tkcli uses, built and written in one place.

The SDO engine sends exactly these frames, dry runs print them, and errors quote them, so
what a plan shows is byte for byte what goes on the wire.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

NMT_COB = 0x000
SDO_RX = 0x600  # client -> server (request), + node ID
SDO_TX = 0x580  # server -> client (response), + node ID
HEARTBEAT = 0x700
EMCY = 0x080
SYNC = 0x080  # the CiA 301 default COB-ID of SYNC (0x1005); EMCY is 0x080 + node ID

NMT_COMMANDS = {"start": 0x01, "stop": 0x02, "preop": 0x80, "reset": 0x81, "reset-comm": 0x82}
NMT_NAMES = {v: k for k, v in NMT_COMMANDS.items()}
NMT_STATES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}

# SDO command specifiers (CiA 301; canopen-notes §1.2)
UPLOAD_INITIATE = 0x40
UPLOAD_SEGMENT = 0x60
DOWNLOAD_SEGMENTED = 0x21
ABORT = 0x80


@dataclass(frozen=True)
class CanFrame:
    cob_id: int
    data: bytes

    @property
    def text(self) -> str:
        """candump's compact form: ``603#2B40600000000000``."""
        return f"{self.cob_id:03X}#{self.data.hex().upper()}"

    def __str__(self) -> str:
        return self.text


def format_object(index: int, subindex: int = 0) -> str:
    return f"0x{index:04X}" if subindex == 0 else f"0x{index:04X}:{subindex}"


def sdo_upload(node_id: int, index: int, subindex: int) -> CanFrame:
    return CanFrame(SDO_RX + node_id, struct.pack("<BHB4x", UPLOAD_INITIATE, index, subindex))


def sdo_upload_segment(node_id: int, toggle: int) -> CanFrame:
    return CanFrame(SDO_RX + node_id, bytes([UPLOAD_SEGMENT | toggle, 0, 0, 0, 0, 0, 0, 0]))


def sdo_download(node_id: int, index: int, subindex: int, data: bytes) -> tuple[CanFrame, ...]:
    """Every request frame of a download of ``data``: one expedited frame for up to four
    bytes, else the segmented initiate and its segments (toggle bits as they are sent)."""
    cob = SDO_RX + node_id
    if 0 < len(data) <= 4:
        cmd = 0x23 | ((4 - len(data)) << 2)
        return (CanFrame(cob, struct.pack("<BHB", cmd, index, subindex)
                         + data + b"\0" * (4 - len(data))),)
    frames = [CanFrame(cob, struct.pack("<BHBI", DOWNLOAD_SEGMENTED, index, subindex,
                                        len(data)))]
    toggle = 0
    for start in range(0, max(len(data), 1), 7):
        chunk = data[start:start + 7]
        last = start + 7 >= len(data)
        cmd = toggle | ((7 - len(chunk)) << 1) | (0x01 if last else 0)
        frames.append(CanFrame(cob, bytes([cmd]) + chunk + b"\0" * (7 - len(chunk))))
        toggle ^= 0x10
    return tuple(frames)


def sdo_download_segment(node_id: int, data: bytes, toggle: int, last: bool) -> CanFrame:
    cmd = toggle | ((7 - len(data)) << 1) | (0x01 if last else 0)
    return CanFrame(SDO_RX + node_id, bytes([cmd]) + data + b"\0" * (7 - len(data)))


def sdo_abort(node_id: int, index: int, subindex: int, code: int) -> CanFrame:
    return CanFrame(SDO_RX + node_id, struct.pack("<BHBI", ABORT, index, subindex, code))


def nmt(command: str, node_id: int) -> CanFrame:
    """NMT module control to ``node_id`` (0 reaches every node on the bus)."""
    return CanFrame(NMT_COB, bytes([NMT_COMMANDS[command], node_id]))


def sync(cob_id: int = SYNC) -> CanFrame:
    """A SYNC (no counter): every node's synchronous TPDOs answer it."""
    return CanFrame(cob_id, b"")
