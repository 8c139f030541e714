"""The one write pipeline (DESIGN §2.1, §7): back up, write, read back, save once.

``plan_writes`` turns a selection of identified TK actuators and the values for each into
a :class:`WritePlan` (reading what is there now: the values before, the configuration for
the backup, the drive state); ``run`` backs up every node that will be saved, then runs one
SDO program per node, all nodes at once: each write is read back and compared, the save
(0x1010) is sent once and never repeated, and a failure stops that node where it is.
``set``, ``set-impedance``, ``mode``, ``save`` and ``apply`` are all this pipeline.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from tkcli.device import codec
from tkcli.device.model import DeviceModel, Param, Value
from tkcli.errors import (
    Interrupted,
    NoResponse,
    PartialFailure,
    TkError,
    UsageError,
    VerifyError,
)
from tkcli.link import Link, sdo
from tkcli.link.link import decode
from tkcli.ops import job
from tkcli.ops.backup import CONFIG_PARAMS, NodeConfig, config_from, save_backup
from tkcli.ops.identity import Identity, Selection, identify_steps

REL_TOL = 1e-6  # REAL32 has 24 bits of mantissa (~6e-8); files round to 7 digits (5e-7)
ABS_TOL = 1e-6
NOTHING_WRITTEN = "nothing was written"


def same(param: Param, a: Value | None, b: Value | None) -> bool:
    """One comparison for read-backs and diffs: REAL32 within float32 precision."""
    if a is None or b is None:
        return a is b
    if codec.is_float(param.dtype):
        if not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
            return False
        return math.isclose(codec.real32(float(a)), codec.real32(float(b)),
                            rel_tol=REL_TOL, abs_tol=ABS_TOL)
    return a == b


def shown(model: DeviceModel, param: Param, value: Value | None) -> str:
    """A value as a user reads it: REAL32 without noise, modes by name, codes in hex."""
    if value is None:
        return "?"
    if isinstance(value, float):
        return f"{codec.real32(value):.7g}"
    return model.display(param, value)


def annotate(err: TkError, done: str) -> TkError:
    """The same error (same exit code and details) with what was done before it."""
    return type(err)(f"{err.message} ({done})", hint=err.hint, node=err.node, **err.details)


def check_tau_sat(value: float, ident: Identity) -> None:
    """τ_sat above the rated torque of the identified model is a usage error (exit 2).

    With an unknown model there is no bound here: the device's own range check answers."""
    rated = ident.rated_torque_nm
    if rated is None or value <= rated:
        return
    raise UsageError(
        f"tau_sat={value:g} is above the rated torque of node {ident.node_id} "
        f"({ident.model_name}, {rated:g} Nm); allowed: 0 to {rated:g} Nm",
        node=ident.node_id, hint=NOTHING_WRITTEN)


# -- plans -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Write:
    param: Param
    value: Value
    before: Value | None = None


@dataclass(frozen=True)
class NodeWrites:
    """What the pipeline does to one node, in order: backup, writes, save."""

    ident: Identity
    writes: tuple[Write, ...]
    save: bool
    config: NodeConfig | None = None  # the backup's content (read while planning)
    drive_state: str | None = None

    @property
    def node_id(self) -> int:
        return self.ident.node_id

    @property
    def enabled(self) -> bool:
        """Operation Enabled: new gains, θ_ref or mode act on the joint at once."""
        return self.drive_state == "operation_enabled"

    def steps(self, model: DeviceModel) -> list[job.Step]:
        n = self.node_id
        out: list[job.Step] = []
        if self.save and self.config is not None:
            out.append(job.backup_step(n))
        for w in self.writes:
            p = w.param
            out.append(job.write_step(n, p, w.value, shown(model, p, w.value)))
            out.append(job.read_step(n, f"{p.name} ({p.object})", p.index, p.subindex,
                                     "read back, verify"))
        if self.save:
            out.append(job.save_step(n))
        return out


@dataclass(frozen=True)
class Skip:
    """A node of ``all`` that is not acted on, and why."""

    node_id: int
    reason: str
    failed: bool  # True: it counts as a failure (exit 7); False: a foreign device, listed
    identity: Identity | None = None


@dataclass(frozen=True)
class WritePlan:
    command: str
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    nodes: tuple[NodeWrites, ...]
    save: bool
    skipped: tuple[Skip, ...] = ()
    reads: tuple[job.Step, ...] = ()  # what planning read
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> tuple[job.Step, ...]:
        out = list(self.reads)
        for nw in self.nodes:
            out += nw.steps(self.model)
        return tuple(out)


