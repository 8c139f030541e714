"""restore-defaults: factory defaults (0x1011 'load'), made valid by a reset, reported.

Per node: a backup of the configuration (read while planning); 0x1011:1 = 'load', sent
once and never repeated (an unconfirmed load is reported, and that node is not reset);
then, listening first, NMT reset node (CiA 301: the defaults become valid at the reset);
the boot-up; and the values now in force, read back. Node ID and bitrate are kept by the
TK firmware (0x1011 restores the application parameters); tkcli checks that they were:
a node that moved is searched for by its serial.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tkcli.device.model import DeviceModel, Value
from tkcli.errors import Interrupted, NoResponse, TkError, VerifyError
from tkcli.link import Link, sdo
from tkcli.ops import identity, job, resets, write
from tkcli.ops.write import NodeOutcome, NodeWrites, Skip, WritePlan

RESTORED = ("control_mode", "heartbeat", "kp", "kd", "theta_ref", "tau_sat")
KEPT = ("node_id", "baud")
BOOT_TIMEOUT = resets.BOOT_TIMEOUT


@dataclass(frozen=True)
class RestorePlan:
    bus: str
    simulated: bool
    writes: WritePlan = field(repr=False)  # no writes: the backups and the drive states
    boot_timeout: float

    @property
    def command(self) -> str:
        return "restore-defaults"

    @property
    def model(self) -> DeviceModel:
        return self.writes.model

    @property
    def nodes(self) -> tuple[NodeWrites, ...]:
        return self.writes.nodes

    @property
    def skipped(self) -> tuple[Skip, ...]:
        return self.writes.skipped

    @property
    def steps(self) -> tuple[job.Step, ...]:
        ids = [nw.node_id for nw in self.nodes]
        read = ", ".join(RESTORED + KEPT)
        return (
            *self.writes.reads,
            *(job.backup_step(n) for n in ids),
            *(job.restore_step(n) for n in ids),
            job.Step(None, job.LISTEN, "listen for the boot-up frames "
                                       + ", ".join(resets.boot_up_frame(n) for n in ids)
                                       + " (before the resets)"),
            *(job.nmt_step(n, "reset", "the defaults become valid at the reset; only where "
                                       "the load was confirmed") for n in ids),
            job.Step(None, job.WAIT, f"wait up to {self.boot_timeout:g} s for the boot-ups"),
            *(job.reads_step(n, read, "the values in force; node ID and bitrate kept?")
              for n in ids),
        )


def plan(link: Link, nodes: Sequence[int] | None, *, boot_timeout: float = BOOT_TIMEOUT,
         allow_enabled: bool = False) -> RestorePlan:
    selection = identity.select(link, nodes)
    wp = write.plan_writes(link, selection, "restore-defaults", lambda ident: (), True)
    resets.check_not_enabled({nw.node_id: nw.drive_state for nw in wp.nodes}, allow_enabled,
                             "restore-defaults")
    return RestorePlan(link.describe(), link.simulated, wp, boot_timeout)


@dataclass
class RestoreOutcome:
    """One node: loaded, reset, booted, and the values now in force."""

    node_id: int
    serial: int | None
    before: dict[str, Value]
    status: str = "pending"  # restored, failed, interrupted, pending
    backup: Path | None = None
    load_sent: bool = False
    loaded: bool = False  # the device confirmed 0x1011 'load'
    reset_sent: bool = False
    boot_up_heard: bool = False
    values: dict[str, Value] = field(default_factory=dict)
    found_at: list[int] = field(default_factory=list)
    error: TkError | None = None

    @property
    def ok(self) -> bool:
        return self.status == "restored"

    def state_text(self) -> str:
        if self.ok:
            return "defaults restored and in force"
        if not self.load_sent:
            return "unchanged (nothing sent)"
        if not self.loaded:
            return ("0x1011 'load' sent but not confirmed: the defaults may or may not apply "
                    "at its next reset; not reset, not repeated")
        if not self.reset_sent:
            return ("0x1011 'load' confirmed, NOT reset: the defaults take effect at its next "
                    "reset or power-cycle")
        if not self.boot_up_heard:
            return ("0x1011 'load' confirmed and NMT reset sent, but no boot-up heard: the "
                    "defaults take effect at its next reset")
        return "defaults loaded and reset; the values in force were not read"


@dataclass
class RestoreResult:
    plan: RestorePlan
    outcomes: list[RestoreOutcome]
    interrupted: bool = False

    @property
    def command(self) -> str:
        return "restore-defaults"

    def failure(self) -> TkError | None:
        return write.job_failure("restore-defaults", self.outcomes, self.plan.skipped,
                                 self.interrupted)


def run(link: Link, plan: RestorePlan, ctx: job.JobContext) -> RestoreResult:
    outs: dict[int, RestoreOutcome] = {}
    for nw in plan.nodes:
        before = {k: nw.config.value(k) for k in (*RESTORED, "baud")} \
            if nw.config is not None else {}
        outs[nw.node_id] = RestoreOutcome(nw.node_id, nw.ident.serial, before)
    res = RestoreResult(plan, [outs[nw.node_id] for nw in plan.nodes])
    with resets.stop_on_sigint(ctx) as stop:
        backed = {n: NodeOutcome(n, o.serial, [], True) for n, o in outs.items()}
        runnable = write.backups(plan.writes, backed, ctx)
        for n, o in outs.items():
            o.backup = backed[n].backup
            if n not in runnable:
                o.status, o.error = "failed", backed[n].error
        ctx.tell("progress", f"restoring the defaults (0x1011 'load') of {len(runnable)} "
                             "node(s)", None, phase="load")
        results = resets.run_programs(
            link, {n: _load_program(outs[n]) for n in sorted(runnable)}, stop)
        for n, err in results.items():
            o = outs[n]
            if err is not None:
                o.status = "interrupted" if isinstance(err, Interrupted) else "failed"
                o.error = err
        loaded = [n for n in sorted(runnable) if outs[n].loaded]
        if loaded:
            ctx.tell("progress", "0x1011 'load' confirmed by node(s) "
                                 f"{', '.join(map(str, loaded))}", None, phase="loaded")
        if loaded and not stop.is_set():
            _reset(link, plan, [outs[n] for n in loaded], ctx, stop)
        for o in outs.values():
            if o.status == "pending" and stop.is_set():
                o.status = "interrupted"
        res.interrupted = stop.is_set()
    for o in outs.values():
        if o.ok:
            ctx.tell("node_done", f"node {o.node_id}: defaults restored", o.node_id)
    return res


def _load_program(o: RestoreOutcome) -> sdo.Program[None]:
    o.load_sent = True
    got = yield sdo.Download(job.RESTORE_INDEX, 1, job.LOAD_SIGNATURE,
                             label="0x1011:1 (restore defaults)")
    if isinstance(got, NoResponse):
        raise NoResponse(
            f"node {o.node_id} did not confirm the restore of the defaults (0x1011:1); they "
            "may or may not apply at its next reset, and the load was not repeated",
            node=o.node_id, hint=f"check with `tkcli info {o.node_id}` after a reset, and "
                                 f"run `tkcli restore-defaults {o.node_id}` if needed")
    if isinstance(got, TkError):
        raise got
    o.loaded = True


def _reset(link: Link, plan: RestorePlan, loaded: list[RestoreOutcome], ctx: job.JobContext,
           stop: threading.Event) -> None:
    model = plan.model
    ids = {o.node_id for o in loaded}
    ctx.tell("progress", f"resetting {len(ids)} node(s) and waiting for the boot-ups", None,
             phase="reset")
    with resets.listening(link) as cap:  # before the reset: a fast boot-up is not lost
        for o in loaded:
            link.nmt(o.node_id, "reset")
            o.reset_sent = True
        complete = resets.wait_boot_ups(cap, ids, plan.boot_timeout, link.clock, stop)
        heard = resets.booted(cap)
    for o in loaded:
        o.boot_up_heard = o.node_id in heard
    if not complete:
        return
    names = RESTORED + KEPT
    params = [model.param(k) for k in names]
    requests = [sdo.Upload(p.index, p.subindex, label=f"{p.name} ({p.object})")
                for p in params]
    done = link.run({o.node_id: sdo.read_program(requests) for o in loaded}, stop)
    if done.interrupted:
        stop.set()
        return
    from tkcli.link.link import decode

    for o in loaded:
        raw = done.results[o.node_id]
        values: list[Value | TkError] = [raw] * len(params) if isinstance(raw, TkError) \
            else [r if isinstance(r, TkError) else decode(o.node_id, p, r)
                  for r, p in zip(raw, params)]
        err = next((v for v in values if isinstance(v, TkError)), None)
        if err is not None:
            _lost(link, o, err, stop)
            continue
        got = {k: v for k, v in zip(names, values) if not isinstance(v, TkError)}
        o.values = {k: got[k] for k in RESTORED}
        moved = [text for text, changed in (
            (f"0x2001 = {got['node_id']!s}", got["node_id"] != o.node_id),
            (f"0x2002 = {got['baud']!s}", got["baud"] != o.before.get("baud"))) if changed]
        if moved:
            o.status = "failed"
            o.error = VerifyError(
                f"node {o.node_id} restored its defaults, but did not keep its node ID and "
                f"bitrate: {', '.join(moved)} (it moves there at its next reset)",
                node=o.node_id, hint=f"put them back with `tkcli set-node-id` / `tkcli "
                                     f"set-baud {o.node_id}`; the backup is {o.backup}")
            continue
        if not o.boot_up_heard:
            # CiA 301: every reset ends with a boot-up; without one the loaded defaults may
            # not be in force yet, and the values above may be the old ones
            o.status = "failed"
            o.error = VerifyError(
                f"node {o.node_id} confirmed 0x1011 'load' and was sent NMT reset, but no "
                f"boot-up was heard within {plan.boot_timeout:g} s: the defaults are in force "
                "only after a reset", node=o.node_id,
                hint=f"`tkcli nmt reset {o.node_id}` applies them; then check the values")
            continue
        o.status = "restored"


def _lost(link: Link, o: RestoreOutcome, err: TkError, stop: threading.Event) -> None:
    """Not answering after the reset: where is it now?"""
    o.status = "failed"
    try:
        o.found_at = [n for n in resets.locate(link, o.serial) if n != o.node_id]
    except Interrupted:
        stop.set()
    heard = "" if o.boot_up_heard else "no boot-up was heard and "
    text = (f"node {o.node_id} restored its defaults (0x1011 'load') and was reset, but "
            f"{heard}it does not answer at its ID now: {err.message}")
    if o.found_at:
        o.error = VerifyError(f"{text}; it answers at node ID "
                              f"{', '.join(map(str, o.found_at))} now (the defaults included "
                              "the node ID)", node=o.node_id, found_at=o.found_at,
                              hint="give it its ID again with `tkcli set-node-id`")
        return
    o.error = NoResponse(text, node=o.node_id, found_at=o.found_at,
                         hint="run `tkcli scan` (and `tkcli -b auto scan`): it may still be "
                              "booting, or be at another bitrate")
