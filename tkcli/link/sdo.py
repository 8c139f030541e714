"""The one SDO client of tkcli: expedited and segmented transfers, pipelined across nodes.

A job hands the engine one *program* per node: a generator that yields SDO requests
(:class:`Upload`, :class:`Download`; :class:`Pause` between polls) and is sent each
outcome (the uploaded bytes, ``None`` for a confirmed download, or the
:class:`~tkcli.errors.TkError` that ended the transfer).
Each node has at most one transaction in flight (CiA 301 allows one per SDO channel), but
every node's program runs at the same time, so N nodes cost about as long as one.

Ctrl-C (or the job's stop event) is a request to stop at a safe point: the transaction in
flight finishes, then each program gets :class:`~tkcli.errors.Interrupted` thrown in where
it asks for its next request, unless that request is marked ``critical`` (the read-back of
a write just sent, the final controlword of a fault reset), which still goes out.

Every answer is checked: a short frame, an unknown command specifier, a wrong toggle bit,
a segmented upload longer than announced are "invalid answer" (exit 5), never a crash.
"""

from __future__ import annotations

import contextlib
import signal
import struct
import threading
from collections.abc import Callable, Generator, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

from tkcli.clock import Clock
from tkcli.errors import Interrupted, TkError
from tkcli.link import frames, sdo_errors
from tkcli.link.frames import CanFrame

MAX_UPLOAD = 65536  # bytes; a device that announces or sends more is not believed
POLL_CAP = 0.05  # s: the longest the engine sleeps without looking at the clock
BUSY_GRACE = 0.002  # s a timed-out transfer must see the machine quiet (a frame's flight)


@dataclass(frozen=True)
class Upload:
    index: int
    subindex: int = 0
    critical: bool = False
    label: str = ""  # a name for messages: "kp (0x2010)"


@dataclass(frozen=True)
class Download:
    index: int
    subindex: int
    data: bytes
    critical: bool = False
    label: str = ""


@dataclass(frozen=True)
class Pause:
    """Not a transfer: let ``seconds`` pass before the program's next request (polls)."""

    seconds: float
    critical: bool = False
    index: int = 0
    subindex: int = 0
    label: str = ""


SdoRequest = Upload | Download | Pause
SdoOutcome = bytes | TkError | None
R = TypeVar("R")
Program = Generator[SdoRequest, SdoOutcome, R]


class Wire(Protocol):
    """What the engine needs of a link."""

    @property
    def clock(self) -> Clock: ...

    def describe(self) -> str: ...

    def quiet(self) -> bool: ...

    def send(self, frame: CanFrame) -> None: ...

    def capture(self, accept: Callable[[int, bytes], bool] | None = None) \
            -> contextlib.AbstractContextManager[Any]: ...

    def node_lock(self, node_id: int) -> threading.Lock: ...


@dataclass
class Run(Generic[R]):
    """What the programs returned (or raised), per node."""

    results: dict[int, R | TkError]
    interrupted: bool = False
    stale: dict[int, int] = field(default_factory=dict)  # late answers: a second device?


@dataclass
class _Transfer:
    request: SdoRequest
    deadline: float
    phase: str = "initiate"  # initiate, upload, download, pause
    toggle: int = 0
    buffer: bytearray = field(default_factory=bytearray)
    size: int | None = None
    chunks: list[bytes] = field(default_factory=list)
    quiet_since: float | None = None  # past its deadline, this machine quiet since then

    @property
    def action(self) -> str:
        kind = "read" if isinstance(self.request, Upload) else "write"
        if self.request.label:
            return f"{kind} of {self.request.label}"
        return sdo_errors.what(kind, self.request.index, self.request.subindex)


class _Node:
    def __init__(self, node_id: int, program: Program[Any]) -> None:
        self.node_id = node_id
        self.program = program
        self.transfer: _Transfer | None = None
        self.done = False
        self.last: tuple[int, int] | None = None  # (index, sub) of the last finished request


