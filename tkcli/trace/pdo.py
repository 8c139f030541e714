"""PDOs through their mapping, when the trace knows it.

The mapping of a node's PDO is known from the SDO traffic the trace saw (a confirmed
write or an answered read of 0x1600-0x17FF / 0x1A00-0x1BFF, and of the COB-IDs in
0x1400-0x15FF / 0x1800-0x19FF sub 1), else, on a TK actuator, from the defaults of the TK
EDS. The COB-IDs are CiA 301's pre-defined connection set unless the trace saw them
changed. Without a mapping a PDO is shown as its bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from tkcli.trace.events import Fields, JsonValue
from tkcli.trace.objects import NodeBook

RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP = 0x1400, 0x1600, 0x1800, 0x1A00
PDO_SPAN = 0x200  # 512 PDOs of each kind
COB_INVALID = 0x80000000  # bit 31 of a PDO's COB-ID: the PDO does not exist / is off
_DUMMY_END = 0x0008  # indices 0x0001-0x0007 map dummy entries (padding)

Mapped = tuple[int, int, int]  # (index, sub, bits)


@dataclass
class _Pdo:
    entries: dict[int, Mapped] = field(default_factory=dict)
    count: int | None = None
    learned: bool = False

    def mapping(self) -> list[Mapped] | None:
        if self.count is None:
            return None
        out = [self.entries.get(i) for i in range(1, self.count + 1)]
        return None if any(e is None for e in out) else [e for e in out if e is not None]


def default_cob(tpdo: bool, number: int, node: int) -> int:
    """The pre-defined connection set: TPDO1-4 0x180/0x280/0x380/0x480, RPDO1-4
    0x200/0x300/0x400/0x500, plus the node ID."""
    return (0x180 if tpdo else 0x200) + 0x100 * (number - 1) + node


class PdoBook:
    def __init__(self, book: NodeBook) -> None:
        self.book = book
        self._pdos: dict[tuple[int, bool, int], _Pdo] = {}
        self._cobs: dict[int, tuple[int, bool, int]] = {}  # learned COB-ID -> PDO

    def learn(self, node: int, index: int, sub: int, data: bytes) -> None:
        """A confirmed write or an answered read of a PDO parameter."""
        for comm, mapping, tpdo in ((RPDO_COMM, RPDO_MAP, False),
                                    (TPDO_COMM, TPDO_MAP, True)):
            if mapping <= index < mapping + PDO_SPAN:
                pdo = self._pdo(node, tpdo, index - mapping + 1)
                pdo.learned = True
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

    def which(self, cob: int) -> tuple[int, bool, int] | None:
        """(node, is a TPDO, number) of a frame in the PDO range."""
        got = self._cobs.get(cob)
        if got is not None:
            return got
        fc = cob >> 7
        if 3 <= fc <= 10:
            return cob & 0x7F, fc % 2 == 1, (fc - 3) // 2 + 1
        return None

    def decode(self, node: int, tpdo: bool, number: int, data: bytes) -> Fields:
        pdo = self._pdo(node, tpdo, number)
        if self.book.is_tk(node) and not pdo.learned and pdo.count is None:
            # the node was found to be TK after this PDO was first seen
            self._pdos[(node, tpdo, number)] = pdo = self._defaults(node, tpdo, number)
        name = f"{'TPDO' if tpdo else 'RPDO'}{number}"
        mapping = pdo.mapping()
        fields: Fields = {"pdo": name, "data_hex": data.hex().upper()}
        if mapping is None:
            fields["values"] = None
            return fields
        whole = int.from_bytes(data, "little")
        offset = 0
        values: list[JsonValue] = []
        for index, sub, bits in mapping:
            if offset + bits > 8 * len(data):
                fields["values"] = None
                fields["problem"] = (f"{len(data)} byte(s), the mapping needs "
                                     f"{(offset + bits + 7) // 8}")
                return fields
            if index >= _DUMMY_END:
                chunk = ((whole >> offset) & ((1 << bits) - 1)).to_bytes((bits + 7) // 8,
                                                                        "little")
                obj = self.book.resolve(node, index, sub)
                d = self.book.decode(node, obj, chunk, index)
                values.append({"object": f"0x{index:04X}" + (f":{sub}" if sub else ""),
                               "name": obj.name, "value": d.value, "unit": d.unit,
                               "text": d.text})
            offset += bits
        fields["values"] = values
        return fields
