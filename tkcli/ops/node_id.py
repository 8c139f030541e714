"""set-node-id: the node-ID change of DESIGN §5 as one verified transaction.

write 0x2001, read back, save (0x1010), listen for the boot-up on 0x700+new, NMT reset
node to the OLD ID (the written ID is only pending until a reset, canopen-notes §2.3), then
verify serial and 0x2001 on the new ID. A node that does not come back is searched for.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tkcli.errors import Interrupted, NoResponse, TkError, UsageError, VerifyError
from tkcli.link import Link
from tkcli.ops import configure
from tkcli.ops.identity import Identity, read_identity

MAX_NODE_ID = 63  # 0x2001 range of the TK firmware


@dataclass
class NodeIdResult:
    old_id: int
    new_id: int
    serial: int | None = None
    model: str | None = None
    steps: list[str] = field(default_factory=list)
    booted: bool = False
    verified: bool = False
    found_at: list[int] = field(default_factory=list)
    backup: str | None = None

    def as_dict(self) -> dict[str, object]:
        return {"old_node_id": self.old_id, "new_node_id": self.new_id, "serial": self.serial,
                "model": self.model, "steps": self.steps, "boot_up_heard": self.booted,
                "verified": self.verified, "backup": self.backup}


def plan(link_model: object, old: int, new: int) -> list[str]:
    from tkcli.device.model import DeviceModel

    assert isinstance(link_model, DeviceModel)
    p = link_model.param("node_id")
    serial = link_model.param("serial")
    return [
        f"SDO probe node {new} (must be free) and node {old}: frames "
        f"{configure.upload_frame(new, 0x1000, 0)}, {configure.upload_frame(old, 0x1000, 0)}",
        f"SDO read  node {old} identity (vendor, product, revision, serial, type, name)",
        configure.plan_backup(old),
        *configure.plan_write(link_model, old, p, new),
        configure.plan_save(old),
        f"listen for the boot-up on 0x{0x700 + new:03X}",
        configure.plan_reset(old),
        f"wait for the boot-up frame {0x700 + new:03X}#00",
        configure.plan_read(new, serial, "verify: same serial"),
        configure.plan_read(new, p, f"verify: {new}"),
    ]


def check_new_id(text: str) -> int:
    """NEW_ID as the TK firmware accepts it (1-63); UsageError (exit 2) otherwise."""
    from tkcli.device.nodes import parse_node

    return parse_node(text, low=1, high=MAX_NODE_ID)


def prepare(link: Link, old: int, new: int) -> Identity:
    """The node at ``old`` (one device, identified) and ``new`` free; nothing is written."""
    answers = link.probe([old, new])
    if new in answers:
        holder = ""
        try:
            serials = link.collect_serials(new)
            if serials:
                holder = f" (serial {', '.join(map(str, serials))})"
        except TkError:
            pass
        raise UsageError(f"node ID {new} is already in use on {link.describe()}{holder}; "
                         f"nothing was written to node {old}",
                         hint="pick a free ID; `tkcli scan` lists the IDs in use", node=new)
    if old not in answers:
        raise NoResponse(f"node {old} does not answer on {link.describe()}; nothing was "
                         "written", node=old,
                         hint="check the ID and the bitrate; `tkcli scan` lists the nodes")
    if len(answers[old]) > 1:
        serials = link.collect_serials(old)
        raise UsageError(
            f"node ID {old} is answered by {max(len(answers[old]), len(serials))} devices"
            + (f" (serials {', '.join(map(str, serials))})" if serials else "")
            + "; an SDO write would change all of them at once; nothing was written",
            node=old, hint="connect the actuators one at a time to give each its own ID")
    return read_identity(link, old)


def change(link: Link, ident: Identity, new: int,
           boot_timeout: float = configure.BOOT_TIMEOUT) -> NodeIdResult:
    """Write, read back, save, reset, verify on the new ID. Raises VerifyError (exit 6)."""
    model = link.model
    old = ident.node_id
    res = NodeIdResult(old, new, ident.serial, ident.model)
    p = model.param("node_id")
    saved = False
    try:
        configure.write_verified(link, old, p, new)
        res.steps.append(f"wrote 0x2001 = {new} on node {old} and read it back")
        configure.save(link, old)
        saved = True
        res.steps.append(f"saved to EEPROM (0x1010:1) on node {old}")
    except (TkError, KeyboardInterrupt) as exc:
        # before the reset nothing is final: put the old ID back (firmware that saves 0x2001
        # on write would otherwise move at its next power-up)
        undo = _undo(link, old, saved)
        if isinstance(exc, KeyboardInterrupt):
            raise Interrupted(f"interrupted before the reset of node {old}; {undo}",
                              node=old) from None
        raise configure.annotate(exc, undo) from None

    def boot(cob: int, data: bytes) -> bool:
        return 0x701 <= cob <= 0x77F and data[:1] == b"\x00"

    with link.capture(boot) as cap:  # listening before the reset: a fast boot-up is not lost
        link.nmt(old, "reset")
        res.steps.append(f"sent NMT reset node to {old}")
        frame = cap.wait_for(lambda f: f.cob_id == 0x700 + new, boot_timeout)
        others = sorted({f.cob_id - 0x700 for f in cap.snapshot()} - {new})
    link.forget(old)
    res.booted = frame is not None
    if res.booted:
        res.steps.append(f"boot-up heard on 0x{0x700 + new:03X}")
    serial_p = model.param("serial")
    try:
        values = link.read_many([new], [serial_p, p])[new]
    except TkError as exc:
        values = [exc, exc]
    if not any(isinstance(v, TkError) for v in values):
        serial, nid = (int(v) if isinstance(v, int) else -1 for v in values)
        if serial != ident.serial or nid != new:
            raise VerifyError(
                f"node ID {new} now answers with serial {serial} and 0x2001 = {nid}, "
                f"expected serial {ident.serial} and {new}", node=new,
                hint="another device may have taken the ID; run `tkcli scan`")
        res.verified = True
        res.steps.append(f"verified on node {new}: serial {serial}, 0x2001 = {nid}")
        return res
    # it did not come back where it should: look for its serial everywhere
    res.found_at = locate(link, ident.serial)
    where = _where(res, others)
    raise VerifyError(
        f"node {old} (serial {ident.serial}) did not reappear at node ID {new} after the "
        f"reset; {where}", node=old, serial=ident.serial, found_at=res.found_at,
        steps=res.steps,
        hint="the new ID was written and saved before the reset; power-cycle the actuator, "
             "then `tkcli scan`")


def _undo(link: Link, old: int, saved: bool) -> str:
    """Write the old ID back (and save it again if the new one was saved); says how it went."""
    try:
        configure.write_verified(link, old, link.model.param("node_id"), old)
        if saved:
            configure.save(link, old)
    except TkError as exc:
        return (f"putting 0x2001 = {old} back failed too ({exc.message}); the node may move "
                "at its next reset: check with `tkcli info`")
    return f"0x2001 = {old} was written back" + (" and saved" if saved else "") + \
        f": node {old} keeps its ID"


def _where(res: NodeIdResult, booted_elsewhere: list[int]) -> str:
    if res.found_at:
        ids = ", ".join(map(str, res.found_at))
        return f"it answers at node ID {ids} now"
    extra = ""
    if booted_elsewhere:
        extra = f" (boot-up heard from {', '.join(map(str, booted_elsewhere))})"
    return (f"it was last seen at node ID {res.old_id} before the reset and does not answer "
            f"at any ID 1-127 at this bitrate{extra}")


def locate(link: Link, serial: int | None) -> list[int]:
    """Every node ID (1-127) whose 0x1018:4 is ``serial``."""
    if serial is None:
        return []
    found = sorted(link.probe(list(range(1, 128))))
    if not found:
        return []
    values = link.read_many(found, [link.model.param("serial")])
    return [n for n in found if values[n][0] == serial]
