"""Encoding of CiA 301 basic data types to and from SDO payload bytes."""

from __future__ import annotations

import math
import struct

# EDS DataType code -> (short name, struct format or None for strings)
DATA_TYPES: dict[int, tuple[str, str | None]] = {
    0x0001: ("bool", "<?"),
    0x0002: ("i8", "<b"),
    0x0003: ("i16", "<h"),
    0x0004: ("i32", "<i"),
    0x0005: ("u8", "<B"),
    0x0006: ("u16", "<H"),
    0x0007: ("u32", "<I"),
    0x0008: ("real32", "<f"),
    0x0009: ("str", None),
    0x000A: ("bytes", None),
    0x0011: ("real64", "<d"),
    0x0015: ("i64", "<q"),
    0x001B: ("u64", "<Q"),
}
# what an EDS may hold that tkcli has no decoder for (DOMAIN, UNICODE_STRING, INTEGER24,
# TIME_OF_DAY ...): its bytes, shown as hex
UNDECODED = "bytes"
_FMT = {name: fmt for name, fmt in DATA_TYPES.values()}

INT_BOUNDS = {
    "bool": (0, 1),
    "i8": (-(2**7), 2**7 - 1),
    "i16": (-(2**15), 2**15 - 1),
    "i32": (-(2**31), 2**31 - 1),
    "u8": (0, 2**8 - 1),
    "u16": (0, 2**16 - 1),
    "u32": (0, 2**32 - 1),
    "i64": (-(2**63), 2**63 - 1),
    "u64": (0, 2**64 - 1),
}

# the type names a user gives (`sdo read --type`), and the codec type each one means
USER_TYPES: dict[str, str] = {
    "u8": "u8", "u16": "u16", "u32": "u32", "u64": "u64",
    "i8": "i8", "i16": "i16", "i32": "i32", "i64": "i64",
    "f32": "real32", "f64": "real64", "str": "str", "hex": "bytes",
}
_USER_NAMES = {v: k for k, v in USER_TYPES.items()}


def user_type(dtype: str) -> str:
    """The name a user gives for a codec type: ``real32`` -> ``f32``, ``bytes`` -> ``hex``."""
    return _USER_NAMES.get(dtype, dtype)


def data_type(code: int) -> str:
    """The codec type of an EDS DataType code; types without a decoder are bytes."""
    entry = DATA_TYPES.get(code)
    return entry[0] if entry is not None else UNDECODED


def is_float(dtype: str) -> bool:
    return dtype in ("real32", "real64")


def is_int(dtype: str) -> bool:
    return dtype in INT_BOUNDS


def size_of(dtype: str) -> int | None:
    fmt = _FMT.get(dtype)
    return struct.calcsize(fmt) if fmt else None


def real32(value: float) -> float:
    """A value as a REAL32 holds it, as a human writes it: the shortest decimal that is the
    same float32 (0.3, not 0.30000001192092896), so writing it back gives the same bits.

    The one place where REAL32 values are tidied: read-backs, files, JSON and tables."""
    if not math.isfinite(value):
        return float(value)
    try:
        bits = struct.pack("<f", value)
    except OverflowError:
        return float(value)
    for digits in range(6, 10):
        short = float(f"{value:.{digits}g}")
        if struct.pack("<f", short) == bits:
            return short
    return float(struct.unpack("<f", bits)[0])


def encode(dtype: str, value: int | float | str | bytes) -> bytes:
    if dtype == "str":
        return str(value).encode("latin-1")
    if dtype == "bytes":
        return bytes(value) if isinstance(value, (bytes, bytearray)) else bytes.fromhex(str(value))
    fmt = _FMT[dtype]
    if is_float(dtype):
        return struct.pack(fmt, float(value))  # type: ignore[arg-type]
    return struct.pack(fmt, int(value))  # type: ignore[arg-type]


def decode(dtype: str, data: bytes) -> int | float | str | bytes:
    if dtype == "str":
        return data.split(b"\x00", 1)[0].decode("latin-1")
    if dtype == "bytes":
        return bytes(data)
    fmt = _FMT[dtype]
    assert fmt is not None
    size = struct.calcsize(fmt)
    if len(data) < size:
        data = data + b"\x00" * (size - len(data))
    value = struct.unpack(fmt, data[:size])[0]
    if dtype == "real32":
        return real32(value)
    if dtype == "bool":
        return int(value)
    return value  # type: ignore[no-any-return]