class Engine:
    """Drives the programs of one :meth:`run` call; one engine per call."""

    def __init__(self, wire: Wire, timeout: float, stop: threading.Event | None) -> None:
        self.wire = wire
        self.clock = wire.clock
        self.timeout = timeout
        self.stop = stop
        self.interrupted = False
        self.nodes: dict[int, _Node] = {}
        self.results: dict[int, Any] = {}
        self.stale: dict[int, int] = {}

    # -- the loop --------------------------------------------------------------------------

    def run(self, programs: Mapping[int, Program[R]], linger: float = 0.0) -> Run[R]:
        self.nodes = {n: _Node(n, p) for n, p in programs.items()}
        locks = [self.wire.node_lock(n) for n in sorted(self.nodes)]
        for lock in locks:
            lock.acquire()
        try:
            wanted = {frames.SDO_TX + n for n in self.nodes}
            with _sigint_as_flag(self), \
                    self.wire.capture(lambda cob, data: cob in wanted) as cap:
                for node in self.nodes.values():
                    self._advance(node, None, first=True)
                seen = 0
                while any(not n.done for n in self.nodes.values()):
                    now = self.clock.now()
                    deadlines = [n.transfer.deadline for n in self.nodes.values()
                                 if n.transfer is not None and n.transfer.phase != "pause"]
                    pauses = [n.transfer.deadline for n in self.nodes.values()
                              if n.transfer is not None and n.transfer.phase == "pause"]
                    # at least 1 ms: a deadline that passed while the sim is still busy must
                    # not turn this loop into a spin that keeps the sim from running; a
                    # pause ends on time (it passes once: no spin), so paced polls keep
                    # their schedule
                    wait = POLL_CAP
                    if deadlines:
                        wait = min(wait, max(0.001, min(deadlines) - now))
                    if pauses:
                        wait = min(wait, max(0.0, min(pauses) - now))
                    fresh = cap.since(seen, wait)
                    seen += len(fresh)
                    for f in fresh:
                        node = self.nodes[f.cob_id - frames.SDO_TX]
                        self._answer(node, f.data)
                    now = self.clock.now()
                    quiet: bool | None = None  # asked once per round, only when needed
                    for node in self.nodes.values():
                        t = node.transfer
                        if t is not None and now >= t.deadline and t.phase == "pause":
                            self._advance(node, None)
                        elif t is not None and now > t.deadline:
                            if quiet is None:
                                quiet = self.wire.quiet()
                            # quiet for a moment first: an answer this machine held up
                            # (until just now) may be on its way, a frame on the wire
                            if not quiet:
                                t.quiet_since = None
                            elif t.quiet_since is None:
                                t.quiet_since = now
                            elif now - t.quiet_since >= BUSY_GRACE:
                                self._timed_out(node, t)
                if linger > 0:
                    self._linger(cap, seen, linger)
        finally:
            for lock in locks:
                lock.release()
        return Run(self.results, self.interrupted, self.stale)

    def _linger(self, cap: Any, seen: int, window: float) -> None:
        """Listen ``window`` longer: a second answer to a node's last request (a second
        device on its ID, another SDO client) is counted in ``stale`` like the others."""
        deadline = self.clock.now() + window
        while True:
            left = deadline - self.clock.now()
            if left <= 0 and self.wire.quiet():
                return
            fresh = cap.since(seen, max(0.001, min(left, POLL_CAP)))
            seen += len(fresh)
            for f in fresh:
                self._late(self.nodes[f.cob_id - frames.SDO_TX], f.data)

    def _stopping(self) -> bool:
        if self.stop is not None and self.stop.is_set():
            self.interrupted = True
        return self.interrupted

    def _advance(self, node: _Node, outcome: SdoOutcome, first: bool = False) -> None:
        """Give the program its outcome and start the request it asks for next."""
        node.transfer = None
        gen = node.program
        try:
            request = next(gen) if first else gen.send(outcome)
            while self._stopping() and not request.critical:
                request = gen.throw(Interrupted("interrupted", node=node.node_id))
        except StopIteration as stop:
            node.done = True
            self.results[node.node_id] = stop.value
            return
        except TkError as exc:
            node.done = True
            self.results[node.node_id] = exc
            return
        self._start(node, request)

    def _finish(self, node: _Node, outcome: SdoOutcome) -> None:
        t = node.transfer
        if t is not None:
            node.last = (t.request.index, t.request.subindex)
        self._advance(node, outcome)

    def _send(self, node: _Node, frame: CanFrame) -> bool:
        try:
            self.wire.send(frame)
            return True
        except TkError as exc:
            self._finish(node, exc)
            return False

    def _start(self, node: _Node, request: SdoRequest) -> None:
        n = node.node_id
        if isinstance(request, Pause):
            node.transfer = _Transfer(request, self.clock.now() + max(0.0, request.seconds),
                                      phase="pause")
            return
        t = _Transfer(request, self.clock.now() + self.timeout)
        node.transfer = t
        if isinstance(request, Upload):
            self._send(node, frames.sdo_upload(n, request.index, request.subindex))
            return
        first, *rest = frames.sdo_download(n, request.index, request.subindex, request.data)
        if rest:
            data = request.data
            t.chunks = [data[i:i + 7] for i in range(0, len(data), 7)]
        self._send(node, first)

    # -- answers ---------------------------------------------------------------------------

    def _answer(self, node: _Node, data: bytes) -> None:
        t = node.transfer
        if t is None or t.phase == "pause":
            self._late(node, data)
            return
        if len(data) != 8:
            self._invalid(node, t, f"a {len(data)}-byte frame (SDO frames have 8)")
            return
        cmd = data[0]
        req = t.request
        if t.phase == "initiate":
            index, sub = struct.unpack_from("<HB", data, 1)
            if (index, sub) != (req.index, req.subindex):
                if node.last == (index, sub):
                    self.stale[node.node_id] = self.stale.get(node.node_id, 0) + 1
                return  # a late answer to an earlier request, or another client's
        if cmd == frames.ABORT:
            code = struct.unpack_from("<I", data, 4)[0]
            self._finish(node, sdo_errors.refused(node.node_id, t.action, code))
            return
        if isinstance(req, Upload):
            self._upload_answer(node, t, cmd, data)
        elif isinstance(req, Download):
            self._download_answer(node, t, cmd)

    def _upload_answer(self, node: _Node, t: _Transfer, cmd: int, data: bytes) -> None:
        n = node.node_id
        if t.phase == "initiate":
            if cmd & 0xE0 != 0x40:
                self._invalid(node, t, f"command 0x{cmd:02X} to an upload request", abort=True)
                return
            if cmd & 0x02:  # expedited
                size = 4 - ((cmd >> 2) & 0x3) if cmd & 0x01 else 4
                self._finish(node, bytes(data[4:4 + size]))
                return
            if cmd & 0x01:
                t.size = struct.unpack_from("<I", data, 4)[0]
                if t.size > MAX_UPLOAD:
                    self._invalid(node, t, f"announces {t.size} bytes", abort=True)
                    return
            t.phase = "upload"
            t.deadline = self.clock.now() + self.timeout
            self._send(node, frames.sdo_upload_segment(n, t.toggle))
            return
        if cmd & 0xE0 != 0x00:
            self._invalid(node, t, f"command 0x{cmd:02X} to a segment request", abort=True)
            return
        if cmd & 0x10 != t.toggle:
            self._invalid(node, t, "toggle bit not alternated", abort=True,
                          code=0x05030000)
            return
        unused = (cmd >> 1) & 0x7
        t.buffer += data[1:8 - unused]
        if len(t.buffer) > (t.size if t.size is not None else MAX_UPLOAD):
            self._invalid(node, t, f"sent more than the {t.size} bytes it announced",
                          abort=True)
            return
        if cmd & 0x01:
            if t.size is not None and len(t.buffer) != t.size:
                self._invalid(node, t, f"sent {len(t.buffer)} of the {t.size} bytes it "
                                       "announced")
                return
            self._finish(node, bytes(t.buffer))
            return
        t.toggle ^= 0x10
        t.deadline = self.clock.now() + self.timeout
        self._send(node, frames.sdo_upload_segment(n, t.toggle))

    def _download_answer(self, node: _Node, t: _Transfer, cmd: int) -> None:
        if t.phase == "initiate":
            if cmd & 0xE0 != 0x60:
                self._invalid(node, t, f"command 0x{cmd:02X} to a download request",
                              abort=True)
                return
            if not t.chunks:
                self._finish(node, None)
                return
            t.phase = "download"
        elif cmd & 0xEF != 0x20 or cmd & 0x10 != t.toggle:
            self._invalid(node, t, f"command 0x{cmd:02X} to a download segment", abort=True,
                          code=0x05030000 if cmd & 0xEF == 0x20 else 0x05040001)
            return
        else:
            t.toggle ^= 0x10
            t.chunks.pop(0)
            if not t.chunks:
                self._finish(node, None)
                return
        chunk = t.chunks[0]
        t.deadline = self.clock.now() + self.timeout
        self._send(node, frames.sdo_download_segment(node.node_id, chunk, t.toggle,
                                                     len(t.chunks) == 1))

    def _late(self, node: _Node, data: bytes) -> None:
        if len(data) == 8 and node.last == struct.unpack_from("<HB", data, 1):
            self.stale[node.node_id] = self.stale.get(node.node_id, 0) + 1

    def _invalid(self, node: _Node, t: _Transfer, detail: str, *, abort: bool = False,
                 code: int = 0x05040001) -> None:
        if abort:
            self._abort(node, t, code)
        self._finish(node, sdo_errors.invalid(node.node_id, t.action, detail))

    def _abort(self, node: _Node, t: _Transfer, code: int) -> None:
        with contextlib.suppress(TkError):
            self.wire.send(frames.sdo_abort(node.node_id, t.request.index,
                                            t.request.subindex, code))

    def _timed_out(self, node: _Node, t: _Transfer) -> None:
        # tell the server the transfer is over, as canopen's client does
        self._abort(node, t, 0x05040000)
        self._finish(node, sdo_errors.no_response(node.node_id, t.action, self.timeout,
                                                  self.wire.describe()))


