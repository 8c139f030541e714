"""save: store the present configuration to EEPROM (0x1010 'save', once), backed up first."""

from __future__ import annotations

from collections.abc import Sequence

from tkcli.link import Link
from tkcli.ops import identity, write

run = write.run


def plan(link: Link, nodes: Sequence[int] | None) -> write.WritePlan:
    selection = identity.select(link, nodes)
    return write.plan_writes(link, selection, "save", lambda ident: (), True)
