"""Link: one python-can bus, the one SDO engine on it, NMT and passive listening.

This is the only place of the tool that opens a bus. Every library exception (python-can,
python-can-remote's ``OSError``\\ s and ``WebsocketClosed``) is mapped here onto the
project's exception tree, so nothing above this layer sees them.
"""

from __future__ import annotations

import contextlib
import errno
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, NamedTuple, TypeVar

from tkcli.clock import MONOTONIC, Clock
from tkcli.device import codec
from tkcli.device.canbits import frame_bits
from tkcli.device.model import SERVED_SIM_CHANNEL, DeviceModel, ObjectRef, Param, Value
from tkcli.errors import BusError, Interrupted, TkError, UsageError
from tkcli.link import frames, sdo, sdo_errors
from tkcli.link.config import BusConfig
from tkcli.link.frames import CanFrame

# bits of one 8-byte standard frame with worst-case stuffing, for pacing and wait sizing
FRAME_BITS = 135
DUPLICATE_WINDOW = 0.02  # s: see Link.duplicate_window
DUPLICATE_WINDOW_MAX = 0.05
SIM_SCAN_BASE = 0.02  # the sim's scan window without latency (tkcli.bus.open_link)
R = TypeVar("R")
Opener = Callable[[int | None, bool], Any]  # (bitrate, listen_only) -> a python-can bus


class Frame(NamedTuple):
    cob_id: int
    data: bytes
    timestamp: float
    # only observers see these kinds (captures get data frames only)
    remote: bool = False  # an RTR frame (node guarding)
    error: bool = False  # an error frame: cob_id 0, no data
    extended: bool = False  # a 29-bit identifier


class Capture:
    """Frames seen on the bus while it is active; thread-safe."""

    def __init__(self, clock: Clock, accept: Callable[[int, bytes], bool] | None = None) \
            -> None:
        self._clock = clock
        self._accept = accept
        self.frames: list[Frame] = []
        self._cond = threading.Condition()

    def feed(self, cob_id: int, data: bytes, timestamp: float) -> None:
        if self._accept is not None and not self._accept(cob_id, data):
            return
        with self._cond:
            self.frames.append(Frame(cob_id, bytes(data), timestamp))
            self._cond.notify_all()

    def wait_for(self, pred: Callable[[Frame], bool], timeout: float) -> Frame | None:
        deadline = self._clock.now() + timeout
        seen = 0
        with self._cond:
            while True:
                for f in self.frames[seen:]:
                    if pred(f):
                        return f
                seen = len(self.frames)
                left = deadline - self._clock.now()
                if left <= 0:
                    return None
                self._clock.wait(self._cond, left)

    def snapshot(self) -> list[Frame]:
        with self._cond:
            return list(self.frames)

    def since(self, seen: int, timeout: float = 0.0) -> list[Frame]:
        """Frames after the first ``seen``; waits up to ``timeout`` for one to arrive."""
        with self._cond:
            if len(self.frames) <= seen and timeout > 0:
                self._clock.wait(self._cond, timeout)
            return self.frames[seen:]


Observer = Callable[[str, Frame], None]  # ("rx" | "tx", frame)


