"""A light reader of the shipped EDS: names, types, access, defaults and limits.

canopen's own parser (``canopen.import_od``) reads the same file for the virtual
actuator; this reader exists because canopen 2.4.1 drops REAL32 limits written as
decimals and because the tool must validate values without importing canopen.
"""

from __future__ import annotations

import configparser
from dataclasses import dataclass
from pathlib import Path

from tkcli.device.codec import data_type
from tkcli.errors import UsageError

MAX_EDS_BYTES = 4 * 1024 * 1024  # the cap of every file tkcli reads whole (DESIGN §7)


@dataclass(frozen=True)
class EdsEntry:
    index: int
    subindex: int
    name: str
    dtype: str
    access: str
    default: str | None
    low: str | None
    high: str | None

    @property
    def readable(self) -> bool:
        return self.access != "wo"

    @property
    def writable(self) -> bool:
        return self.access in ("rw", "wo", "rww", "rwr")


@dataclass(frozen=True)
class EdsObject:
    index: int
    name: str
    kind: str  # "var", "array" or "record"
    subs: dict[int, EdsEntry]


def read_eds(text: str) -> dict[int, EdsObject]:
    parser = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(text)
    objects: dict[int, EdsObject] = {}
    subs: dict[int, dict[int, EdsEntry]] = {}
    for section in parser.sections():
        if len(section) == 4:
            try:
                index = int(section, 16)
            except ValueError:
                continue
            sec = parser[section]
            otype = int(sec.get("ObjectType", "0x7"), 0)
            kind = {0x7: "var", 0x8: "array", 0x9: "record"}.get(otype, "var")
            entries = subs.setdefault(index, {})
            if kind == "var":
                entries[0] = _entry(index, 0, sec)
            objects[index] = EdsObject(index, sec["ParameterName"], kind, entries)
        elif "sub" in section:
            head, _, tail = section.partition("sub")
            try:
                index, subindex = int(head, 16), int(tail, 16)
            except ValueError:
                continue
            subs.setdefault(index, {})[subindex] = _entry(index, subindex, parser[section])
    return objects


def _entry(index: int, subindex: int, sec: configparser.SectionProxy) -> EdsEntry:
    dtype = data_type(int(sec["DataType"], 0))
    return EdsEntry(
        index=index,
        subindex=subindex,
        name=sec["ParameterName"],
        dtype=dtype,
        access=sec["AccessType"].lower(),
        default=sec.get("DefaultValue"),
        low=sec.get("LowLimit"),
        high=sec.get("HighLimit"),
    )


def read_eds_file(path: str | Path) -> dict[int, EdsObject]:
    """A user's EDS (``sdo --eds FILE``): a regular file up to 4 MiB, else UsageError."""
    from tkcli.files import read_bytes

    p = Path(path)
    try:
        data = read_bytes(p, limit=MAX_EDS_BYTES)
    except UsageError as exc:
        raise UsageError(f"cannot read the EDS {exc.message}") from None
    try:
        return read_eds(data.decode("utf-8", errors="replace"))
    except (configparser.Error, KeyError, ValueError) as exc:
        raise UsageError(f"{p} is not a valid EDS: {exc}") from None
