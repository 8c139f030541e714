"""A light reader of the shipped EDS: names, types, access, defaults and limits.

canopen's own parser (``canopen.import_od``) reads the same file for the virtual
actuator; this reader exists because canopen 2.4.1 drops REAL32 limits written as
decimals and because the tool must validate values without importing canopen.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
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


_INLINE_COMMENT = re.compile(r"\s;")


def sections(text: str) -> dict[str, dict[str, str]]:
    """The sections of an EDS (CiA 306, an INI file): ``[name]`` headers and ``key=value``
    lines, ``;`` starting a comment (a whole line, or after whitespace), as configparser
    reads them; ValueError naming the line for anything else. Written out because every
    tkcli process reads the shipped EDS, and configparser takes ten times as long."""
    out: dict[str, dict[str, str]] = {}
    current: dict[str, str] | None = None
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line[0] in ";#":
            continue
        if line[0] == "[":
            name = line[1:-1].strip()
            if not line.endswith("]") or not name:
                raise ValueError(f"line {number}: {raw.strip()!r} is not a section header")
            if name in out:
                raise ValueError(f"line {number}: section [{name}] appears twice")
            current = out[name] = {}
            continue
        key, sep, value = line.partition("=")
        key = key.strip()
        if not sep or not key or current is None:
            raise ValueError(f"line {number}: {raw.strip()!r} is not KEY=VALUE in a section")
        if key in current:
            raise ValueError(f"line {number}: {key} appears twice in its section")
        current[key] = _INLINE_COMMENT.split(value, 1)[0].strip()
    return out


def read_eds(text: str) -> dict[int, EdsObject]:
    parsed = sections(text)
    objects: dict[int, EdsObject] = {}
    subs: dict[int, dict[int, EdsEntry]] = {}
    for section, sec in parsed.items():
        if len(section) == 4:
            try:
                index = int(section, 16)
            except ValueError:
                continue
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
            subs.setdefault(index, {})[subindex] = _entry(index, subindex, sec)
    return objects


def _entry(index: int, subindex: int, sec: Mapping[str, str]) -> EdsEntry:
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
    except (KeyError, ValueError) as exc:
        raise UsageError(f"{p} is not a valid EDS: {exc}") from None
