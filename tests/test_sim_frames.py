"""The virtual actuator on the wire: exact frames for NMT, heartbeat, SDO aborts, EEPROM,
and every switch of `tkcli sim set` (the frames it causes, the state it leaves).

The bench runs on a clock that moves only when a test advances it, and the wire is read
without a listener thread: python-can's virtual bus queues a frame for every other bus as
it is sent, so once the bench has handled something, its answer is already queued. No test
measures or sleeps for wall-clock time.
"""

from __future__ import annotations

import contextlib
import math
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import can
import pytest
from conftest import SAVE_BYTES, Sim

from tkcli.device.model import load_model
from tkcli.sim.knobs import KNOBS
from tkcli.sim.session import sim_session, unique_channel

MODEL = load_model()
LOAD_BYTES = bytes([0x23, 0x11, 0x10, 0x01]) + b"load"
CONFIRM_SAVE = bytes([0x60, 0x10, 0x10, 0x01, 0, 0, 0, 0])
REAL_TIME_BOUND = 5.0  # s: how long to wait for a frame that must come (never measured)
# times exact in binary, so the bench's 10 ms ticks fall every 2 steps (1/64 s) exactly
START = 1024.0
STEP = 1 / 128


class ManualClock:
    """A tkcli.clock.Clock whose time moves only in :meth:`advance`.

    ``advance`` returns once the bench's ticker has run at the new time (it hands the
    ticker's condition over and waits until the ticker waits again)."""

    def __init__(self, start: float = START) -> None:
        self.t = start
        self._meta = threading.Condition()
        self._waits = 0
        self._conds: list[threading.Condition] = []

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(0.0, seconds)

    def wait(self, cond: threading.Condition, seconds: float) -> None:
        with self._meta:
            if cond not in self._conds:
                self._conds.append(cond)
            self._waits += 1
            self._meta.notify_all()
        cond.wait(1.0)  # woken by advance(); the timeout only guards against a lost wake-up

    def advance(self, seconds: float, step: float = STEP) -> None:
        """Let ``seconds`` pass in steps (the ticker runs at each)."""
        steps = max(1, math.ceil(round(seconds / step, 9)))
        for _ in range(steps):
            self._step(seconds / steps)

    def _step(self, dt: float) -> None:
        with self._meta:
            assert self._meta.wait_for(lambda: self._conds, REAL_TIME_BOUND), "no ticker"
        cond = self._conds[0]
        with cond:  # the ticker is inside cond.wait: it sees the new time when it wakes
            before = self._waits
            self.t += dt
            cond.notify_all()
        with self._meta:
            assert self._meta.wait_for(lambda: self._waits > before, REAL_TIME_BOUND)


class Wire:
    """A raw CAN master on the simulated bus: send frames, read what is queued."""

    def __init__(self, channel: str, rate: int = 1_000_000) -> None:
        self.bus = can.Bus(interface="virtual", channel=f"{channel}@{rate}")

    def send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def frames(self) -> list[tuple[int, bytes]]:
        """Everything queued for us so far (nothing is waited for)."""
        out = []
        while (msg := self.bus.recv(0)) is not None:
            out.append((msg.arbitration_id, bytes(msg.data)))
        return out

    def expect(self, cob_id: int) -> bytes | None:
        """The next frame of ``cob_id`` (frames of other IDs before it are dropped)."""
        while (msg := self.bus.recv(REAL_TIME_BOUND)) is not None:
            if msg.arbitration_id == cob_id:
                return bytes(msg.data)
        return None

    def sdo(self, node: int, request: bytes) -> bytes | None:
        self.frames()
        self.send(0x600 + node, request)
        return self.expect(0x580 + node)

    def settle(self, ping: int) -> list[tuple[int, bytes]]:
        """Everything the bench sent in answer to what we sent so far: node ``ping``
        answers an upload only after the bench handled our earlier frames (one receive
        thread, in order)."""
        self.send(0x600 + ping, upload(0x1000, 0))
        seen = []
        while (msg := self.bus.recv(REAL_TIME_BOUND)) is not None:
            frame = (msg.arbitration_id, bytes(msg.data))
            if frame[0] == 0x580 + ping and frame[1][1:3] == b"\x00\x10":
                return seen
            seen.append(frame)
        raise AssertionError(f"node {ping} did not answer")

    def silent(self, node: int, request: bytes, ping: int = 1) -> bool:
        """True when ``node`` does not answer ``request`` (no SDO answer after it)."""
        self.frames()
        self.send(0x600 + node, request)
        return all(cob != 0x580 + node for cob, _ in self.settle(ping))

    def close(self) -> None:
        self.bus.shutdown()


@dataclass
class Rig:
    wire: Wire
    clock: ManualClock


@contextlib.contextmanager
def running(sim: Sim) -> Iterator[Rig]:
    """The bench of the test's state file running on a manual clock; saved afterwards.

    On the instant wire: a frame the bench sends is queued for us at once (on the timed
    wire it would take its bit time in real time, which a manual clock does not move)."""
    clock = ManualClock()
    name = unique_channel()
    with sim_session(sim.state, MODEL, name=name, clock=clock, wire="instant"):
        wire = Wire(name)
        try:
            yield Rig(wire, clock)
        finally:
            wire.close()


@pytest.fixture
def rig(sim: Sim) -> Iterator[Rig]:
    with running(sim) as r:
        yield r


def upload(index: int, sub: int) -> bytes:
    return struct.pack("<BHB4x", 0x40, index, sub)


def download(index: int, sub: int, fmt: str, value: object) -> bytes:
    data = struct.pack(fmt, value)
    return struct.pack("<BHB", 0x23 | ((4 - len(data)) << 2), index, sub) + data.ljust(4, b"\0")


def confirm(index: int, sub: int) -> bytes:
    return struct.pack("<BHB4x", 0x60, index, sub)


def abort(index: int, sub: int, code: int) -> bytes:
    return struct.pack("<BHBI", 0x80, index, sub, code)


