"""set: named parameters of one node, each read back, optionally saved (DESIGN §5)."""

from __future__ import annotations

from collections.abc import Sequence

from tkcli.device.model import Param, Value
from tkcli.link import Link
from tkcli.ops import identity, write
from tkcli.ops.params import check_unique

run = write.run


def plan(link: Link, node_id: int, assignments: Sequence[tuple[Param, Value]],
         save: bool) -> write.WritePlan:
    pairs = list(assignments)
    check_unique(pairs)
    selection = identity.select(link, [node_id])
    return write.plan_writes(link, selection, "set", lambda ident: pairs, save)
