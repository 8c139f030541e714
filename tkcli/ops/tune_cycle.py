"""The motion of ``tune`` (see :mod:`tkcli.ops.tune`): SDO programs per phase.

Per gain set three engine runs, so each has the timeout it needs: the preparation (trial
gains, θ_ref, mode, enable) with the SDO timeout; the cyclic motion (hold, step, back)
with the sample deadline as its timeout; the disable, every request ``critical`` (it goes
out even after Ctrl-C) with the SDO timeout. After the last set the put-back run, also
critical, then the NMT state.

Sampling is pipelined SDO (one transaction in flight, CiA 301): per cycle θ_ref and the
controlword are written, position, velocity and torque read, and every few cycles the
statusword; EMCY frames are watched all along. Cycles keep an absolute schedule: a cycle
that starts late (this machine was busy) is made up by the next ones, which start at once;
after a stall of more than ten periods the cycle skips to the slot of now (counted) rather
than crowd in.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field, replace

from tkcli.clock import Clock
from tkcli.device import cia402, codec
from tkcli.device.emcy import decode_emcy
from tkcli.device.model import DeviceModel, Value
from tkcli.errors import (
    BusError,
    Interrupted,
    Mismatch,
    NoResponse,
    TkError,
    UsageError,
    VerifyError,
)
from tkcli.link import Link, sdo
from tkcli.link.frames import EMCY as EMCY_COB
from tkcli.link.frames import SDO_TX
from tkcli.link.link import Capture, Frame, decode
from tkcli.ops import job, tune_journal
from tkcli.ops.step_response import Prediction, measure, predict
from tkcli.ops.tune import (
    BUS_ERROR,
    COMPLETED,
    DEADLINE,
    EMCY,
    ENABLE_TIMEOUT,
    FAILED,
    FAULT,
    HOLD,
    IMPEDANCE,
    INTERRUPTED,
    REST_VELOCITY,
    STOP_TIMEOUT,
    Sample,
    Sampling,
    TunePlan,
    TuneResult,
    TuneRun,
)
from tkcli.ops.tune_journal import Restore
from tkcli.ops.write import same, shown

POLL = 0.002  # s between statusword reads while a transition completes
CATCH_UP = 10  # periods a cycle may start late and still keep its slot (made up at once)
Tell = Callable[[str, str], None]  # (kind, text)


class _End(Exception):
    """Ends the motion of one gain set: how, and the error or fault code behind it."""

    def __init__(self, how: str, error: TkError | None = None, code: int = 0) -> None:
        super().__init__(how)
        self.how = how
        self.error = error
        self.code = code


Raw = tuple[float, str, float, float, float, float]  # t, phase, θ_ref, θ, θ̇, τ


@dataclass
class _Trace:
    """What one gain set's motion recorded. Sample times come from the bus: the
    timestamp of each answer to the position request (when the device sampled) against
    that of the confirmation of the step's θ_ref write (when the device took the step),
    so a stall on this machine before a request went out does not shift a sample; the
    tool's own clock stands in where the frames are missing."""

    raw: list[Raw] = field(default_factory=list)  # one per cycle, the tool's clock
    marks: dict[str, float] = field(default_factory=dict)  # when each phase began
    first: dict[str, int] = field(default_factory=dict)  # the cycle each phase began with
    theta_acks: list[float] = field(default_factory=list)  # bus time of each θ_ref write
    positions: list[float] = field(default_factory=list)  # bus time of each position read


THETA_KEY = bytes([0x12, 0x20, 0x00])  # 0x2012:0 as an SDO answer names it
POSITION_KEY = bytes([0x64, 0x60, 0x00])  # 0x6064:0


