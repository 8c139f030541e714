"""restore-defaults: factory defaults (0x1011 'load'), made valid by a reset, reported.

Per node: a backup of the configuration (read while planning); 0x1011:1 = 'load', sent
once and never repeated (an unconfirmed load is reported, and that node is not reset);
then, listening first, NMT reset node (CiA 301: the defaults become valid at the reset);
the boot-up; and the values now in force, read back. Node ID and bitrate are kept by the
TK firmware (0x1011 restores the application parameters); tkcli checks that they were:
a node that moved is searched for by its serial and, found alone at an ID, given its ID
and bitrate back (:mod:`tkcli.ops.restore_ids`). ``--include-id-and-bitrate`` restores
them too, as a set-node-id transaction to the factory ID and rate.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tkcli.device.model import DeviceModel, Value, format_bitrate
from tkcli.errors import Interrupted, NoResponse, SharedId, TkError, VerifyError
from tkcli.link import Link, sdo
from tkcli.ops import identity, job, resets, restore_ids, write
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
    include: bool = False  # --include-id-and-bitrate: to the factory ID and rate as well
    moves: tuple[NodeWrites, ...] = ()  # include: 0x2001/0x2002 written and saved first
    probe: tuple[job.Step, ...] = ()  # include: the factory ID checked free
    bus_rate: int | None = None  # the bus's bitrate now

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

    def expected(self, node: int) -> int:
        """The node ID the node answers at after the reset."""
        return restore_ids.factory_id(self.model) if self.include else node

    @property
    def target_rate(self) -> int | None:
        """The bitrate after the reset when it changes (include, from another rate)."""
        rate = restore_ids.target_rate(self.model)
        return rate if self.include and self.bus_rate != rate else None

    @property
    def steps(self) -> tuple[job.Step, ...]:
        ids = [nw.node_id for nw in self.nodes]
        read = ", ".join(RESTORED + KEPT)
        out = [*self.writes.reads, *self.probe, *(job.backup_step(n) for n in ids)]
        model = self.model
        for nw in self.moves:
            out += dataclasses.replace(nw, config=None).steps(model)
        if self.moves and any(nw.writes for nw in self.moves):
            out.append(job.Step(None, job.NOTE, "on a failure or Ctrl-C before the load: "
                                                "write the old 0x2001/0x2002 back, read them "
                                                "back, save again; no load, no reset"))
        out += [job.restore_step(n) for n in ids]
        rate = self.target_rate
        if rate is None:
            out.append(job.Step(None, job.LISTEN, "listen for the boot-up frames "
                                + ", ".join(resets.boot_up_frame(self.expected(n))
                                            for n in ids) + " (before the resets)"))
        out += [job.nmt_step(n, "reset", "the defaults become valid at the reset; only "
                                         "where the load was confirmed") for n in ids]
        if rate is not None:
            out.append(job.Step(None, job.REOPEN, "close the bus and reopen it at "
                                                  f"{restore_ids.rate_text(rate)}"))
        out.append(job.Step(None, job.WAIT, f"wait up to {self.boot_timeout:g} s for the "
                                            "boot-ups"))
        if self.include:
            out += [job.reads_step(self.expected(n), "serial (0x1018:4), " + read,
                                   f"verify: serial {nw.ident.serial}; the values in force")
                    for n, nw in zip(ids, self.nodes)]
        else:
            out += [job.reads_step(n, read, "the values in force; node ID and bitrate kept?")
                    for n in ids]
            out.append(job.Step(None, job.NOTE, "a node that does not answer at its ID "
                                                "(firmware whose load includes node ID and "
                                                "bitrate): find it by its serial, write "
                                                "0x2001/0x2002 back, save, reset it, verify"))
        return tuple(out)


def plan(link: Link, nodes: Sequence[int] | None, *, boot_timeout: float = BOOT_TIMEOUT,
         allow_enabled: bool = False, include_id_and_bitrate: bool = False) -> RestorePlan:
    include = include_id_and_bitrate
    if include:
        restore_ids.check_one_node(nodes)
    selection = identity.select(link, nodes)
    pairs = restore_ids.factory_pairs(link.model) if include else []
    wp = write.plan_writes(link, selection, "restore-defaults", lambda ident: pairs, True)
    resets.check_not_enabled({nw.node_id: nw.drive_state for nw in wp.nodes}, allow_enabled,
                             "restore-defaults")
    moves = restore_ids.moves(wp) if include else ()
    probe = restore_ids.probe_factory_id(link, wp.nodes[0]) if include and wp.nodes else []
    rate = link.bitrate
    if rate is None and wp.nodes and wp.nodes[0].config is not None:
        rate = link.model.baud_table.get(wp.nodes[0].config.baud)
    return RestorePlan(link.describe(), link.simulated, wp, boot_timeout, include, moves,
                       tuple(probe), rate)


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
    now_id: int | None = None  # where it answers after the reset (verified)
    now_bitrate: int | None = None
    put_back: bool = False  # the load moved it; its ID and bitrate were put back
    prepared: NodeOutcome | None = None  # include: 0x2001/0x2002 written and saved first
    rollback: resets.Rollback | None = None

    @property
    def ok(self) -> bool:
        return self.status == "restored"

    def state_text(self) -> str:
        if self.ok:
            text = "defaults restored and in force"
            if self.put_back:
                text += ("; the load had restored node ID and bitrate too: put back, saved "
                         f"and verified at node {self.node_id}")
            elif self.now_id is not None and self.now_id != self.node_id:
                text += f"; it is node {self.now_id} now"
            if self.now_bitrate is not None:
                text += f" at {format_bitrate(self.now_bitrate)}bit/s"
            return text
        rb = self.rollback
        if rb is not None:
            return ("0x2001/0x2002 written back" + (" and saved" if rb.resave else "")
                    + f": node {self.node_id} keeps its ID and bitrate; no load sent"
                    if rb.done else f"putting 0x2001/0x2002 back failed "
                    f"({rb.error.message if rb.error else '?'}): check with `tkcli info "
                    f"{self.node_id}`")
        if self.prepared is not None and not self.load_sent and \
                resets.touched(self.prepared):
            return self.prepared.state_text()
        if not self.load_sent:
            return "unchanged (nothing sent)"
        if not self.loaded:
            return ("0x1011 'load' sent but not confirmed: the defaults may or may not apply "
                    "at its next reset; not reset, not repeated")
        if not self.reset_sent:
            return ("0x1011 'load' confirmed, NOT reset: the defaults take effect at its next "
                    "reset or power-cycle")
        if self.found_at:
            return (f"0x1011 'load' confirmed and reset: it answers at node ID "
                    f"{', '.join(map(str, self.found_at))} now")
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
        if plan.moves and runnable:
            runnable = _prepare(link, plan, outs, runnable, ctx, stop)
        if stop.is_set():
            runnable = set()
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


def _prepare(link: Link, plan: RestorePlan, outs: dict[int, RestoreOutcome],
             runnable: set[int], ctx: job.JobContext, stop: threading.Event) -> set[int]:
    """include: 0x2001/0x2002 = the factory values, read back, saved; a failure or Ctrl-C
    puts the old values back (and saves them again) and sends no load."""
    programs = {}
    for nw in plan.moves:
        if nw.node_id not in runnable or not nw.writes:
            continue
        o = outs[nw.node_id]
        o.prepared = NodeOutcome(nw.node_id, o.serial,
                                 [write.Change(w.param, w.value, w.before) for w in nw.writes],
                                 True)
        programs[nw.node_id] = write.node_program(plan.model, nw, o.prepared)
    if not programs:
        return runnable
    ctx.tell("progress", "writing the factory node ID and bitrate (0x2001, 0x2002) and "
                         "saving", None, phase="prepare")
    prepared = {n: o.prepared for n, o in outs.items() if o.prepared is not None}
    resets.settle(prepared, resets.run_programs(link, programs, stop))
    ok = {n for n, out in prepared.items() if out.ok}
    for n, out in prepared.items():
        if n in ok and not stop.is_set():
            continue
        o = outs[n]
        if not out.ok:
            o.status = "interrupted" if out.status == "interrupted" else "failed"
            o.error = out.error
        if resets.touched(out):
            o.rollback = _roll_back(link, n, out, stop)
    if stop.is_set():
        for o in outs.values():
            if o.status == "pending":
                o.status = "interrupted"
        return set()
    return {n for n in runnable if n not in prepared or n in ok}


def _roll_back(link: Link, n: int, out: NodeOutcome, stop: threading.Event) \
        -> resets.Rollback:
    rb = resets.Rollback(resets.resave_needed(out))
    # every value goes back (writing the old value is harmless where the new one never
    # arrived), the save once, after the last
    back = [(c.param, c.before) for c in out.changes if c.before is not None]

    def program() -> sdo.Program[None]:
        for i, (param, value) in enumerate(back):
            yield from resets.put_back_program(n, param, value, rb.resave and
                                               i == len(back) - 1)

    rb.error = resets.run_programs(link, {n: program()}, stop).get(n)
    rb.done = rb.error is None
    return rb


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
    ids = {plan.expected(o.node_id) for o in loaded}
    ctx.tell("progress", f"resetting {len(ids)} node(s) and waiting for the boot-ups", None,
             phase="reset")
    with resets.listening(link) as cap:  # before the reset: a fast boot-up is not lost
        for o in loaded:
            link.nmt(o.node_id, "reset")
            o.reset_sent = True
        rate = plan.target_rate
        if rate is not None:  # include, to another bitrate: the boot-up is sent there
            link.reopen(rate)
            complete = True
        else:
            complete = resets.wait_boot_ups(cap, ids, plan.boot_timeout, link.clock, stop)
        heard = resets.booted(cap)
    for o in loaded:
        o.boot_up_heard = plan.expected(o.node_id) in heard or rate is not None
    if not complete:
        return
    if plan.include:
        _verify_moved(link, plan, loaded, stop)
        return
    _check_values(link, plan, loaded, stop)


def _read_values(link: Link, plan: RestorePlan, at: dict[int, int], stop: threading.Event,
                 serial: bool = False, poll_until: float | None = None) \
        -> dict[int, dict[str, Value] | TkError] | None:
    """RESTORED + KEPT of each node at its ID ``at[node]`` (None: interrupted); with
    ``serial``, 0x1018:4 first, polled while the node boots (up to ``poll_until``)."""
    from tkcli.link.link import decode

    model = plan.model
    names = (("serial",) if serial else ()) + RESTORED + KEPT
    params = [model.param(k) for k in names]

    def program(n: int) -> sdo.Program[dict[str, Value]]:
        got: dict[str, Value] = {}
        for i, p in enumerate(params):
            raw = yield sdo.Upload(p.index, p.subindex, label=f"{p.name} ({p.object})")
            while i == 0 and isinstance(raw, NoResponse) and poll_until is not None and \
                    link.clock.now() < poll_until:
                yield sdo.Pause(resets.WAIT_SLICE)
                raw = yield sdo.Upload(p.index, p.subindex, label=f"{p.name} ({p.object})")
            if isinstance(raw, TkError):
                raise raw
            v = decode(n, p, raw or b"")
            if isinstance(v, TkError):
                raise v
            got[p.name] = v
        return got

    done = link.run({at[n]: program(at[n]) for n in at}, stop)
    if done.interrupted:
        stop.set()
        return None
    return {n: done.results[at[n]] for n in at}


def _verify_moved(link: Link, plan: RestorePlan, loaded: list[RestoreOutcome],
                  stop: threading.Event) -> None:
    """include: the node answers with its serial at the factory ID (and rate)."""
    target = {o.node_id: plan.expected(o.node_id) for o in loaded}
    got = _read_values(link, plan, target, stop, serial=True,
                       poll_until=link.clock.now() + plan.boot_timeout)
    if got is None:
        return
    for o in loaded:
        values = got[o.node_id]
        where = f"node {target[o.node_id]} at {restore_ids.rate_text(link.bitrate)}"
        if isinstance(values, TkError):
            o.status, o.error = "failed", VerifyError(
                f"node {o.node_id} restored its defaults including node ID and bitrate, but "
                f"does not answer as {where}: {values.message}", node=o.node_id,
                hint="run `tkcli scan` (and `tkcli -b auto scan`)")
            continue
        if values.get("serial") != o.serial:
            o.status, o.error = "failed", VerifyError(
                f"{where} answers with serial {values.get('serial')!s}, not {o.serial}",
                node=target[o.node_id], hint="run `tkcli scan` to see which device is where")
            continue
        o.values = {k: values[k] for k in RESTORED}
        o.now_id, o.now_bitrate = target[o.node_id], plan.target_rate
        o.status = "restored"


def _check_values(link: Link, plan: RestorePlan, loaded: list[RestoreOutcome],
                  stop: threading.Event) -> None:
    got_all = _read_values(link, plan, {o.node_id: o.node_id for o in loaded}, stop)
    if got_all is None:
        return
    for o in loaded:
        got = got_all[o.node_id]
        if isinstance(got, TkError):
            _lost(link, plan, o, got, stop)
            continue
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


def _lost(link: Link, plan: RestorePlan, o: RestoreOutcome, err: TkError,
          stop: threading.Event) -> None:
    """Not answering after the reset: where is it now? Found alone at one ID (firmware
    whose load includes node ID and bitrate): its ID and bitrate are put back."""
    o.status = "failed"
    try:
        o.found_at = [n for n in resets.locate(link, o.serial) if n != o.node_id]
    except Interrupted:
        stop.set()
    if len(o.found_at) == 1 and not stop.is_set():
        _put_back(link, plan, o, o.found_at[0], stop)
        if o.ok or stop.is_set() or o.error is not None:
            return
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


def _put_back(link: Link, plan: RestorePlan, o: RestoreOutcome, at: int,
              stop: threading.Event) -> None:
    """The load moved the node to ``at``: 0x2001 = its ID back, saved, reset, verified."""
    model = plan.model
    old_index = o.before.get("baud")
    if not isinstance(old_index, int):
        return
    ident = identity.identify(link, [at])[at]
    if ident.shared or ident.serial != o.serial:
        # the factory ID is another node's too: a write there would move both
        serials = ", ".join(map(str, sorted(set(ident.serials))))
        o.error = SharedId(
            f"node {o.node_id} restored its defaults including its node ID: it answers at "
            f"node ID {at} now, which another device uses too (serials {serials}); nothing "
            "was written there", node=o.node_id, found_at=[at],
            hint=f"disconnect the other device at ID {at}, then `tkcli set-node-id {at} "
                 f"{o.node_id}`")
        return
    try:  # found at this bitrate: 0x2002 holds what the load left there
        index = link.read(at, model.param("baud"))
    except TkError:
        return
    if not isinstance(index, int) or stop.is_set():
        return
    program = restore_ids.put_back_program(model, at, o.node_id, old_index, index)
    err = resets.run_programs(link, {at: program}, stop).get(at)
    if err is not None:
        o.error = err
        return
    with resets.listening(link) as cap:
        link.nmt(at, "reset")
        resets.wait_boot_ups(cap, {o.node_id}, plan.boot_timeout, link.clock, stop)
    got = _read_values(link, plan, {o.node_id: o.node_id}, stop, serial=True,
                       poll_until=link.clock.now() + plan.boot_timeout)
    if got is None:
        return
    values = got[o.node_id]
    if isinstance(values, TkError) or values.get("serial") != o.serial or \
            values.get("node_id") != o.node_id:
        return
    o.values = {k: values[k] for k in RESTORED}
    o.put_back, o.found_at, o.status, o.error = True, [], "restored", None