class Link:
    """An open connection to the bus, for SDO, NMT and passive listening."""

    def __init__(self, config: BusConfig, model: DeviceModel, clock: Clock = MONOTONIC) \
            -> None:
        self.config = config
        self.model = model
        self.clock = clock
        self._bus: Any = None
        self._rx: threading.Thread | None = None
        self._running = False
        self._locks: dict[int, threading.Lock] = {}
        self._locks_guard = threading.Lock()
        self._captures: list[Capture] = []
        self._captures_lock = threading.Lock()
        self._send_lock = threading.Lock()
        self.observers: list[Observer] = []
        self.failure: BaseException | None = None  # the receive side died with this
        # the in-process sim: True while it holds frames it has not answered yet
        self.peer_busy: Callable[[], bool] | None = None
        self.frames_sent = 0
        self.sending_refused = False  # a live trace runs: any send is a bug, never a frame
        self.error_frames = 0
        self.served_sim = False
        # the caller's Ctrl-C (the CLI's): an engine run given no stop event of its own
        # stops at a safe point when this is set, planning reads included
        self.stop: threading.Event | None = None
        # opens the bus instead of can.Bus (the sim's medium: tkcli.bus hands it over)
        self.opener: Opener | None = None
        self.listen_only = False
        self.meter = Meter(clock)

    # -- lifetime ------------------------------------------------------------------------

    @property
    def simulated(self) -> bool:
        """In-process sim, or the actuators of a `tkcli sim serve` reached over remote."""
        return self.config.simulated or self.served_sim

    @property
    def bitrate(self) -> int | None:
        return self.config.bitrate

    @property
    def timeout(self) -> float:
        return self.config.timeout

    def describe(self) -> str:
        text = self.config.describe()
        return text + " (tkcli sim serve: simulated actuators)" if self.served_sim else text

    def open(self) -> None:
        import can

        from tkcli.device.model import sim_channel

        cfg = self.config
        kwargs: dict[str, Any] = dict(cfg.extra)
        if self.listen_only:
            kwargs.update(listen_only_kwargs(cfg.interface, self.opener is not None))
        if self.opener is not None:
            self._start(self.opener(cfg.bitrate, self.listen_only))
            return
        if cfg.simulated:
            assert cfg.bitrate is not None
            kwargs.update(interface="virtual",
                          channel=sim_channel(cfg.channel or "tkcli", cfg.bitrate))
        else:
            if cfg.interface is None:
                raise BusError("no CAN interface was given",
                               hint="give -i/--interface (e.g. -i socketcan -c can0), set "
                                    "TKCLI_INTERFACE or python-can's CAN_INTERFACE / "
                                    "~/.canrc, or try the virtual actuators with -i sim")
            kwargs["interface"] = cfg.interface
            if cfg.channel is not None:
                kwargs["channel"] = cfg.channel
            if cfg.bitrate is not None:
                kwargs["bitrate"] = cfg.bitrate
        try:
            bus = can.Bus(**kwargs)
        except Exception as exc:  # python-can and its plugins raise many types on open
            hint = ("is `tkcli sim serve` running at that URL?" if cfg.interface == "remote"
                    else "check the adapter, its driver and -i/-c; "
                         "or use -i sim for the virtual actuators")
            raise BusError(f"cannot open CAN interface {self.describe()}: {exc}",
                           hint=hint) from None
        if cfg.interface == "remote":
            # the server names its channel after itself: say that these are simulated
            self.served_sim = SERVED_SIM_CHANNEL in str(getattr(bus, "channel_info", ""))
        self._start(bus)

    def _start(self, bus: Any) -> None:
        self._bus = bus
        self.failure = None
        self._running = True
        self._rx = threading.Thread(target=self._receive, args=(bus,), daemon=True,
                                    name="tkcli-link-rx")
        self._rx.start()

    def close(self) -> None:
        bus, self._bus = self._bus, None
        self._running = False
        rx, self._rx = self._rx, None
        if rx is not None and rx is not threading.current_thread():
            rx.join(0.5)
        if bus is None:
            return
        with contextlib.suppress(Exception):
            bus.shutdown()
        if getattr(bus, "_is_shutdown", True) is False:
            # python-can-remote's shutdown raises on a dead socket before it marks the bus
            # closed; python-can would then retry at exit and print a traceback
            bus._is_shutdown = True

    def reopen(self, bitrate: int, listen_only: bool = False) -> None:
        """Close and open again at another bitrate (most adapters cannot change it live);
        ``listen_only``: the adapter's silent mode (see :func:`listen_only_kwargs`)."""
        self.close()
        self.config = self.config.with_bitrate(bitrate)
        self.listen_only = listen_only
        self.open()

    def __enter__(self) -> Link:
        if self._bus is None:
            self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- frames --------------------------------------------------------------------------

    def _receive(self, bus: Any) -> None:
        queue = getattr(bus, "queue", None)  # python-can's virtual bus: see quiet()
        while self._running:
            try:
                msg = bus.recv(0.01)
            except Exception as exc:  # the adapter or the sim server went away
                if self._running:
                    self.failure = exc
                    self._wake_all()
                return
            if msg is None:
                continue
            try:
                self._deliver(msg)
            finally:
                if queue is not None:
                    with contextlib.suppress(ValueError):
                        queue.task_done()

    def _deliver(self, msg: Any) -> None:
        if msg.is_error_frame:
            self.error_frames += 1
            self._observe("rx", Frame(0, b"", msg.timestamp, error=True))
            return
        frame = Frame(msg.arbitration_id, bytes(msg.data), msg.timestamp,
                      remote=bool(msg.is_remote_frame), extended=bool(msg.is_extended_id))
        self._observe("rx", frame)
        if msg.is_remote_frame:
            return
        if frames.SDO_TX < frame.cob_id < frames.SDO_TX + 0x80:
            self.meter.count(frame.cob_id, frame.data)
        with self._captures_lock:
            caps = list(self._captures)
        for c in caps:
            c.feed(frame.cob_id, frame.data, frame.timestamp)

    def quiet(self) -> bool:
        """Nothing received is still unhandled, here or in the in-process sim.

        A timeout counts only then: on a busy machine the sim's thread (or ours) may not
        have run yet, which says nothing about the device. For a real adapter the frames
        are in the OS's hands and this is always True."""
        if self.peer_busy is not None and self.peer_busy():
            return False
        queue = getattr(self._bus, "queue", None)
        return queue is None or queue.unfinished_tasks == 0

    def check(self) -> None:
        """Raise the bus error if the receive side died (adapter gone, server closed)."""
        if self.failure is not None:
            raise self._gone()

    def _wake_all(self) -> None:
        with self._captures_lock:
            caps = list(self._captures)
        for c in caps:
            c.feed(-1, b"", 0.0)  # a wake-up that no filter accepts as a frame

    def _gone(self) -> BusError:
        exc = self.failure
        name = type(exc).__name__ if exc is not None else ""
        if name == "WebsocketClosed" or self.config.interface == "remote":
            return BusError(f"the connection to {self.describe()} was lost: {exc}",
                            hint="is `tkcli sim serve` still running?")
        return BusError(f"the bus {self.describe()} failed: {exc}",
                        hint="check the adapter and the bus (bus-off? unplugged?)")

    def send(self, frame: CanFrame) -> None:
        if self._bus is None:
            raise BusError("the bus is not open")
        if self.sending_refused:
            raise BusError(f"this link listens only; it does not send ({frame.text})")
        if self.failure is not None:
            raise self._gone()
        import can

        msg = can.Message(arbitration_id=frame.cob_id, data=frame.data, is_extended_id=False)
        with self._send_lock:
            # observed before it goes out, so an observer (--record) has the request before
            # the answer can arrive
            if self.observers:
                self._observe("tx", Frame(frame.cob_id, frame.data, time.time()))
            self._send_paced(msg)
        self.frames_sent += 1
        self.meter.count(frame.cob_id, frame.data)

    def _observe(self, direction: str, frame: Frame) -> None:
        for obs in list(self.observers):
            obs(direction, frame)

    def _send_paced(self, msg: Any) -> None:
        """Send; a full transmit queue (SocketCAN's ENOBUFS, python-can's "buffer full") is
        waited out a few frame times at a time, up to the SDO timeout plus a second (a
        queue that never drains is a bus nobody acknowledges: exit 3)."""
        deadline: float | None = None
        while True:
            try:
                self._bus.send(msg)
                return
            except Exception as exc:
                if type(exc).__name__ == "WebsocketClosed" or \
                        self.config.interface == "remote":
                    self.failure = exc
                    raise self._gone() from None
                if not _queue_full(exc):
                    raise BusError(f"cannot send on {self.describe()}: {exc}",
                                   hint="check the adapter and the bus (bus-off?)") from None
                now = time.monotonic()
                if deadline is None:
                    deadline = now + self.config.timeout + 1.0
                elif now > deadline:
                    raise BusError(
                        f"cannot send on {self.describe()}: the transmit queue stays full "
                        f"({exc})", hint="is any other node on the bus at this bitrate to "
                        "acknowledge frames? check wiring, termination and -b") from None
                time.sleep(4 * FRAME_BITS / (self.config.bitrate or 125_000))

    @contextlib.contextmanager
    def capture(self, accept: Callable[[int, bytes], bool] | None = None) -> Iterator[Capture]:
        """Listen passively; frames received while the block runs are in the capture."""
        cap = Capture(self.clock, accept)
        with self._captures_lock:
            self._captures.append(cap)
        try:
            yield cap
        finally:
            with self._captures_lock:
                self._captures.remove(cap)

    def node_lock(self, node_id: int) -> threading.Lock:
        with self._locks_guard:
            lock = self._locks.get(node_id)
            if lock is None:
                lock = self._locks[node_id] = threading.Lock()
            return lock

    # -- SDO -----------------------------------------------------------------------------

    def run(self, programs: Mapping[int, sdo.Program[R]],
            stop: threading.Event | None = None, timeout: float | None = None, *,
            linger: bool = False) -> sdo.Run[R]:
        """One SDO program per node, all nodes at once (see :mod:`tkcli.link.sdo`);
        ``timeout`` replaces the SDO timeout for this run (a cyclic job's deadline); with
        ``linger``, listening :meth:`duplicate_window` longer for second answers."""
        result = sdo.run(self, programs, self.config.timeout if timeout is None else timeout,
                         stop if stop is not None else self.stop,
                         self.duplicate_window() if linger else 0.0)
        if self.failure is not None:
            raise self._gone()
        return result

    def _one(self, node_id: int, request: sdo.SdoRequest) -> bytes | None:
        def program() -> sdo.Program[bytes | TkError | None]:
            got = yield request
            return got

        run = self.run({node_id: program()})
        got = run.results[node_id]
        if isinstance(got, TkError):
            raise got
        if run.interrupted:
            raise Interrupted("interrupted", node=node_id)
        return got

    def upload(self, node_id: int, index: int, subindex: int = 0) -> bytes:
        got = self._one(node_id, sdo.Upload(index, subindex))
        assert isinstance(got, bytes)
        return got

    def download(self, node_id: int, index: int, subindex: int, data: bytes) -> None:
        self._one(node_id, sdo.Download(index, subindex, bytes(data)))

    def read(self, node_id: int, ref: Param | ObjectRef) -> Value:
        value = decode(node_id, ref, self.upload(node_id, ref.index, ref.subindex))
        if isinstance(value, TkError):
            raise value
        return value

    def write(self, node_id: int, ref: Param | ObjectRef, value: Value) -> None:
        if not ref.access or ref.access in ("ro", "const"):
            raise UsageError(f"{ref.name} is read-only")
        self.download(node_id, ref.index, ref.subindex, codec.encode(ref.dtype, value))

    def read_many(self, nodes: Sequence[int], refs: Sequence[Param | ObjectRef]) \
            -> dict[int, list[Value | TkError]]:
        """Read ``refs`` from every node in ``nodes``, all nodes at once; failures per value.

        Ctrl-C during the reads raises :class:`Interrupted` (nothing was changed)."""
        requests = [sdo.Upload(r.index, r.subindex) for r in refs]
        run = self.run({n: sdo.read_program(requests) for n in nodes})
        if run.interrupted:
            raise Interrupted("interrupted while reading; nothing was changed")
        out: dict[int, list[Value | TkError]] = {}
        for n in nodes:
            raw = run.results[n]
            if isinstance(raw, TkError):
                out[n] = [raw] * len(refs)
                continue
            out[n] = [r if isinstance(r, TkError) else decode(n, ref, r)
                      for r, ref in zip(raw, refs)]
        return out

    # -- NMT -----------------------------------------------------------------------------

    def nmt(self, node_id: int, command: str) -> None:
        """Send an NMT command to one node (0 = all). No confirmation exists in CANopen."""
        self.send(frames.nmt(command, node_id))

    # -- discovery -----------------------------------------------------------------------

    def probe(self, ids: Sequence[int], window: float | None = None) -> dict[int, list[bytes]]:
        """Paced SDO uploads of 0x1000 to ``ids``; every answer per node (2+ = duplicate IDs).

        Answers arrive in the capture while the probes go out; the wait after the last
        probe comes from the bitrate on a real bus and from the bench on the sim.
        """
        return self.collect(ids, 0x1000, 0, window=window, paced=True)

    def collect(self, ids: Sequence[int], index: int, subindex: int, *,
                window: float | None = None, paced: bool = False,
                until_all: bool = False) -> dict[int, list[bytes]]:
        """One upload request of (index, sub) to every node; every answer to it per node.

        Two answers on one ID are two devices sharing it. The wait is ``window`` after the
        last request, or with ``until_all`` until every node answered (at most the SDO
        timeout) plus ``window`` for a second device's answer."""
        wanted = set(ids)
        key = bytes([index & 0xFF, index >> 8, subindex])

        def reply(cob: int, data: bytes) -> bool:
            # a frame too short to name its object is still this node's answer
            return (cob - frames.SDO_TX) in wanted and (len(data) < 4 or data[1:4] == key)

        rate = self.config.bitrate or 125_000
        frame_time = FRAME_BITS / rate
        burst = 16
        extra = self.scan_window(len(ids)) if window is None else window
        locks = [self.node_lock(n) for n in sorted(wanted)]
        for lock in locks:
            lock.acquire()
        try:
            with self.capture(reply) as cap:
                for i, node_id in enumerate(ids):
                    self.send(frames.sdo_upload(node_id, index, subindex))
                    if paced and self.opener is None and (i + 1) % burst == 0:
                        # keep the adapter's transmit queue from overflowing (notes §4.2);
                        # the sim's medium reports a full queue as SocketCAN does instead
                        self.clock.sleep(burst * frame_time * 1.5)
                if until_all:
                    deadline = self.clock.now() + self.config.timeout
                    while {f.cob_id - frames.SDO_TX for f in cap.snapshot()} < wanted:
                        left = deadline - self.clock.now()
                        if left <= 0 and self.quiet():
                            break
                        cap.since(len(cap.snapshot()), max(0.001, min(left, 0.05)))
                    self.clock.sleep(extra)
                    self.meter.waited(extra)
                    # a second device's answer must not be missed because this machine is
                    # busy: on the in-process sim wait until it handled every request
                    self._until_quiet(self.config.timeout)
                else:
                    self._settle(cap, extra)
                got = cap.snapshot()
        finally:
            for lock in locks:
                lock.release()
        if self.failure is not None:
            raise self._gone()
        answers: dict[int, list[bytes]] = {}
        for f in got:
            answers.setdefault(f.cob_id - frames.SDO_TX, []).append(f.data)
        return answers

    def _until_quiet(self, limit: float) -> None:
        end = self.clock.now() + limit
        while not self.quiet() and self.clock.now() < end:
            self.clock.sleep(0.001)

    def _settle(self, cap: Capture, window: float) -> None:
        """Wait for answers to requests that went to unknown nodes: at least ``window``,
        then on while answers still arrive (a quiet ``window`` ends it); with no answer at
        all, up to the SDO timeout (a slow bus or a busy machine is not an empty bus)."""
        start = self.clock.now()
        limit = start + 2 * self.config.timeout + window
        last, count = start, 0
        while True:
            now = self.clock.now()
            got = len(cap.snapshot())
            if got != count:
                last, count = now, got
            quiet = now - last >= window and now - start >= window and self.quiet()
            waited_enough = count > 0 or now - start >= max(window, self.config.timeout)
            if (quiet and waited_enough) or now >= limit:
                self.meter.waited(window)
                return
            cap.since(got, min(window, 0.02))

    def duplicate_window(self) -> float:
        """How long after an answer a second device's answer to the same request may come.

        Two devices take the same request frame off the bus at once, so their answers are
        a device's processing time apart: 20 ms on a real bus. The in-process sim answers
        in the same pass for every device on an ID (and the engine waits until it has
        handled every frame), so there only its simulated latency counts: 5 ms plus twice
        the longest latency, at most 50 ms."""
        if self.config.scan_window is not None:
            latency_part = self.config.scan_window - SIM_SCAN_BASE
            return min(max(latency_part, 0.0) + 0.005, DUPLICATE_WINDOW_MAX)
        return DUPLICATE_WINDOW

    def scan_window(self, count: int) -> float:
        """How long to wait for probe answers after the last probe went out."""
        if self.config.scan_window is not None:
            return self.config.scan_window
        rate = self.config.bitrate or 125_000
        wire = count * 2 * FRAME_BITS / rate
        return wire + 0.05


