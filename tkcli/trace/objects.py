"""Which dictionary a node's objects are read with, and their values in SI units.

A node is a TK actuator for the trace when its identity answer in the trace says so
(0x1018:1 = the TK vendor ID), when it answers 0x1018:4 with the serial of a TK actuator
seen earlier under another ID (a node-ID change), when LSS gave it its node-ID as a device
of the TK vendor (:meth:`NodeBook.learn_lss`), or when the user names it (``--tk``).
An identity answer of another vendor makes it foreign, whatever ``--tk`` said: the device
said so. Only on a TK actuator are 0x2000-0x9FFF read with the TK EDS (names, types, SI
units); on every node 0x1000-0x1FFF are CiA 301 objects (DESIGN §3.1); anything else is
shown as its bytes.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from tkcli.device import cia402, codec
from tkcli.device.model import ActuatorModel, DeviceModel, Param
from tkcli.ops.values import reading, si_scale
from tkcli.trace import cia301
from tkcli.trace.events import JsonValue

TK, FOREIGN, UNKNOWN = "tk", "foreign", "unknown"
CIA301_END = 0x2000
IDENTITY = 0x1018
VENDOR, PRODUCT, SERIAL = 1, 2, 4
SIGNATURES = {b"save": "save", b"load": "load"}  # 0x1010 / 0x1011 sub 1+
_CACHE_LIMIT = 8192  # entries of a lookup cache before it starts afresh (bounded memory)


@dataclass
class NodeInfo:
    node: int
    kind: str = UNKNOWN
    vendor: int | None = None
    product: int | None = None
    serial: int | None = None
    declared: bool = False  # named with --tk
    actuator: ActuatorModel | None = None


@dataclass(frozen=True, slots=True)
class ObjInfo:
    name: str | None  # the tkcli parameter name, else the dictionary's name
    dtype: str | None  # the codec type; None: shown as bytes
    param: Param | None
    dictionary: str  # "tk", "cia301" or "raw"


class Decoded(NamedTuple):
    value: JsonValue  # SI units, enums by name, codes in hex (like `get`)
    raw: JsonValue  # the value on the wire, by its type (None when it is ``value``)
    unit: str | None
    # as a person reads it: "0x1000 (Over-temperature)"; None: the value and its unit
    text: str | None
    invalid: str | None = None  # why the bytes cannot be the object's value


Converter = Callable[[int | float | str], Decoded]


def shown(value: JsonValue, unit: str | None, text: str | None) -> str:
    """What a person reads: the decoded text, else the value and its unit."""
    if text is not None:
        return text
    return f"{value} {unit}" if unit else str(value)


class NodeBook:
    """What the trace knows about each node."""

    def __init__(self, model: DeviceModel, tk_nodes: frozenset[int] = frozenset(),
                 tk_all: bool = False) -> None:
        self.model = model
        self._declared = tk_nodes
        self._tk_all = tk_all
        self.nodes: dict[int, NodeInfo] = {}
        self._serials: dict[int, NodeInfo] = {}  # serial -> what it was seen as
        self._objects: dict[tuple[bool, int, int], ObjInfo] = {}
        self.version = 0  # changes whenever what a node is changes (its values then too)

    def info(self, node: int) -> NodeInfo:
        n = self.nodes.get(node)
        if n is None:
            declared = self._tk_all or node in self._declared
            n = self.nodes[node] = NodeInfo(node, kind=TK if declared else UNKNOWN,
                                            declared=declared)
        return n

    def is_tk(self, node: int) -> bool:
        n = self.nodes.get(node)
        if n is None:
            return self.info(node).kind == TK
        return n.kind == TK

    def preload(self, answers: list[tuple[int, int, bytes]]) -> None:
        """Identity answers found anywhere in a file (:func:`source.identities`): what
        the nodes are from the first frame on. What was seen when (the serials' history)
        is left to the trace itself."""
        first = NodeBook(self.model, self._declared, self._tk_all)
        for node, sub, data in answers:
            first.learn(node, IDENTITY, sub, data)
        for node, info in first.nodes.items():
            self.nodes[node] = dataclasses.replace(info)
        self.version += 1

    def learn(self, node: int, index: int, sub: int, data: bytes) -> str | None:
        """An upload answer that tells the node's identity; the news, if any."""
        if index != IDENTITY or len(data) < 4 or sub not in (VENDOR, PRODUCT, SERIAL):
            return None
        self.version += 1
        n = self.info(node)
        value = struct.unpack_from("<I", data)[0]
        if sub == VENDOR:
            n.vendor = value
            n.kind = TK if value == self.model.vendor_id else FOREIGN
            if n.serial is not None:
                self._serials[n.serial] = n
            if n.kind == TK:
                return f"node {node} is a TK actuator"
            return f"node {node} is not a TK actuator (vendor 0x{value:08X}): CiA 301 only"
        if sub == PRODUCT:
            n.product = value
            n.actuator = self.model.model_for(value) if n.kind == TK else None
            if n.actuator is not None:
                return f"node {node} is a {n.actuator.name}"
            return None
        n.serial = value
        seen = self._serials.get(value)
        self._serials[value] = n
        if seen is None or seen is n:
            return None
        if n.kind == UNKNOWN and seen.kind != UNKNOWN:
            # the actuator seen earlier under another ID (set-node-id): same identity
            n.kind, n.vendor, n.product, n.actuator = seen.kind, seen.vendor, seen.product, \
                seen.actuator
        what = {TK: " (a TK actuator)", FOREIGN: " (not a TK actuator)"}.get(seen.kind, "")
        return f"node {node} is serial {value}, seen before at node {seen.node}{what}"

    def learn_lss(self, node: int, vendor: int, product: int, serial: int) -> str:
        """LSS configured ``node`` as the device of this LSS address (CiA 305): what an
        identity read there would say. The news."""
        for sub, value in ((VENDOR, vendor), (PRODUCT, product), (SERIAL, serial)):
            self.learn(node, IDENTITY, sub, struct.pack("<I", value))
        n = self.info(node)
        what = (f"a {n.actuator.name}" if n.actuator is not None else "a TK actuator") \
            if n.kind == TK else f"vendor 0x{vendor:08X}: not a TK actuator"
        return f"serial {serial} ({what}) is node {node} from now on"

    # -- objects -----------------------------------------------------------------------------

    def resolve(self, node: int, index: int, sub: int) -> ObjInfo:
        tk = self.is_tk(node)
        key = (tk, index, sub)
        got = self._objects.get(key)
        if got is None:
            if len(self._objects) >= _CACHE_LIMIT:
                self._objects.clear()
            got = self._objects[key] = self._resolve(tk, index, sub)
        return got

    def _resolve(self, tk: bool, index: int, sub: int) -> ObjInfo:
        where = "tk" if index >= CIA301_END else "cia301"
        if tk or index < CIA301_END:
            ref = self.model.object_at(index, sub)
            if ref is not None:
                name = ref.param.name if ref.param is not None else ref.name
                return ObjInfo(name, ref.dtype, ref.param, where)
        if index < CIA301_END:
            std = cia301.lookup(index, sub)
            if std is not None:
                return ObjInfo(std[0], std[1], None, "cia301")
        return ObjInfo(None, None, None, "raw")

    def decode(self, node: int, obj: ObjInfo, data: bytes, index: int = 0) -> Decoded:
        """The value of ``data`` as ``obj`` says, in SI units on a TK actuator."""
        if 0x1010 <= index <= 0x1011 and bytes(data[:4]) in SIGNATURES and len(data) == 4:
            sig = SIGNATURES[bytes(data)]
            return Decoded(sig, None, None, f"'{sig}'")
        dtype = obj.dtype
        if dtype is None or dtype == "bytes":
            return _as_bytes(data)
        size = codec.size_of(dtype)
        if size is not None and len(data) < size:
            d = _as_bytes(data)
            return Decoded(d.value, None, None, d.text,
                           invalid=f"{len(data)} byte(s) for a {dtype}")
        v = codec.decode(dtype, bytes(data if size is None else data[:size]))
        if isinstance(v, bytes):
            return _as_bytes(v)
        return self.value(node, obj, v)

    def value(self, node: int, obj: ObjInfo, v: int | float | str) -> Decoded:
        """A value decoded by its type, as a person reads it (SI units on a TK node)."""
        return self.converter(node, obj)(v)

    def converter(self, node: int, obj: ObjInfo) -> Converter:
        """The function that turns ``obj``'s values on ``node`` into what a person reads;
        valid until :attr:`version` changes (PDOs keep theirs)."""
        param = obj.param
        unit = param.unit if param is not None else None

        def plain(v: int | float | str) -> Decoded:
            if isinstance(v, float) and not math.isfinite(v):
                return Decoded(None, None, unit, str(v), f"{v} is not a finite number")
            if isinstance(v, str):
                return Decoded(v, None, None, repr(v))
            return Decoded(v, None, None, str(v))

        if param is None:
            return plain
        scale = self.scaler(node, obj)
        if scale is not None:  # measured values hardly repeat: no memo

            def scaled(v: int | float | str) -> Decoded:
                if not isinstance(v, int):
                    return plain(v)
                # text None: "value unit", made only where it is shown
                return Decoded(scale(v), v, unit, None)

            return scaled
        memo: dict[int | float | str, Decoded] = {}

        def remembered(v: int | float | str) -> Decoded:
            got = memo.get(v)
            if got is None:
                if isinstance(v, float) and not math.isfinite(v):
                    return plain(v)
                if len(memo) >= _CACHE_LIMIT:
                    memo.clear()
                got = memo[v] = self._reading(node, param, v)
            return got

        return remembered

    def scaler(self, node: int, obj: ObjInfo) -> Callable[[int], float] | None:
        """The SI scaling of a measured value (position, velocity, torque) on ``node``;
        None when it has none or the node's actuator model is not known."""
        param = obj.param
        if param is None or param.scale is None:
            return None
        return si_scale(param, self.info(node).actuator)

    def _reading(self, node: int, param: Param, v: int | float | str) -> Decoded:
        r = reading(self.model, param, v, self.info(node).actuator)
        value: JsonValue = r.value if not isinstance(r.value, bytes) else r.value.hex()
        raw: JsonValue = v if r.value != v else None
        text = r.shown()
        if r.fault is not None:
            text += f" ({r.fault.name})"
        elif param.name == "statusword" and isinstance(v, int):
            text += f" ({cia402.NAMES[cia402.decode_state(v)]})"
        elif param.name == "controlword" and isinstance(v, int):
            meaning = CONTROLWORDS.get(v)
            if meaning:
                text += f" ({meaning})"
        elif isinstance(v, str):
            text = repr(v)
        return Decoded(value, raw, r.unit, text)


CONTROLWORDS = {cia402.CW_CLEAR: "disable voltage, bit 7 low", 0x0080: "fault reset",
                cia402.CW_FAULT_RESET: "fault reset edge, quick stop pattern",
                0x0006: "shutdown", 0x0007: "switch on", 0x000F: "enable operation",
                0x0002: "quick stop"}


def _as_bytes(data: bytes) -> Decoded:
    raw = bytes(data)
    return Decoded(raw.hex().upper(), None, None,
                   " ".join(f"{b:02X}" for b in raw) if raw else "(no data)")