def value_f32(answer: bytes | None) -> float:
    assert answer is not None and answer[0] == 0x43, answer
    return float(struct.unpack_from("<f", answer, 4)[0])


def value_int(answer: bytes | None, fmt: str = "<I") -> int:
    assert answer is not None and answer[0] & 0xF3 == 0x43, answer
    return int(struct.unpack_from(fmt, answer, 4)[0])


def heartbeats(rig: Rig, node: int, seconds: float) -> list[tuple[float, bytes]]:
    """(manual time, state byte) of each heartbeat of ``node`` while ``seconds`` pass."""
    rig.wire.frames()
    seen = []
    for _ in range(round(seconds / STEP)):
        rig.clock.advance(STEP)
        seen += [(rig.clock.now(), d) for cob, d in rig.wire.frames() if cob == 0x700 + node]
    return seen


# -- NMT and heartbeat -----------------------------------------------------------------------


def test_reset_node_sends_boot_up_then_preop_heartbeat(rig: Rig) -> None:
    """NMT reset node: boot-up 0x700+id [00], then heartbeats with 7F (pre-operational)."""
    wire = rig.wire
    assert wire.sdo(3, download(0x1017, 0, "<H", 20)) == confirm(0x1017, 0)
    wire.send(0x000, bytes([0x81, 3]))
    assert (0x703, b"\x00") in wire.settle(ping=1)
    # reset node reloads EEPROM: the unsaved 20 ms heartbeat is back at the saved 1000 ms
    beats = heartbeats(rig, 3, 1.1)
    assert [d for _, d in beats] == [b"\x7f"]
    assert beats[0][0] - START == 1.0


def test_heartbeat_period_follows_0x1017(rig: Rig) -> None:
    """With 0x1017 = 125 ms the node sends a heartbeat every 125 ms of simulated time,
    the first one period after the change."""
    rig.wire.sdo(2, download(0x1017, 0, "<H", 125))
    beats = heartbeats(rig, 2, 1.0)
    assert [t - START for t, _ in beats] == [2 / 128 + k * 0.125 for k in range(1, 8)]
    assert {d for _, d in beats} == {b"\x7f"}


def test_nmt_start_stop_and_no_sdo_in_stopped(rig: Rig) -> None:
    """STOPPED answers no SDO; its heartbeat says 04; start brings SDO back (05)."""
    wire = rig.wire
    wire.sdo(4, download(0x1017, 0, "<H", 125))
    wire.send(0x000, bytes([0x02, 4]))
    wire.settle(ping=1)  # the bench has handled the NMT frame before time moves on
    assert [d for _, d in heartbeats(rig, 4, 0.3)] == [b"\x04", b"\x04"]
    assert wire.silent(4, upload(0x1000, 0))
    wire.send(0x000, bytes([0x01, 4]))
    wire.settle(ping=1)
    assert [d for _, d in heartbeats(rig, 4, 0.3)] == [b"\x05", b"\x05"]
    assert wire.sdo(4, upload(0x1000, 0)) == bytes([0x43, 0, 0x10, 0, 0x92, 0x01, 0x02, 0])


def test_broadcast_reset_boots_every_node(rig: Rig) -> None:
    """NMT reset to node 0 resets all six; six boot-ups arrive."""
    rig.wire.send(0x000, bytes([0x81, 0]))
    booted = {cob - 0x700 for cob, d in rig.wire.settle(ping=1)
              if 0x701 <= cob <= 0x77F and d == b"\x00"}
    assert booted == {1, 2, 3, 4, 5, 6}


def test_node_id_takes_effect_at_reset_communication(rig: Rig) -> None:
    """A written 0x2001 is pending; after reset communication the node boots at the new ID."""
    wire = rig.wire
    assert wire.sdo(6, download(0x2001, 0, "<B", 40)) == confirm(0x2001, 0)
    assert wire.sdo(6, upload(0x1000, 0)) is not None  # still at 6
    wire.send(0x000, bytes([0x82, 6]))
    assert (0x728, b"\x00") in wire.settle(ping=1)
    assert wire.silent(6, upload(0x1000, 0))
    assert wire.sdo(40, upload(0x2001, 0)) == bytes([0x4F, 0x01, 0x20, 0, 40, 0, 0, 0])


# -- SDO -------------------------------------------------------------------------------------


@pytest.mark.parametrize(("request_", "answer"), [
    # read-only object written
    (download(0x2030, 0, "<f", 20.0), abort(0x2030, 0, 0x06010002)),
    # object that does not exist
    (upload(0x2099, 0), abort(0x2099, 0, 0x06020000)),
    # sub-index that does not exist
    (upload(0x1018, 7), abort(0x1018, 7, 0x06090011)),
    # above and below the range of Kp (0-500)
    (download(0x2010, 0, "<f", 600.0), abort(0x2010, 0, 0x06090031)),
    (download(0x2011, 0, "<f", -1.0), abort(0x2011, 0, 0x06090032)),
    # a control mode that does not exist
    (download(0x2020, 0, "<B", 11), abort(0x2020, 0, 0x06090030)),
    # wrong store and restore signatures
    (download(0x1010, 1, "<I", 0x12345678), abort(0x1010, 1, 0x08000020)),
    (download(0x1011, 1, "<I", 0x65766173), abort(0x1011, 1, 0x08000020)),
    # wrong length for a U8
    (struct.pack("<BHB", 0x2B, 0x2001, 0) + b"\x05\x00\x00\x00", abort(0x2001, 0, 0x06070010)),
])
def test_abort_codes(rig: Rig, request_: bytes, answer: bytes) -> None:
    """Each refused request gets the CiA 301 abort code it deserves."""
    assert rig.wire.sdo(3, request_) == answer


def test_tau_sat_limited_to_the_model(rig: Rig) -> None:
    """A TK-A40 (node 4) refuses tau_sat 60 Nm; a TK-A80 (node 1) takes it."""
    assert rig.wire.sdo(4, download(0x2013, 0, "<f", 60.0)) == abort(0x2013, 0, 0x06090031)
    assert rig.wire.sdo(1, download(0x2013, 0, "<f", 60.0)) == confirm(0x2013, 0)


