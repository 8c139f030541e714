"""faults --watch: EMCY frames and fault changes of TK actuators, streamed until stopped.

Listening starts before the first read, so no EMCY is missed. The fault state of every node
is read at the start (a fault already active is the first event), then the statusword and
0x2040 are polled every ``poll`` seconds (0: EMCY only; note that SDO traffic feeds a
drive's fieldbus watchdog on some firmware). EMCY codes are decoded per DESIGN §3.2.
"""

from __future__ import annotations

import time
from collections.abc import Generator, Iterator, Sequence
from dataclasses import dataclass, field

from tkcli.device import cia402
from tkcli.device.emcy import Emcy, decode_emcy
from tkcli.device.model import DeviceModel
from tkcli.errors import FaultActive, NoResponse, PartialFailure, TkError
from tkcli.link import Link, frames, sdo
from tkcli.link.link import Capture, decode
from tkcli.ops import faults, identity, job
from tkcli.ops.identity import Identity
from tkcli.ops.read_guard import readable
from tkcli.ops.stream import Stream
from tkcli.ops.write import Skip

DEFAULT_POLL = 0.25  # s
TICK = 0.05  # s: the longest wait before the stop event is looked at again

# kinds of event
ACTIVE, EMCY, CHANGE, SILENT, ANSWERING = "active", "emcy", "change", "silent", "answering"


@dataclass(frozen=True)
class WatchPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    targets: tuple[Identity, ...]
    unidentified: tuple[Identity, ...]
    skipped: tuple[Skip, ...]
    duration: float | None  # None: until stopped
    poll: float
    steps: tuple[job.Step, ...]


def plan(link: Link, nodes: Sequence[int] | None, duration: float | None = None,
         poll: float = DEFAULT_POLL) -> WatchPlan:
    selection = identity.select(link, nodes)
    ok = readable(selection, faults.READ_ONLY_TK)
    ids = [t.node_id for t in ok.targets]
    until = f"for {duration:g} s" if duration is not None else "until stopped (Ctrl-C)"
    steps = [*identity.identify_steps(nodes),
             job.Step(None, job.LISTEN, "listen for EMCY (COB-ID 0x080 + node) of node(s) "
                                        f"{', '.join(map(str, ids))} {until}")]
    steps += [faults.read_step(n) for n in ids]
    if poll > 0:
        steps += [job.Step(n, job.POLL, f"SDO read  node {n} statusword (0x6041) and "
                                        f"last_fault (0x2040) every {poll:g} s") for n in ids]
    return WatchPlan(link.describe(), link.simulated, link.model, ok.targets, ok.unidentified,
                     ok.skipped, duration, poll, tuple(steps))


@dataclass(frozen=True)
class WatchEvent:
    t: float  # s since the watch started
    node_id: int
    kind: str  # active (at the start), emcy, change (seen by polling), silent, answering
    code: int = 0  # the TK fault code; 0: none, or not a TK fault
    faulted: bool = False  # the node is (for an EMCY: went) into a fault
    statusword: int | None = None
    error_register: int | None = None
    previous: int | None = None  # change: the TK code before
    emcy: Emcy | None = None
    message: str = ""
    latency_ms: float | None = None  # EMCY: from the frame's bus timestamp to this event

    @property
    def drive_state(self) -> str | None:
        return None if self.statusword is None else cia402.decode_state(self.statusword)


@dataclass
class WatchResult:
    plan: WatchPlan
    counts: dict[str, int] = field(default_factory=lambda: {EMCY: 0, CHANGE: 0})
    faulted: set[int] = field(default_factory=set)  # nodes seen in a fault
    silent: set[int] = field(default_factory=set)  # nodes that did not answer at some point
    interrupted: bool = False  # ended by the stop event (Ctrl-C): a watch's normal end
    elapsed_s: float = 0.0

    def failure(self) -> TkError | None:
        """8 when a fault was seen; else 4/7 for nodes that did not answer; else None."""
        silent = sorted(self.silent)
        tail = f"; node(s) {', '.join(map(str, silent))} did not answer at some point" \
            if silent else ""
        if self.faulted:
            ids = sorted(self.faulted)
            return FaultActive(f"fault(s) seen on node(s) {', '.join(map(str, ids))}{tail}",
                               node=ids[0], nodes=ids,
                               hint="`tkcli faults NODES` shows them with recovery advice")
        if not silent:
            return None
        total = len(self.plan.targets) + len(self.plan.unidentified)
        if len(silent) == total:
            return NoResponse(f"node(s) {', '.join(map(str, silent))} did not answer",
                              node=silent[0], hint="`tkcli scan` lists the nodes that answer")
        return PartialFailure(tail.lstrip("; "), node=silent[0], failed=silent)


def run(link: Link, plan: WatchPlan, ctx: job.JobContext) -> Stream[WatchEvent, WatchResult]:
    """The events as they happen; the Result once the duration ends or ``ctx.stop`` is set."""
    return Stream(_watch(link, plan, ctx))


Known = dict[int, tuple[bool, int] | None]  # per node: (faulted, code); None: silent


