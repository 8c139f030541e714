"""The simulated CAN medium (DESIGN §8): frames take their bit time, one at a time.

Every transmitter is a controller with its own FIFO transmit queue. When the medium is
free, the controllers whose first frame is waiting arbitrate: the lowest COB-ID wins and
occupies the medium for its bit time at its bitrate (stuff bits counted, see
:mod:`tkcli.device.canbits`), in real time. At its end the frame is delivered:

- to every port and listener at the frame's bitrate (not back to its sender);
- as an error frame to every port at another bitrate (a controller at the wrong rate
  sees only stuff and form errors), listen-only ports included;
- as an error frame back to the sender when an active node at another bitrate is on the
  medium (its error flags).

Two controllers that win arbitration with one identifier and identical data send one
frame, as on a real bus. With different data they collide: both see a bit error, every
port an error frame, both retry, each raising its transmit error counter by 8; once both
are error passive (16 collisions) the dominant frame gets through and the other follows.

A full transmit queue raises python-can's ``CanOperationError`` with ``ENOBUFS``, as a
SocketCAN adapter does. The sim does not retransmit an unacknowledged frame (a real
controller would retry it until bus-off) and does not model error confinement (a node at
the wrong rate does not destroy the frames of the others).

The schedule is kept in simulated bus time: a frame starts when the medium is free
(``free_at``) or when it was queued, whichever is later, so a late wake-up of the wire's
thread delays a delivery but never the frames after it. ``instant`` delivers every frame
at once, in the order sent (the bit times are still counted).

Other in-process python-can participants (tests' recorders, another vendor's device,
``tkcli sim serve`` clients) reach the medium through one virtual channel per bitrate,
``<name>@<bitrate>``, bridged here.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import queue
import sys
import threading
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from typing import Any

import can

from tkcli.clock import MONOTONIC, Clock
from tkcli.device.canbits import ERROR_FLAG_BITS, first_difference, frame_bits
from tkcli.device.model import sim_channel

SWITCH_INTERVAL = 0.001  # s: the interpreter's thread switch interval while timed
TX_QUEUE = 10  # frames; SocketCAN's default txqueuelen for CAN devices
ERROR_PASSIVE = 128  # transmit error count at which a controller turns error passive
MODES = ("timed", "instant")

# an error frame as SocketCAN reports one: CAN_ERR_PROT, with the kind in data[2]
ERR_PROT = 0x00000008
ERR_BIT, ERR_STUFF = 0x01, 0x04

Receiver = Callable[[int, int, bytes], None]  # (bitrate, cob_id, data)


@dataclass
class _Frame:
    cob_id: int
    data: bytes
    ready: float  # bus time it was queued


class Controller:
    """One transmitter on the medium: its transmit queue and its error counter.

    An adapter's queue is FIFO (SocketCAN's qdisc); a device's controller (``by_id``)
    offers its lowest COB-ID first, as mailbox controllers do, so a heartbeat waiting
    for a quiet bus does not hold back the SDO answer queued behind it."""

    def __init__(self, label: str, bitrate: int, queue_len: int | None = TX_QUEUE,
                 by_id: bool = False) -> None:
        self.label = label
        self.bitrate = bitrate
        self.queue_len = queue_len
        self.by_id = by_id
        self.pending: collections.deque[_Frame] = collections.deque()
        self.tec = 0
        self.listen_only = False

    @property
    def passive(self) -> bool:
        return self.tec >= ERROR_PASSIVE

    def head(self) -> _Frame:
        if not self.by_id:
            return self.pending[0]
        return min(self.pending, key=lambda f: f.cob_id)  # the first of equal IDs

    def pop(self, frame: _Frame) -> None:
        if self.pending[0] is frame:
            self.pending.popleft()
        else:
            self.pending.remove(frame)


@dataclass
class WireStats:
    """The medium's own accounting (for tests and `trace --stats`)."""

    frames: int = 0
    bits: int = 0
    busy_s: float = 0.0  # time the medium was occupied (frames, collisions)
    error_frames: int = 0  # error frames delivered to ports at another rate
    collisions: int = 0
    overflows: int = 0  # sends refused with a full queue
    # with Wire.keep_log: (bitrate, cob_id, data, bits, start, end) of every frame
    log: list[tuple[int, int, bytes, int, float, float]] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        return {"frames": self.frames, "bits": self.bits, "busy_s": round(self.busy_s, 6),
                "error_frames": self.error_frames, "collisions": self.collisions,
                "overflows": self.overflows}