def test_store_parameters_survive_reset_node(rig: Rig) -> None:
    """Write kp, store with 'save' (73 61 76 65), reset node: kp is kept."""
    wire = rig.wire
    assert wire.sdo(2, download(0x2010, 0, "<f", 35.0)) == confirm(0x2010, 0)
    assert wire.sdo(2, SAVE_BYTES) == CONFIRM_SAVE
    wire.send(0x000, bytes([0x81, 2]))
    assert (0x702, b"\x00") in wire.settle(ping=1)
    assert wire.sdo(2, upload(0x2010, 0)) == bytes([0x43, 0x10, 0x20, 0]) + struct.pack("<f", 35)


def test_unsaved_value_is_lost_on_reset_node(rig: Rig) -> None:
    """Without 'save', reset node reloads the EEPROM value (20.0)."""
    wire = rig.wire
    wire.sdo(2, download(0x2010, 0, "<f", 35.0))
    wire.send(0x000, bytes([0x81, 2]))
    assert (0x702, b"\x00") in wire.settle(ping=1)
    assert value_f32(wire.sdo(2, upload(0x2010, 0))) == 20.0


def test_restore_defaults_takes_effect_at_the_next_reset(rig: Rig) -> None:
    """'load' (6C 6F 61 64) then reset: factory gains; node ID and bitrate are kept."""
    wire = rig.wire
    wire.sdo(5, download(0x2010, 0, "<f", 99.0))
    wire.sdo(5, SAVE_BYTES)
    assert wire.sdo(5, LOAD_BYTES) == confirm(0x1011, 1)
    assert value_f32(wire.sdo(5, upload(0x2010, 0))) == 99.0
    wire.send(0x000, bytes([0x81, 5]))
    assert (0x705, b"\x00") in wire.settle(ping=1)
    assert value_f32(wire.sdo(5, upload(0x2010, 0))) == 20.0


def test_store_capability_reads_1(rig: Rig) -> None:
    """0x1010:1 reads as the capability word (saves on command), not as the signature."""
    rig.wire.sdo(1, SAVE_BYTES)
    assert rig.wire.sdo(1, upload(0x1010, 1)) == bytes([0x43, 0x10, 0x10, 0x01, 1, 0, 0, 0])


def test_segmented_upload_of_the_device_name(rig: Rig) -> None:
    """0x1008 (longer than 4 bytes) comes as a segmented upload."""
    wire = rig.wire
    first = wire.sdo(1, upload(0x1008, 0))
    assert first is not None and first[0] == 0x41
    assert struct.unpack_from("<I", first, 4)[0] == len("TK-A80 actuator")
    seg = wire.sdo(1, bytes([0x60, 0, 0, 0, 0, 0, 0, 0]))
    assert seg is not None and seg[0] & 0xE0 == 0
    assert seg[1:8] == b"TK-A80 "


# -- every switch of `tkcli sim set` ----------------------------------------------------------


def test_every_knob_has_a_test() -> None:
    """Each key of `sim set` (tkcli.sim.knobs.KNOBS) has its test_knob_<key> here."""
    missing = [k for k in KNOBS if f"test_knob_{k}" not in globals()]
    assert missing == []


def test_knob_refuse_next_save(sim: Sim) -> None:
    """refuse_next_save=true: the next save aborts 0x06060000 and stores nothing; the one
    after it stores (the switch cleared itself)."""
    sim.set(3, "refuse_next_save=true")
    assert sim.node(3)["refuse_next_save"] is True
    with running(sim) as rig:
        assert rig.wire.sdo(3, download(0x2010, 0, "<f", 35.0)) == confirm(0x2010, 0)
        assert rig.wire.sdo(3, SAVE_BYTES) == abort(0x1010, 1, 0x06060000)
    a = sim.node(3)
    assert a["refuse_next_save"] is False
    assert a["ram"]["kp"] == 35.0 and a["eeprom"]["kp"] == 20.0
    with running(sim) as rig:
        assert rig.wire.sdo(3, SAVE_BYTES) == CONFIRM_SAVE
    assert sim.node(3)["eeprom"]["kp"] == 35.0


def test_knob_refuse_next_save_silent(sim: Sim) -> None:
    """refuse_next_save=silent: the save is stored but its answer never comes; once."""
    sim.set(3, "refuse_next_save=silent")
    with running(sim) as rig:
        rig.wire.sdo(3, download(0x2010, 0, "<f", 35.0))
        assert rig.wire.silent(3, SAVE_BYTES)
        assert rig.wire.sdo(3, SAVE_BYTES) == CONFIRM_SAVE
    a = sim.node(3)
    assert a["eeprom"]["kp"] == 35.0 and a["refuse_next_save"] is False


def test_knob_ignore_next_write(sim: Sim) -> None:
    """ignore_next_write=true: the write is confirmed, the read-back shows the old value;
    the next write is taken."""
    sim.set(3, "ignore_next_write=true")
    with running(sim) as rig:
        assert rig.wire.sdo(3, download(0x2010, 0, "<f", 35.0)) == confirm(0x2010, 0)
        assert value_f32(rig.wire.sdo(3, upload(0x2010, 0))) == 20.0
        assert rig.wire.sdo(3, download(0x2010, 0, "<f", 36.0)) == confirm(0x2010, 0)
        assert value_f32(rig.wire.sdo(3, upload(0x2010, 0))) == 36.0
    a = sim.node(3)
    assert a["ram"]["kp"] == 36.0 and a["ignore_next_write"] is False


def test_knob_drop_next_nmt(sim: Sim) -> None:
    """drop_next_nmt=true: the next NMT command (here a broadcast reset) does not reach
    node 3, the others boot; the one after it reaches node 3."""
    sim.set(3, "drop_next_nmt=true")
    with running(sim) as rig:
        rig.wire.send(0x000, bytes([0x82, 0]))
        booted = {cob - 0x700 for cob, d in rig.wire.settle(ping=1) if d == b"\x00"
                  and 0x701 <= cob <= 0x77F}
        assert booted == {1, 2, 4, 5, 6}
        rig.wire.send(0x000, bytes([0x81, 3]))
        assert (0x703, b"\x00") in rig.wire.settle(ping=1)
    assert sim.node(3)["drop_next_nmt"] is False