def run(link: Link, plan: TunePlan, ctx: job.JobContext) -> TuneResult:
    n = plan.node_id
    result = TuneResult(plan, [TuneRun(s, p, plan.step)
                               for s, p in zip(plan.sets, plan.predictions)])
    written: set[str] = set()

    def tell(kind: str, text: str) -> None:
        ctx.tell(kind, text, n)

    if _stopping(ctx):  # Ctrl-C before the first write: nothing is written
        result.interrupted = True
        return result
    journal = None
    if plan.journal_dir is not None and plan.ident.serial is not None:
        b = plan.before
        journal = tune_journal.Journal(
            plan.ident.serial, n, plan.bus, tune_journal.now_text(),
            {"theta_ref": b.theta_ref, "kp": b.kp, "kd": b.kd, "tau_sat": b.tau_sat,
             "control_mode": float(b.control_mode)}, b.nmt_state)
        tune_journal.write(plan.journal_dir, journal)
    try:
        with link.capture(lambda cob, data: cob == EMCY_COB + n) as emcy:
            if plan.before.nmt_state != "operational":
                link.nmt(n, "start")
                result.nmt_started = True
            for i, r in enumerate(result.runs):
                if _stopping(ctx):
                    result.interrupted = True
                    break
                _one_set(link, plan, i, r, ctx, emcy, written, tell)
                if r.ended == INTERRUPTED:
                    result.interrupted = True
                if r.ended != COMPLETED:
                    break
    except BusError as exc:
        result.error = exc
    finally:
        _put_back(link, plan, result, written, ctx.clock)
        if journal is not None and plan.journal_dir is not None and result.error is None \
                and all(x.ok for x in result.restores) \
                and all(r.disabled is not False for r in result.runs):
            tune_journal.remove(plan.journal_dir, journal.serial)
    return result


def _stopping(ctx: job.JobContext) -> bool:
    return ctx.stop is not None and ctx.stop.is_set()


def _one_set(link: Link, plan: TunePlan, i: int, r: TuneRun, ctx: job.JobContext,
             emcy: Capture, written: set[str], tell: Tell) -> None:
    n = plan.node_id
    trace = _Trace()
    enable_sent = [False]

    def timing(cob: int, data: bytes) -> bool:
        return cob == SDO_TX + n and len(data) == 8 and data[0] & 0xE0 in (0x40, 0x60) \
            and data[1:4] in (THETA_KEY, POSITION_KEY)

    try:
        done = link.run({n: _prepare(link.model, plan, i, r, written, enable_sent, ctx.clock,
                                     tell)}, ctx.stop)
        _settle(r, done.results[n])
        if r.enabled and not done.interrupted:
            seen = len(emcy.snapshot())
            with link.capture(timing) as answers:
                if plan.sync is not None:
                    from tkcli.ops import tune_sync

                    tune_sync.motion(link, plan, r, plan.sync, ctx, emcy, seen, trace, tell)
                else:
                    done = link.run({n: _motion(link.model, plan, r, ctx.clock, emcy, seen,
                                                trace, tell)}, ctx.stop,
                                    timeout=plan.deadline)
                    _settle(r, done.results[n])
                for f in answers.snapshot():
                    if f.data[1:4] == THETA_KEY:
                        trace.theta_acks.append(f.timestamp)
                    elif plan.sync is None:
                        trace.positions.append(f.timestamp)
        elif done.interrupted and r.ended not in (FAILED, FAULT):
            r.ended = INTERRUPTED
    except BusError as exc:
        r.ended, r.error = BUS_ERROR, exc
    finally:
        if enable_sent[0]:
            aborted = r.ended != COMPLETED
            try:
                link.run({n: _disable(link.model, plan, r, aborted, ctx.clock)}, None)
            except BusError as exc:
                r.disabled = False
                if r.error is None or r.ended == DEADLINE:  # the silence was the bus lost
                    r.ended, r.error = BUS_ERROR, exc
            tell("motion", f"node {n}: drive " + (
                f"disabled ({cia402.NAMES.get(r.drive_state or 'unknown', '?')})"
                if r.disabled else "NOT confirmed disabled (its fieldbus timeout is the "
                                   "backstop)"))
        _finish(plan, r, trace)


def _settle(r: TuneRun, outcome: object) -> None:
    """A program that raised (instead of recording how it ended)."""
    if isinstance(outcome, Interrupted) and r.ended in ("not_run", COMPLETED):
        r.ended = INTERRUPTED
    elif isinstance(outcome, TkError) and r.error is None:
        r.ended = BUS_ERROR if isinstance(outcome, BusError) else FAILED
        r.error = outcome


# -- programs --------------------------------------------------------------------------------


Program = Generator[sdo.SdoRequest, sdo.SdoOutcome, None]


def _download(model: DeviceModel, name: str, value: Value, critical: bool = False) \
        -> sdo.Download:
    p = model.param(name)
    return sdo.Download(p.index, p.subindex, codec.encode(p.dtype, value), critical=critical,
                        label=f"{p.name} ({p.object})")


def _upload(model: DeviceModel, name: str, critical: bool = False) -> sdo.Upload:
    p = model.param(name)
    return sdo.Upload(p.index, p.subindex, critical=critical, label=f"{p.name} ({p.object})")


