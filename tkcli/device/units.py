"""Numbers with a unit from the user: ``90deg``, ``500ms``, ``0.5s``, ``35Nm/rad``.

A suffix is taken only where it is unambiguous: the value's own unit (``kp=35Nm/rad``,
``--timeout 0.5s``), or another unit of the same dimension with a fixed factor (degrees
for an angle, milliseconds for seconds and back). Without a suffix a number is in the
value's own unit, as before. Bitrates (``500k``, ``1M``) have their own parser
(:func:`tkcli.device.model.parse_bitrate`).
"""

from __future__ import annotations

import math
import re

_NUMBER = re.compile(r"^\s*([+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)\s*(\S.*?)?\s*$")
DEG = math.pi / 180.0

# a value's unit -> the suffixes it takes, with the factor into that unit
_DIMENSIONS: dict[str, dict[str, float]] = {
    "rad": {"rad": 1.0, "deg": DEG, "°": DEG, "degree": DEG, "degrees": DEG},
    "rad/s": {"rad/s": 1.0, "deg/s": DEG, "°/s": DEG},
    "s": {"s": 1.0, "ms": 1e-3},
    "ms": {"ms": 1.0, "s": 1e3},
}


class UnitError(ValueError):
    """A suffix that is not a unit of the value (the message says which are)."""


def _norm(unit: str) -> str:
    """Spelling aside: ``Nm·s/rad``, ``Nm*s/rad``, ``N m s/rad`` are one unit."""
    return re.sub(r"[\s·*.]", "", unit).lower()


def suffixes(unit: str) -> list[str]:
    """The suffixes a value in ``unit`` accepts (its own unit first)."""
    table = _DIMENSIONS.get(_norm(unit))
    if table is None:
        return [unit] if unit else []
    return [unit, *[s for s in table if s != _norm(unit) and s not in ("degree", "degrees")]]


def split(text: str) -> tuple[str, str]:
    """``"90deg"`` -> ``("90", "deg")``; text that does not start with a number is
    returned whole (``nan``, ``0x10``: the caller's own parser decides)."""
    m = _NUMBER.match(text)
    if m is None or text.strip().lower().startswith(("0x", "-0x", "+0x")):
        return text, ""
    return m.group(1), m.group(2) or ""


def quantity(text: str, unit: str) -> float:
    """``text`` as a number in ``unit``; ValueError when it is no number, UnitError when
    its suffix is not a unit of the value."""
    number, suffix = split(text)
    value = float(number)  # ValueError: not a number at all
    if not suffix:
        return value
    key = _norm(suffix)
    table = _DIMENSIONS.get(_norm(unit), {_norm(unit): 1.0} if unit else {})
    if key not in table:
        allowed = " or ".join(suffixes(unit)) if unit else "a plain number"
        raise UnitError(f"{suffix!r} is not a unit of this value; give {allowed}")
    return value * table[key]


def degrees(rad: float) -> str:
    return f"{math.degrees(rad):.4g}°"


def range_text(unit: str, low: float | None, high: float | None) -> str:
    """The range in a second unit where people think in it: radians in degrees."""
    if _norm(unit) == "rad" and low is not None and high is not None:
        return f" ({degrees(low)} to {degrees(high)})"
    return ""


def range_hint(value: float, unit: str, low: float | None, high: float | None) -> str:
    """For an out-of-range plain number: the unit it is read in, and what it would be in
    the unit the user probably meant (``90`` for an angle: 90° is 1.571 rad)."""
    u = _norm(unit)

    def inside(v: float) -> bool:
        return (low is None or v >= low) and (high is None or v <= high)

    if u == "rad":
        rad = value * DEG
        if inside(rad):
            return (f"the unit is radians: {value:g}° is {rad:.4g} rad, written "
                    f"{value:g}deg")
        return "the unit is radians"
    if u == "s" and inside(value / 1000):
        return f"the unit is seconds: {value:g} ms is {value / 1000:g} s, written {value:g}ms"
    if u == "ms" and inside(value * 1000):
        return (f"the unit is milliseconds: {value:g} s is {value * 1000:g} ms, written "
                f"{value:g}s")
    return ""