@contextlib.contextmanager
def _sigint_as_flag(engine: Engine) -> Iterator[None]:
    """Ctrl-C sets the engine's flag instead of raising in the middle of a transfer."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        engine.interrupted = True
        if engine.stop is not None:  # the rest of the job stops too
            engine.stop.set()

    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main interpreter
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run(wire: Wire, programs: Mapping[int, Program[R]], timeout: float,
        stop: threading.Event | None = None, linger: float = 0.0) -> Run[R]:
    """Run one program per node, all nodes at once; see the module docstring. With
    ``linger`` the engine listens that much longer for second answers (``Run.stale``)."""
    return Engine(wire, timeout, stop).run(programs, linger)


# -- the programs every caller needs --------------------------------------------------------


def read_program(requests: list[Upload], *, stop_when_silent: bool = True) \
        -> Program[list[bytes | TkError]]:
    """Upload each object in turn; after a node stays silent, the rest are not asked."""
    from tkcli.errors import NoResponse

    out: list[bytes | TkError] = []
    silent: TkError | None = None
    for req in requests:
        if silent is not None:
            out.append(silent)
            continue
        got = yield req
        if isinstance(got, TkError):
            out.append(got)
            if stop_when_silent and isinstance(got, NoResponse):
                silent = got
        else:
            assert isinstance(got, bytes)
            out.append(got)
    return out
