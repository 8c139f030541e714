"""dump, diff and apply of bus files and gain profiles (DESIGN §5, §9).

``plan`` reads every target node at once (one pipelined batch), ``execute`` then works the
nodes in parallel on a thread pool: per node one SDO transaction at a time (the Link's node
lock), in the order backup -> writes (each read back) -> one save. A node that fails stops
where it is and its result says what was written and whether it was saved; the other nodes
go on.

Bitrates are never changed here: a node whose baud differs from the file's stops the whole
apply before any write, pointing at ``tkcli set-baud`` (a coordinated change: a node whose
bitrate changes alone vanishes from the bus at its next reset).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

from tkcli.device import codec
from tkcli.device.cia402 import decode_state
from tkcli.device.model import DeviceModel, Param, Value, format_bitrate
from tkcli.errors import NoResponse, TkError, UsageError, VerifyError
from tkcli.link import Link
from tkcli.ops.backup import CONFIG_PARAMS, NodeConfig, save_backup
from tkcli.ops.configure import as_sent, download_frame, plan_save
from tkcli.ops.configure import save as save_once
from tkcli.ops.profiles import BusFile, GainProfile, NodeSpec, real32

# gains before the mode, so a joint entering impedance mode already has its new gains
WRITE_ORDER = ("heartbeat", "kp", "kd", "theta_ref", "tau_sat", "control_mode")
WORKERS = 32
REL_TOL = 1e-6  # REAL32 has 24 bits of mantissa (~6e-8); dump rounds to 7 digits (5e-7)
ABS_TOL = 1e-6


def same(param: Param, device: Value, target: Value) -> bool:
    """Device value equals file value, REAL32 within float32 precision."""
    if codec.is_float(param.dtype):
        assert isinstance(device, (int, float)) and isinstance(target, (int, float))
        return math.isclose(float(device), float(target), rel_tol=REL_TOL, abs_tol=ABS_TOL)
    return device == target


def show(model: DeviceModel, name: str, value: Value | None) -> str:
    """A value as the user wrote it in the file: modes by name, baud as 1M, REAL32 tidy."""
    if value is None:
        return "?"
    if name == "control_mode" and isinstance(value, int):
        return model.mode_names.get(value, str(value))
    if name == "baud" and isinstance(value, int):
        return format_bitrate(model.baud_table.get(value)) if value in model.baud_table \
            else f"{value} (invalid)"
    if isinstance(value, float):
        return repr(real32(value))
    return str(value)


def file_key(name: str) -> str:
    """The key of a parameter in a bus file (control_mode is ``mode`` there)."""
    return "mode" if name == "control_mode" else name


# -- targets ---------------------------------------------------------------------------------


def targets(source: BusFile | GainProfile, nodes: list[int] | None) -> dict[int, NodeSpec]:
    """What to hold per node; ``nodes`` picks a subset of a bus file, and is needed for a
    gain profile (the caller resolves ``all`` beforehand)."""
    if isinstance(source, GainProfile):
        if nodes is None:
            raise UsageError(f"{source.source} is a gain profile: name the nodes to apply it to "
                             "with --nodes (e.g. --nodes 1-6)")
        specs = {}
        for n in nodes:
            spec = NodeSpec(n, impedance=dict(source.values), key_prefix="")
            spec.lines.update(source.lines)
            specs[n] = spec
        return specs
    if nodes is None:
        return dict(sorted(source.nodes.items()))
    missing = [n for n in nodes if n not in source.nodes]
    if missing:
        raise UsageError(f"node(s) {', '.join(map(str, missing))} are not in {source.source}; "
                         f"it lists {', '.join(map(str, sorted(source.nodes)))}")
    return {n: source.nodes[n] for n in sorted(nodes)}


# -- reading the bus -------------------------------------------------------------------------


@dataclass
class Change:
    param: str
    current: Value | None
    target: Value
    written: bool = False
    verified: bool = False
    read_back: Value | None = None


@dataclass
class NodePlan:
    node_id: int
    spec: NodeSpec
    config: NodeConfig | None = None
    product_code: int | None = None
    changes: list[Change] = field(default_factory=list)
    equal: list[str] = field(default_factory=list)
    skip: str | None = None
    error: TkError | None = None
    drive_state: str | None = None  # CiA 402 state; None where the statusword is unreadable

    @property
    def enabled(self) -> bool:
        """Operation Enabled: new gains and a new mode act on the joint at once."""
        return self.drive_state == "operation_enabled"

    @property
    def serial(self) -> int | None:
        return None if self.config is None else self.config.serial

    def current(self, name: str) -> Value | None:
        if self.config is None:
            return None
        attr = "serial" if name == "serial" else name
        value: Value = getattr(self.config, attr)
        return value


@dataclass
class Plan:
    source: str
    nodes: list[NodePlan]
    save: bool = False

    @property
    def blocked(self) -> list[NodePlan]:
        """Nodes whose baud differs: apply refuses to run at all while there are any."""
        return [p for p in self.nodes if any(c.param == "baud" for c in p.changes)]


def read_nodes(link: Link, specs: dict[int, NodeSpec], source: str) -> list[NodePlan]:
    """Current configuration of every node in ``specs``, all nodes in one pipelined batch.

    Also checks pinned serials and tau_sat against each node's rated torque (a ProfileError
    naming the file's line, raised before anything is written)."""
    model = link.model
    names = (*CONFIG_PARAMS, "product_code")
    params = [model.param(n) for n in (*names, "statusword")]
    raw = link.read_many(list(specs), params)
    plans: list[NodePlan] = []
    for nid, spec in specs.items():
        plan = NodePlan(nid, spec)
        plans.append(plan)
        values = raw[nid][:len(names)]
        status = raw[nid][len(names)]
        if isinstance(status, int):
            plan.drive_state = decode_state(status)
        err = next((v for v in values if isinstance(v, TkError)), None)
        if err is not None:
            plan.error = err
            continue
        d = dict(zip(names, values))
        plan.config = NodeConfig(nid, int(d["serial"]), int(d["baud"]),  # type: ignore[arg-type]
                                 int(d["control_mode"]), int(d["heartbeat"]),  # type: ignore[arg-type]
                                 float(d["kp"]), float(d["kd"]),  # type: ignore[arg-type]
                                 float(d["theta_ref"]), float(d["tau_sat"]))  # type: ignore[arg-type]
        plan.product_code = int(d["product_code"])  # type: ignore[arg-type]
        if spec.serial is not None and spec.serial != plan.config.serial:
            plan.skip = (f"serial {plan.config.serial} does not match the file's pin "
                         f"{spec.serial}: another actuator is at node {nid}")
            continue
        am = model.model_for(plan.product_code)
        spec.check_rated_torque(am.rated_torque_nm if am else None, source)
        for name, target in spec.targets().items():
            param = model.param(name)
            cur = plan.current(name)
            assert cur is not None
            if same(param, cur, target):
                plan.equal.append(name)
            else:
                plan.changes.append(Change(name, cur, target))
        plan.changes.sort(key=lambda c: WRITE_ORDER.index(c.param)
                          if c.param in WRITE_ORDER else -1)
    return plans


