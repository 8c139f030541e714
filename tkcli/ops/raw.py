"""sdo read / sdo write: raw access to any object of the EDS."""

from __future__ import annotations

import math
from dataclasses import dataclass

from tkcli.device import codec
from tkcli.device.model import DeviceModel, ObjectRef, Value
from tkcli.errors import UsageError, VerifyError
from tkcli.link import Link

SIGNATURES = {"save": 0x65766173, "load": 0x64616F6C}
# objects whose read value is not what was written (commands, capabilities)
NOT_READ_BACK = {0x1010, 0x1011}


@dataclass
class RawResult:
    node_id: int
    ref: ObjectRef
    value: Value
    raw: bytes
    verified: bool | None = None


def parse_raw_value(model: DeviceModel, ref: ObjectRef, text: str) -> Value:
    """VALUE for ``sdo write`` by the object's EDS type, checked against its EDS range."""
    t = text.strip()
    if ref.index in (0x1010, 0x1011) and t.lower() in SIGNATURES:
        return SIGNATURES[t.lower()]
    if ref.param is not None:
        return model.parse_value(ref.param, t)
    if codec.is_float(ref.dtype):
        try:
            f = float(t)
        except ValueError:
            raise UsageError(f"{t!r} is not a number (object {ref.text} is {ref.dtype})") \
                from None
        if not math.isfinite(f):
            raise UsageError(f"{t!r} is not a finite number")
        return f
    if codec.is_int(ref.dtype):
        try:
            i = int(t, 0)
        except ValueError:
            raise UsageError(f"{t!r} is not an integer (object {ref.text} is {ref.dtype})") \
                from None
        lo, hi = codec.INT_BOUNDS[ref.dtype]
        if not lo <= i <= hi:
            raise UsageError(f"{i} does not fit {ref.dtype} ({lo} to {hi}) of {ref.text}")
        return i
    return t


def sdo_read(link: Link, node_id: int, ref: ObjectRef) -> RawResult:
    raw = link.upload(node_id, ref.index, ref.subindex)
    return RawResult(node_id, ref, codec.decode(ref.dtype, raw), raw)


def sdo_write(link: Link, node_id: int, ref: ObjectRef, value: Value) -> RawResult:
    data = codec.encode(ref.dtype, value)
    link.download(node_id, ref.index, ref.subindex, data)
    result = RawResult(node_id, ref, value, data)
    if ref.index in NOT_READ_BACK or ref.access == "wo":
        return result
    back = link.upload(node_id, ref.index, ref.subindex)
    got = codec.decode(ref.dtype, back)
    if codec.decode(ref.dtype, data) != got:
        raise VerifyError(f"node {node_id} {ref.text}: wrote {value!r} but read back {got!r}",
                          node=node_id, written=value, read_back=got)
    result.verified = True
    return result