def test_knob_malformed(sim: Sim) -> None:
    """malformed=true: every SDO answer is 2 bytes, until switched off."""
    sim.set(3, "malformed=true")
    with running(sim) as rig:
        for _ in range(2):
            assert rig.wire.sdo(3, upload(0x1000, 0)) == bytes([0x43, 0x00])
    assert sim.node(3)["malformed"] is True
    sim.set(3, "malformed=false")
    with running(sim) as rig:
        assert rig.wire.sdo(3, upload(0x1000, 0)) == bytes([0x43, 0, 0x10, 0, 0x92, 1, 2, 0])


def test_knob_malformed_next(sim: Sim) -> None:
    """malformed=next: only the next SDO answer is 2 bytes."""
    sim.set(3, "malformed=next")
    with running(sim) as rig:
        assert rig.wire.sdo(3, upload(0x1000, 0)) == bytes([0x43, 0x00])
        assert rig.wire.sdo(3, upload(0x1000, 0)) == bytes([0x43, 0, 0x10, 0, 0x92, 1, 2, 0])
    assert sim.node(3)["malformed"] is False


def test_knob_reboot_mid_transfer(sim: Sim) -> None:
    """reboot_mid_transfer=true: in a segmented upload the node boots (00) instead of
    answering the first segment, with RAM reloaded from EEPROM; the next transfer works."""
    sim.set(1, "reboot_mid_transfer=true")
    with running(sim) as rig:
        wire = rig.wire
        wire.sdo(1, download(0x2010, 0, "<f", 35.0))
        first = wire.sdo(1, upload(0x1008, 0))
        assert first is not None and first[0] == 0x41
        wire.send(0x601, bytes([0x60, 0, 0, 0, 0, 0, 0, 0]))
        after = wire.settle(ping=2)
        assert (0x701, b"\x00") in after
        assert all(cob != 0x581 for cob, _ in after)
        assert value_f32(wire.sdo(1, upload(0x2010, 0))) == 20.0  # RAM from EEPROM
        assert wire.sdo(1, upload(0x1008, 0)) == first
        seg = wire.sdo(1, bytes([0x60, 0, 0, 0, 0, 0, 0, 0]))
        assert seg is not None and seg[1:8] == b"TK-A80 "
    a = sim.node(1)
    assert a["reboot_mid_transfer"] is False and a["ram"]["kp"] == 20.0


def test_knob_overcurrent(sim: Sim) -> None:
    """overcurrent=true latches 0x3000 at once; a fault reset cannot clear it while the
    cause is there; without the cause it clears, with EMCY 0000."""
    sim.set(3, "overcurrent=true")
    a = sim.node(3)
    assert a["faulted"] and a["fault"]["hex"] == "0x3000" and a["overcurrent"] is True
    with running(sim) as rig:
        wire = rig.wire
        assert value_int(wire.sdo(3, upload(0x2040, 0)), "<H") == 0x3000
        wire.sdo(3, download(0x6040, 0, "<H", 0x00))
        wire.sdo(3, download(0x6040, 0, "<H", 0x80))
        assert value_int(wire.sdo(3, upload(0x6041, 0)), "<H") & 0x4F == 0x08  # FAULT
    sim.set(3, "overcurrent=false")
    with running(sim) as rig:
        wire = rig.wire
        wire.sdo(3, download(0x6040, 0, "<H", 0x00))
        wire.frames()
        wire.send(0x603, download(0x6040, 0, "<H", 0x80))
        sent = wire.settle(ping=1)
        assert (0x83, bytes(8)) in sent  # EMCY: error reset
    assert not sim.node(3)["faulted"]


def test_knob_encoder_ok(sim: Sim) -> None:
    """encoder_ok=false latches 0x4000; a power-cycle finds it again while it is lost."""
    sim.set(4, "encoder_ok=false")
    assert sim.node(4)["fault"]["hex"] == "0x4000"
    assert sim.sim("power-cycle", "4").exit_code == 0
    a = sim.node(4)
    assert a["faulted"] and [h["hex"] for h in a["history"]] == ["0x4000", "0x4000"]
    with running(sim) as rig:
        assert value_int(rig.wire.sdo(4, upload(0x2040, 0)), "<H") == 0x4000
    sim.set(4, "encoder_ok=true")
    assert sim.sim("power-cycle", "4").exit_code == 0
    assert not sim.node(4)["faulted"]


def test_knob_enabled(sim: Sim) -> None:
    """enabled=true: the statusword says Operation Enabled; false: Switch On Disabled."""
    sim.set(2, "enabled=true")
    assert sim.node(2)["drive_state"] == "operation_enabled"
    with running(sim) as rig:
        assert value_int(rig.wire.sdo(2, upload(0x6041, 0)), "<H") & 0x6F == 0x27
    sim.set(2, "enabled=false")
    with running(sim) as rig:
        assert value_int(rig.wire.sdo(2, upload(0x6041, 0)), "<H") & 0x4F == 0x40


def test_knob_powered(sim: Sim) -> None:
    """powered=false: no heartbeat, no SDO answer; powered=true: back."""
    sim.set(5, "powered=false")
    with running(sim) as rig:
        assert rig.wire.silent(5, upload(0x1000, 0))
        assert heartbeats(rig, 5, 1.1) == []
    assert sim.node(5)["powered"] is False
    sim.set(5, "powered=true")
    with running(sim) as rig:
        assert rig.wire.sdo(5, upload(0x1000, 0)) is not None