def make_plan(link: Link, source: BusFile | GainProfile, nodes: list[int] | None,
              save: bool) -> Plan:
    specs = targets(source, nodes)
    return Plan(source.source, read_nodes(link, specs, source.source), save)


def dry_run_steps(model: DeviceModel, plan: Plan) -> list[str]:
    """The exact sequence apply would send per node (the reads of the plan already ran)."""
    steps: list[str] = []
    for p in plan.nodes:
        if p.error is not None or p.skip is not None:
            continue
        if plan.save:
            steps.append(f"node {p.node_id}: write a backup file of its configuration")
        for c in p.changes:
            param = model.param(c.param)
            data = codec.encode(param.dtype, c.target)
            steps.append(f"node {p.node_id}: SDO write {param.object} ({c.param}) = "
                         f"{show(model, c.param, c.target)}: "
                         f"{download_frame(p.node_id, param.index, param.subindex, data)}")
            steps.append(f"node {p.node_id}: SDO read  {param.object} ({c.param}) to verify")
        if plan.save:
            steps.append(f"node {p.node_id}: {plan_save(p.node_id)}")
    return steps


# -- applying --------------------------------------------------------------------------------


@dataclass
class NodeResult:
    node_id: int
    status: str  # applied, unchanged, skipped, failed, interrupted
    changes: list[Change] = field(default_factory=list)
    saved: bool = False
    save_attempted: bool = False
    backup: Path | None = None
    error: TkError | None = None
    skip: str | None = None

    @property
    def written(self) -> list[str]:
        return [c.param for c in self.changes if c.written]

    def left_in(self) -> str:
        """What state a node that did not finish was left in, in words."""
        written = self.written
        if not written and not self.saved:
            return "unchanged (nothing written)"
        what = f"wrote {', '.join(written)}" if written else "nothing written"
        pending = [c.param for c in self.changes if not c.written]
        if pending:
            what += f"; not written: {', '.join(pending)}"
        if self.saved:
            return what + "; saved to EEPROM"
        if self.save_attempted:
            return what + "; save sent but not confirmed (EEPROM state unknown)"
        return what + "; NOT saved (the written values are lost at the next reset)"


