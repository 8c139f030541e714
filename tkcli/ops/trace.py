"""trace: the bus in CANopen and TK terms, from a log file or live (DESIGN §13).

``plan_file`` / ``plan_live`` validate the choices (the source, the filters, the nodes
named TK actuators); ``run`` returns a :class:`~tkcli.ops.stream.Stream` of the events
that pass the filters, then the :class:`TraceResult` (with the statistics when asked).

Live, the trace listens only: the Link refuses to send (a frame sent would be a bug), so
a live trace puts nothing on the bus. It ends at ``until``, or at the stop event (Ctrl-C).
Times are seconds since the first frame of a file, or since a live trace started.
"""

from __future__ import annotations

from collections.abc import Generator, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from tkcli.device.model import DeviceModel
from tkcli.errors import PartialFailure, TkError, UsageError
from tkcli.link import Link
from tkcli.ops import job
from tkcli.ops.stream import Stream
from tkcli.trace.decoder import Decoder, frame_kind
from tkcli.trace.events import KINDS, SDO, Event
from tkcli.trace.source import (
    FileInfo,
    LiveFrames,
    RawFrame,
    check_file,
    identities,
    read_file,
)
from tkcli.trace.stats import Stats
from tkcli.trace.transfers import ABORT, INVALID, NO_ANSWER

DEFAULT_SDO_TIMEOUT = 1.0  # s of trace time an SDO request waits for its answer
POLL = 0.05  # s: the longest a live trace waits before looking at the stop event


@dataclass(frozen=True)
class Filters:
    """Which events are shown (and which frames counted by --stats)."""

    nodes: frozenset[int] | None = None
    kinds: frozenset[str] | None = None
    since: float | None = None
    until: float | None = None

    def event(self, e: Event) -> bool:
        if self.kinds is not None and e.kind not in self.kinds:
            return False
        if self.nodes is not None and e.node not in self.nodes and \
                not (e.node is None and e.fields.get("broadcast")) and \
                not (e.node is None and _any_in(e.fields.get("nodes"), self.nodes)):
            return False
        return self.since is None or e.t >= self.since

    def frame(self, t: float, kind: str, node: int | None) -> bool:
        if self.kinds is not None and kind not in self.kinds:
            return False
        if self.nodes is not None and node not in self.nodes:
            return False
        return self.since is None or t >= self.since


def _any_in(nodes: object, wanted: frozenset[int]) -> bool:
    return isinstance(nodes, list) and any(n in wanted for n in nodes)


def parse_kinds(text: str | None) -> frozenset[str] | None:
    """``--kind nmt,sdo``: None for every kind."""
    if text is None:
        return None
    wanted = {k.strip().lower() for k in text.split(",") if k.strip()}
    unknown = sorted(wanted - set(KINDS))
    if unknown or not wanted:
        raise UsageError(f"--kind {text!r}: unknown kind {', '.join(unknown) or '(none)'}; "
                         f"allowed: {', '.join(KINDS)}")
    return frozenset(wanted)


@dataclass(frozen=True)
class Options:
    """What the user chose: filters, the nodes named TK actuators, what to show."""

    filters: Filters = Filters()
    tk_nodes: frozenset[int] = frozenset()
    tk_all: bool = False  # --tk all
    all_heartbeats: bool = False
    stats: bool = False
    interval: float = 1.0  # s: bus-load buckets
    sdo_timeout: float = DEFAULT_SDO_TIMEOUT

    def __post_init__(self) -> None:
        f = self.filters
        if f.since is not None and f.until is not None and f.until < f.since:
            raise UsageError(f"--until {f.until:g} is before --since {f.since:g}")


@dataclass(frozen=True)
class TracePlan:
    model: DeviceModel = field(repr=False, compare=False)
    source: str  # "file" or "live"
    bus: str  # what is traced: the file, or the bus
    simulated: bool
    file: FileInfo | None
    bitrate: int | None  # for the bus load; unknown for a file without -b
    options: Options
    steps: tuple[job.Step, ...] = ()

    @property
    def filters(self) -> Filters:
        return self.options.filters


def plan_file(model: DeviceModel, path: Path, options: Options = Options(), *,
              bitrate: int | None = None) -> TracePlan:
    """Decode a log file (any format python-can reads)."""
    info = check_file(path)
    step = job.Step(None, job.NOTE, f"read {path} ({info.format}) and decode it")
    return TracePlan(model, "file", str(path), False, info, bitrate, options, (step,))


def plan_live(link: Link, options: Options = Options()) -> TracePlan:
    """Listen to the open bus; while the trace runs nothing is sent (the link refuses)."""
    until = options.filters.until
    step = job.Step(None, job.LISTEN, f"listen to {link.describe()}"
                    + (f" for {until:g} s" if until is not None else "")
                    + " (listen-only: nothing is sent)")
    return TracePlan(link.model, "live", link.describe(), link.simulated, None, link.bitrate,
                     options, (step,))


@dataclass
class TraceResult:
    bus: str
    simulated: bool
    source: str
    bitrate: int | None
    frames: int = 0  # frames read (all of them, before the filters)
    events: int = 0  # events that passed the filters
    duration_s: float = 0.0
    dropped: int = 0  # live: frames lost because the decoder fell behind
    interrupted: bool = False
    stats: Stats | None = None

    def failure(self) -> TkError | None:
        if self.dropped:
            return PartialFailure(
                f"trace: {self.dropped} frame(s) were dropped (the decoder fell behind the "
                "bus); the trace is incomplete",
                hint="filter less on the screen (--kind, --node), or record the bus with "
                     "--record FILE and decode the file")
        return None


