"""The journal of a tune in progress, and ``tune --recover`` (DESIGN §14, §7).

Before ``tune`` writes anything it records, per actuator serial, what it will put back
(θ_ref, gains, mode, NMT state) in a small file; it removes the file once everything is
put back. A tune that never got there (the process killed, the machine lost) leaves the
file behind: the drive's own fieldbus timeout stops the joint, and

* the next ``tune`` of that actuator refuses to start (exit 9): the values it would read
  as "before" are the unfinished tune's, and the joint's real configuration would be lost;
* ``tune NODE --recover`` disables the drive if it is still enabled (quick stop first),
  writes back what the journal holds (each write read back), puts the NMT state back, and
  removes the journal.
"""

from __future__ import annotations

import json
import math
from collections.abc import Generator
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from tkcli.device import cia402, codec
from tkcli.device.model import DeviceModel, Param, Value
from tkcli.errors import BusError, Mismatch, TkError, UsageError, VerifyError
from tkcli.files import write_atomic
from tkcli.link import Link, sdo
from tkcli.link.link import decode
from tkcli.ops import identity, job
from tkcli.ops.identity import Identity
from tkcli.ops.write import same, shown

FORMAT = "tkcli-tune-journal"
VERSION = 1
VALUES = ("theta_ref", "kp", "kd", "tau_sat", "control_mode")
STOP_TIMEOUT = 0.5  # s for a quick stop to bring the joint to rest
POLL = 0.005


@dataclass(frozen=True)
class Journal:
    serial: int
    node_id: int
    bus: str
    started: str  # UTC, ISO 8601
    values: dict[str, float]  # VALUES as they were before the tune
    nmt_state: str | None  # before the tune (None: not known)

    @property
    def nmt_back(self) -> str | None:
        return None if self.nmt_state == "operational" else "preop"


def path_of(directory: Path, serial: int) -> Path:
    return directory / f"{serial}.json"


def write(directory: Path, journal: Journal) -> Path:
    path = path_of(directory, journal.serial)
    doc = {"format": FORMAT, "version": VERSION, **asdict(journal)}
    write_atomic(path, json.dumps(doc, indent=1, sort_keys=True))
    return path


def read(directory: Path | None, serial: int | None) -> Journal | None:
    """The journal an unfinished tune of this actuator left, or None. A file that is not
    one is a UsageError naming it (it is not silently ignored, nor trusted)."""
    if directory is None or serial is None:
        return None
    path = path_of(directory, serial)
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if doc.get("format") != FORMAT or doc.get("version") != VERSION:
            raise ValueError("not a tune journal")
        values = {k: float(doc["values"][k]) for k in VALUES}
        if not all(math.isfinite(v) for v in values.values()):
            raise ValueError("a value is not finite")
        nmt = doc.get("nmt_state")
        return Journal(int(doc["serial"]), int(doc["node_id"]), str(doc["bus"]),
                       str(doc["started"]), values, nmt if isinstance(nmt, str) else None)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"{path}: not a usable tune journal ({exc})",
                         hint="remove it if you know the joint's configuration is as "
                              "it should be") from None


def remove(directory: Path, serial: int) -> None:
    path_of(directory, serial).unlink(missing_ok=True)


def now_text() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def unfinished_error(j: Journal, node: int) -> Mismatch:
    return Mismatch(
        f"a tune of node {node} (serial {j.serial}) started {j.started} did not finish: "
        "its theta_ref, gains, mode and NMT state may not be what they were; nothing was "
        "written", node=node, started=j.started,
        hint=f"run `tkcli tune {node} --recover` first: it puts back what that tune "
             "recorded before it moved the joint")


# -- --recover -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecoverPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    ident: Identity
    directory: Path
    journal: Journal | None
    drive_state: str
    present: dict[str, float]
    reads: tuple[job.Step, ...]

    @property
    def node_id(self) -> int:
        return self.ident.node_id

    @property
    def enabled(self) -> bool:
        return self.drive_state in ("operation_enabled", "quick_stop_active")

    def writes(self) -> list[tuple[str, float]]:
        if self.journal is None:
            return []
        return [(k, v) for k, v in self.journal.values.items()
                if not same(self.model.param(k), v, self.present.get(k))]

    @property
    def steps(self) -> tuple[job.Step, ...]:
        n, model = self.node_id, self.model
        out = list(self.reads)
        if self.journal is None:
            out.append(job.Step(n, job.NOTE, f"no unfinished tune of node {n}: nothing to do"))
            return tuple(out)
        cw = model.param("controlword")
        if self.enabled:
            out += [job.write_step(n, cw, cia402.CW_QUICK_STOP, "0x0002 (Quick Stop)"),
                    job.Step(n, job.POLL, f"SDO read  node {n} velocity (0x606C) until at "
                                          f"rest, at most {STOP_TIMEOUT:g} s"),
                    job.write_step(n, cw, cia402.CW_DISABLE_VOLTAGE,
                                   "0x0000 (Disable Voltage)")]
        for name, value in self.writes():
            p = model.param(name)
            v: Value = int(value) if p.enum == "modes" else float(value)
            out += [job.write_step(n, p, v, shown(model, p, v)),
                    job.read_step(n, f"{p.name} ({p.object})", p.index, p.subindex,
                                  "read back, verify")]
        if self.journal.nmt_back:
            out.append(job.nmt_step(n, self.journal.nmt_back, "the NMT state before the "
                                                             "tune"))
        out.append(job.Step(n, job.NOTE, "remove the journal "
                                         f"{path_of(self.directory, self.journal.serial)}"))
        return tuple(out)