def apply_node(link: Link, plan: NodePlan, save: bool, backup_dir: Path | None,
               reason: str, stop: threading.Event | None = None) -> NodeResult:
    """One node: backup (with save), write + read back each change, then one save."""
    model = link.model
    if plan.error is not None:
        return NodeResult(plan.node_id, "failed", list(plan.changes), error=plan.error)
    if plan.skip is not None:
        return NodeResult(plan.node_id, "skipped", skip=plan.skip)
    res = NodeResult(plan.node_id, "applied", [Change(c.param, c.current, c.target)
                                               for c in plan.changes])
    if stop is not None and stop.is_set():
        res.status = "interrupted"
        return res
    if not res.changes and not save:
        res.status = "unchanged"
        return res
    try:
        if save and backup_dir is not None and plan.config is not None:
            res.backup = save_backup(model, plan.config, backup_dir, reason)
        for c in res.changes:
            if stop is not None and stop.is_set():
                res.status = "interrupted"
                return res
            param = model.param(c.param)
            link.write(plan.node_id, param, c.target)
            c.written = True
            back = link.read(plan.node_id, param)
            c.read_back = back
            if back != as_sent(param, c.target):
                raise VerifyError(
                    f"node {plan.node_id} {c.param}: wrote {show(model, c.param, c.target)} "
                    f"but read back {show(model, c.param, back)}", node=plan.node_id,
                    param=c.param, written=c.target, read_back=back)
            c.verified = True
        if save:
            if stop is not None and stop.is_set():
                res.status = "interrupted"
                return res
            res.save_attempted = True
            save_once(link, plan.node_id)
            res.saved = True
    except TkError as exc:
        res.status = "failed"
        res.error = exc
    except OSError as exc:
        res.status = "failed"
        res.error = TkError(f"cannot write the backup of node {plan.node_id}: {exc}",
                            node=plan.node_id)
    if res.status == "applied" and not res.changes:
        res.status = "unchanged"
    return res


def execute(link: Link, plan: Plan, *, backup_dir: Path | None, reason: str = "apply",
            workers: int = WORKERS,
            on_done: Callable[[NodeResult], None] | None = None,
            stop: threading.Event | None = None) -> tuple[list[NodeResult], bool]:
    """Apply every node of ``plan``, ``workers`` nodes at a time; (results, interrupted).

    Ctrl-C stops every node at its next safe point (between two transactions, never between
    a write and its read-back) and the results say how far each got; setting ``stop`` from
    another thread does the same."""
    if plan.blocked:
        raise baud_refusal(link.model, plan)
    stop = stop or threading.Event()
    interrupted = False
    width = max(1, min(workers, len(plan.nodes)))
    pool = ThreadPoolExecutor(max_workers=width, thread_name_prefix="tkcli-apply")
    futures: list[Future[NodeResult]] = []
    try:
        futures = [pool.submit(apply_node, link, p, plan.save, backup_dir, reason, stop)
                   for p in plan.nodes]
        pending = set(futures)
        while pending:
            try:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                if on_done is not None and not interrupted:
                    for f in done:
                        on_done(f.result())
            except KeyboardInterrupt:
                interrupted = True
                stop.set()
    finally:
        pool.shutdown(wait=True)
    return [f.result() for f in futures], interrupted


def baud_refusal(model: DeviceModel, plan: Plan) -> UsageError:
    parts = []
    for p in plan.blocked:
        c = next(c for c in p.changes if c.param == "baud")
        parts.append(f"node {p.node_id} is at {show(model, 'baud', c.current)}, "
                     f"the file says {show(model, 'baud', c.target)}")
    first = plan.blocked[0]
    target = next(c.target for c in first.changes if c.param == "baud")
    return UsageError(
        "apply does not change bitrates (a node would vanish from this bus at its next "
        f"reset): {'; '.join(parts)}; nothing was written",
        hint=f"change the bitrate first with `tkcli set-baud "
             f"{','.join(str(p.node_id) for p in plan.blocked)} "
             f"{show(model, 'baud', target)}`, or remove baud from the file",
        node=first.node_id)


# -- diff ------------------------------------------------------------------------------------


@dataclass
class Difference:
    node_id: int
    param: str  # file key: serial, baud, mode, heartbeat, kp, ...
    device: Value | None
    file: Value | None
    note: str = ""


def differences(model: DeviceModel, plans: list[NodePlan]) -> list[Difference]:
    """Every way the bus differs from the file: values, pins, and nodes that did not answer."""
    out: list[Difference] = []
    for p in plans:
        if p.error is not None:
            out.append(Difference(p.node_id, "node", None, None,
                                  f"no answer: {p.error.message}"))
            continue
        if p.skip is not None:
            out.append(Difference(p.node_id, "serial", p.serial, p.spec.serial, p.skip))
            continue
        for c in p.changes:
            out.append(Difference(p.node_id, c.param, c.current, c.target))
    return out


def unreachable(plans: list[NodePlan]) -> list[NodePlan]:
    return [p for p in plans if p.error is not None]


def all_silent(plans: list[NodePlan]) -> TkError | None:
    """NoResponse when not one node answered (wrong bus or bitrate, not a difference)."""
    if plans and all(p.error is not None for p in plans):
        first = plans[0].error
        assert first is not None
        return NoResponse(f"none of the node(s) {', '.join(str(p.node_id) for p in plans)} "
                          f"answered: {first.message}", hint=first.hint, node=plans[0].node_id)
    return None


# -- dump ------------------------------------------------------------------------------------


def tidy_config(cfg: NodeConfig) -> NodeConfig:
    """REAL32 values as a human writes them, so the dumped file reads 0.3, not 0.30000001."""
    return NodeConfig(cfg.node_id, cfg.serial, cfg.baud, cfg.control_mode, cfg.heartbeat,
                      real32(cfg.kp), real32(cfg.kd), real32(cfg.theta_ref),
                      real32(cfg.tau_sat))
