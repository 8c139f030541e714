"""set-baud: one coordinated bitrate change of one or many nodes (DESIGN §5, §7).

write 0x2002 on all, read back all, save all, reset all, reopen the bus at the new rate,
verify all. Until the reset nothing is final: any failure before it puts the old index
back on every node that was touched (and saves it again where the new one was saved), so
no node is left to switch to a rate the others do not use.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from tkcli.device.model import DeviceModel, format_bitrate
from tkcli.errors import Interrupted, PartialFailure, TkError, UsageError, VerifyError
from tkcli.link import Link
from tkcli.ops import configure
from tkcli.ops.backup import NodeConfig

# interfaces whose bitrate python-can cannot set: the OS configures it
OS_CONFIGURED = {"socketcan"}


@dataclass
class BaudNode:
    node_id: int
    serial: int | None
    old_index: int
    touched: bool = False  # a write of 0x2002 was sent (it may have been applied)
    written: bool = False  # ... and read back as the new index
    saved: bool = False
    reset_sent: bool = False
    rolled_back: bool | None = None  # None: nothing to roll back
    verified: bool = False
    error: TkError | None = None
    rollback_error: TkError | None = None
    seen_at: str | None = None  # where a node missing after the reset was found

    def as_dict(self, model: DeviceModel) -> dict[str, object]:
        d: dict[str, object] = {
            "node_id": self.node_id, "serial": self.serial, "old_index": self.old_index,
            "old_bitrate": model.baud_table.get(self.old_index), "written": self.written,
            "saved": self.saved, "reset": self.reset_sent, "rolled_back": self.rolled_back,
            "verified": self.verified, "seen_at": self.seen_at}
        if self.error is not None:
            d["error"] = self.error.as_dict()
        if self.rollback_error is not None:
            d["rollback_error"] = self.rollback_error.as_dict()
        return d

    def state_text(self, model: DeviceModel, new_rate: int) -> str:
        old = format_bitrate(model.baud_table.get(self.old_index))
        if self.verified:
            return f"verified at {format_bitrate(new_rate)}"
        if self.rolled_back:
            return f"rolled back: still {old} (index {self.old_index})"
        if self.rolled_back is False:
            return "ROLLBACK FAILED: " + (self.rollback_error.message
                                          if self.rollback_error else "?")
        if self.error is not None:
            return f"failed: {self.error.message}"
        if self.reset_sent:
            return "reset sent; " + (self.seen_at or "not verified")
        return f"unchanged: {old} (index {self.old_index})"


@dataclass
class BaudResult:
    index: int
    rate: int
    nodes: list[BaudNode]
    reopened: bool = False
    os_commands: list[str] = field(default_factory=list)
    error: TkError | None = None

    def as_dict(self, model: DeviceModel) -> dict[str, object]:
        return {"baud_index": self.index, "bitrate": self.rate,
                "bitrate_text": format_bitrate(self.rate), "reopened": self.reopened,
                "os_commands": self.os_commands,
                "nodes": [n.as_dict(model) for n in self.nodes]}


def os_commands(channel: str | None, rate: int) -> list[str]:
    ch = channel or "can0"
    return [f"ip link set {ch} down", f"ip link set {ch} type can bitrate {rate}",
            f"ip link set {ch} up"]


def plan(model: DeviceModel, nodes: list[int] | None, index: int, interface: str | None,
         channel: str | None) -> list[str]:
    rate = model.baud_table[index]
    who = nodes if nodes is not None else ["N"]
    p = model.param("baud")
    steps: list[str] = []
    if nodes is None:
        steps.append("SDO probe nodes 1-127 (0x1000) to find every node ('all'); N below is "
                     "each node found")
    for n in who:
        steps.append(configure.plan_backup(n) if isinstance(n, int) else
                     "SDO read  node N configuration (backup file)")
    for n in who:
        if isinstance(n, int):
            steps.extend(configure.plan_write(model, n, p, index))
        else:
            steps.append(f"SDO write node N baud (0x2002) = {index}, then read it back")
    for n in who:
        steps.append(configure.plan_save(n) if isinstance(n, int) else
                     "SDO write node N 0x1010:1 = 'save'")
    steps.append("on any failure so far: write the old index back (and save it where the new "
                 "one was saved) on every node")
    for n in who:
        steps.append(configure.plan_reset(n) if isinstance(n, int) else "NMT reset node N")
    if interface in OS_CONFIGURED:
        steps.append("print the commands to change the interface's bitrate: "
                     + "; ".join(os_commands(channel, rate)))
    else:
        steps.append(f"close the bus and reopen it at {format_bitrate(rate)}bit/s")
        steps.append("SDO read  every node serial (0x1018:4) and baud (0x2002) at the new rate "
                     "(verify)")
    return steps


def check_all_tk(link: Link, nodes: list[int]) -> None:
    """Only TK actuators can be moved by tkcli; a bus with another device cannot follow."""
    model = link.model
    vendor = model.param("vendor_id")
    values = link.read_many(nodes, [vendor])
    foreign = {n: v[0] for n, v in values.items()
               if not isinstance(v[0], TkError) and v[0] != model.vendor_id}
    if foreign:
        listed = ", ".join(f"{n} (vendor 0x{int(v) if isinstance(v, int) else 0:08X})"
                           for n, v in sorted(foreign.items()))
        raise UsageError(
            f"node(s) {listed} are not TK actuators: tkcli cannot change their bitrate, and "
            "they would stop hearing the others; nothing was written",
            node=min(foreign), foreign=sorted(foreign),
            hint="change those devices with their own tool in the same maintenance window, "
                 "and name the TK nodes explicitly (e.g. set-baud 1-6 500k)")


def change(link: Link, configs: list[NodeConfig], index: int,
           boot_timeout: float = configure.BOOT_TIMEOUT,
           progress: Callable[[str], None] | None = None) -> BaudResult:
    """The coordinated change; ``result.error`` says what went wrong, nodes say where."""
    say = progress or (lambda text: None)
    model = link.model
    rate = model.baud_table[index]
    old_rate = link.bitrate
    nodes = [BaudNode(c.node_id, c.serial, c.baud) for c in configs]
    res = BaudResult(index, rate, nodes)
    p = model.param("baud")

    def write(n: BaudNode) -> BaudNode:
        try:
            n.touched = True
            configure.write_verified(link, n.node_id, p, index)
            n.written = True
        except TkError as exc:
            n.error = exc
        return n

    def save(n: BaudNode) -> BaudNode:
        try:
            configure.save(link, n.node_id)
            n.saved = True
        except TkError as exc:
            n.error = exc
        return n

    try:
        say(f"writing 0x2002 = {index} on {len(nodes)} node(s) and reading it back")
        configure.parallel(nodes, write)
        if all(n.written for n in nodes):
            say(f"saving on {len(nodes)} node(s)")
            configure.parallel(nodes, save)
    except KeyboardInterrupt:
        # Ctrl-C before the reset: the safe point is "nothing changed"
        _rollback(link, nodes)
        stuck = [n.node_id for n in nodes if n.rolled_back is False]
        raise Interrupted("set-baud interrupted before the reset; "
                          + (f"the rollback failed on node(s) {stuck}" if stuck else
                             "every node that was written has its old index back"),
                          rollback_failed=stuck) from None
    if any(n.error is not None for n in nodes):
        say("a node failed before the reset: rolling every node back")
        _rollback(link, nodes)
        res.error = _before_reset_error(model, nodes, rate)
        return res
    # the point of no return: every node has the new index saved
    say(f"resetting {len(nodes)} node(s)")
    for n in nodes:
        link.nmt(n.node_id, "reset")
        n.reset_sent = True
        link.forget(n.node_id)
    if link.config.interface in OS_CONFIGURED and not link.simulated:
        res.os_commands = os_commands(link.config.channel, rate)
        return res
    say(f"reopening the bus at {format_bitrate(rate)}bit/s and verifying")
    link.reopen(rate)
    res.reopened = True
    _verify(link, nodes, index, boot_timeout)
    missing = [n for n in nodes if not n.verified]
    if missing:
        if old_rate is not None and old_rate != rate:
            _look_at(link, missing, old_rate)
            link.reopen(rate)
        res.error = VerifyError(
            f"after the change to {format_bitrate(rate)}bit/s, node(s) "
            f"{', '.join(str(n.node_id) for n in missing)} did not answer at the new rate: "
            + "; ".join(f"node {n.node_id}: {n.seen_at}" for n in missing),
            node=missing[0].node_id, missing=[n.node_id for n in missing],
            hint="power-cycle the missing node(s) and run `tkcli -b "
                 f"{format_bitrate(rate)} scan`")
    return res


def _rollback(link: Link, nodes: list[BaudNode]) -> None:
    p = link.model.param("baud")

    def undo(n: BaudNode) -> BaudNode:
        if not n.touched:
            return n
        try:
            configure.write_verified(link, n.node_id, p, n.old_index)
            if n.saved:
                # the new index is in EEPROM: store the old one over it (a new save of the
                # old value, not a repeat of the failed one)
                configure.save(link, n.node_id)
            n.rolled_back = True
        except TkError as exc:
            if n.written or n.saved:
                n.rolled_back = False
                n.rollback_error = exc
            # a node whose own write failed and that still does not answer: its write was
            # most likely never applied; the report says it failed
        return n

    configure.parallel(nodes, undo)


def _before_reset_error(model: DeviceModel, nodes: list[BaudNode], rate: int) -> TkError:
    failed = [n for n in nodes if n.error is not None]
    stuck = [n for n in nodes if n.rolled_back is False]
    what = "; ".join(f"node {n.node_id}: {n.error.message}" for n in failed if n.error)
    if stuck:
        return PartialFailure(
            f"set-baud {format_bitrate(rate)} failed before the reset ({what}) and the rollback "
            f"failed on node(s) {', '.join(str(n.node_id) for n in stuck)}: they hold the new "
            "index and switch at their next reset", node=stuck[0].node_id,
            failed=[n.node_id for n in failed], rollback_failed=[n.node_id for n in stuck],
            hint="fix the bus, then run the same set-baud again or `tkcli set-baud "
                 f"{','.join(str(n.node_id) for n in stuck)} <old rate>`")
    if len(nodes) == 1:
        err = failed[0].error
        assert err is not None
        return configure.annotate(err, "nothing was changed")
    return PartialFailure(
        f"set-baud {format_bitrate(rate)} stopped before any reset ({what}); every node that "
        "was written has its old index back: nothing was changed", node=failed[0].node_id,
        failed=[n.node_id for n in failed],
        hint="fix the failing node(s), then run the same command again")


def _verify(link: Link, nodes: list[BaudNode], want: int, boot_timeout: float) -> None:
    """Serial and 0x2002 of every node at the new rate, polled while the nodes boot."""
    model = link.model
    refs = [model.param("serial"), model.param("baud")]
    deadline = time.monotonic() + boot_timeout
    pending = list(nodes)
    while pending:
        values = link.read_many([n.node_id for n in pending], refs)
        still = []
        for n in pending:
            got = values[n.node_id]
            if any(isinstance(v, TkError) for v in got):
                n.seen_at = "not answering at the new rate"
                still.append(n)
                continue
            serial, idx = (int(v) if isinstance(v, int) else -1 for v in got)
            if serial != n.serial:
                n.seen_at = f"another device (serial {serial}) answers at its ID"
                n.error = VerifyError(f"node {n.node_id}: serial {serial} instead of "
                                      f"{n.serial}", node=n.node_id)
                continue
            if idx != want:
                n.seen_at = f"answers, but 0x2002 reads {idx}"
                continue
            n.verified = True
            n.seen_at = None
        pending = still
        if not pending or time.monotonic() >= deadline:
            break
        time.sleep(0.05)


def _look_at(link: Link, missing: list[BaudNode], old_rate: int) -> None:
    """Where the missing nodes are: at the old rate, or nowhere this tool can see."""
    link.reopen(old_rate)
    serial = link.model.param("serial")
    values = link.read_many([n.node_id for n in missing], [serial])
    for n in missing:
        v = values[n.node_id][0]
        if v == n.serial:
            n.seen_at = f"still answers at {format_bitrate(old_rate)}bit/s (old rate)"
        elif n.seen_at is None or n.seen_at.startswith("not answering"):
            n.seen_at = (f"not answering at the new rate nor at "
                         f"{format_bitrate(old_rate)}bit/s; last seen at node ID "
                         f"{n.node_id}, {format_bitrate(old_rate)}bit/s before the reset")