def plan_recover(link: Link, node: int, directory: Path) -> RecoverPlan:
    selection = identity.select(link, [node])
    ident = selection.require_targets("nothing was written")[0]
    journal = read(directory, ident.serial)
    model = link.model
    names = ["statusword", *VALUES]
    got = link.read_many([node], [model.param(k) for k in names])[node]
    values: dict[str, float] = {}
    for name, v in zip(names, got):
        if isinstance(v, TkError):
            raise type(v)(f"{v.message}; nothing was written", hint=v.hint, node=node,
                          **v.details)
        values[name] = float(v) if isinstance(v, (int, float)) else 0.0
    state = cia402.decode_state(int(values.pop("statusword")))
    reads = (*identity.identify_steps([node]),
             job.reads_step(node, ", ".join(names), "the drive state, the present values"))
    return RecoverPlan(link.describe(), link.simulated, model, ident, directory, journal,
                       state, values, reads)


@dataclass
class Restore:
    """One value put back at the end (of a tune, or by --recover)."""

    param: Param
    value: float
    read_back: Value | None = None
    ok: bool = False
    error: TkError | None = None


@dataclass
class RecoverResult:
    plan: RecoverPlan
    stopped: bool = False
    drive_state: str | None = None
    restores: list[Restore] = field(default_factory=list)
    nmt_sent: str | None = None
    removed: bool = False
    error: TkError | None = None

    def failure(self) -> TkError | None:
        if self.error is not None:
            return self.error
        bad = [x for x in self.restores if not x.ok]
        if bad:
            e = bad[0].error
            assert e is not None
            return type(e)(f"node {self.plan.node_id}: could not put back "
                           + ", ".join(x.param.name for x in bad) + f": {e.message}; the "
                           "journal is kept, --recover can be run again", hint=e.hint,
                           node=self.plan.node_id)
        return None


def run_recover(link: Link, plan: RecoverPlan, ctx: job.JobContext) -> RecoverResult:
    result = RecoverResult(plan, drive_state=plan.drive_state)
    if plan.journal is None:
        return result
    n, model = plan.node_id, link.model
    result.restores = [Restore(model.param(k), v) for k, v in plan.writes()]

    def program() -> Generator[sdo.SdoRequest, sdo.SdoOutcome, None]:
        cw = model.param("controlword")
        if plan.enabled:
            got = yield sdo.Download(cw.index, 0, codec.encode(cw.dtype, cia402.CW_QUICK_STOP),
                                     critical=True, label="controlword (0x6040)")
            result.stopped = not isinstance(got, TkError)
            deadline = ctx.clock.now() + STOP_TIMEOUT
            vel = model.param("velocity")
            while result.stopped and ctx.clock.now() < deadline:
                raw = yield sdo.Upload(vel.index, 0, critical=True, label="velocity (0x606C)")
                speed = decode(n, vel, raw) if isinstance(raw, bytes) else raw
                if not isinstance(speed, int) or abs(speed) < 100:  # counts/s: at rest
                    break
                yield sdo.Pause(POLL, critical=True)
            got = yield sdo.Download(cw.index, 0, codec.encode(cw.dtype,
                                                               cia402.CW_DISABLE_VOLTAGE),
                                     critical=True, label="controlword (0x6040)")
            sw = model.param("statusword")
            raw = yield sdo.Upload(sw.index, 0, critical=True, label="statusword (0x6041)")
            if isinstance(raw, bytes):
                value = decode(n, sw, raw)
                if isinstance(value, int):
                    result.drive_state = cia402.decode_state(value)
        for x in result.restores:
            p = x.param
            want: Value = int(x.value) if p.enum == "modes" else float(x.value)
            got = yield sdo.Download(p.index, p.subindex, codec.encode(p.dtype, want),
                                     critical=True, label=f"{p.name} ({p.object})")
            if isinstance(got, TkError):
                x.error = got
                continue
            raw = yield sdo.Upload(p.index, p.subindex, critical=True,
                                   label=f"{p.name} ({p.object})")
            back = decode(n, p, raw) if isinstance(raw, bytes) else raw
            if not isinstance(back, (int, float, str, bytes)):
                x.error = back if isinstance(back, TkError) else VerifyError(
                    f"node {n} {p.name}: no read-back", node=n)
                continue
            x.read_back = back
            x.ok = same(p, want, back)
            if not x.ok:
                x.error = VerifyError(f"node {n} {p.name}: wrote {shown(model, p, want)}, "
                                      f"read back {shown(model, p, back)}", node=n)

    try:
        link.run({n: program()}, None)
        if plan.journal.nmt_back:
            link.nmt(n, plan.journal.nmt_back)
            result.nmt_sent = plan.journal.nmt_back
    except BusError as exc:
        result.error = exc
        return result
    if all(x.ok for x in result.restores):
        remove(plan.directory, plan.journal.serial)
        result.removed = True
    return result