def _value(n: int, model: DeviceModel, name: str, got: sdo.SdoOutcome) -> Value:
    if isinstance(got, TkError):
        raise got
    value = decode(n, model.param(name), got or b"")
    if isinstance(value, TkError):
        raise value
    return value


def _si(plan: TunePlan, name: str, raw: Value) -> float:
    am = plan.ident.model
    assert am is not None  # tune plans only for a known model
    if not isinstance(raw, int):
        return float(raw)
    if name == "position":
        return am.position_to_si(raw)
    if name == "velocity":
        return am.velocity_to_si(raw)
    return am.torque_to_si(raw)


def _write_verify(n: int, model: DeviceModel, name: str, value: float,
                  written: set[str] | None, critical: bool = False) \
        -> Generator[sdo.SdoRequest, sdo.SdoOutcome, Value]:
    """One write and its read-back; VerifyError when the device kept another value."""
    p = model.param(name)
    v: Value = int(value) if p.enum == "modes" else float(value)
    got = yield _download(model, name, v, critical)
    if isinstance(got, TkError):
        raise got
    if written is not None:
        written.add(name)
    back = _value(n, model, name, (yield _upload(model, name, critical=True)))
    if not same(p, v, back):
        raise VerifyError(f"node {n} {p.name} ({p.object}): wrote {shown(model, p, v)} but "
                          f"read back {shown(model, p, back)}", node=n, param=p.name)
    return back


def _state(n: int, model: DeviceModel, got: sdo.SdoOutcome) -> str:
    return cia402.decode_state(int(_value(n, model, "statusword", got)))


def _fault_code(n: int, model: DeviceModel) -> Generator[sdo.SdoRequest, sdo.SdoOutcome, int]:
    got = yield _upload(model, "last_fault", critical=True)
    if isinstance(got, TkError):
        return 0
    value = decode(n, model.param("last_fault"), got or b"")
    return value if isinstance(value, int) else 0


def _prepare(model: DeviceModel, plan: TunePlan, i: int, r: TuneRun, written: set[str],
             enable_sent: list[bool], clock: Clock, tell: Tell) -> Program:
    """Trial gains, θ_ref = the present angle, impedance mode, then enable."""
    n = plan.node_id
    try:
        for name, value in plan.gain_writes(i):
            yield from _write_verify(n, model, name, value, written)
        start = plan.before.position
        if i:
            start = _si(plan, "position", _value(n, model, "position",
                                                 (yield _upload(model, "position"))))
            limit = model.limits["position_limit_rad"]
            if abs(start + plan.step) > limit:
                raise UsageError(f"node {n}: the joint now stands at {start:+.4f} rad: the "
                                 f"target {start + plan.step:+.4f} rad is beyond ±π",
                                 node=n)
        r.start = start
        yield from _write_verify(n, model, "theta_ref", start, written)
        impedance = model.modes[IMPEDANCE]
        if i == 0 and plan.before.control_mode != impedance:
            yield from _write_verify(n, model, "control_mode", impedance, written)
        for cw, want in ((cia402.CW_SHUTDOWN, "ready_to_switch_on"),
                         (cia402.CW_SWITCH_ON, "switched_on"),
                         (cia402.CW_ENABLE_OPERATION, "operation_enabled")):
            enable_sent[0] = True
            got = yield _download(model, "controlword", cw)
            if isinstance(got, TkError):
                raise got
            deadline = clock.now() + ENABLE_TIMEOUT
            while True:
                state = _state(n, model, (yield _upload(model, "statusword")))
                if state == want:
                    break
                if state in ("fault", "fault_reaction_active"):
                    r.fault_code = yield from _fault_code(n, model)
                    raise _End(FAULT, code=r.fault_code)
                if clock.now() >= deadline:
                    raise Mismatch(f"node {n} did not reach {cia402.NAMES[want]} after "
                                   f"controlword 0x{cw:04X} (it is {cia402.NAMES[state]})",
                                   node=n, hint="the drive refuses to enable: check "
                                                f"`tkcli status {n}` and `tkcli faults {n}`")
                yield sdo.Pause(POLL)
        r.enabled = True
        tell("motion", f"node {n}: drive ENABLED (Operation Enabled), gain set "
                       f"{r.gains.name!r}: the joint is under power")
    except Interrupted:
        r.ended = INTERRUPTED
    except _End as end:
        r.ended, r.fault_code = end.how, end.code
    except TkError as exc:
        r.ended = BUS_ERROR if isinstance(exc, BusError) else FAILED
        r.error = exc


