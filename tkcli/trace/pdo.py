"""PDOs through their mapping, when the trace knows it.

The mapping of a node's PDO is known from the SDO traffic the trace saw (a confirmed
write or an answered read of 0x1600-0x17FF / 0x1A00-0x1BFF, and of the COB-IDs in
0x1400-0x15FF / 0x1800-0x19FF sub 1), else, on a TK actuator, from the defaults of the TK
EDS. The COB-IDs are CiA 301's pre-defined connection set unless the trace saw them
changed. Without a mapping a PDO is shown as its bytes.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from tkcli.trace.events import Fields, JsonValue
from tkcli.trace.objects import Converter, Decoded, NodeBook, ObjInfo

RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP = 0x1400, 0x1600, 0x1800, 0x1A00
PDO_SPAN = 0x200  # 512 PDOs of each kind
COB_INVALID = 0x80000000  # bit 31 of a PDO's COB-ID: the PDO does not exist / is off
_DUMMY_END = 0x0008  # indices 0x0001-0x0007 map dummy entries (padding)

Mapped = tuple[int, int, int]  # (index, sub, bits)


# struct codes of the types a byte-aligned mapping can be unpacked with in one call
_CODES = {("u8", 8): "B", ("i8", 8): "b", ("bool", 8): "B", ("u16", 16): "H",
          ("i16", 16): "h", ("u32", 32): "I", ("i32", 32): "i", ("real32", 32): "f",
          ("u64", 64): "Q", ("i64", 64): "q", ("real64", 64): "d"}
_UNSIGNED = {8: "B", 16: "H", 32: "I", 64: "Q"}
_MEMO_LIMIT = 4096  # value objects kept per mapped entry

Maker = Callable[[int | float], JsonValue]  # raw -> {object, name, value, unit, text}
Values = Callable[[bytes], list[JsonValue]]  # a frame's data -> its value objects


@dataclass
class _Compiled:
    """A mapping made ready for the frames: one function from the data to the value
    objects (one struct unpack for a byte-aligned mapping), or None: bit fields, decoded
    one by one."""

    version: int
    name: str  # TPDO1
    items: list[tuple[str, ObjInfo, int, int, int]]  # (object, info, index, offset, bits)
    values: Values | None
    need: int  # bytes the mapping needs


@dataclass
class _Pdo:
    entries: dict[int, Mapped] = field(default_factory=dict)
    count: int | None = None
    learned: bool = False
    compiled: _Compiled | None = None

    def mapping(self) -> list[Mapped] | None:
        if self.count is None:
            return None
        out = [self.entries.get(i) for i in range(1, self.count + 1)]
        return None if any(e is None for e in out) else [e for e in out if e is not None]


def default_cob(tpdo: bool, number: int, node: int) -> int:
    """The pre-defined connection set: TPDO1-4 0x180/0x280/0x380/0x480, RPDO1-4
    0x200/0x300/0x400/0x500, plus the node ID."""
    return (0x180 if tpdo else 0x200) + 0x100 * (number - 1) + node


def _unpacker(unpack: struct.Struct, makers: list[Maker]) -> Values:
    """data -> value objects, specialised for the usual one to four entries (the hot path
    of a trace of a running robot is this function)."""
    u = unpack.unpack_from
    if len(makers) == 1:
        (m0,) = makers
        return lambda data: [m0(u(data)[0])]
    if len(makers) == 2:
        m0, m1 = makers

        def two(data: bytes) -> list[JsonValue]:
            r0, r1 = u(data)
            return [m0(r0), m1(r1)]

        return two
    if len(makers) == 3:
        m0, m1, m2 = makers

        def three(data: bytes) -> list[JsonValue]:
            r0, r1, r2 = u(data)
            return [m0(r0), m1(r1), m2(r2)]

        return three
    return lambda data: [m(r) for m, r in zip(makers, u(data))]


class PdoBook:
    def __init__(self, book: NodeBook) -> None:
        self.book = book
        self._pdos: dict[tuple[int, bool, int], _Pdo] = {}
        self._cobs: dict[int, tuple[int, bool, int]] = {}  # learned COB-ID -> PDO
        # COB-ID -> (node, its compiled PDO, the PDO's values function, TPDO?, number):
        # what the decoder's hot path looks a PDO frame up in
        self.fast: dict[int, tuple[int, _Compiled, Values, bool, int]] = {}

    def learn(self, node: int, index: int, sub: int, data: bytes) -> None:
        """A confirmed write or an answered read of a PDO parameter."""
        for comm, mapping, tpdo in ((RPDO_COMM, RPDO_MAP, False),
                                    (TPDO_COMM, TPDO_MAP, True)):
            if mapping <= index < mapping + PDO_SPAN:
                pdo = self._pdo(node, tpdo, index - mapping + 1)
                pdo.learned = True
                pdo.compiled = None
                self.fast.clear()
                if sub == 0 and data:
                    pdo.count = data[0]
                elif sub >= 1 and len(data) >= 4:
                    entry = struct.unpack_from("<I", data)[0]
                    pdo.entries[sub] = (entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF)
                return
            if comm <= index < comm + PDO_SPAN and sub == 1 and len(data) >= 4:
                cob = struct.unpack_from("<I", data)[0]
                number = index - comm + 1
                for k, v in list(self._cobs.items()):
                    if v == (node, tpdo, number):
                        del self._cobs[k]
                if not cob & COB_INVALID:
                    self._cobs[cob & 0x7FF] = (node, tpdo, number)
                self.fast.clear()
                return

    def _pdo(self, node: int, tpdo: bool, number: int) -> _Pdo:
        key = (node, tpdo, number)
        pdo = self._pdos.get(key)
        if pdo is None:
            pdo = self._pdos[key] = self._defaults(node, tpdo, number)
        return pdo

    def _defaults(self, node: int, tpdo: bool, number: int) -> _Pdo:
        """The TK EDS's default mapping of this PDO (an actuator that was never
        reconfigured); empty when the EDS has none."""
        pdo = _Pdo()
        if not self.book.is_tk(node):
            return pdo
        obj = self.book.model.objects.get((TPDO_MAP if tpdo else RPDO_MAP) + number - 1)
        if obj is None:
            return pdo
        for sub, entry in obj.subs.items():
            try:
                value = int(entry.default or "", 0)
            except ValueError:
                continue
            if sub == 0:
                pdo.count = value
            else:
                pdo.entries[sub] = (value >> 16, (value >> 8) & 0xFF, value & 0xFF)
        return pdo

    def decode_frame(self, cob: int, data: bytes) -> tuple[int, Fields] | None:
        """(node, fields) of a frame in the PDO range; None when it is no PDO."""
        got = self._cobs.get(cob)
        if got is None:
            fc = cob >> 7
            if not 3 <= fc <= 10:
                return None
            got = (cob & 0x7F, fc % 2 == 1, (fc - 3) // 2 + 1)
        return got[0], self.decode(got[0], got[1], got[2], data, cob)

    def decode(self, node: int, tpdo: bool, number: int, data: bytes,
               cob: int | None = None) -> Fields:
        """The PDO's mapped values (``values`` None when the mapping is not known)."""
        pdo = self._pdo(node, tpdo, number)
        c = pdo.compiled
        if c is None or c.version != self.book.version:
            if self.book.is_tk(node) and not pdo.learned and pdo.count is None:
                # the node was found to be TK after this PDO was first seen
                self._pdos[(node, tpdo, number)] = pdo = self._defaults(node, tpdo, number)
            c = pdo.compiled = self._compile(node, tpdo, number, pdo)
            if c is None:
                return {"pdo": f"{'TPDO' if tpdo else 'RPDO'}{number}", "values": None}
        if len(data) < c.need:
            return self._short(c, data)
        if c.values is not None:
            if cob is not None:
                self.fast[cob] = (node, c, c.values, tpdo, number)
            return {"pdo": c.name, "values": c.values(data)}
        values: list[JsonValue] = []
        whole = int.from_bytes(data, "little")
        for obj_text, obj, index, offset, bits in c.items:
            chunk = ((whole >> offset) & ((1 << bits) - 1)).to_bytes((bits + 7) // 8,
                                                                    "little")
            d = self.book.decode(node, obj, chunk, index)
            values.append({"object": obj_text, "name": obj.name, "value": d.value,
                           "unit": d.unit, "text": d.text})
        return {"pdo": c.name, "values": values}

    @staticmethod
    def _short(c: _Compiled, data: bytes) -> Fields:
        return {"pdo": c.name, "values": None,
                "problem": f"{len(data)} byte(s), the mapping needs {c.need}"}

    def _compile(self, node: int, tpdo: bool, number: int, pdo: _Pdo) -> _Compiled | None:
        mapping = pdo.mapping()
        if mapping is None:
            return None
        items = []
        makers = []
        codes = ["<"]
        aligned = True
        offset = 0
        for index, sub, bits in mapping:
            if index < _DUMMY_END:  # padding
                codes.append(f"{bits // 8}x" if bits % 8 == 0 else "?")
                aligned = aligned and bits % 8 == 0
                offset += bits
                continue
            obj = self.book.resolve(node, index, sub)
            code = _CODES.get((obj.dtype or "", bits)) if obj.dtype is not None else \
                _UNSIGNED.get(bits)
            if code is None or offset % 8:
                aligned = False
            codes.append(code or "?")
            obj_text = f"0x{index:04X}" + (f":{sub}" if sub else "")
            items.append((obj_text, obj, index, offset, bits))
            makers.append(self._maker(node, obj_text, obj))
            offset += bits
        values = _unpacker(struct.Struct("".join(codes)), makers) if aligned and makers \
            else None
        return _Compiled(self.book.version, f"{'TPDO' if tpdo else 'RPDO'}{number}", items,
                         values, (offset + 7) // 8)

    def _maker(self, node: int, obj_text: str, obj: ObjInfo) -> Maker:
        """raw -> ``{object, name, value, unit, text}`` for one mapped entry. A measured
        value (position...) is scaled per frame; every other value object is made once per
        raw value and shared by the events that carry it (nobody changes them)."""
        name = obj.name
        conv: Converter = self.book.converter(node, obj) if obj.dtype is not None else \
            _hex_value
        scale = self.book.scaler(node, obj)
        if scale is not None and obj.dtype in ("i8", "i16", "i32", "i64", "u8", "u16", "u32"):
            unit = obj.param.unit if obj.param is not None else None
            # an integer struct code unpacks an int: no check per frame
            return lambda raw: {"object": obj_text, "name": name,
                                "value": scale(raw),  # type: ignore[arg-type]
                                "unit": unit, "text": None}
        memo: dict[int | float, JsonValue] = {}

        def remembered(raw: int | float) -> JsonValue:
            got = memo.get(raw)
            if got is None:
                if len(memo) >= _MEMO_LIMIT:
                    memo.clear()
                d = conv(raw)
                got = memo[raw] = {"object": obj_text, "name": name, "value": d.value,
                                   "unit": d.unit, "text": d.text}
            return got

        return remembered


def _hex_value(raw: int | float | str) -> Decoded:
    """A mapped object outside every dictionary the node is read with: its bits."""
    if not isinstance(raw, int):
        return Decoded(raw, None, None, str(raw))
    return Decoded(f"0x{raw:X}", None, None, f"0x{raw:X}")
