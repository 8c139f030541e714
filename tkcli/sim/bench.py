"""The bench: every simulated actuator on one simulated CAN medium, in this process.

The medium (:mod:`tkcli.sim.wire`) hands every frame to the bench when it has gone over
the wire; one ticker thread sends latency-delayed answers and heartbeats and runs physics
and faults. All actuator state is guarded by one lock.
"""

from __future__ import annotations

import functools
import heapq
import itertools
import threading
import time
from collections.abc import Callable
from typing import Any

from tkcli.clock import MONOTONIC, Clock
from tkcli.device.model import DeviceModel
from tkcli.sim import drive, lss
from tkcli.sim.actuator import SimActuator, power_cycle_state
from tkcli.sim.pdo import PdoEngine
from tkcli.sim.state import ActuatorState, BenchState
from tkcli.sim.wire import Wire

NMT_STATE_BYTE = {"pre-operational": 0x7F, "operational": 0x05, "stopped": 0x04}
TICK = 0.01  # s between physics/heartbeat checks when nothing else is due
DRAIN_LIMIT = 2.0  # s: at most this long for the frames still queued when the bench stops


def wall_time() -> float:
    """Seconds since the epoch: a "wall" bench follows them across processes (unlike a
    Clock, whose readings mean something only within one process)."""
    return time.time()


def bench_clock(bench: BenchState, clock: Clock = MONOTONIC) -> Callable[[], float]:
    """Simulated time: the wall clock, or (session clock) time that runs while we run."""
    if bench.clock == "wall":
        return lambda: wall_time() + bench.clock_offset
    base, start = bench.sim_time, clock.now()
    return lambda: base + (clock.now() - start)


