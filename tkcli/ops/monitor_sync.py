"""monitor by SYNC + TPDO (DESIGN §11): one SYNC frame per sample, every node's TPDOs
bring position, velocity, torque and the statusword; the slow JointState fields
(temperatures, mode, the fault code) are read over SDO a few objects at a time, in turn,
so that each is read again every ``SLOW_REFRESH`` seconds (at 200 Hz one object every
fourth sample: little of the bus and of the period), and carried between; the fault code
at once when a statusword shows a fault.

Used where every node to monitor has TPDOs that carry those objects at every SYNC (read
over SDO while planning: :mod:`tkcli.ops.pdo_sampling`) and answers a probe SYNC, i.e. is
OPERATIONAL; monitor changes no NMT state and no PDO configuration. ``--sdo`` keeps to SDO
(on a bus where another master produces SYNC, an extra SYNC would disturb its cycle).
"""

from __future__ import annotations

from collections.abc import Generator, Sequence
from typing import TYPE_CHECKING

from tkcli.device import cia402
from tkcli.device.model import ActuatorModel
from tkcli.errors import NoResponse, TkError
from tkcli.link import Link, sdo
from tkcli.link import frames as can_frames
from tkcli.link.link import decode
from tkcli.ops import job
from tkcli.ops.identity import Identity
from tkcli.ops.pdo_sampling import SyncSampling, detect, values

if TYPE_CHECKING:
    from tkcli.ops.monitor import JointState, MonitorPlan, MonitorResult, Sample

SLOW = ("winding_temp", "housing_temp", "control_mode", "last_fault")
PROBE_WAIT = 0.05  # s the probe SYNC's TPDOs may take
SLOW_REFRESH = 0.5  # s in which every slow field of every node is read once
CATCH_UP = 4  # periods a sample may start late and still keep its slot (see samples())


def probe(link: Link, targets: Sequence[Identity]) -> tuple[dict[int, SyncSampling], str]:
    """The nodes SYNC samples (all targets, or none), and why not when none."""
    ids = [t.node_id for t in targets]
    if not ids:
        return {}, "no node to sample"
    found = detect(link, ids)
    why = [f"node {n}: {v}" for n, v in found.items() if isinstance(v, str)]
    if why:
        return {}, "; ".join(why)
    sampling = {n: v for n, v in found.items() if isinstance(v, SyncSampling)}
    cobs = frozenset(c for s in sampling.values() for c in s.cob_ids)
    with link.capture(lambda cob, data: cob in cobs) as cap:
        link.send(can_frames.sync())
        deadline = link.clock.now() + PROBE_WAIT
        while link.clock.now() < deadline:
            if {f.cob_id for f in cap.snapshot()} >= cobs:
                return sampling, ""
            cap.since(len(cap.snapshot()), 0.005)
    heard = {f.cob_id for f in cap.snapshot()}
    silent = [n for n, s in sampling.items() if not s.cob_ids <= heard]
    return {}, (f"node(s) {', '.join(map(str, silent))} sent no TPDO to a SYNC (not "
                "OPERATIONAL?)")