def _motion(model: DeviceModel, plan: TunePlan, r: TuneRun, clock: Clock, emcy: Capture,
            seen: int, trace: _Trace, tell: Tell) -> Program:
    """Hold, step, step back: θ_ref every cycle, θ, θ̇, τ sampled every cycle."""
    n = plan.node_id
    assert r.start is not None
    period = plan.period
    cycle = 0
    try:
        for phase, ref, seconds in phases(plan, r.start):
            t0 = clock.now()
            trace.marks[phase] = t0
            announce(tell, n, plan, phase)
            k = 0
            first = True
            while k * period < seconds - 1e-9:
                due = t0 + k * period
                now = clock.now()
                if now - due >= CATCH_UP * period:
                    # far behind: on to the slot of now (a shorter delay is made up by the
                    # next cycles, which start at once)
                    k += int((now - due) / period)
                    r.late_cycles += 1
                    continue
                if now < due:
                    yield sdo.Pause(due - now)
                if first:
                    trace.marks[phase] = clock.now()  # the step (or back) goes out now
                    trace.first[phase] = cycle
                    first = False
                got = yield _download(model, "theta_ref", float(ref))
                _check(got)
                if cycle % plan.status_every == 0:
                    # the command the watchdog counts (an SDO parameter write is not one)
                    got = yield _download(model, "controlword", cia402.CW_ENABLE_OPERATION)
                    _check(got)
                values = []
                t = clock.now()  # the device samples when the position request reaches it
                for name in ("position", "velocity", "torque"):
                    got = yield _upload(model, name)
                    _check(got)
                    values.append(_si(plan, name, _value(n, model, name, got)))
                state = None
                if cycle % plan.status_every == 0:
                    got = yield _upload(model, "statusword")
                    _check(got)
                    state = _state(n, model, got)
                trace.raw.append((t, phase, float(ref), values[0], values[1], values[2]))
                seen = emcy_check(model, emcy.snapshot(), seen)
                if state in ("fault", "fault_reaction_active"):
                    code = yield from _fault_code(n, model)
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
    r.ended = COMPLETED


def phases(plan: TunePlan, start: float) -> tuple[tuple[str, float, float], ...]:
    """(phase, θ_ref, seconds) of a motion: hold the present angle, step, step back."""
    return (("hold", start, HOLD), ("step", start + plan.step, plan.duration),
            ("back", start, plan.duration))


def announce(tell: Tell, n: int, plan: TunePlan, phase: str) -> None:
    """The step is said as motion (even off a terminal); the step back as progress."""
    if phase == "step":
        tell("motion", f"node {n}: step {plan.step:+g} rad")
    elif phase == "back":
        tell("progress", f"node {n}: step back")


def emcy_check(model: DeviceModel, frames: Sequence[Frame], seen: int) -> int:
    """End the motion on a fault EMCY among the frames after ``seen`` (it names the fault:
    looked at before the statusword); the new count of frames seen."""
    for f in frames[seen:]:
        e = decode_emcy(model, f.data)
        if e is not None and not e.reset:
            raise _End(EMCY, code=e.tk_code or e.code)
    return len(frames)


def _still_enabled(n: int, state: str | None) -> None:
    """A drive that leaves Operation Enabled mid-step without a fault: someone else
    commands it, and the motion must end."""
    if state is not None and state != "operation_enabled":
        raise _End(FAILED, Mismatch(
            f"node {n} left Operation Enabled during the motion (it is "
            f"{cia402.NAMES[state]}): another master?", node=n))


def _check(got: sdo.SdoOutcome) -> None:
    if isinstance(got, NoResponse):
        raise _End(DEADLINE, got)
    if isinstance(got, BusError):
        raise _End(BUS_ERROR, got)
    if isinstance(got, Interrupted):
        raise got
    if isinstance(got, TkError):
        raise _End(FAILED, got)


