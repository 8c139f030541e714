"""Firmware version conditions: ``>=2.4.0``, ``==2.4.1``, ``>=2.3,<2.5`` (all must hold).

A version is ``MM.mm.pp`` as tkcli shows it (0x2000 holds it as 0x00MMmmpp); a missing
minor or patch part is 0.
"""

from __future__ import annotations

import operator
import re
from collections.abc import Callable
from dataclasses import dataclass

from tkcli.errors import UsageError

_OPS: dict[str, Callable[[int, int], bool]] = {
    "==": operator.eq, "!=": operator.ne, ">=": operator.ge, "<=": operator.le,
    ">": operator.gt, "<": operator.lt}
_CONDITION = re.compile(r"^\s*(==|!=|>=|<=|>|<|=)?\s*(\d{1,3})(?:\.(\d{1,3}))?(?:\.(\d{1,3}))?\s*$")


def version_value(major: int, minor: int = 0, patch: int = 0) -> int:
    return (major << 16) | (minor << 8) | patch


@dataclass(frozen=True)
class VersionSpec:
    text: str
    conditions: tuple[tuple[str, int], ...]

    def contains(self, version: int) -> bool:
        return all(_OPS[op](version, bound) for op, bound in self.conditions)

    def __str__(self) -> str:
        return self.text


def parse_spec(text: str) -> VersionSpec:
    """``>=2.4.0``; a comma list of conditions; a bare version means ``==``."""
    conditions = []
    for part in text.split(","):
        m = _CONDITION.match(part)
        if m is None or not part.strip():
            raise UsageError(
                f"firmware condition {part.strip()!r} in {text!r} is not a version "
                "condition; allowed: ==, !=, >=, <=, >, < followed by MM.mm.pp, several "
                "joined by commas (e.g. >=2.4.0 or >=2.3,<2.5)")
        op, major, minor, patch = m.groups()
        values = [int(major), int(minor or 0), int(patch or 0)]
        if any(v > 255 for v in values):
            raise UsageError(f"firmware version in {part.strip()!r}: each part is 0 to 255")
        conditions.append(("==" if op in (None, "=") else op, version_value(*values)))
    return VersionSpec(",".join(p.strip() for p in text.split(",")), tuple(conditions))