def skips_of(selection: Selection) -> tuple[Skip, ...]:
    """``all``'s foreign devices (listed) and unidentified nodes (a failure, exit 7)."""
    out = [Skip(i.node_id, f"not a TK actuator ({i.describe()})", False, i)
           for i in selection.foreign]
    out += [Skip(i.node_id, f"could not be identified: {i.error.message if i.error else '?'}",
                 True, i) for i in selection.unidentified]
    return tuple(sorted(out, key=lambda s: s.node_id))


ValuesFor = Callable[[Identity], Sequence[tuple[Param, Value]]]


def plan_writes(link: Link, selection: Selection, command: str, values_for: ValuesFor,
                save: bool, *, extra: Mapping[str, Any] | None = None) -> WritePlan:
    """Identity checked, values validated per node, present values read: the plan."""
    model = link.model
    targets = selection.require_targets(NOTHING_WRITTEN)
    wanted = {t.node_id: list(values_for(t)) for t in targets}
    for t in targets:
        for p, v in wanted[t.node_id]:
            if p.name == "tau_sat" and isinstance(v, (int, float)):
                check_tau_sat(float(v), t)
    names: list[str] = []
    for pairs in wanted.values():
        for p, _ in pairs:
            if p.name not in names:
                names.append(p.name)
    if save:
        names += [n for n in CONFIG_PARAMS if n not in names]
    names.append("statusword")
    ids = [t.node_id for t in targets]
    values = link.read_many(ids, [model.param(n) for n in names])
    failed: list[tuple[int, TkError]] = []
    nodes: list[NodeWrites] = []
    for t in targets:
        got = dict(zip(names, values[t.node_id]))
        err = next((v for k, v in got.items() if isinstance(v, TkError) and k != "statusword"),
                   None)
        if err is not None:
            failed.append((t.node_id, err))
            continue
        config = config_from(t.node_id, got) if save else None
        assert not isinstance(config, TkError)
        sw = got["statusword"]
        state = None
        if isinstance(sw, int):
            from tkcli.device.cia402 import decode_state

            state = decode_state(sw)
        writes = tuple(Write(p, v, _value(got.get(p.name))) for p, v in wanted[t.node_id])
        nodes.append(NodeWrites(t, writes, save, config, state))
    if failed:
        raise _unreadable(failed, len(targets))
    reads = [*identify_steps(selection.requested)]
    labels = ", ".join(names)
    reads += [job.reads_step(n, labels, "present values" + (", backup" if save else ""))
              for n in ids]
    return WritePlan(command, link.describe(), link.simulated, model, tuple(nodes), save,
                     skips_of(selection) if selection.all else (), tuple(reads),
                     dict(extra or {}))


def _value(v: Value | TkError | None) -> Value | None:
    return None if isinstance(v, TkError) else v


def _unreadable(failed: list[tuple[int, TkError]], total: int) -> TkError:
    if total == 1:
        return annotate(failed[0][1], NOTHING_WRITTEN)
    return PartialFailure(
        "could not read " + "; ".join(f"node {n}: {e.message}" for n, e in failed)
        + "; nothing was written to any node", node=failed[0][0],
        failed=[n for n, _ in failed],
        hint="every node must answer before the change; `tkcli scan` lists them")


# -- running ---------------------------------------------------------------------------------


@dataclass
class Change:
    param: Param
    value: Value
    before: Value | None = None
    read_back: Value | None = None
    written: bool = False  # the device confirmed the download
    verified: bool = False  # ... and reads back the value


@dataclass
class NodeOutcome:
    """How far one node got: the one per-node outcome of every write job."""

    node_id: int
    serial: int | None
    changes: list[Change]
    save: bool
    status: str = "pending"  # applied, unchanged, failed, interrupted, pending (not started)
    saved: bool = False
    save_attempted: bool = False
    backup: Path | None = None
    error: TkError | None = None

    @property
    def ok(self) -> bool:
        return self.status in ("applied", "unchanged")

    @property
    def written(self) -> list[str]:
        return [c.param.name for c in self.changes if c.written]

    def state_text(self) -> str:
        """What the node holds now, in words."""
        written = [c.param.name for c in self.changes if c.verified]
        unverified = [c.param.name for c in self.changes if c.written and not c.verified]
        pending = [c.param.name for c in self.changes if not c.written]
        if not written and not unverified and not self.saved and not self.save_attempted:
            return "unchanged (nothing written)"
        parts = [f"written and verified: {', '.join(written)}" if written
                 else "nothing verified"]
        if unverified:
            parts.append(f"written but not verified: {', '.join(unverified)}")
        if pending and self.status != "applied":
            parts.append(f"not written: {', '.join(pending)}")
        if self.saved:
            parts.append("saved to EEPROM")
        elif self.save_attempted:
            parts.append("save sent but not confirmed (EEPROM state unknown)")
        elif written:
            parts.append("NOT saved (held in RAM until the next reset)")
        return "; ".join(parts)


