"""NODE and NODES arguments: ``3``, ``1-6``, ``1,3,5-7`` or ``all``."""

from __future__ import annotations

from tkcli.errors import UsageError

ALL = "all"


def parse_node(text: str | int, *, low: int = 1, high: int = 127) -> int:
    t = str(text).strip()
    try:
        n = int(t, 0)
    except ValueError:
        raise UsageError(f"invalid node ID {text!r}; allowed: {low}-{high}") from None
    if not low <= n <= high:
        raise UsageError(f"node ID {n} is out of range; allowed: {low}-{high}")
    return n


def parse_nodes(text: str, *, allow_all: bool = True) -> list[int] | None:
    """Sorted node IDs, or None for ``all`` (meaning: every node a scan finds)."""
    t = text.strip().lower()
    if t == ALL:
        if not allow_all:
            raise UsageError("'all' is not allowed here; give node IDs like 3, 1-6 or 1,3,5-7")
        return None
    ids: set[int] = set()
    for part in t.split(","):
        part = part.strip()
        if not part:
            raise UsageError(f"invalid node list {text!r}; use 3, 1-6, 1,3,5-7 or all")
        if "-" in part[1:]:
            a, _, b = part.partition("-")
            lo, hi = parse_node(a), parse_node(b)
            if lo > hi:
                raise UsageError(f"invalid node range {part!r}: {lo} > {hi}")
            ids.update(range(lo, hi + 1))
        else:
            ids.add(parse_node(part))
    return sorted(ids)


def format_nodes(ids: list[int]) -> str:
    """Compact form: [1,2,3,5] -> '1-3,5'."""
    out: list[str] = []
    s = sorted(set(ids))
    i = 0
    while i < len(s):
        j = i
        while j + 1 < len(s) and s[j + 1] == s[j] + 1:
            j += 1
        out.append(str(s[i]) if i == j else f"{s[i]}-{s[j]}")
        i = j + 1
    return ",".join(out)