def samples(link: Link, plan: MonitorPlan, ctx: job.JobContext) \
        -> Generator[Sample, None, MonitorResult]:
    """The SYNC form of ``monitor._samples`` (same schedule, same Result), except that a
    sample that starts late (this machine was busy) keeps its slot up to ``CATCH_UP``
    periods late, and the next samples follow at once until the schedule is kept again:
    one SYNC cycle takes far less than a period of the bus (the TPDOs of 6 nodes, about
    2 ms at 1 Mbit/s), so a stall of a few milliseconds costs no sample. Each sample
    carries the time its SYNC went out; beyond ``CATCH_UP`` the slots are skipped and
    counted."""
    from tkcli.ops.monitor import JointState, MonitorResult, Sample

    model = link.model
    clock = ctx.clock
    result = MonitorResult(plan)
    sync = plan.sync
    models: dict[int, ActuatorModel | None] = {t.node_id: t.model for t in plan.targets}
    cobs = frozenset(c for s in sync.values() for c in s.cob_ids)
    owner = {c: n for n, s in sync.items() for c in s.cob_ids}
    slow: dict[int, dict[str, float | int | None]] = {n: {} for n in models}
    period = 1.0 / plan.rate
    start = clock.now()
    k = 0
    skipped = 0

    def stopping() -> bool:
        if ctx.stop is not None and ctx.stop.is_set():
            result.interrupted = True
        return result.interrupted

    def read_slow(wanted: Sequence[tuple[int, str]]) -> None:
        """Read these (node, field) pairs, each node's in turn, all nodes at once."""
        per_node: dict[int, list[str]] = {}
        for n, name in wanted:
            per_node.setdefault(n, []).append(name)
        done = link.run({n: sdo.read_program([sdo.Upload(model.param(x).index,
                                                          model.param(x).subindex)
                                              for x in names])
                         for n, names in per_node.items()}, ctx.stop)
        if done.interrupted:
            result.interrupted = True
        for n, names in per_node.items():
            raw = done.results.get(n)
            if not isinstance(raw, list):
                continue
            for name, r in zip(names, raw):
                v = None if isinstance(r, TkError) else decode(n, model.param(name), r)
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    slow[n][name] = round(float(v), 2) if name.endswith("temp") else v
                else:
                    slow[n][name] = None

    # one slow field of one node per sample, in turn; all of them before the first sample
    turns = [(n, name) for name in SLOW for n in models]
    read_slow(turns)
    per_sample = len(turns) / (SLOW_REFRESH * plan.rate)  # slow reads per sample

    with link.capture(lambda cob, data: cob in cobs) as cap:
        while not stopping():
            due = start + k * period
            if plan.duration is not None and due - start >= plan.duration - 1e-9:
                break
            now = clock.now()
            if now - due >= CATCH_UP * period:
                missed = int((now - due) / period)
                k += missed
                skipped += missed
                continue
            while now < due and not stopping():
                clock.sleep(min(due - now, 0.05))
                now = clock.now()
            if result.interrupted:
                break
            t = clock.now() - start
            seen = len(cap.snapshot())
            link.send(can_frames.sync())
            frames: dict[int, dict[int, bytes]] = {n: {} for n in models}
            until = due + period  # the next slot
            while True:
                for f in cap.since(seen, 0.0):
                    seen += 1
                    frames[owner[f.cob_id]].setdefault(f.cob_id, f.data)
                if all(len(frames[n]) == len(sync[n].cob_ids) for n in models):
                    break
                left = until - clock.now()
                if left <= 0 and link.quiet():
                    break
                cap.since(seen, max(0.0002, min(left, 0.005)))
            due_reads = int((result.samples + 1) * per_sample) - int(result.samples * per_sample)
            if due_reads:
                first = int(result.samples * per_sample)
                read_slow([turns[(first + j) % len(turns)] for j in range(due_reads)])
            joints = []
            faulted_now = []
            for n, am in models.items():
                got = values(model, sync[n], frames[n])
                if len(frames[n]) < len(sync[n].cob_ids):
                    joints.append(JointState(n, error=NoResponse(
                        f"node {n} sent no TPDO to the SYNC of sample {result.samples}",
                        node=n)))
                    continue
                sw = got.get("statusword")
                if sw is not None and cia402.is_faulted(sw, None) and not slow[n].get(
                        "last_fault"):
                    faulted_now.append(n)
                joints.append(_joint(n, am, got, slow[n]))
            if faulted_now:  # the fault code at once, not at its turn
                read_slow([(n, "last_fault") for n in faulted_now])
                joints = [_joint(j.node_id, models[j.node_id], values(
                    model, sync[j.node_id], frames[j.node_id]), slow[j.node_id])
                    if j.node_id in faulted_now else j for j in joints]
            result.answered.update(j.node_id for j in joints if j.answered)
            result.samples += 1
            result.skipped_slots += skipped
            yield Sample(result.samples - 1, t, tuple(joints), skipped)
            skipped = 0
            k += 1
    result.elapsed_s = clock.now() - start
    return result


def _joint(n: int, am: ActuatorModel | None, got: dict[str, int],
           slow: dict[str, float | int | None]) -> JointState:
    from tkcli.ops.monitor import JointState

    def si(name: str) -> float | None:
        raw = got.get(name)
        if raw is None or am is None:
            return None
        if name == "position":
            return round(am.position_to_si(raw), 6)
        if name == "velocity":
            return round(am.velocity_to_si(raw), 6)
        return round(am.torque_to_si(raw), 4)

    def num(name: str) -> float | None:
        v = slow.get(name)
        return None if v is None else float(v)

    def integer(name: str) -> int | None:
        v = slow.get(name)
        return v if isinstance(v, int) else None

    return JointState(n, si("position"), si("velocity"), si("torque"), num("winding_temp"),
                      num("housing_temp"), integer("control_mode"), integer("last_fault"),
                      got.get("statusword"))