def _watch(link: Link, plan: WatchPlan, ctx: job.JobContext) \
        -> Generator[WatchEvent, None, WatchResult]:
    model = link.model
    clock = ctx.clock
    result = WatchResult(plan)
    ids = [t.node_id for t in plan.targets]
    wanted = {frames.EMCY + n for n in ids}
    start = clock.now()
    end = None if plan.duration is None else start + plan.duration
    known: Known = {}

    def stopping() -> bool:
        if ctx.stop is not None and ctx.stop.is_set():
            result.interrupted = True
        return result.interrupted

    def emit(ev: WatchEvent) -> WatchEvent:
        if ev.kind in result.counts:
            result.counts[ev.kind] += 1
        if ev.faulted:
            result.faulted.add(ev.node_id)
        if ev.kind == SILENT:
            result.silent.add(ev.node_id)
        return ev

    with link.capture(lambda cob, data: cob in wanted) as cap:
        emcy = _EmcyReader(model, cap)
        for ident in plan.unidentified:
            why = ident.error.message if ident.error else "could not be identified"
            yield emit(WatchEvent(0.0, ident.node_id, SILENT, message=why))
        first = link.run({t.node_id: faults.read_program(model, t) for t in plan.targets},
                         ctx.stop)
        if first.interrupted:
            result.interrupted = True
        for t in plan.targets:
            nf = first.results[t.node_id]
            now = clock.now() - start
            if isinstance(nf, TkError):
                if not result.interrupted:
                    known[t.node_id] = None
                    yield emit(WatchEvent(now, t.node_id, SILENT, message=nf.message))
                continue
            if nf.error is not None:
                known[t.node_id] = None
                yield emit(WatchEvent(now, nf.node_id, SILENT, message=nf.error.message))
                continue
            known[nf.node_id] = (nf.faulted, nf.active_code)
            if nf.faulted:
                yield emit(WatchEvent(now, nf.node_id, ACTIVE, nf.active_code, True,
                                      nf.statusword, nf.error_register))
        for ev in emcy.drain(known, clock.now() - start):
            yield emit(ev)
        poll = plan.poll
        next_poll = start + poll if poll > 0 else None
        sw_p, lf_p = model.param("statusword"), model.param("last_fault")
        requests = [faults.upload(sw_p), faults.upload(lf_p)]
        while not stopping():
            now = clock.now()
            if end is not None and now >= end:
                break
            if next_poll is not None and now >= next_poll:
                next_poll += poll
                if next_poll < now:  # a slow bus: skip the missed polls
                    next_poll = now + poll
                done = link.run({n: sdo.read_program(requests) for n in ids}, ctx.stop)
                # an EMCY that came with the change explains it first
                for ev in emcy.drain(known, clock.now() - start):
                    yield emit(ev)
                if done.interrupted:
                    result.interrupted = True
                    break
                at = clock.now() - start
                for n in ids:
                    for ev in _poll_event(model, known, n, done.results[n], at):
                        yield emit(ev)
            waits = [TICK]
            if end is not None:
                waits.append(end - clock.now())
            if next_poll is not None:
                waits.append(next_poll - clock.now())
            emcy.wait(max(0.0, min(waits)))
            for ev in emcy.drain(known, clock.now() - start):
                yield emit(ev)
    result.elapsed_s = clock.now() - start
    return result


class _EmcyReader:
    """The EMCY frames of a capture, decoded, each once."""

    def __init__(self, model: DeviceModel, cap: Capture) -> None:
        self.model = model
        self.cap = cap
        self.seen = 0

    def wait(self, seconds: float) -> None:
        self.cap.since(self.seen, seconds)

    def drain(self, known: Known, t: float) -> Iterator[WatchEvent]:
        fresh = self.cap.since(self.seen)
        self.seen += len(fresh)
        for f in fresh:
            em = decode_emcy(self.model, f.data)
            if em is None:
                continue
            n = f.cob_id - frames.EMCY
            known[n] = (not em.reset, em.tk_code)
            latency = (time.time() - f.timestamp) * 1000.0
            # adapters with hardware clocks stamp in their own time base: drop those
            yield WatchEvent(t, n, EMCY, em.tk_code, not em.reset,
                             error_register=em.error_register, emcy=em,
                             latency_ms=latency if 0 <= latency < 60_000 else None)


def _poll_event(model: DeviceModel, known: Known, n: int,
                values: list[bytes | TkError] | TkError, t: float) -> Iterator[WatchEvent]:
    if isinstance(values, TkError):
        values = [values, values]
    sw_p, lf_p = model.param("statusword"), model.param("last_fault")
    sw = values[0] if isinstance(values[0], TkError) else decode(n, sw_p, values[0])
    lf = values[1] if isinstance(values[1], TkError) else decode(n, lf_p, values[1])
    if isinstance(sw, TkError) or isinstance(lf, TkError):
        err = sw if isinstance(sw, TkError) else lf
        assert isinstance(err, TkError)
        if known.get(n, (False, 0)) is not None:
            known[n] = None
            yield WatchEvent(t, n, SILENT, message=err.message)
        return
    if not isinstance(sw, int) or not isinstance(lf, int):
        return
    faulted = cia402.is_faulted(sw, lf)
    now = (faulted, lf if faulted else 0)
    if n in known and known[n] is None:
        known[n] = now
        yield WatchEvent(t, n, ANSWERING, now[1], faulted, sw)
        return
    prev = known.get(n)
    if prev != now:
        known[n] = now
        yield WatchEvent(t, n, CHANGE, now[1], faulted, sw,
                         previous=None if prev is None else prev[1])