class Wire:
    """One simulated CAN medium shared by every bitrate."""

    def __init__(self, name: str, *, mode: str = "timed", clock: Clock = MONOTONIC) -> None:
        if mode not in MODES:
            raise ValueError(f"wire mode {mode!r}; allowed: {', '.join(MODES)}")
        self.name = name
        self.mode = mode
        self.clock = clock  # bus time: real time, or a test's own
        self.now = clock.now
        self.stats = WireStats()
        self.keep_log = False  # record every frame in stats.log
        # rates at which active nodes other than ports sit (the bench's actuators)
        self.node_rates: Callable[[], Collection[int]] = lambda: ()
        self._cond = threading.Condition(threading.Lock())  # never re-entered
        self._controllers: list[Controller] = []
        self._by_key: dict[object, Controller] = {}
        self._ports: list[WirePort] = []
        self._receivers: list[Receiver] = []
        self._taps: dict[int, Any] = {}
        self._tap_ctl: dict[int, Controller] = {}
        self._threads: list[threading.Thread] = []
        self._running = False
        self._free_at = 0.0
        self._due: float | None = None  # end of the frame on the medium, not delivered yet
        self._instant: collections.deque[tuple[Controller, _Frame]] = collections.deque()
        self._draining = False
        self._switch = False
        self._rates_cache: frozenset[int] = frozenset()
        self._rates_at = -1.0

    # -- lifetime --------------------------------------------------------------------------

    @property
    def timed(self) -> bool:
        return self.mode == "timed"

    def start(self, tap_rates: Collection[int] = ()) -> None:
        """Run the medium; bridge the virtual channels ``<name>@<rate>`` of ``tap_rates``."""
        self._running = True
        for rate in tap_rates:
            self._taps[rate] = can.Bus(interface="virtual",
                                      channel=sim_channel(self.name, rate))
            self._tap_ctl[rate] = self.controller(("tap", rate), rate, queue_len=None)
            t = threading.Thread(target=self._tap_loop, args=(rate,), daemon=True,
                                 name=f"tkcli-wire-tap-{rate}")
            t.start()
            self._threads.append(t)
        if self.timed:
            _fast_switching(True)
            self._switch = True
            t = threading.Thread(target=self._medium_loop, daemon=True, name="tkcli-wire")
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        """Deliver what is still queued (without waiting for it), then stop."""
        with self._cond:
            self._running = False
            self._cond.notify_all()
        for t in self._threads:
            if t.name == "tkcli-wire":
                t.join(1.0)
        self._threads.clear()
        if self._switch:
            _fast_switching(False)
            self._switch = False
        self._flush()
        taps, self._taps = self._taps, {}
        for bus in taps.values():
            bus.shutdown()

    # -- who is on the medium ----------------------------------------------------------------

    def controller(self, key: object, bitrate: int, *, queue_len: int | None = TX_QUEUE,
                   by_id: bool = False) -> Controller:
        """The transmitter of ``key`` (created on first use), now at ``bitrate``."""
        with self._cond:
            ctl = self._by_key.get(key)
            if ctl is None:
                ctl = self._by_key[key] = Controller(str(key), bitrate, queue_len, by_id)
                self._controllers.append(ctl)
            ctl.bitrate = bitrate
            return ctl

    def listen(self, receiver: Receiver) -> None:
        """Hand every frame (any bitrate) to ``receiver`` when it has gone over the wire."""
        self._receivers.append(receiver)

    def open_port(self, bitrate: int | None, listen_only: bool = False) -> WirePort:
        """A python-can bus on this medium (what the tool's Link opens)."""
        if bitrate is None:
            raise ValueError("the simulated wire needs a bitrate")
        return WirePort(self, bitrate, listen_only=listen_only)

    def _attach(self, port: WirePort) -> None:
        with self._cond:
            self._ports.append(port)

    def _detach(self, port: WirePort) -> None:
        with self._cond:
            if port in self._ports:
                self._ports.remove(port)

    # -- sending ---------------------------------------------------------------------------

    def send(self, ctl: Controller, cob_id: int, data: bytes) -> None:
        """Queue a frame on ``ctl``; raises like SocketCAN when its queue is full."""
        frame = _Frame(cob_id, bytes(data), self.now())
        with self._cond:
            if ctl.queue_len is not None and len(ctl.pending) >= ctl.queue_len:
                self.stats.overflows += 1
                raise _no_buffer_space()
            if not self.timed:
                self._instant.append((ctl, frame))
            else:
                ctl.pending.append(frame)
                self._cond.notify_all()
        if not self.timed:
            self._drain()

    def _waiting(self) -> list[Controller]:
        return [c for c in self._controllers if c.pending]

    def busy(self) -> bool:
        """The medium owes a delivery it has not made yet (this machine is behind the
        physics), or a bridged frame waits to be handed to the medium: a timeout must not
        count meanwhile."""
        now = self.now()
        with self._cond:
            if self._instant or self._draining:
                return True
            if self._due is not None and self._due <= now:
                return True
            if self._due is None and self._free_at <= now and \
                    any(c.pending for c in self._controllers):
                return True
        return any(getattr(b, "queue", None) is not None and b.queue.unfinished_tasks
                   for b in list(self._taps.values()))

    def idle(self) -> bool:
        """Nothing queued for the medium, nothing on it."""
        with self._cond:
            return not (self._instant or self._draining or self._due is not None
                        or any(c.pending for c in self._controllers))

    # -- the instant wire ------------------------------------------------------------------

    def _drain(self) -> None:
        """Deliver queued frames in order; one thread at a time, nested sends appended."""
        with self._cond:
            if self._draining:
                return
            self._draining = True
        try:
            while True:
                with self._cond:
                    if not self._instant:
                        self._draining = False
                        return
                    ctl, frame = self._instant.popleft()
                    bits = frame_bits(frame.cob_id, frame.data)
                    self._count(ctl.bitrate, frame, bits)
                self._deliver(ctl, frame)
        except BaseException:
            with self._cond:
                self._draining = False
            raise

    # -- the timed wire --------------------------------------------------------------------

    def _medium_loop(self) -> None:
        while True:
            with self._cond:
                while self._running and not any(c.pending for c in self._controllers):
                    self._cond.wait(0.1)
                if not self._running:
                    return
                plan = self._arbitrate()
                end = plan[0]
                self._due = end
            self.clock.sleep(end - self.now())
            self._complete(plan)

    def _arbitrate(self) -> tuple[float, list[tuple[Controller, _Frame]], bool, float]:
        """Who gets the medium next (called with the lock held): (end, senders, collided,
        start)."""
        heads = [(c, c.head()) for c in self._controllers if c.pending]
        start = max(self._free_at, min(f.ready for _, f in heads))
        ready = [(c, f) for c, f in heads if f.ready <= start]
        best = min(f.cob_id for _, f in ready)
        group = [(c, f) for c, f in ready if f.cob_id == best]
        contents = {(len(f.data), f.data) for _, f in group}
        rate = group[0][0].bitrate
        if len(contents) == 1:
            bits = frame_bits(best, group[0][1].data)
            end = start + bits / rate
            return end, group, False, start
        if all(c.passive for c, _ in group):
            # error-passive flags do not destroy the dominant frame: it goes through
            dominant = min(contents)
            winners = [(c, f) for c, f in group if (len(f.data), f.data) == dominant]
            bits = frame_bits(best, winners[0][1].data)
            return start + bits / rate, winners, False, start
        frames_ = sorted(contents)
        at = first_difference((best, frames_[0][1]), (best, frames_[1][1]))
        bits = at + 1 + ERROR_FLAG_BITS
        return start + bits / rate, group, True, start

    def _complete(self, plan: tuple[float, list[tuple[Controller, _Frame]], bool, float]) \
            -> None:
        end, senders, collided, start = plan
        with self._cond:
            self._free_at = end
            self._due = None
            self.stats.busy_s += end - start
            if collided:
                self.stats.collisions += 1
                for c, _ in senders:
                    c.tec += 8
            else:
                for c, f in senders:
                    c.pop(f)
                    c.tec = max(0, c.tec - 1)
                ctl, frame = senders[0]
                self._count(ctl.bitrate, frame, frame_bits(frame.cob_id, frame.data), start)
        if collided:
            self._error_everywhere(senders[0][0].bitrate)
            return
        self._deliver(senders[0][0], senders[0][1], {c for c, _ in senders}, at=end)

    def _flush(self) -> None:
        """At stop: what is still queued goes out at once (a recorder must see it)."""
        while True:
            with self._cond:
                heads = [c for c in self._controllers if c.pending]
                if not heads:
                    return
                ctl = min(heads, key=lambda c: (c.head().ready, c.head().cob_id))
                frame = ctl.head()
                ctl.pop(frame)
                self._count(ctl.bitrate, frame, frame_bits(frame.cob_id, frame.data))
            self._deliver(ctl, frame, receivers=False)

    # -- delivery --------------------------------------------------------------------------

    def _count(self, rate: int, frame: _Frame, bits: int, start: float | None = None) \
            -> None:
        self.stats.frames += 1
        self.stats.bits += bits
        if not self.timed:
            self.stats.busy_s += bits / rate
        if self.keep_log:
            t = self.now() if start is None else start
            self.stats.log.append((rate, frame.cob_id, frame.data, bits, t, t + bits / rate))

    def _deliver(self, sender: Controller, frame: _Frame,
                 group: set[Controller] | None = None, receivers: bool = True,
                 at: float | None = None) -> None:
        rate = sender.bitrate
        senders = group or {sender}
        now = time.time()
        if at is not None:
            # stamped with the end of the frame in bus time, as an adapter stamps it: a late
            # wake-up of this thread delays the delivery, not the frame's time
            now -= max(0.0, self.now() - at)
        with self._cond:
            ports = list(self._ports)
        other_rates = {r for r in self._rates() if r != rate}
        msg = can.Message(arbitration_id=frame.cob_id, data=frame.data,
                          is_extended_id=False, timestamp=now)
        for p in ports:
            if p.controller in senders:
                continue
            if p.bitrate == rate:
                p.put(msg)
            else:
                self.stats.error_frames += 1
                p.put(_error_frame(ERR_STUFF, now))
            if not p.listen_only and p.bitrate != rate:
                other_rates.add(p.bitrate)
        if other_rates:
            # an active node at another rate answers every frame with error flags
            for p in ports:
                if p.controller in senders:
                    p.put(_error_frame(ERR_STUFF, now))
        if receivers:
            for r in list(self._receivers):
                r(rate, frame.cob_id, frame.data)
        tap = self._taps.get(rate)
        # python-can's virtual bus lists the queues of its channel: only ours, no listener
        if tap is not None and sender is not self._tap_ctl.get(rate) and \
                len(getattr(tap, "channel", (0, 0))) > 1:
            with contextlib.suppress(Exception):
                tap.send(can.Message(arbitration_id=frame.cob_id, data=frame.data,
                                     is_extended_id=False))

    def _rates(self) -> Collection[int]:
        """``node_rates()``, asked at most every 10 ms (a reset moves a node's rate; the
        answer is not needed per frame)."""
        now = time.monotonic()
        if now - self._rates_at > 0.01:
            self._rates_cache = frozenset(self.node_rates())
            self._rates_at = now
        return self._rates_cache

    def _error_everywhere(self, rate: int) -> None:
        now = time.time()
        with self._cond:
            ports = list(self._ports)
        for p in ports:
            self.stats.error_frames += 1
            p.put(_error_frame(ERR_BIT, now))

    # -- the bridge to virtual channels ----------------------------------------------------

    def _tap_loop(self, rate: int) -> None:
        bus = self._taps.get(rate)
        ctl = self._tap_ctl[rate]
        q = getattr(bus, "queue", None)
        while self._running and bus is not None:
            try:
                msg = bus.recv(timeout=0.05)
            except Exception:
                return
            if msg is None:
                continue
            try:
                if not (msg.is_error_frame or msg.is_remote_frame):
                    self.send(ctl, msg.arbitration_id, bytes(msg.data))
            except Exception:  # a bridged frame must never kill the bridge
                pass
            finally:
                if q is not None:
                    with contextlib.suppress(ValueError):
                        q.task_done()