class Meter:
    """The bus time of the tool's own exchange (DESIGN §11): the bits of every frame it
    sent and every SDO answer it received, the protocol waits it took (listen windows),
    and the span from its first frame to its last (time paused for a person excluded).
    A job's floor is the wire time of those bits plus those waits."""

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        self.frames = 0
        self.bits = 0
        self.waits_s = 0.0
        self.paused_s = 0.0
        self.first: float | None = None
        self.last: float | None = None

    def _touch(self) -> None:
        now = self._clock.now()
        if self.first is None:
            self.first = now
        self.last = now

    def count(self, cob_id: int, data: bytes) -> None:
        bits = frame_bits(cob_id, bytes(data))
        with self._lock:
            self.frames += 1
            self.bits += bits
            self._touch()

    def waited(self, seconds: float) -> None:
        with self._lock:
            self.waits_s += seconds
            self._touch()

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """Time spent in the block (a confirmation question) is not bus time."""
        start = self._clock.now()
        try:
            yield
        finally:
            with self._lock:
                if self.first is not None:
                    self.paused_s += self._clock.now() - start

    @property
    def elapsed_s(self) -> float:
        with self._lock:
            if self.first is None or self.last is None:
                return 0.0
            return max(0.0, self.last - self.first - self.paused_s)