def test_knob_latency_ms(sim: Sim) -> None:
    """latency_ms=30: the answer comes 30 ms of simulated time after the request."""
    sim.set(1, "latency_ms=30")
    with running(sim) as rig:
        wire = rig.wire
        wire.frames()
        wire.send(0x601, upload(0x1000, 0))
        assert all(cob != 0x581 for cob, _ in wire.settle(ping=2))  # queued at t0
        rig.clock.advance(0.029, step=0.029)
        assert all(cob != 0x581 for cob, _ in wire.frames())
        rig.clock.advance(0.002, step=0.002)
        assert (0x581, bytes([0x43, 0, 0x10, 0, 0x92, 1, 2, 0])) in wire.frames()
    assert sim.node(1)["latency_ms"] == 30


def test_knob_mute(sim: Sim) -> None:
    """mute=true: the node sends nothing (no SDO answer, no heartbeat)."""
    sim.set(2, "mute=true")
    with running(sim) as rig:
        assert rig.wire.silent(2, upload(0x1000, 0))
        assert heartbeats(rig, 2, 1.1) == []
    assert sim.node(2)["mute"] is True


def test_knob_mute_on_reset(sim: Sim) -> None:
    """mute=on-reset: answers until its next reset, then silent (no boot-up even)."""
    sim.set(2, "mute=on-reset")
    with running(sim) as rig:
        assert rig.wire.sdo(2, upload(0x1000, 0)) is not None
        rig.wire.send(0x000, bytes([0x81, 2]))
        assert all(cob != 0x702 for cob, _ in rig.wire.settle(ping=1))
        assert rig.wire.silent(2, upload(0x1000, 0))
    assert sim.node(2)["mute"] is True


def test_knob_garble(sim: Sim) -> None:
    """garble=true: SDO answers carry an invalid command byte (0xE0)."""
    sim.set(3, "garble=true")
    with running(sim) as rig:
        answer = rig.wire.sdo(3, upload(0x1000, 0))
    assert answer is not None and answer[0] == 0xE0 and answer[1:] == bytes([0, 0x10, 0, 0x92,
                                                                              1, 2, 0])
    assert sim.node(3)["garble"] is True


def test_knob_has_history_object(sim: Sim) -> None:
    """has_history_object=false: 0x1003 does not exist (abort 0x06020000)."""
    sim.set(3, "has_history_object=false")
    with running(sim) as rig:
        assert rig.wire.sdo(3, upload(0x1003, 0)) == abort(0x1003, 0, 0x06020000)
        assert value_int(rig.wire.sdo(4, upload(0x1003, 0)), "<B") == 0
    assert sim.node(3)["has_history_object"] is False


def test_knob_load_resets_id(sim: Sim) -> None:
    """load_resets_id=true: after 0x1011 'load' and a reset node 3 boots at the factory ID 1
    (1 Mbit/s), node ID and bitrate in EEPROM too; without it a load keeps them (node 4)."""
    assert sim.sim("init", "--nodes", "3-6").exit_code == 0
    sim.set(3, "load_resets_id=true")
    with running(sim) as rig:
        for n in (3, 4):
            assert rig.wire.sdo(n, LOAD_BYTES) == confirm(0x1011, 1)
            rig.wire.send(0x000, bytes([0x81, n]))
        rig.wire.settle(ping=4)
    a = sim.node(1)
    assert a["load_resets_id"] is True and a["eeprom"]["node_id"] == 1
    assert sim.node(4)["eeprom"]["node_id"] == 4


def test_knob_winding_temp(sim: Sim) -> None:
    """winding_temp=91: 0x2030 reads 91.0 and over-temperature (0x1000) latches at once."""
    sim.set(3, "winding_temp=91")
    a = sim.node(3)
    assert a["winding_temp_c"] == 91.0 and a["fault"]["hex"] == "0x1000"
    with running(sim) as rig:
        assert value_f32(rig.wire.sdo(3, upload(0x2030, 0))) == pytest.approx(91.0)


def test_knob_housing_temp(sim: Sim) -> None:
    """housing_temp=40: 0x2031 reads 40.0; no fault."""
    sim.set(3, "housing_temp=40")
    with running(sim) as rig:
        assert value_f32(rig.wire.sdo(3, upload(0x2031, 0))) == pytest.approx(40.0)
    assert not sim.node(3)["faulted"]


def test_knob_ambient_temp(sim: Sim) -> None:
    """ambient_temp=10: an idle joint cools toward it as simulated time passes."""
    sim.set(3, "ambient_temp=10", "winding_temp=60")
    with running(sim) as rig:
        rig.clock.advance(2000, step=100)
        winding = value_f32(rig.wire.sdo(3, upload(0x2030, 0)))
    assert 10.0 <= winding < 11.0
    assert sim.node(3)["ambient_temp_c"] == 10.0


def test_knob_supply_voltage(sim: Sim) -> None:
    """supply_voltage=30: 0x2032 reads 30.0 and under-voltage (0x2001) latches."""
    sim.set(3, "supply_voltage=30")
    with running(sim) as rig:
        assert value_f32(rig.wire.sdo(3, upload(0x2032, 0))) == pytest.approx(30.0)
        assert value_int(rig.wire.sdo(3, upload(0x2040, 0)), "<H") == 0x2001
    assert sim.node(3)["supply_voltage_v"] == 30.0


def test_knob_position(sim: Sim) -> None:
    """position=1: 0x6064 reads it in counts; position=4 (beyond ±π) latches 0x6000."""
    sim.set(1, "position=1")
    with running(sim) as rig:
        counts = value_int(rig.wire.sdo(1, upload(0x6064, 0)), "<i")
    tk = MODEL.model_for(0x0000A080)
    assert tk is not None and counts == tk.position_from_si(1.0)
    sim.set(1, "position=4")
    assert sim.node(1)["fault"]["hex"] == "0x6000"