def _count(stats: Stats, e: Event) -> None:
    """Errors the events tell (error frames are counted per frame)."""
    if e.kind == SDO:
        result = e.fields.get("result")
        if result == ABORT:
            stats.error("sdo_aborts")
        elif result == NO_ANSWER:
            nodes = e.fields.get("nodes")
            if isinstance(nodes, list):  # probes of free IDs: not an error of a device
                stats.errors["sdo_unanswered_probes"] = \
                    stats.errors.get("sdo_unanswered_probes", 0) + len(nodes)
            else:
                stats.error("sdo_unanswered")
        elif result == INVALID:
            stats.error("sdo_invalid")
        if e.fields.get("duplicate"):
            stats.error("sdo_duplicate_answers")
    elif e.kind == "emcy" and not e.fields.get("reset"):
        stats.error("emcy")


def run(link: Link | None, plan: TracePlan, ctx: job.JobContext) -> Stream[Event, TraceResult]:
    result = TraceResult(plan.bus, plan.simulated, plan.source, plan.bitrate)
    if plan.options.stats:
        result.stats = Stats(interval=plan.options.interval)
    if plan.source == "file":
        return Stream(_file(plan, result))
    assert link is not None
    # listening from here on (not from the first iteration): whatever is sent after run()
    # returned is in the trace
    live = LiveFrames(link).attach()
    link.sending_refused = True
    return Stream(_live(link, live, plan, ctx, result))


def _decoder(plan: TracePlan) -> Decoder:
    o = plan.options
    return Decoder(plan.model, tk_nodes=o.tk_nodes, tk_all=o.tk_all,
                   all_heartbeats=o.all_heartbeats, sdo_timeout=o.sdo_timeout)


def _passed(plan: TracePlan, result: TraceResult, batches: Iterable[list[Event]]) \
        -> Iterator[Event]:
    """The events the filters let through (counted; errors into the statistics)."""
    flt = plan.filters
    stats = result.stats
    if stats is None and flt == Filters():
        for batch in batches:
            result.events += len(batch)
            yield from batch
        return
    until = flt.until
    for batch in batches:
        for e in batch:
            if until is not None and e.t > until:
                continue
            if flt.event(e):
                result.events += 1
                if stats is not None:
                    _count(stats, e)
                yield e


def _file(plan: TracePlan, result: TraceResult) -> Generator[Event, None, TraceResult]:
    assert plan.file is not None
    dec = _decoder(plan)
    stats, flt = result.stats, plan.filters
    on_frame = None
    if stats is not None:
        add = stats.add

        def on_frame(t: float, cob: int, data: bytes, flags: int) -> None:
            kind, node = frame_kind(cob, flags, data)
            if flt.frame(t, kind, node):
                add(t, cob, data, flags, node, kind)

    dec.book.preload(identities(plan.file))
    batches = dec.run(read_file(plan.file), until=flt.until, on_frame=on_frame)
    if stats is None and flt == Filters():  # the hot path: every event, no detour
        for batch in batches:
            result.events += len(batch)
            yield from batch
    else:
        yield from _passed(plan, result, batches)
    result.frames = dec.frames
    result.duration_s = dec.last_t
    return result


def _live(link: Link, live: LiveFrames, plan: TracePlan, ctx: job.JobContext,
          result: TraceResult) -> Generator[Event, None, TraceResult]:
    try:
        yield from _listen(link, live, plan, ctx, result)
    finally:
        link.sending_refused = False
    link.check()
    return result


def _listen(link: Link, live: LiveFrames, plan: TracePlan, ctx: job.JobContext,
            result: TraceResult) -> Generator[Event, None, None]:
    dec = _decoder(plan)
    clock = ctx.clock
    stats, flt = result.stats, plan.filters
    until = flt.until
    stop = ctx.stop
    start = clock.now()
    t0: float | None = None
    with live:
        last = False
        while not last:
            elapsed = clock.now() - start
            if until is not None and elapsed >= until:
                last = True
            if stop is not None and stop.is_set():
                result.interrupted = last = True
            # at the end, the frames received by then are still decoded (no wait)
            wait = 0.0 if last else POLL if until is None else \
                max(0.0, min(POLL, until - elapsed))
            batch: list[RawFrame] = live.get(wait, drain=last)
            for ts, cob, data, flags in batch:
                if t0 is None:
                    # the first frame is "now": the adapter's timestamps may have any origin
                    t0 = ts - (clock.now() - start)
                t = ts - t0
                result.frames += 1
                dec.feed(t, cob, data, flags)
                if stats is not None:
                    kind, node = frame_kind(cob, flags, data)
                    if flt.frame(t, kind, node):
                        stats.add(t, cob, data, flags, node, kind)
            dec.advance(clock.now() - start)
            yield from _passed(plan, result, (dec.take(),))
            if link.failure is not None:
                break
        result.dropped = live.dropped
    dec.finish()
    yield from _passed(plan, result, (dec.take(final=True),))
    result.duration_s = clock.now() - start
