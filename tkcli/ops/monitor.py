"""monitor: JointState samples (position, velocity, torque, temperatures, mode, fault) in SI.

One sample reads every node at once (one SDO engine run, one program per node). Samples
are paced to an absolute schedule (start + k / rate), so the rate does not drift with the
cost of each read; a sample that would start more than one period late is skipped and
counted, not crowded in. The statusword is read with the JointState fields, since it (not
0x2040, which keeps the most recent code) says whether a fault is active.
"""

from __future__ import annotations

from collections.abc import Generator, Mapping, Sequence
from dataclasses import dataclass, field

from tkcli.device import cia402
from tkcli.device.model import ActuatorModel, DeviceModel, Param, Value
from tkcli.errors import NoResponse, PartialFailure, TkError
from tkcli.link import Link, frames, sdo
from tkcli.link.link import decode
from tkcli.ops import identity, job
from tkcli.ops.faults import READ_ONLY_TK, upload
from tkcli.ops.identity import Identity
from tkcli.ops.pdo_sampling import SyncSampling
from tkcli.ops.read_guard import readable
from tkcli.ops.stream import Stream
from tkcli.ops.values import to_si
from tkcli.ops.write import Skip

SAMPLE_PARAMS = ("position", "velocity", "torque", "winding_temp", "housing_temp",
                 "control_mode", "last_fault", "statusword")
DEFAULT_RATE = 10.0  # Hz
WAIT_SLICE = 0.05  # s: the longest sleep before the stop event is looked at again


@dataclass(frozen=True)
class JointState:
    """One node in one sample; None where the value could not be read (or scaled)."""

    node_id: int
    position: float | None = None  # rad
    velocity: float | None = None  # rad/s
    torque: float | None = None  # Nm
    winding_temp: float | None = None  # °C
    housing_temp: float | None = None  # °C
    control_mode: int | None = None  # 0x2020
    last_fault: int | None = None  # 0x2040
    statusword: int | None = None  # 0x6041
    error: TkError | None = None  # the first read that failed

    @property
    def answered(self) -> bool:
        return any(v is not None for v in (self.position, self.control_mode, self.statusword,
                                           self.last_fault, self.winding_temp))

    @property
    def faulted(self) -> bool | None:
        if self.statusword is None and self.last_fault is None:
            return None
        return cia402.is_faulted(self.statusword, self.last_fault)

    @property
    def fault_code(self) -> int:
        """The active TK fault; 0 = none."""
        return (self.last_fault or 0) if self.faulted else 0


@dataclass(frozen=True)
class Sample:
    seq: int
    t: float  # s since the start of the monitor, when the sample was taken
    joints: tuple[JointState, ...]
    skipped: int = 0  # schedule slots skipped before this sample (the bus was too slow)


@dataclass(frozen=True)
class MonitorPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    targets: tuple[Identity, ...]
    unidentified: tuple[Identity, ...]
    skipped: tuple[Skip, ...]
    rate: float
    duration: float | None
    steps: tuple[job.Step, ...]
    # per node, how a SYNC samples it (tkcli.ops.monitor_sync); empty: over SDO
    sync: Mapping[int, SyncSampling] = field(default_factory=dict)


@dataclass
class MonitorResult:
    plan: MonitorPlan
    samples: int = 0
    skipped_slots: int = 0
    answered: set[int] = field(default_factory=set)
    interrupted: bool = False  # ended by the stop event (Ctrl-C): a monitor's normal end
    elapsed_s: float = 0.0

    @property
    def silent(self) -> list[int]:
        """Nodes asked for that never answered (unidentified ones included)."""
        ids = [t.node_id for t in self.plan.targets] + \
            [i.node_id for i in self.plan.unidentified]
        if not self.samples:
            return sorted(i.node_id for i in self.plan.unidentified)
        return sorted(n for n in ids if n not in self.answered)

    def failure(self) -> TkError | None:
        silent = self.silent
        if not silent:
            return None
        total = len(self.plan.targets) + len(self.plan.unidentified)
        names = ", ".join(map(str, silent))
        if len(silent) == total:
            return NoResponse(f"node(s) {names} never answered", node=silent[0],
                              hint="`tkcli scan` lists the nodes that answer")
        return PartialFailure(f"node(s) {names} never answered; the others were sampled",
                              node=silent[0], failed=silent)