def test_knob_load_torque(sim: Sim) -> None:
    """load_torque: an enabled joint in impedance mode holding 20 Nm with Kp 100 Nm/rad
    settles about 0.2 rad away from theta_ref."""
    sim.set(3, "control_mode=impedance", "kp=100", "kd=5", "load_torque=20")
    sim.set(3, "enabled=true")
    with running(sim) as rig:
        rig.clock.advance(3, step=0.05)
        counts = value_int(rig.wire.sdo(3, upload(0x6064, 0)), "<i")
    tk = MODEL.model_for(0x0000A080)
    assert tk is not None
    assert counts == pytest.approx(tk.position_from_si(0.2), rel=0.02)
    assert sim.node(3)["load_torque_nm"] == 20.0


def test_knob_controller(sim: Sim) -> None:
    """controller=true (what enabled=true sets): the enabled drive's watchdog stays fed;
    controller=false: 0x5000 latches once 500 ms pass without a command."""
    sim.set(3, "enabled=true")
    assert sim.node(3)["controller"] is True
    with running(sim) as rig:
        rig.clock.advance(2, step=0.05)
    assert sim.node(3)["fault"] is None
    sim.set(3, "controller=false")
    with running(sim) as rig:
        rig.clock.advance(0.4, step=0.05)
        assert sim_state(rig, 3) == 0x27  # still Operation Enabled at 400 ms
        rig.clock.advance(0.2, step=0.05)
        emcy = [d for cob, d in rig.wire.frames() if cob == 0x83]
    assert emcy == [struct.pack("<HBH3x", 0x8100, 0x11, 0x5000)]
    assert sim.node(3)["fault"]["hex"] == "0x5000"


# -- CiA 301 answers of an independent master's requests (DESIGN §8) -------------------------


def sim_state(rig: Rig, node: int) -> int:
    """The CiA 402 state bits of the node's statusword (mask 0x6F)."""
    return value_int(rig.wire.sdo(node, upload(0x6041, 0)), "<H") & 0x6F


@pytest.mark.parametrize(("request_", "answer"), [
    # a sub-index of a plain variable does not exist (upload and download)
    (upload(0x2010, 1), abort(0x2010, 1, 0x06090011)),
    (download(0x2010, 1, "<f", 30.0), abort(0x2010, 1, 0x06090011)),
    (upload(0x6041, 2), abort(0x6041, 2, 0x06090011)),
    # block upload and block download initiate: not supported, in both directions
    (bytes([0xA4, 0x08, 0x10, 0x00, 0x7F, 0x00, 0, 0]), abort(0x1008, 0, 0x05040001)),
    (bytes([0xC6, 0x10, 0x20, 0x00, 0x04, 0x00, 0, 0]), abort(0x2010, 0, 0x05040001)),
    # 0x6502: CSP, CSV and CST supported (bits 7, 8, 9)
    (upload(0x6502, 0), bytes([0x43, 0x02, 0x65, 0x00, 0x80, 0x03, 0x00, 0x00])),
])
def test_cia301_answers(rig: Rig, request_: bytes, answer: bytes) -> None:
    assert rig.wire.sdo(3, request_) == answer


# -- the fieldbus watchdog (DESIGN §8): what is a command ---------------------------------------


def _enable_by_controlword(wire: Wire, node: int) -> None:
    for cw in (0x06, 0x07, 0x0F):
        assert wire.sdo(node, download(0x6040, 0, "<H", cw)) == confirm(0x6040, 0)


def test_watchdog_ignores_sdo_reads_parameter_writes_sync_and_heartbeats(sim: Sim) -> None:
    """A drive enabled by a master that then sends only SDO reads, Kp writes, SYNC and its
    own heartbeat latches 0x5000 after 500 ms, in PRE-OPERATIONAL as in OPERATIONAL."""
    for node in (3, 4):
        sim.set(node, "enabled=true", "controller=false")
    with running(sim) as rig:
        wire = rig.wire
        wire.send(0x000, bytes([0x01, 4]))
        for _ in range(8):
            for node in (3, 4):
                wire.sdo(node, upload(0x6041, 0))
                wire.sdo(node, download(0x2010, 0, "<f", 30.0))
            wire.send(0x080, b"")
            wire.send(0x77F, b"\x05")  # a master's heartbeat
            rig.clock.advance(0.1)
    for node, nmt in ((3, "pre-operational"), (4, "operational")):
        a = sim.node(node)
        assert a["nmt_state"] == nmt and a["fault"]["hex"] == "0x5000", node
        assert a["ram"]["kp"] == 30.0


def test_watchdog_fed_by_controlword_writes(sim: Sim) -> None:
    """Enabled through the controlword and written every 100 ms: no timeout in 1 s; 600 ms
    without a write: 0x5000."""
    with running(sim) as rig:
        wire = rig.wire
        _enable_by_controlword(wire, 3)
        for _ in range(10):
            wire.sdo(3, download(0x6040, 0, "<H", 0x0F))
            rig.clock.advance(0.1)
        assert sim_state(rig, 3) == 0x27
        rig.clock.advance(0.6)
        assert sim_state(rig, 3) & 0x0F == 0x08  # FAULT
    assert sim.node(3)["fault"]["hex"] == "0x5000"


def test_watchdog_fed_by_rpdo_targets(sim: Sim) -> None:
    """In OPERATIONAL, enabled through RPDO1 and fed by RPDO2 (controlword + target
    position) at each SYNC every 100 ms: no timeout in 1 s."""
    with running(sim) as rig:
        wire = rig.wire
        wire.send(0x000, bytes([0x01, 3]))
        for cw in (0x06, 0x07, 0x0F):
            wire.send(0x203, struct.pack("<Hb", cw, 8))
        wire.settle(ping=1)
        assert sim_state(rig, 3) == 0x27
        for _ in range(10):
            wire.send(0x303, struct.pack("<Hi", 0x0F, 0))
            wire.send(0x080, b"")
            wire.settle(ping=1)  # taken before the clock moves on
            rig.clock.advance(0.1)
        assert sim_state(rig, 3) == 0x27
    a = sim.node(3)
    assert a["fault"] is None and a["controller"] is False


# -- PDOs and SYNC ------------------------------------------------------------------------------