# python-can's way to open an adapter in its listen-only (silent) mode, per interface
LISTEN_ONLY: dict[str, dict[str, Any]] = {
    "slcan": {"listen_only": True},
    "vector": {"listen_only": True},
    "nixnet": {"listen_only": True},
    "cantact": {"monitor": True},
    "kvaser": {"driver_mode": False},  # canlib's DRIVER_MODE_SILENT
    "pcan": {"state": "passive"},
    "systec": {"state": "passive"},
}


def listen_only_kwargs(interface: str | None, sim: bool = False) -> dict[str, Any]:
    """The open arguments of ``interface``'s listen-only mode; UsageError where python-can
    offers none (DESIGN §4: then tkcli refuses to guess a bitrate)."""
    if sim:
        return {}
    entry = LISTEN_ONLY.get(interface or "")
    if entry is None:
        raise UsageError(
            f"-b auto needs the adapter's listen-only mode, which python-can does not offer "
            f"for interface {interface or '(none given)'!r}",
            hint="give the bitrate with -b (250k, 500k, 1M); listen-only works with "
                 + ", ".join(sorted(LISTEN_ONLY)) + " and -i sim")
    out = dict(entry)
    if out.get("state") == "passive":
        import can

        out["state"] = can.BusState.PASSIVE
    return out


