"""tune's motion sampled by SYNC + TPDO (see :mod:`tkcli.ops.tune_cycle` for the SDO one).

Per cycle: one SYNC frame, answered by the node's TPDOs with statusword, position, velocity
and torque (:mod:`tkcli.ops.pdo_sampling`), and meanwhile θ_ref (and every fifth cycle the
controlword, every cycle at low rates) written over SDO, each confirmed. The sample's time
is the TPDOs' bus timestamp.
A cycle whose TPDOs do not all arrive within three sample periods (counted only while this
machine has handled every frame it received) is a missed deadline.
"""

from __future__ import annotations

from collections.abc import Generator

from tkcli.device import cia402
from tkcli.errors import BusError, Interrupted, NoResponse, TkError
from tkcli.link import Link, sdo
from tkcli.link import frames as can_frames
from tkcli.link.link import Capture, Frame
from tkcli.ops import job
from tkcli.ops.pdo_sampling import SyncSampling, values
from tkcli.ops.tune import (
    COMPLETED,
    DEADLINE,
    FAILED,
    FAULT,
    INTERRUPTED,
    TunePlan,
    TuneRun,
)
from tkcli.ops.tune_cycle import (
    CATCH_UP,
    Tell,
    _check,
    _download,
    _End,
    _fault_code,
    _still_enabled,
    _Trace,
    announce,
    emcy_check,
    phases,
)

WAIT_SLICE = 0.05  # s: the longest sleep before the stop event is looked at again


def motion(link: Link, plan: TunePlan, r: TuneRun, sampling: SyncSampling,
           ctx: job.JobContext, emcy: Capture, seen: int, trace: _Trace, tell: Tell) -> None:
    """Hold, step, step back; records ``r.ended`` (and the error or fault behind it)."""
    n, model, clock = plan.node_id, link.model, ctx.clock
    assert r.start is not None
    period = plan.period
    cobs = sampling.cob_ids
    cycle = 0

    marks: dict[str, float] = {}

    def commands(ref: float, keepalive: bool) -> Generator[sdo.SdoRequest, sdo.SdoOutcome,
                                                            None]:
        # the SYNC goes out first, and its TPDOs come while θ_ref's write is answered (SYNC
        # and TPDOs win arbitration over SDO; they are not SDO: no transfer waits for them)
        marks["tpdo"] = float(len(tpdo.snapshot()))
        marks["t"] = clock.now()
        link.send(can_frames.sync(sampling.sync_cob))
        _check((yield _download(model, "theta_ref", float(ref))))
        if keepalive:  # the command the watchdog counts (an SDO parameter write is not one)
            _check((yield _download(model, "controlword", cia402.CW_ENABLE_OPERATION)))

    try:
        with link.capture(lambda cob, data: cob in cobs) as tpdo:
            for phase, ref, seconds in phases(plan, r.start):
                t0 = clock.now()
                trace.marks[phase] = t0
                announce(tell, n, plan, phase)
                k = 0
                first = True
                while k * period < seconds - 1e-9:
                    if ctx.stop is not None and ctx.stop.is_set():
                        raise Interrupted("interrupted", node=n)
                    due = t0 + k * period
                    now = clock.now()
                    if now - due >= CATCH_UP * period:
                        k += int((now - due) / period)
                        r.late_cycles += 1
                        continue
                    if now < due:
                        clock.sleep(min(due - now, WAIT_SLICE))
                        continue
                    if first:
                        trace.marks[phase] = clock.now()
                        trace.first[phase] = cycle
                        first = False
                    keepalive = cycle % plan.status_every == 0
                    done = link.run({n: commands(ref, keepalive)}, ctx.stop,
                                    timeout=plan.deadline)
                    got = done.results[n]
                    if done.interrupted or isinstance(got, Interrupted):
                        raise Interrupted("interrupted", node=n)
                    if isinstance(got, TkError):
                        raise _End(FAILED, got)
                    mark, t = int(marks["tpdo"]), marks["t"]
                    answers = _await(link, tpdo, mark, cobs,
                                     max(0.0, plan.deadline - (clock.now() - t)))
                    if answers is None:
                        raise _End(DEADLINE, NoResponse(
                            f"node {n} sent no TPDO within {plan.deadline * 1000:g} ms of a "
                            "SYNC", node=n))
                    got_values = values(model, sampling, {c: f.data for c, f in
                                                          answers.items()})
                    am = plan.ident.model
                    assert am is not None
                    th = am.position_to_si(got_values.get("position", 0))
                    om = am.velocity_to_si(got_values.get("velocity", 0))
                    tq = am.torque_to_si(got_values.get("torque", 0))
                    trace.raw.append((t, phase, float(ref), th, om, tq))
                    trace.positions.append(min(f.timestamp for f in answers.values()))
                    seen = emcy_check(model, emcy.snapshot(), seen)
                    sw = got_values.get("statusword")
                    state = cia402.decode_state(sw) if sw is not None else None
                    if state in ("fault", "fault_reaction_active"):
                        code = _last_fault(link, n)
                        raise _End(FAULT, code=code)
                    _still_enabled(n, state)
                    k += 1
                    cycle += 1
    except Interrupted:
        r.ended = INTERRUPTED
        return
    except _End as end:
        r.ended, r.error, r.fault_code = end.how, end.error, end.code or r.fault_code
        return
    except BusError as exc:
        r.ended, r.error = "bus_error", exc
        return
    r.ended = COMPLETED


def _await(link: Link, cap: Capture, mark: int, cobs: frozenset[int], deadline: float) \
        -> dict[int, Frame] | None:
    """The first frame of each TPDO after ``mark``; None once ``deadline`` passed with
    this machine's side quiet (a frame still queued here does not make a device late)."""
    clock = link.clock
    start = clock.now()
    got: dict[int, Frame] = {}
    seen = mark
    quiet_since: float | None = None
    while True:
        for f in cap.since(seen, 0.0):
            seen += 1
            got.setdefault(f.cob_id, f)
        if cobs <= got.keys():
            return got
        now = clock.now()
        left = start + deadline - now
        if left <= 0:  # as the SDO engine: quiet for a moment (frames may be on the wire)
            if not link.quiet():
                quiet_since = None
            elif quiet_since is None:
                quiet_since = now
            elif now - quiet_since >= sdo.BUSY_GRACE:
                return None
        cap.since(seen, max(0.0005, min(left, 0.005)))


def _last_fault(link: Link, n: int) -> int:
    def program() -> Generator[sdo.SdoRequest, sdo.SdoOutcome, int]:
        return (yield from _fault_code(n, link.model))

    got = link.run({n: program()}, None).results[n]
    return got if isinstance(got, int) else 0