def test_pdos_only_in_operational(rig: Rig) -> None:
    """PRE-OPERATIONAL: RPDOs ignored, no TPDO at SYNC. OPERATIONAL: TPDO1 once at the
    start, on each change (RPDO1 acts at once), TPDO2-4 at each SYNC."""
    wire = rig.wire
    wire.send(0x203, struct.pack("<Hb", 0x06, 9))
    wire.send(0x080, b"")
    seen = wire.settle(ping=1)
    assert [f for f in seen if 0x180 < f[0] < 0x580] == []
    assert sim_state(rig, 3) & 0x4F == 0x40  # the RPDO was not taken
    sw = value_int(wire.sdo(3, upload(0x6041, 0)), "<H")
    wire.send(0x000, bytes([0x01, 3]))
    assert (0x183, struct.pack("<Hb", sw, 8)) in wire.settle(ping=1)
    wire.send(0x203, struct.pack("<Hb", 0x06, 9))
    seen = wire.settle(ping=1)
    sw = value_int(wire.sdo(3, upload(0x6041, 0)), "<H")
    assert sw & 0x6F == 0x21  # Ready To Switch On
    assert (0x183, struct.pack("<Hb", sw, 9)) in seen  # CSV shown at once
    wire.send(0x080, b"")
    seen = wire.settle(ping=1)
    tpdos = {cob: d for cob, d in seen if 0x180 < cob < 0x500}
    assert tpdos == {0x283: struct.pack("<Hi", sw, 0), 0x383: struct.pack("<Hi", sw, 0),
                     0x483: struct.pack("<Hh", sw, 0)}  # the other nodes: pre-operational


def test_tpdo1_event_timer(rig: Rig) -> None:
    """TPDO1 (event-driven) repeats every 100 ms of its event timer without a change."""
    wire = rig.wire
    wire.send(0x000, bytes([0x01, 2]))
    wire.settle(ping=1)
    wire.frames()
    rig.clock.advance(0.5)
    assert 4 <= [cob for cob, _ in wire.frames()].count(0x182) <= 5


def test_synchronous_rpdo_is_taken_at_the_next_sync(rig: Rig) -> None:
    wire = rig.wire
    wire.send(0x000, bytes([0x01, 3]))
    wire.send(0x303, struct.pack("<Hi", 0x06, 0))
    wire.settle(ping=1)
    assert sim_state(rig, 3) & 0x4F == 0x40
    wire.send(0x080, b"")
    wire.settle(ping=1)
    assert sim_state(rig, 3) == 0x21


def test_rpdo_length_errors(rig: Rig) -> None:
    """Shorter than its mapping: not taken, EMCY 0x8210; longer: taken, EMCY 0x8220."""
    wire = rig.wire
    wire.send(0x000, bytes([0x01, 3]))
    wire.settle(ping=1)
    wire.send(0x203, struct.pack("<H", 0x06))
    seen = wire.settle(ping=1)
    assert [d[:2] for cob, d in seen if cob == 0x83] == [b"\x10\x82"]
    assert sim_state(rig, 3) & 0x4F == 0x40
    wire.send(0x203, struct.pack("<HbB", 0x06, 8, 0))
    seen = wire.settle(ping=1)
    assert [d[:2] for cob, d in seen if cob == 0x83] == [b"\x20\x82"]
    assert sim_state(rig, 3) == 0x21


def _w32(wire: Wire, node: int, index: int, sub: int, value: int) -> bytes | None:
    return wire.sdo(node, download(index, sub, "<I", value))


def _w8(wire: Wire, node: int, index: int, sub: int, value: int) -> bytes | None:
    return wire.sdo(node, download(index, sub, "<B", value))


def test_pdo_configuration_aborts(rig: Rig) -> None:
    """The CiA 301 rules of changing a PDO, each with its abort code."""
    w = rig.wire
    # a valid PDO's mapping and count are fixed
    assert _w32(w, 3, 0x1A03, 1, 0x20300020) == abort(0x1A03, 1, 0x06010000)
    assert _w8(w, 3, 0x1A03, 0, 0) == abort(0x1A03, 0, 0x06010000)
    # a valid PDO's CAN-ID, inhibit time; 29-bit IDs; RTR transmission types
    assert _w32(w, 3, 0x1803, 1, 0x4A3) == abort(0x1803, 1, 0x06090030)
    assert _w32(w, 3, 0x1803, 1, 0x20000483) == abort(0x1803, 1, 0x06090030)
    assert w.sdo(3, download(0x1803, 3, "<H", 10)) == abort(0x1803, 3, 0x06090030)
    assert _w8(w, 3, 0x1803, 2, 252) == abort(0x1803, 2, 0x06090030)
    assert _w8(w, 3, 0x1403, 2, 241) == abort(0x1403, 2, 0x06090030)
    assert _w8(w, 3, 0x1803, 0, 6) == abort(0x1803, 0, 0x06010002)
    assert w.sdo(3, upload(0x1803, 4)) == abort(0x1803, 4, 0x06090011)
    assert _w32(w, 3, 0x1005, 0, 0x40000080) == abort(0x1005, 0, 0x06090030)
    # not valid: the count to 0 first, then entries
    assert _w32(w, 3, 0x1803, 1, 0x80000483) == confirm(0x1803, 1)
    assert _w32(w, 3, 0x1803, 1, 0x80000701) == confirm(0x1803, 1)  # not valid: any ID
    assert _w32(w, 3, 0x1803, 1, 0x00000701) == abort(0x1803, 1, 0x06090030)  # restricted
    assert _w32(w, 3, 0x1A03, 1, 0x20300020) == abort(0x1A03, 1, 0x06010000)
    assert _w8(w, 3, 0x1A03, 0, 0) == confirm(0x1A03, 0)
    assert _w32(w, 3, 0x1A03, 1, 0x20100020) == abort(0x1A03, 1, 0x06040041)  # Kp
    assert _w32(w, 3, 0x1A03, 1, 0x60640010) == abort(0x1A03, 1, 0x06040041)  # length
    assert _w32(w, 3, 0x1A03, 1, 0x20990020) == abort(0x1A03, 1, 0x06020000)
    assert _w32(w, 3, 0x1A03, 1, 0x10180120) == abort(0x1A03, 1, 0x06040041)
    assert _w8(w, 3, 0x1A03, 0, 9) == abort(0x1A03, 0, 0x06040042)
    for sub in (1, 2, 3):
        assert _w32(w, 3, 0x1A03, sub, 0x60640020) == confirm(0x1A03, sub)
    assert _w8(w, 3, 0x1A03, 0, 3) == abort(0x1A03, 0, 0x06040042)  # 96 bits
    # an RPDO maps only what a master may write
    assert _w32(w, 3, 0x1403, 1, 0x80000503) == confirm(0x1403, 1)
    assert _w8(w, 3, 0x1603, 0, 0) == confirm(0x1603, 0)
    assert _w32(w, 3, 0x1603, 1, 0x60410010) == abort(0x1603, 1, 0x06040041)
    assert _w32(w, 3, 0x1603, 1, 0x20120020) == confirm(0x1603, 1)  # theta_ref
    # in OPERATIONAL the configuration is read only
    w.send(0x000, bytes([0x01, 3]))
    w.settle(ping=1)
    assert _w8(w, 3, 0x1800, 2, 1) == abort(0x1800, 2, 0x08000022)
    assert value_int(w.sdo(3, upload(0x1800, 2)), "<B") == 255