def _disable(model: DeviceModel, plan: TunePlan, r: TuneRun, aborted: bool,
             clock: Clock) -> Program:
    """Quick stop first when the motion was cut short; always ends with Disable Voltage.
    Every request is critical: a second Ctrl-C does not stop it."""
    n = plan.node_id
    errors: list[TkError] = []
    if aborted:
        got = yield _download(model, "controlword", cia402.CW_QUICK_STOP, critical=True)
        if isinstance(got, TkError):
            errors.append(got)
        else:
            r.stopped = True
            deadline = clock.now() + STOP_TIMEOUT
            while clock.now() < deadline:
                got = yield _upload(model, "velocity", critical=True)
                if isinstance(got, TkError):
                    errors.append(got)
                    break
                v = decode(n, model.param("velocity"), got or b"")
                if isinstance(v, TkError) or abs(_si(plan, "velocity", v)) < REST_VELOCITY:
                    break
                yield sdo.Pause(POLL, critical=True)
        sequence: tuple[int, ...] = (cia402.CW_DISABLE_VOLTAGE,)
    else:
        sequence = (cia402.CW_SWITCH_ON, cia402.CW_SHUTDOWN, cia402.CW_DISABLE_VOLTAGE)
    for cw in sequence:
        got = yield _download(model, "controlword", cw, critical=True)
        if isinstance(got, TkError):
            errors.append(got)
    got = yield _upload(model, "statusword", critical=True)
    if isinstance(got, TkError):
        r.disabled = False
        if r.error is None:
            r.error = got
        return
    sw = decode(n, model.param("statusword"), got or b"")
    if isinstance(sw, TkError):
        r.disabled = False
        return
    r.drive_state = cia402.decode_state(int(sw))
    r.disabled = r.drive_state not in ("operation_enabled", "quick_stop_active")
    if int(sw) & cia402.FAULT_BIT and not r.fault_code:
        r.fault_code = yield from _fault_code(n, model)
    if errors and r.error is None and not r.disabled:
        r.error = errors[0]


def _put_back(link: Link, plan: TunePlan, result: TuneResult, written: set[str],
              clock: Clock) -> None:
    """θ_ref, the gains (unless kept), the mode as they were; then the NMT state."""
    model = link.model
    n = plan.node_id
    keep = plan.keep and all(r.ended == COMPLETED for r in result.runs)
    result.restores = [Restore(model.param(name), value) for name, value
                       in plan.restores(keep) if name in written]

    def program() -> Program:
        for x in result.restores:
            try:
                x.read_back = yield from _write_verify(n, model, x.param.name, x.value, None,
                                                       critical=True)
                x.ok = True
            except TkError as exc:
                x.error = exc

    try:
        if result.restores:
            link.run({n: program()}, None)
        if result.nmt_started and plan.nmt_back:
            link.nmt(n, plan.nmt_back)
            result.nmt_sent = plan.nmt_back
    except BusError as exc:
        if result.error is None:
            result.error = exc


# -- measuring -------------------------------------------------------------------------------


def _finish(plan: TunePlan, r: TuneRun, trace: _Trace) -> None:
    """Samples relative to the step; the metrics and the sampling statistics."""
    raw = trace.raw
    step_cycle = trace.first.get("step")
    if step_cycle is not None and len(trace.positions) >= len(raw) \
            and len(trace.theta_acks) > step_cycle:
        t_step = trace.theta_acks[step_cycle]
        times = [trace.positions[k] - t_step for k in range(len(raw))]
    else:
        t_step = trace.marks.get("step", trace.marks.get("hold", 0.0) + HOLD)
        times = [x[0] - t_step for x in raw]
    r.samples = [Sample(t, ph, ref, th, om, tq)
                 for t, (_, ph, ref, th, om, tq) in zip(times, raw)]
    if len(raw) >= 2:
        gaps = sorted(b - a for a, b in itertools.pairwise(times))
        p99 = gaps[max(0, math.ceil(0.99 * len(gaps)) - 1)]
        span = times[-1] - times[0]
        r.sampling = Sampling(len(raw), (len(raw) - 1) / span if span > 0 else 0.0,
                              gaps[len(gaps) // 2], p99, gaps[-1], r.late_cycles)
    hold = [x for x in r.samples if x.phase == "hold"]
    if hold:
        r.holding_torque = sum(x.torque for x in hold) / len(hold)
    step = [x for x in r.samples if x.phase == "step"]
    if r.start is None or len(step) < 3:
        return
    am = plan.ident.model
    g = r.gains
    r.metrics = measure([x.t for x in step], [x.position for x in step],
                        [x.torque for x in step], r.start, plan.step, g.tau_sat,
                        am.torque_to_si(1) if am is not None else 0.0,
                        am.position_to_si(1) if am is not None else 0.0)
    p = predict(plan.physics, g.kp, g.kd, plan.step, g.tau_sat, r.holding_torque)
    if r.metrics.tau_sat_hit and not any("τ_sat" in why for why in p.reasons):
        p = _approximate(p, f"τ_sat {g.tau_sat:g} Nm reached")
    r.prediction = p


def _approximate(p: Prediction, why: str) -> Prediction:
    return replace(p, approximate=True, reasons=(*p.reasons, why))
