"""``-b auto`` and ``scan --all-bitrates`` (DESIGN §4): which bitrate(s) the nodes use.

Listening comes first, at every rate, in the adapter's listen-only mode (a controller
opened normally at the wrong rate sends error flags into a live bus): valid frames there
(heartbeats, boot-ups, EMCY) say nodes run at that rate; error frames say the bus carries
traffic at another rate. Then, only at rates whose listening found no error frames, paced
probes (SDO uploads of 0x1000 to 1-127) at the rates a TK actuator can run (250k, 500k,
1M); at the other rates of the table one probe of node 1, left at once at an error frame
(the nodes answer a wrong rate with error flags). Every rate where nodes were heard or
answered is reported. Error frames while probing a TK rate do not end the sweep: on a bus
with nodes at two rates each rate's probes meet the other rate's error flags.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.device.model import format_bitrate
from tkcli.device.nodes import format_nodes
from tkcli.errors import NoResponse, UsageError
from tkcli.link import Link, frames
from tkcli.ops import job

# the TK firmware's rates first, then the rest of the CiA 301 table
TK_RATES = (1_000_000, 500_000, 250_000)
RATES = (*TK_RATES, 800_000, 125_000, 50_000, 20_000, 10_000)
LISTEN_S = 0.2  # s per rate: several heartbeats of a usual 50-100 ms period
FIRST_PROBE_WAIT = 0.02  # s: a wrong rate shows error flags within a few frame times
ALL_IDS = tuple(range(1, 128))


@dataclass(frozen=True)
class AutoPlan:
    rates: tuple[int, ...]
    listen_s: float
    steps: tuple[job.Step, ...]


def plan(rates: Sequence[int] = RATES, listen_s: float = LISTEN_S) -> AutoPlan:
    names = ", ".join(format_bitrate(r) for r in rates)
    steps = (
        job.Step(None, job.LISTEN, f"listen-only at {names}: {listen_s:g} s each (heartbeat, "
                                   "boot-up, EMCY; error frames mean another rate)"),
        job.Step(None, job.READ, "at each rate whose listening found no error frames: paced "
                                 "probes of 0x1000 to 1-127 (250k, 500k, 1M), one probe of "
                                 "node 1 (the other rates)",
                 tuple(frames.sdo_upload(n, 0x1000, 0) for n in ALL_IDS)),
    )
    return AutoPlan(tuple(rates), listen_s, steps)


@dataclass
class RateReport:
    bitrate: int
    listened_s: float = 0.0
    frames: int = 0  # valid frames heard while listening
    error_frames: int = 0  # error frames heard while listening
    heard: list[int] = field(default_factory=list)  # node IDs heard while listening
    probed: bool = False
    probe_error_frames: int = 0
    answered: list[int] = field(default_factory=list)

    @property
    def nodes(self) -> list[int]:
        return sorted(set(self.heard) | set(self.answered))

    def as_dict(self) -> dict[str, object]:
        return {"bitrate": self.bitrate, "listened_s": round(self.listened_s, 4),
                "frames": self.frames, "error_frames": self.error_frames,
                "heard": self.heard, "probed": self.probed,
                "probe_error_frames": self.probe_error_frames, "answered": self.answered}


@dataclass
class AutoResult:
    plan: AutoPlan
    rates: list[RateReport]

    @property
    def found(self) -> list[int]:
        """Every rate where nodes were heard or answered."""
        return [r.bitrate for r in self.rates if r.nodes]

    def text(self) -> str:
        found = self.found
        if not found:
            return "-b auto: no node heard or answered at " + ", ".join(
                format_bitrate(r.bitrate) for r in self.rates)
        return "-b auto: " + "; ".join(
            f"nodes {format_nodes(r.nodes)} at {format_bitrate(r.bitrate)}bit/s"
            for r in self.rates if r.nodes)

    def as_dict(self) -> dict[str, object]:
        return {"found": self.found, "rates": [r.as_dict() for r in self.rates]}

    def failure(self) -> NoResponse | None:
        if self.found:
            return None
        return NoResponse(self.text(), hint="check power, wiring and termination; a bus "
                                            "with nodes of several vendors may use a rate "
                                            "outside the CiA table")

    def one_rate(self) -> int:
        """The one rate nodes use, else the reason (none: exit 4; several: exit 2)."""
        found = self.found
        failure = self.failure()
        if failure is not None:
            raise failure
        if len(found) > 1:
            raise UsageError(f"{self.text()}: nodes use more than one bitrate",
                             hint="give the rate with -b; `tkcli scan --all-bitrates` lists "
                                  "every rate's nodes")
        return found[0]


def _node_of(cob: int) -> int | None:
    for base in (frames.HEARTBEAT, frames.EMCY, frames.SDO_TX):
        if base < cob <= base + 127:
            return cob - base
    return None


def run(link: Link, plan: AutoPlan, ctx: job.JobContext) -> AutoResult:
    """Listen at every rate, then probe where listening was clean; the link is left
    open (listen-only) at the last rate tried."""
    reports = [RateReport(r) for r in plan.rates]
    clock = link.clock
    for rep in reports:
        ctx.tell("progress", f"listening at {format_bitrate(rep.bitrate)}bit/s ...")
        link.reopen(rep.bitrate, listen_only=True)
        errors = link.error_frames
        start = clock.now()
        with link.capture() as cap:
            # an error frame ends the window at once; valid traffic after a short look
            while True:
                elapsed = clock.now() - start
                if link.error_frames > errors or elapsed >= plan.listen_s:
                    break
                if cap.snapshot() and elapsed >= plan.listen_s / 4:
                    break
                cap.since(len(cap.snapshot()), min(0.01, plan.listen_s - elapsed))
            got = cap.snapshot()
        rep.listened_s = clock.now() - start
        rep.error_frames = link.error_frames - errors
        rep.frames = len(got)
        rep.heard = sorted({n for f in got if (n := _node_of(f.cob_id)) is not None})
        if ctx.stop is not None and ctx.stop.is_set():
            break
    for rep in reports:
        if rep.error_frames:
            continue  # traffic at another rate: transmitting here would disturb it
        _probe(link, rep, ctx)
        if ctx.stop is not None and ctx.stop.is_set():
            break
    return AutoResult(plan, reports)


def _probe(link: Link, rep: RateReport, ctx: job.JobContext) -> None:
    ctx.tell("progress", f"probing at {format_bitrate(rep.bitrate)}bit/s ...")
    link.reopen(rep.bitrate)
    rep.probed = True
    errors = link.error_frames
    clock = link.clock
    # one probe first: at a wrong rate the nodes' error flags come back within a few
    # frame times (a busy machine only delays them: the wait ends when the sim is quiet)
    with link.capture(lambda cob, data: cob == frames.SDO_TX + 1) as cap:
        link.send(frames.sdo_upload(1, 0x1000, 0))
        deadline = clock.now() + FIRST_PROBE_WAIT
        while link.error_frames == errors and not cap.snapshot():
            if clock.now() >= deadline and link.quiet():
                break
            cap.since(0, 0.002)
        first = bool(cap.snapshot())
    rep.probe_error_frames = link.error_frames - errors
    if rep.bitrate not in TK_RATES:
        rep.answered = [1] if first else []
        return
    answers = link.probe(ALL_IDS)
    rep.probe_error_frames = link.error_frames - errors
    rep.answered = sorted(set(answers) | ({1} if first else set()))