def _remap_tpdo4(w: Wire, node: int) -> None:
    """TPDO4: winding temperature (REAL32) every 2nd SYNC."""
    cob = 0x480 + node
    assert _w32(w, node, 0x1803, 1, 0x80000000 | cob) == confirm(0x1803, 1)
    assert _w8(w, node, 0x1A03, 0, 0) == confirm(0x1A03, 0)
    assert _w32(w, node, 0x1A03, 1, 0x20300020) == confirm(0x1A03, 1)
    assert _w8(w, node, 0x1A03, 0, 1) == confirm(0x1A03, 0)
    assert _w8(w, node, 0x1803, 2, 2) == confirm(0x1803, 2)
    assert _w32(w, node, 0x1803, 1, cob) == confirm(0x1803, 1)


def test_pdo_mapping_saved_reset_and_restored(rig: Rig) -> None:
    """A changed mapping is active at once, lost at a reset unless saved (0x1010), kept
    after a saved reset, and back to the EDS default after 'load' (0x1011) and a reset."""
    w = rig.wire

    def mapped() -> int:
        return value_int(w.sdo(3, upload(0x1A03, 1)))

    def reset() -> None:
        w.send(0x000, bytes([0x81, 3]))
        assert (0x703, b"\x00") in w.settle(ping=1)

    _remap_tpdo4(w, 3)
    assert mapped() == 0x20300020
    reset()
    assert mapped() == 0x60410010
    _remap_tpdo4(w, 3)
    assert w.sdo(3, SAVE_BYTES) == CONFIRM_SAVE
    reset()
    assert mapped() == 0x20300020
    assert value_int(w.sdo(3, upload(0x1803, 2)), "<B") == 2
    w.send(0x000, bytes([0x01, 3]))
    w.settle(ping=1)
    sent = []
    for _ in range(4):
        w.send(0x080, b"")
        sent += [d for cob, d in w.settle(ping=1) if cob == 0x483]
    assert sent == [struct.pack("<f", 25.0)] * 2  # every 2nd SYNC
    w.send(0x000, bytes([0x80, 3]))
    assert w.sdo(3, LOAD_BYTES) == confirm(0x1011, 1)
    reset()
    assert mapped() == 0x60410010


def test_default_cob_ids_follow_the_node_id(rig: Rig) -> None:
    """The pre-defined COB-IDs are $NODEID-relative: node 6 moved to 40 sends TPDO1 on
    0x1A8; a COB-ID set by hand stays."""
    w = rig.wire
    assert value_int(w.sdo(6, upload(0x1800, 1))) == 0x186
    assert _w32(w, 6, 0x1801, 1, 0x80000286) == confirm(0x1801, 1)
    assert _w32(w, 6, 0x1801, 1, 0x2A6) == confirm(0x1801, 1)
    assert w.sdo(6, download(0x2001, 0, "<B", 40)) == confirm(0x2001, 0)
    assert w.sdo(6, SAVE_BYTES) == CONFIRM_SAVE
    w.send(0x000, bytes([0x81, 6]))
    assert (0x728, b"\x00") in w.settle(ping=1)
    assert value_int(w.sdo(40, upload(0x1800, 1))) == 0x1A8
    assert value_int(w.sdo(40, upload(0x1400, 1))) == 0x228
    assert value_int(w.sdo(40, upload(0x1801, 1))) == 0x2A6


def test_knob_emcy_form(sim: Sim) -> None:
    """emcy_form: the standard form of DESIGN §3.2, the TK code itself (tk), or the CiA
    code without the TK one (bare), in EMCY, 0x603F and 0x1003 alike."""
    expected = {"standard": (struct.pack("<HBH3x", 0x2310, 0x03, 0x3000), 0x2310,
                             0x3000_2310),
                "tk": (struct.pack("<HBH3x", 0x3000, 0x03, 0), 0x3000, 0x0000_3000),
                "bare": (struct.pack("<HBH3x", 0x2310, 0x03, 0), 0x2310, 0x0000_2310)}
    for form, (emcy, error_code, entry) in expected.items():
        assert sim.sim("reset").exit_code == 0
        sim.set(3, f"emcy_form={form}")
        assert sim.node(3)["emcy_form"] == form
        assert sim.sim("inject", "3", "over-current", "--latch-only", "--after",
                       "0.01").exit_code == 0
        with running(sim) as rig:
            rig.clock.advance(0.05)
            assert [d for cob, d in rig.wire.frames() if cob == 0x83] == [emcy], form
            assert value_int(rig.wire.sdo(3, upload(0x603F, 0)), "<H") == error_code
            assert value_int(rig.wire.sdo(3, upload(0x1003, 1))) == entry