def outcomes_for(plan: WritePlan) -> dict[int, NodeOutcome]:
    return {nw.node_id: NodeOutcome(nw.node_id, nw.ident.serial,
                                    [Change(w.param, w.value, w.before) for w in nw.writes],
                                    nw.save) for nw in plan.nodes}


@dataclass
class WriteResult:
    plan: WritePlan
    outcomes: list[NodeOutcome]
    interrupted: bool = False

    @property
    def command(self) -> str:
        return self.plan.command

    def failure(self) -> TkError | None:
        return job_failure(self.plan.command, self.outcomes, self.plan.skipped,
                           self.interrupted)


class Outcome(Protocol):
    """What ``job_failure`` needs of a per-node outcome (NodeOutcome, and the outcomes of
    jobs that do more than write: restore-defaults, nmt)."""

    @property
    def node_id(self) -> int: ...

    @property
    def status(self) -> str: ...

    @property
    def error(self) -> TkError | None: ...

    @property
    def ok(self) -> bool: ...

    def state_text(self) -> str: ...


def job_failure(command: str, outcomes: Sequence[Outcome], skipped: Sequence[Skip],
                interrupted: bool) -> TkError | None:
    """The error that ends a write job (DESIGN §6), or None when everything was done."""
    unfinished = [o for o in outcomes if not o.ok]
    if interrupted and unfinished:
        return Interrupted(f"{command} interrupted; " + "; ".join(
            f"node {o.node_id}: {'not started' if o.status == 'pending' else o.state_text()}"
            for o in outcomes), nodes={o.node_id: o.status for o in outcomes})
    failed = [o for o in outcomes if o.status == "failed"]
    bad_skips = [s for s in skipped if s.failed]
    if not failed and not bad_skips:
        return None
    if len(outcomes) == 1 and failed and not bad_skips:
        o = failed[0]
        assert o.error is not None
        return annotate(o.error, o.state_text())
    errors = [o.error for o in failed if o.error is not None]
    lines = [f"node {o.node_id}: {o.error.message if o.error else '?'} ({o.state_text()})"
             for o in failed] + [f"node {s.node_id}: {s.reason}" for s in bad_skips]
    done = [o.node_id for o in outcomes if o.ok]
    codes = {e.exit_code for e in errors}
    text = (f"{command} failed on {len(failed) + len(bad_skips)} of "
            f"{len(outcomes) + len(bad_skips)} node(s): " + "; ".join(lines)
            + (f"; done on node(s) {', '.join(map(str, done))}" if done else ""))
    failed_ids = [o.node_id for o in failed] + [s.node_id for s in bad_skips]
    if not done and not bad_skips and len(codes) == 1:
        first = errors[0]
        return type(first)(text, hint=first.hint, node=first.node, failed=failed_ids)
    return PartialFailure(text, node=failed_ids[0], failed=failed_ids)


def run(link: Link, plan: WritePlan, ctx: job.JobContext) -> WriteResult:
    """Back up, then write, read back and save every node of ``plan``, all at once."""
    outcomes = outcomes_for(plan)
    for nw in plan.nodes:
        if nw.enabled and nw.writes:
            ctx.tell("warning", f"the drive of node {nw.node_id} is enabled: the new values "
                                "act on the joint at once", nw.node_id)
    # each node's backup is written while the bus serves the nodes already backed up;
    # a node's first write waits for its own backup (DESIGN §7)
    with ThreadPoolExecutor(max_workers=8) as pool:
        programs = {}
        for nw in plan.nodes:
            out = outcomes[nw.node_id]
            program = node_program(link.model, nw, out)
            if _backed_up(plan, nw, ctx):
                assert ctx.backup_dir is not None and nw.config is not None
                future = pool.submit(_write_backup, plan, nw, ctx.backup_dir)
                program = _after_backup(nw, out, future, ctx, program)
            programs[nw.node_id] = program
        done = link.run(programs, ctx.stop)
    for n, res in done.results.items():
        if isinstance(res, TkError) and outcomes[n].status in ("pending", "applied"):
            outcomes[n].status = "interrupted" if isinstance(res, Interrupted) else "failed"
            outcomes[n].error = res
    for o in outcomes.values():
        if o.ok:
            ctx.tell("node_done", f"node {o.node_id}: {o.status}", o.node_id)
    return WriteResult(plan, [outcomes[nw.node_id] for nw in plan.nodes], done.interrupted)


def _backed_up(plan: WritePlan, nw: NodeWrites, ctx: job.JobContext) -> bool:
    return nw.save and nw.config is not None and ctx.backup_dir is not None


