"""Turning a NODES argument into node IDs; ``all`` means every node that answers a probe."""

from __future__ import annotations

from tkcli.errors import NoResponse
from tkcli.link import Link


def resolve(link: Link, ids: list[int] | None, *, tk_only: bool = False) -> list[int]:
    if ids is not None:
        return ids
    found = sorted(link.probe(list(range(1, 128))))
    if tk_only and found:
        vendor = link.model.param("vendor_id")
        values = link.read_many(found, [vendor])
        found = [n for n in found if values[n][0] == link.model.vendor_id]
    if not found:
        raise NoResponse(f"no node answered on {link.describe()}",
                         hint="check power, wiring, termination and the bitrate (-b)")
    return found
