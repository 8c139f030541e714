"""sdo read / sdo write: the object, its type and where the type came from, the value."""

from __future__ import annotations

from typing import Any

from tkcli.device import codec
from tkcli.device.model import Value
from tkcli.ops.sdo_access import ReadResult, WriteResult, shown
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out


def _json(v: Value | None) -> Value | None:
    if isinstance(v, bytes):
        return v.hex()
    if isinstance(v, float):
        return codec.real32(v)
    return v


def _hex(v: Value | None, dtype: str) -> str | None:
    if not isinstance(v, int) or isinstance(v, bool):
        return None
    width = 2 * (codec.size_of(dtype) or 4)
    return f"0x{v & (2 ** (4 * width) - 1):0{width}X}"


def _object(plan: Any) -> dict[str, Any]:
    spec, otype, ident = plan.spec, plan.otype, plan.identity
    return {"node_id": plan.node_id, "tk": ident.tk, "serial": ident.serial,
            "object": spec.object, "index": spec.index, "subindex": spec.subindex,
            "name": otype.name, "type": otype.type_name, "type_source": otype.source}


class _Read:
    @staticmethod
    def document(result: ReadResult) -> dict[str, Any]:
        p = result.plan
        doc = head("sdo-read", p.bus, p.simulated)
        doc.update(_object(p))
        data = result.data
        doc.update(value=_json(result.value), hex=_hex(result.value, p.otype.dtype),
                   raw_hex=None if data is None else data.hex(),
                   size=None if data is None else len(data), error=error_doc(result.error))
        return doc

    @staticmethod
    def human(result: ReadResult, out: Out) -> None:
        p = result.plan
        if result.value is None:
            return
        out.line(shown(result.value, p.otype.dtype))
        if not p.otype.known:
            out.note(f"note: {p.spec.object} is in no dictionary tkcli has for node "
                     f"{p.node_id}: its bytes are shown as hex (--type or --eds decode them)")


class _Write:
    @staticmethod
    def document(result: WriteResult) -> dict[str, Any]:
        p = result.plan
        doc = head("sdo-write", p.bus, p.simulated)
        doc.update(_object(p))
        doc.update(value=_json(p.value), data_hex=p.data.hex(), written=result.written,
                   read_back=_json(result.read_back),
                   read_back_hex=None if result.read_back_data is None
                   else result.read_back_data.hex(),
                   verified=result.verified,
                   backup=None if result.backup is None else str(result.backup),
                   interrupted=result.interrupted, error=error_doc(result.error))
        return doc

    @staticmethod
    def human(result: WriteResult, out: Out) -> None:
        p = result.plan
        out.line(bus_line(p.bus, p.simulated))
        what = f"node {p.node_id} {p.spec.object}" + (f" ({p.otype.name})" if p.otype.name
                                                      else "")
        value = f"'{p.value}'" if isinstance(p.value, str) else shown(p.value, p.otype.dtype)
        if not result.written:
            out.line(f"{what} = {value}: NOT written")
            return
        if result.verified:
            tail = f"written, read back {shown(result.read_back, p.otype.dtype)}: verified"
        elif result.verified is None and not p.read_back:
            tail = "written (not read back: a command, not a stored value)"
        else:
            tail = "written, NOT verified"
        out.line(f"{what} = {value}: {tail}")


read = _Read()
write = _Write()
