"""CiA 301 communication objects the TK EDS does not list, by name and type.

Every CANopen device has these meanings in 0x1000-0x1FFF, so trace can name them on any
node, foreign or unidentified (the TK EDS's own 0x1xxx entries come first; DESIGN §3.1).
"""

from __future__ import annotations

# index -> (name, {sub: (name, type)}); a sub missing from the dict: the object's type
_FIXED: dict[int, tuple[str, dict[int, tuple[str, str]]]] = {
    0x1002: ("manufacturer status register", {0: ("", "u32")}),
    0x1005: ("COB-ID SYNC", {0: ("", "u32")}),
    0x1006: ("communication cycle period", {0: ("", "u32")}),
    0x1007: ("synchronous window length", {0: ("", "u32")}),
    0x100C: ("guard time", {0: ("", "u16")}),
    0x100D: ("life time factor", {0: ("", "u8")}),
    0x1012: ("COB-ID TIME", {0: ("", "u32")}),
    0x1013: ("high resolution time stamp", {0: ("", "u32")}),
    0x1014: ("COB-ID EMCY", {0: ("", "u32")}),
    0x1015: ("inhibit time EMCY", {0: ("", "u16")}),
    0x1016: ("consumer heartbeat time", {0: ("highest sub-index", "u8")}),
    0x1019: ("synchronous counter overflow value", {0: ("", "u8")}),
    0x1020: ("verify configuration", {1: ("configuration date", "u32"),
                                      2: ("configuration time", "u32")}),
    0x1029: ("error behaviour", {0: ("highest sub-index", "u8")}),
    0x1F80: ("NMT startup", {0: ("", "u32")}),
}
_SDO_SERVER = {0: ("highest sub-index", "u8"), 1: ("COB-ID client->server", "u32"),
               2: ("COB-ID server->client", "u32"), 3: ("node-ID of the SDO client", "u8")}
_PDO_COMM = {0: ("highest sub-index", "u8"), 1: ("COB-ID", "u32"),
             2: ("transmission type", "u8"), 3: ("inhibit time", "u16"),
             5: ("event timer", "u16"), 6: ("SYNC start value", "u8")}


def lookup(index: int, sub: int) -> tuple[str, str] | None:
    """``(name, type)`` of a CiA 301 object, or None when CiA 301 does not define it."""
    fixed = _FIXED.get(index)
    if fixed is not None:
        name, subs = fixed
        if sub in subs:
            sub_name, dtype = subs[sub]
            return (f"{name} {sub_name}".strip() if sub_name else name), dtype
        if index == 0x1016 and sub >= 1:
            return f"{name} {sub}", "u32"
        if index == 0x1029 and sub >= 1:
            return f"{name} {sub}", "u8"
        return None
    if 0x1200 <= index <= 0x12FF and sub in _SDO_SERVER:
        name, dtype = _SDO_SERVER[sub]
        return f"SDO server {index - 0x1200 + 1} {name}", dtype
    for base, what in ((0x1400, "RPDO"), (0x1800, "TPDO")):
        if base <= index < base + 0x200 and sub in _PDO_COMM:
            name, dtype = _PDO_COMM[sub]
            return f"{what}{index - base + 1} {name}", dtype
    for base, what in ((0x1600, "RPDO"), (0x1A00, "TPDO")):
        if base <= index < base + 0x200:
            if sub == 0:
                return f"{what}{index - base + 1} number of mapped objects", "u8"
            if sub <= 64:
                return f"{what}{index - base + 1} mapped object {sub}", "u32"
    return None