class Bench:
    """Simulated actuators attached to in-process virtual buses (one per bitrate)."""

    def __init__(self, state: BenchState, model: DeviceModel, *, name: str = "tkcli",
                 clock: Clock = MONOTONIC, sim_time: Callable[[], float] | None = None,
                 wire: str | None = None) -> None:
        self.state = state
        self.model = model
        self.name = name
        self.rt = clock  # schedules answers and heartbeats
        self.lock = threading.RLock()
        self._od = object_dictionary(model.eds_path)
        # ``wire`` overrides the state file's mode (a manual clock needs the instant wire)
        self.wire = Wire(name, mode=wire or state.wire)
        self._threads: list[threading.Thread] = []
        self._running = False
        self._handling = 0  # frames the medium delivered that the bench is handling now
        self._delayed: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._wake = threading.Condition(self.lock)
        self._next_hb: dict[int, float] = {}
        self._t: dict[int, float] = {}
        self._hb_period: dict[int, float] = {}
        self.pdo = PdoEngine()
        self.actuators: list[SimActuator] = [
            SimActuator(a, model, self._od, self._sender(a), self._now)
            for a in state.actuators]
        # simulated time starts now, after the slow set-up above: a fault due 0.1 s from
        # now must not latch (with its EMCY lost) while the buses do not exist yet
        self.clock = sim_time or bench_clock(state, clock)
        self.catch_up()

    def _now(self) -> float:
        return self.clock()

    # -- lifetime --------------------------------------------------------------------------

    def start(self, bitrates: list[int] | None = None) -> None:
        """Run; other in-process python-can users reach the medium on the virtual channels
        ``sim_channel(name, rate)`` of ``bitrates`` (default: the actuators' rates)."""
        rates = bitrates or sorted(set(self.model.baud_table.values()))
        self._running = True
        self.wire.node_rates = self._node_rates
        self.wire.listen(self._on_frame)
        self.wire.start(tap_rates=rates)
        t = threading.Thread(target=self._tick_loop, daemon=True, name="tkcli-sim-tick")
        t.start()
        self._threads.append(t)

    def stop(self) -> None:
        """Stop answering. Frames already sent to the actuators (an NMT command just before
        the tool exits) are handled first. The threads are daemons that notice on their
        next wake-up; joining them would cost up to one receive timeout per bitrate."""
        deadline = self.rt.now() + DRAIN_LIMIT
        # on the timed wire a frame still queued for the medium is on its way too
        while self._running and (self.busy() or not self.wire.idle()) \
                and self.rt.now() < deadline:
            self.rt.sleep(0.001)
        with self.lock:
            self._running = False
            self._wake.notify_all()
            self.catch_up()
        self._threads.clear()
        self.wire.stop()

    def catch_up(self) -> None:
        """Advance every joint to the clock's now (physics, cooling, faults)."""
        with self.lock:
            now = self.clock()
            for act in self.actuators:
                self._advance(act, now)
            self.state.sim_time = now

    def replace(self, state: BenchState) -> None:
        """Run ``state`` instead (another process changed the state file): new actuators
        at their active IDs; a fault that latched there sends its EMCY, as a real drive
        does. The simulated-time function given at construction must already follow
        ``state``'s time."""
        with self.lock:
            old_faults = {a.state.uid: a.state.fault for a in self.actuators}
            was_plugged = {a.state.uid: a.state.plugged for a in self.actuators}
            self.state = state
            self._t.clear()
            self.actuators = [SimActuator(a, self.model, self._od, self._sender(a),
                                          self._now) for a in state.actuators]
            for act in self.actuators:
                if act.state.plugged and was_plugged.get(act.state.uid) is False:
                    self.boot(act)  # `sim plug` powered it up from the file
                code = act.state.fault
                if code and old_faults.get(act.state.uid) != code:
                    act.emcy(code)

    def _advance(self, act: SimActuator, now: float) -> None:
        t0 = self._t.get(act.state.uid)
        if t0 is None:
            # a session clock starts at 0.0, which is a time like any other (on a wall
            # clock 0.0 means a file that never ran)
            s = self.state
            t0 = s.sim_time if s.sim_time or s.clock == "session" else now
        if now > t0:
            for code in drive.advance(act.state, self.model, t0, now):
                act.emcy(code)
            self._t[act.state.uid] = now

    # -- sending ---------------------------------------------------------------------------

    def _sender(self, a: ActuatorState) -> Callable[[int, bytes], None]:
        def send(cob_id: int, data: bytes) -> None:
            if a.mute is True or not a.on_bus:
                return
            if not a.configured and cob_id != lss.SLAVE:
                return  # no node ID: no boot-up, heartbeat, EMCY or SDO (CiA 305)
            payload = bytearray(data)
            if a.garble and 0x580 < cob_id < 0x600 and payload:
                payload[0] = 0xE0  # not a valid SDO server command specifier
            if a.malformed and 0x580 < cob_id < 0x600:
                payload = payload[:2]  # a frame no SDO client can take
                if a.malformed == "next":
                    a.malformed = False
            rate = self.model.baud_table.get(a.baud)
            if rate is None or not self._running:
                return
            ctl = self.wire.controller(("node", a.uid), rate, queue_len=None, by_id=True)
            self.wire.send(ctl, cob_id, bytes(payload))
        return send

    def _node_rates(self) -> set[int]:
        """Bitrates at which a powered actuator listens (it signals errors at others)."""
        return {r for a in self.state.actuators if a.on_bus
                and (r := self.model.baud_table.get(a.baud)) is not None}

    def _hears(self, act: SimActuator, rate: int) -> bool:
        a = act.state
        return a.on_bus and self.model.baud_table.get(a.baud) == rate

    # -- receiving -------------------------------------------------------------------------

    def _on_frame(self, rate: int, cob_id: int, data: bytes) -> None:
        self._handling += 1  # delivered, not handled yet: busy (a timeout must not count)
        try:
            self._dispatch(rate, cob_id, data)
        except Exception:  # a simulator bug must not kill the medium
            import logging

            logging.getLogger(__name__).exception("sim dispatch failed")
        finally:
            self._handling -= 1

    def busy(self) -> bool:
        """Frames the medium owes, or answers overdue: a master waiting for an answer has
        not been kept waiting by the device but by this machine (a busy CPU), so its
        timeout must not count yet."""
        if self._handling or self.wire.busy():
            return True
        with self.lock:
            return bool(self._delayed) and self._delayed[0][0] <= self.rt.now()

    def _dispatch(self, rate: int, cob_id: int, data: bytes) -> None:
        with self.lock:
            if not self._running:
                return
            if cob_id == 0x000 and len(data) >= 2:
                for act in self.actuators:
                    if self._hears(act, rate) and data[1] in (0, act.state.node_id):
                        if act.state.drop_next_nmt:
                            act.state.drop_next_nmt = False
                            continue
                        self._nmt(act, data[0])
                return
            if cob_id == lss.MASTER:
                for act in self.actuators:
                    if act.lss is not None and self._hears(act, rate) \
                            and act.lss.on_request(data) == "reset-comm":
                        act.reset_communication()
                        self.boot(act)
                return
            self.pdo.on_frame(self, rate, cob_id, data)
            if 0x601 <= cob_id <= 0x67F and len(data) == 8:
                node_id = cob_id - 0x600
                for act in self.actuators:
                    a = act.state
                    if a.node_id != node_id or not self._hears(act, rate):
                        continue
                    if a.mute is True or a.nmt == "stopped":
                        continue
                    if a.latency_ms > 0:
                        due = self.rt.now() + a.latency_ms / 1000.0
                        heapq.heappush(self._delayed, (due, next(self._seq),
                                                       _bind(self._sdo, act, data)))
                        self._wake.notify_all()
                    else:
                        self._sdo(act, data)

    def _sdo(self, act: SimActuator, data: bytes) -> None:
        now = self.clock()
        a = act.state
        # the joint runs up to now before it answers, so reads see current values
        self._advance(act, now)
        if a.reboot_mid_transfer and data[0] & 0xE0 in (0x00, 0x60):
            # a segment of a transfer in progress: the node reboots instead of answering
            a.reboot_mid_transfer = False
            act.reset_node()
            self.boot(act)
            return
        before = (a.drive_state, a.fault)
        if a.refuse_next_save == "silent" and data[:4] == b"\x23\x10\x10\x01":
            a.refuse_next_save = False
            mute, a.mute = a.mute, True  # stored, but the answer is lost
            try:
                act.on_sdo_request(data)
            finally:
                a.mute = mute
            return
        act.on_sdo_request(data)
        if before != (a.drive_state, a.fault) and before[0] == "fault" and a.fault == 0:
            act.emcy(0x0000)  # error reset
        self.pdo.check(self, act)

    def _nmt(self, act: SimActuator, cs: int) -> None:
        a = act.state
        if cs == 0x01:
            if a.nmt != "operational":
                a.nmt = "operational"
                self.pdo.started(self, act)  # PDOs from now on
            return
        self.pdo.forget(act)
        if cs == 0x02:
            a.nmt = "stopped"
        elif cs == 0x80:
            a.nmt = "pre-operational"
        elif cs in (0x81, 0x82):
            if cs == 0x81:
                act.reset_node()
            else:
                act.reset_communication()
            self.boot(act)

    def boot(self, act: SimActuator) -> None:
        """The boot-up frame, then PRE-OPERATIONAL (done by the reset) and heartbeats."""
        if act.lss is not None:
            act.lss.reset()
        act._send(0x700 + act.state.node_id, b"\x00")
        period = act.state.ram.get("heartbeat", 0) / 1000.0
        self._next_hb[act.state.uid] = self.rt.now() + period if period else 0.0

    # -- the bench's cable -----------------------------------------------------------------

    def plug(self, serial: int) -> bool:
        """Connect (and so power up) the actuator ``serial``: RAM from EEPROM, boot-up.
        False when it was already plugged in or no actuator has that serial."""
        with self.lock:
            act = self._by_serial(serial)
            if act is None or act.state.plugged:
                return False
            act.state.plugged = True
            old = act.state.node_id
            power_cycle_state(act.state, self.model)
            drive.latch_causes(act.state, self.model)
            if act.state.node_id != old:
                act.build_node()
            self.boot(act)
            return True

    def unplug(self, serial: int) -> bool:
        """Disconnect the actuator ``serial`` at once (mid-transfer, as a cable is pulled)."""
        with self.lock:
            act = self._by_serial(serial)
            if act is None or not act.state.plugged:
                return False
            act.state.plugged = False
            return True

    def _by_serial(self, serial: int) -> SimActuator | None:
        return next((a for a in self.actuators if a.state.serial == serial), None)

    # -- ticker ----------------------------------------------------------------------------

    def _tick_loop(self) -> None:
        last_physics = 0.0
        with self.lock:
            while self._running:
                now = self.rt.now()
                while self._running and self._delayed and self._delayed[0][0] <= now:
                    _, _, job = heapq.heappop(self._delayed)
                    job()
                if self._running and now - last_physics >= TICK:
                    last_physics = now
                    self._heartbeats(now)
                    t = self.clock()
                    for act in self.actuators:
                        # idle joints only cool; checking them ten times a second is plenty
                        # (a pending injected fault is due soon: its EMCY must be on time)
                        if act.state.enabled or act.state.pending_faults \
                                or t - self._t.get(act.state.uid, 0.0) > 0.1:
                            self._advance(act, t)
                    self.pdo.tick(self)
                wait = TICK
                if self._delayed:
                    wait = min(wait, max(0.0, self._delayed[0][0] - self.rt.now()))
                self.rt.wait(self._wake, wait)

    def _heartbeats(self, now: float) -> None:
        for act in self.actuators:
            a = act.state
            period = a.ram.get("heartbeat", 0) / 1000.0
            if not period or not a.on_bus:
                continue
            due = self._next_hb.get(a.uid)
            if self._hb_period.get(a.uid, period) != period:
                due = now + period  # a new 0x1017 applies at once
                self._next_hb[a.uid] = due
            self._hb_period[a.uid] = period
            if due is None:
                # resumed from the state file: first heartbeat at a random-ish phase
                self._next_hb[a.uid] = now + period * ((a.uid * 0.37) % 1.0)
                continue
            if now >= due:
                act._send(0x700 + a.node_id, bytes([NMT_STATE_BYTE.get(a.nmt, 0x7F)]))
                self._next_hb[a.uid] = max(due + period, now)


@functools.lru_cache(maxsize=4)
def object_dictionary(eds_path: str) -> Any:
    """canopen's dictionary of the EDS, parsed once per process (tens of ms each time): the
    LocalNodes only read it (their values live in their own data store and the state)."""
    import canopen

    return canopen.import_od(eds_path)


def _bind(fn: Callable[[SimActuator, bytes], None], act: SimActuator, data: bytes) \
        -> Callable[[], None]:
    return lambda: fn(act, data)