def _write_backup(plan: WritePlan, nw: NodeWrites, backup_dir: Path) -> Path | OSError:
    assert nw.config is not None
    try:
        return save_backup(plan.model, nw.config, backup_dir, plan.command)
    except OSError as exc:
        return exc


def _backup_failed(nw: NodeWrites, backup_dir: Path | None, exc: OSError) -> UsageError:
    return UsageError(f"cannot write the backup of node {nw.node_id} to {backup_dir}: "
                      f"{exc}; nothing was written to it", node=nw.node_id)


def _after_backup(nw: NodeWrites, out: NodeOutcome, backup: Future[Path | OSError],
                  ctx: job.JobContext, program: sdo.Program[None]) -> sdo.Program[None]:
    """``program`` once the node's backup file is written; none of it if that failed."""
    while not backup.done():
        yield sdo.Pause(0.002)
    got = backup.result()
    if isinstance(got, OSError):
        out.status = "failed"
        out.error = _backup_failed(nw, ctx.backup_dir, got)
        return None
    out.backup = got
    ctx.tell("backup", f"backup of node {nw.node_id}: {got}", nw.node_id, path=str(got))
    return (yield from program)


def backups(plan: WritePlan, outcomes: Mapping[int, NodeOutcome], ctx: job.JobContext) \
        -> set[int]:
    """Write the backup of every node that will be saved; the nodes that may go on.

    The files are written side by side (each waits for its own fsync, so a 63-node job
    would otherwise spend most of its time on the disk, not on the bus)."""
    backup_dir = ctx.backup_dir
    todo = [nw for nw in plan.nodes if _backed_up(plan, nw, ctx)]
    written: dict[int, Path | OSError] = {}
    if todo:
        assert backup_dir is not None
        with ThreadPoolExecutor(max_workers=min(8, len(todo))) as pool:
            written = dict(zip([nw.node_id for nw in todo],
                               pool.map(lambda nw: _write_backup(plan, nw, backup_dir), todo)))
    runnable: set[int] = set()
    for nw in plan.nodes:
        out = outcomes[nw.node_id]
        if nw.node_id in written:
            got = written[nw.node_id]
            if isinstance(got, OSError):
                out.status = "failed"
                out.error = _backup_failed(nw, backup_dir, got)
                continue
            out.backup = got
            ctx.tell("backup", f"backup of node {nw.node_id}: {out.backup}", nw.node_id,
                     path=str(out.backup))
        runnable.add(nw.node_id)
    return runnable


def node_program(model: DeviceModel, nw: NodeWrites, out: NodeOutcome) -> sdo.Program[None]:
    """One node's SDO program: each write read back, then the save, once."""
    n = nw.node_id
    try:
        for c in out.changes:
            p = c.param
            label = f"{p.name} ({p.object})"
            got = yield sdo.Download(p.index, p.subindex, codec.encode(p.dtype, c.value),
                                     label=label)
            if isinstance(got, TkError):
                raise got
            c.written = True
            # the read-back of a write just sent goes out even after Ctrl-C
            back = yield sdo.Upload(p.index, p.subindex, critical=True, label=label)
            if isinstance(back, TkError):
                raise back
            assert isinstance(back, bytes)  # an upload's outcome
            value = decode(n, p, back)
            if isinstance(value, TkError):
                raise VerifyError(value.message, node=n, hint=value.hint)
            c.read_back = value
            if not same(p, c.value, value):
                raise VerifyError(
                    f"node {n} {label}: wrote {shown(model, p, c.value)} but read back "
                    f"{shown(model, p, value)}", node=n, param=p.name,
                    written=_json(c.value), read_back=_json(value),
                    hint="the device did not take the value" + (
                        "; nothing was saved" if nw.save else ""))
            c.verified = True
        if nw.save:
            out.save_attempted = True
            try:
                got = yield sdo.Download(job.STORE_INDEX, 1, job.SAVE_SIGNATURE,
                                         label="0x1010:1 (save)")
            except Interrupted:
                out.save_attempted = False  # thrown in instead of sending it
                raise
            if isinstance(got, NoResponse):
                raise NoResponse(
                    f"node {n} did not confirm the save to EEPROM (0x1010:1); the values may "
                    "or may not be stored, and the save was not repeated", node=n,
                    hint=f"check with `tkcli info {n}` and run `tkcli save {n}` if needed")
            if isinstance(got, TkError):
                raise got
            out.saved = True
        out.status = "applied" if (out.changes or out.saved) else "unchanged"
    except Interrupted:
        out.status = "interrupted"
    except TkError as exc:
        out.status = "failed"
        out.error = exc


def _json(v: Value) -> Value:
    return codec.real32(v) if isinstance(v, float) else v