def supports_listen_only(interface: str | None, sim: bool = False) -> bool:
    return sim or (interface or "") in LISTEN_ONLY


def _queue_full(exc: BaseException) -> bool:
    code = getattr(exc, "error_code", None)
    return code == errno.ENOBUFS or "buffer full" in str(exc).lower() or \
        "no buffer space" in str(exc).lower()


def decode(node_id: int, ref: Param | ObjectRef, data: bytes) -> Value | TkError:
    """A value as its type says, or "invalid answer" when the bytes cannot be one."""
    size = codec.size_of(ref.dtype)
    if size is not None and len(data) < size:
        return sdo_errors.invalid(node_id, sdo_errors.what("read", ref.index, ref.subindex),
                                  f"{len(data)} byte(s) for a {ref.dtype}")
    value = codec.decode(ref.dtype, data)
    if isinstance(value, float) and not math.isfinite(value):
        return sdo_errors.invalid(node_id, sdo_errors.what("read", ref.index, ref.subindex),
                                  f"{ref.name} reads {value} (not a finite number)")
    if isinstance(ref, Param) and isinstance(value, float) and not _possible(ref, value):
        return sdo_errors.invalid(node_id, sdo_errors.what("read", ref.index, ref.subindex),
                                  f"{ref.name} reads {value:g}, which the device never holds "
                                  f"(it refuses a write outside {ref.range_text()})")
    return value


# a REAL32 bound (pi) is held rounded to float32: a read-back of the limit itself is fine
_REAL32_SLACK = 1e-6


def _possible(param: Param, value: float) -> bool:
    """A REAL32 parameter's value within the range the device enforces on writes. The upper
    bound of tau_sat is the actuator model's rated torque, unknown here: only its floor."""
    lo, hi = param.minimum, param.maximum
    if param.name == "tau_sat":
        hi = None
    slack = _REAL32_SLACK * max(1.0, abs(lo or 0.0), abs(hi or 0.0))
    return (lo is None or value >= lo - slack) and (hi is None or value <= hi + slack)