_switch_lock = threading.Lock()
_switch_users = 0
_switch_saved = 0.005


def _fast_switching(on: bool) -> None:
    """The medium's thread must run when a frame's time is up: with the interpreter's
    default 5 ms switch interval a computing thread would hold the bus idle that long.
    The first timed wire of the process shortens it, the last one to stop restores it."""
    global _switch_users, _switch_saved
    with _switch_lock:
        if on:
            if _switch_users == 0:
                _switch_saved = sys.getswitchinterval()
                sys.setswitchinterval(min(_switch_saved, SWITCH_INTERVAL))
            _switch_users += 1
        elif _switch_users > 0:
            _switch_users -= 1
            if _switch_users == 0:
                sys.setswitchinterval(_switch_saved)


def _no_buffer_space() -> Exception:
    return can.CanOperationError("Failed to transmit: No buffer space available",
                                 errno.ENOBUFS)


def _error_frame(kind: int, timestamp: float) -> can.Message:
    return can.Message(arbitration_id=ERR_PROT, is_error_frame=True, is_extended_id=False,
                       data=bytes([0, 0, kind, 0, 0, 0, 0, 0]), timestamp=timestamp)


class WirePort(can.BusABC):
    """A python-can bus on a :class:`Wire`: what an adapter is to a real bus."""

    def __init__(self, wire: Wire, bitrate: int, *, listen_only: bool = False) -> None:
        self.wire = wire
        self.bitrate = bitrate
        self.listen_only = listen_only
        self.queue: queue.Queue[Any] = queue.Queue()
        self.controller = wire.controller(self, bitrate)
        self.controller.listen_only = listen_only
        self.channel_info = (f"tkcli sim wire {wire.name} @ {bitrate} bit/s"
                             + (" (listen-only)" if listen_only else ""))
        super().__init__(channel=sim_channel(wire.name, bitrate))
        wire._attach(self)

    def put(self, msg: Any) -> None:
        self.queue.put(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.listen_only:
            raise can.CanOperationError("Failed to transmit: the port is listen-only")
        if self._is_shutdown:
            raise can.CanOperationError("Failed to transmit: the port is closed")
        self.wire.send(self.controller, msg.arbitration_id, bytes(msg.data))

    def _recv_internal(self, timeout: float | None) -> tuple[Any, bool]:
        try:
            return self.queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        self.wire._detach(self)
        super().shutdown()
