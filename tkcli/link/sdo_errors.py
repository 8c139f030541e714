"""The one error factory of the SDO engine: one text per case, every case a TkError."""

from __future__ import annotations

from tkcli.errors import BusError, DeviceRefused, InvalidAnswer, NoResponse, TkError
from tkcli.link.aborts import ABORT_HINT, abort_text
from tkcli.link.frames import format_object


def what(kind: str, index: int, subindex: int) -> str:
    """``read of 0x1018:4`` / ``write of 0x2010``."""
    return f"{kind} of {format_object(index, subindex)}"


def refused(node_id: int, action: str, code: int) -> DeviceRefused:
    text = abort_text(code)
    return DeviceRefused(
        f"node {node_id} refused {action}: SDO abort 0x{code:08X} ({text})",
        hint=ABORT_HINT.get(code), node=node_id, abort_code=code,
        abort_code_hex=f"0x{code:08X}", abort_text=text)


def no_response(node_id: int, action: str, timeout: float, bus: str) -> NoResponse:
    return NoResponse(
        f"node {node_id} did not answer {action} within {timeout:g} s on {bus}",
        hint=f"is node {node_id} powered, at this bitrate, and not STOPPED? "
             "`tkcli scan` lists the nodes that answer", node=node_id)


def invalid(node_id: int, action: str, detail: str) -> InvalidAnswer:
    return InvalidAnswer(
        f"invalid answer from node {node_id} to {action}: {detail}",
        hint="two devices sharing one node ID, another SDO client on the bus, or a faulty "
             "node; `tkcli scan` flags duplicates", node=node_id)


def bus_failure(node_id: int | None, action: str, exc: BaseException, bus: str) -> TkError:
    where = f" on node {node_id}" if node_id is not None else ""
    return BusError(f"bus error during {action}{where} on {bus}: {exc}",
                    hint="check the adapter and the bus (bus-off? server gone?)",
                    node=node_id)
