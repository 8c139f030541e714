"""restore-defaults and the node's ID and bitrate (DESIGN §5): kept, or restored on purpose.

Restoring defaults must not lose the node. The TK firmware's 0x1011 'load' keeps node ID
and bitrate; firmware whose load restores them too (the factory ID and rate) comes back
somewhere else after the reset: it is found there by its serial, 0x2001/0x2002 are put
back and saved, and it is reset once more to where it was (:func:`put_back_program`).

``--include-id-and-bitrate`` restores them on purpose. It runs like a set-node-id
transaction: one node, the factory ID checked free first (an SDO probe with the full
timeout plus a heartbeat period of listening, refused when another device is there),
0x2001/0x2002 = the factory values written, read back and saved before the load, the reset,
and the node verified by its serial at the factory ID and rate.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from tkcli.device import codec
from tkcli.device.model import DeviceModel, Param, format_bitrate
from tkcli.errors import TkError, UsageError, VerifyError
from tkcli.link import Link, sdo
from tkcli.link.link import decode
from tkcli.ops import job, node_id
from tkcli.ops.write import NodeWrites, WritePlan, same


def factory_id(model: DeviceModel) -> int:
    default = model.param("node_id").default
    return int(default) if isinstance(default, (int, float)) else 1


def factory_index(model: DeviceModel) -> int:
    default = model.param("baud").default
    return int(default) if isinstance(default, (int, float)) else 2


def factory_pairs(model: DeviceModel) -> list[tuple[Param, int]]:
    return [(model.param("node_id"), factory_id(model)),
            (model.param("baud"), factory_index(model))]


def check_one_node(nodes: Sequence[int] | None) -> int:
    """--include-id-and-bitrate moves a node to the factory ID: one node at a time."""
    if nodes is None or len(nodes) != 1:
        raise UsageError("--include-id-and-bitrate restores one node at a time: every node "
                         "would take the factory node ID, and two nodes cannot share it; "
                         "name one node")
    return nodes[0]


def moves(plan: WritePlan) -> tuple[NodeWrites, ...]:
    """The writes that differ from what the node holds (0x2001/0x2002 already at the
    factory values are not written), saved before the load."""
    out = []
    for nw in plan.nodes:
        writes = tuple(w for w in nw.writes if not same(w.param, w.value, w.before))
        out.append(dataclasses.replace(nw, writes=writes, save=bool(writes)))
    return tuple(out)


def probe_factory_id(link: Link, nw: NodeWrites) -> list[job.Step]:
    """The factory ID must be free (at this rate) unless it is the node's own: refused
    (exit 2, nothing written) when another device answers there."""
    target = factory_id(link.model)
    rate = link.model.baud_table.get(factory_index(link.model))
    if target == nw.node_id or (link.bitrate is not None and rate != link.bitrate):
        return []
    window = node_id.listen_window(nw.config)
    node_id.ensure_free(link, nw.node_id, target, window)
    return node_id.free_steps(nw.node_id, target, window)


def target_rate(model: DeviceModel) -> int:
    return model.baud_table[factory_index(model)]


def rate_text(rate: int | None) -> str:
    return f"{format_bitrate(rate)}bit/s"


def put_back_program(model: DeviceModel, at: int, old_id: int, old_index: int,
                     index_now: int) -> sdo.Program[None]:
    """At node ID ``at`` (where the load put it): 0x2001 = ``old_id`` (and 0x2002 =
    ``old_index`` where the bitrate moved too), each read back, then one save."""
    todo: list[tuple[Param, int]] = []
    if at != old_id:
        todo.append((model.param("node_id"), old_id))
    if index_now != old_index:
        todo.append((model.param("baud"), old_index))
    for p, value in todo:
        label = f"{p.name} ({p.object})"
        got = yield sdo.Download(p.index, p.subindex, codec.encode(p.dtype, value),
                                 label=label)
        if isinstance(got, TkError):
            raise got
        back = yield sdo.Upload(p.index, p.subindex, critical=True, label=label)
        if isinstance(back, TkError):
            raise back
        read = decode(at, p, back or b"")
        if isinstance(read, TkError) or not same(p, value, read):
            raise VerifyError(f"node {at} {label} reads {read!s} after {value} was written",
                              node=at)
    got = yield sdo.Download(job.STORE_INDEX, 1, job.SAVE_SIGNATURE, critical=True,
                             label="0x1010:1 (save)")
    if isinstance(got, TkError):
        raise got