def plan(link: Link, nodes: Sequence[int] | None, rate: float = DEFAULT_RATE,
         duration: float | None = None, sync: bool = True) -> MonitorPlan:
    """Identity first (the actuator model gives the SI scaling); the reads of each sample:
    with ``sync``, one SYNC and the TPDOs where every node has them and is OPERATIONAL
    (:mod:`tkcli.ops.monitor_sync`), else SDO."""
    selection = identity.select(link, nodes)
    ok = readable(selection, READ_ONLY_TK)
    model = link.model
    until = f"for {duration:g} s" if duration is not None else "until stopped (Ctrl-C)"
    steps = [*identity.identify_steps(nodes)]
    by_sync: dict[int, SyncSampling] = {}
    why = "--sdo"
    if sync:
        from tkcli.ops import monitor_sync

        by_sync, why = monitor_sync.probe(link, ok.targets)
        steps.append(job.Step(None, job.READ, "SDO read 0x1005, 0x1800-0x1803:1-2, "
                                              "0x1A00-0x1A03 of each node, then one SYNC: "
                                              "do its TPDOs come back?"))
    if by_sync:
        from tkcli.ops.monitor_sync import SLOW, SLOW_REFRESH

        slow = ", ".join(model.param(p).object for p in SLOW)
        steps.append(job.Step(None, job.POLL, f"SYNC {frames.sync().text} every "
                                              f"{1 / rate:g} s {until}; the TPDOs "
                                              "bring statusword, position, velocity, torque"))
        steps += [job.Step(n, job.POLL, f"SDO read  node {n} {slow}, a few objects per "
                                        f"sample in turn, each every {SLOW_REFRESH:g} s "
                                        f"({by_sync[n].text()})")
                  for n in (t.node_id for t in ok.targets)]
    else:
        objects = ", ".join(model.param(p).object for p in SAMPLE_PARAMS)
        steps += [job.Step(t.node_id, job.POLL, f"SDO read  node {t.node_id} {objects} every "
                                                f"{1 / rate:g} s {until}"
                                                + (f" (not by SYNC: {why})" if sync else ""))
                  for t in ok.targets]
    return MonitorPlan(link.describe(), link.simulated, model, ok.targets, ok.unidentified,
                       ok.skipped, rate, duration, tuple(steps), by_sync)


def run(link: Link, plan: MonitorPlan, ctx: job.JobContext) -> Stream[Sample, MonitorResult]:
    """The samples as they are taken; the Result once the duration ends or ``ctx.stop``."""
    if plan.sync:
        from tkcli.ops import monitor_sync

        return Stream(monitor_sync.samples(link, plan, ctx))
    return Stream(_samples(link, plan, ctx))


def joint_state(model: DeviceModel, n: int, am: ActuatorModel | None,
                params: Sequence[Param], raw: list[bytes | TkError] | TkError) -> JointState:
    values: list[Value | TkError] = []
    if isinstance(raw, TkError):
        values = [raw] * len(params)
    else:
        values = [r if isinstance(r, TkError) else decode(n, p, r)
                  for p, r in zip(params, raw)]
    got: dict[str, float | int | None] = {}
    error: TkError | None = None
    for p, v in zip(params, values):
        if isinstance(v, TkError):
            error = error or v
            continue
        si = to_si(p, v, am)
        if p.scale is not None:
            # without a model the raw CiA 402 units cannot be called SI: leave them out
            got[p.name] = si if isinstance(si, float) else None
        elif p.name in ("winding_temp", "housing_temp") and isinstance(si, (int, float)):
            got[p.name] = round(float(si), 2)
        elif isinstance(si, int):
            got[p.name] = si
    return JointState(n, _f(got.get("position")), _f(got.get("velocity")),
                      _f(got.get("torque")), _f(got.get("winding_temp")),
                      _f(got.get("housing_temp")), _i(got.get("control_mode")),
                      _i(got.get("last_fault")), _i(got.get("statusword")), error)


def _f(v: float | int | None) -> float | None:
    return None if v is None else float(v)


def _i(v: float | int | None) -> int | None:
    return v if isinstance(v, int) else None


def _samples(link: Link, plan: MonitorPlan, ctx: job.JobContext) \
        -> Generator[Sample, None, MonitorResult]:
    model = link.model
    clock = ctx.clock
    result = MonitorResult(plan)
    params = [model.param(p) for p in SAMPLE_PARAMS]
    requests = [upload(p) for p in params]
    models = {t.node_id: t.model for t in plan.targets}
    period = 1.0 / plan.rate
    start = clock.now()
    k = 0

    def stopping() -> bool:
        if ctx.stop is not None and ctx.stop.is_set():
            result.interrupted = True
        return result.interrupted

    skipped = 0
    while not stopping():
        due = start + k * period
        if plan.duration is not None and due - start >= plan.duration - 1e-9:
            break
        now = clock.now()
        if now - due >= period:
            # too late for this slot: on to the next slot in the future, on the schedule
            missed = int((now - due) / period)
            k += missed
            skipped += missed
            continue
        while now < due and not stopping():
            clock.sleep(min(due - now, WAIT_SLICE))
            now = clock.now()
        if result.interrupted:
            break
        t = clock.now() - start
        done = link.run({n: sdo.read_program(requests) for n in models}, ctx.stop)
        if done.interrupted:
            result.interrupted = True
            break
        joints = tuple(joint_state(model, n, models[n], params, done.results[n])
                       for n in models)
        result.answered.update(j.node_id for j in joints if j.answered)
        result.samples += 1
        result.skipped_slots += skipped
        yield Sample(result.samples - 1, t, joints, skipped)
        skipped = 0
        k += 1
    result.elapsed_s = clock.now() - start
    return result
