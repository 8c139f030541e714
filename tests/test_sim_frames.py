"""The virtual actuator on the wire: exact frames for NMT, heartbeat, SDO aborts, EEPROM."""

from __future__ import annotations

import itertools
import queue
import struct
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from tkcli.device.model import load_model
from tkcli.sim import store
from tkcli.sim.bench import Bench
from tkcli.sim.session import sim_session, unique_channel


class Wire:
    """A raw CAN master on the simulated bus: send frames, wait for exact answers."""

    def __init__(self, channel: str, rate: int = 1_000_000) -> None:
        self.bus = can.Bus(interface="virtual", channel=f"{channel}@{rate}")
        self.rx: queue.Queue[can.Message] = queue.Queue()
        self.notifier = can.Notifier(self.bus, [self.rx.put], timeout=0.01)

    def send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def expect(self, cob_id: int, timeout: float = 0.5) -> bytes | None:
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = self.rx.get(timeout=left)
            except queue.Empty:
                return None
            if msg.arbitration_id == cob_id:
                return bytes(msg.data)
        return None

    def sdo(self, node: int, request: bytes) -> bytes | None:
        self.drain()
        self.send(0x600 + node, request)
        return self.expect(0x580 + node)

    def drain(self) -> None:
        while not self.rx.empty():
            self.rx.get_nowait()

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[tuple[Bench, Wire]]:
    path = tmp_path / "state.json"
    name = unique_channel()
    with sim_session(path, load_model(), name=name) as b:
        wire = Wire(name)
        try:
            yield b, wire
        finally:
            wire.close()


def upload(index: int, sub: int) -> bytes:
    return struct.pack("<BHB4x", 0x40, index, sub)


def download(index: int, sub: int, fmt: str, value: object) -> bytes:
    data = struct.pack(fmt, value)
    return struct.pack("<BHB", 0x23 | ((4 - len(data)) << 2), index, sub) + data.ljust(4, b"\0")


def abort(index: int, sub: int, code: int) -> bytes:
    return struct.pack("<BHBI", 0x80, index, sub, code)


def test_reset_node_sends_boot_up_then_preop_heartbeat(bench: tuple[Bench, Wire]) -> None:
    """NMT reset node: boot-up 0x700+id [00], then heartbeats with 7F (pre-operational)."""
    _, wire = bench
    assert wire.sdo(3, download(0x1017, 0, "<H", 20)) == bytes([0x60, 0x17, 0x10, 0, 0, 0, 0, 0])
    wire.drain()
    wire.send(0x000, bytes([0x81, 3]))
    assert wire.expect(0x703) == b"\x00"
    # reset node reloads EEPROM: the unsaved 20 ms heartbeat is back at the saved 1000 ms
    hb = wire.expect(0x703, timeout=1.5)
    assert hb == b"\x7f"


def test_heartbeat_period_follows_0x1017(bench: tuple[Bench, Wire]) -> None:
    """With 0x1017 = 20 ms the node sends heartbeats about every 20 ms."""
    _, wire = bench
    wire.sdo(2, download(0x1017, 0, "<H", 20))
    wire.drain()
    stamps = []
    deadline = time.monotonic() + 0.25
    while time.monotonic() < deadline:
        if wire.expect(0x702, timeout=0.1) == b"\x7f":
            stamps.append(time.monotonic())
    gaps = [b2 - a for a, b2 in itertools.pairwise(stamps)]
    assert len(gaps) >= 5
    assert 0.010 <= sorted(gaps)[len(gaps) // 2] <= 0.035


def test_nmt_start_stop_and_no_sdo_in_stopped(bench: tuple[Bench, Wire]) -> None:
    """STOPPED answers no SDO; its heartbeat says 04; start brings SDO back (05)."""
    _, wire = bench
    wire.sdo(4, download(0x1017, 0, "<H", 20))
    wire.send(0x000, bytes([0x02, 4]))
    assert wire.expect(0x704, timeout=0.2) == b"\x04"
    assert wire.sdo(4, upload(0x1000, 0)) is None
    wire.send(0x000, bytes([0x01, 4]))
    assert wire.expect(0x704, timeout=0.2) == b"\x05"
    assert wire.sdo(4, upload(0x1000, 0)) == bytes([0x43, 0, 0x10, 0, 0x92, 0x01, 0x02, 0])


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
def test_abort_codes(bench: tuple[Bench, Wire], request_: bytes, answer: bytes) -> None:
    """Each refused request gets the CiA 301 abort code it deserves."""
    _, wire = bench
    assert wire.sdo(3, request_) == answer


def test_tau_sat_limited_to_the_model(bench: tuple[Bench, Wire]) -> None:
    """A TK-A40 (node 4) refuses tau_sat 60 Nm; a TK-A80 (node 1) takes it."""
    _, wire = bench
    assert wire.sdo(4, download(0x2013, 0, "<f", 60.0)) == abort(0x2013, 0, 0x06090031)
    assert wire.sdo(1, download(0x2013, 0, "<f", 60.0))[:1] == b"\x60"  # type: ignore[index]


def test_store_parameters_survive_reset_node(bench: tuple[Bench, Wire]) -> None:
    """Write kp, store with 'save' (73 61 76 65), reset node: kp is kept."""
    _, wire = bench
    assert wire.sdo(2, download(0x2010, 0, "<f", 35.0))[:1] == b"\x60"  # type: ignore[index]
    save = bytes([0x23, 0x10, 0x10, 0x01]) + b"save"
    assert wire.sdo(2, save) == bytes([0x60, 0x10, 0x10, 0x01, 0, 0, 0, 0])
    wire.send(0x000, bytes([0x81, 2]))
    assert wire.expect(0x702) == b"\x00"
    assert wire.sdo(2, upload(0x2010, 0)) == bytes([0x43, 0x10, 0x20, 0]) + struct.pack("<f", 35)


def test_unsaved_value_is_lost_on_reset_node(bench: tuple[Bench, Wire]) -> None:
    """Without 'save', reset node reloads the EEPROM value (20.0)."""
    _, wire = bench
    wire.sdo(2, download(0x2010, 0, "<f", 35.0))
    wire.send(0x000, bytes([0x81, 2]))
    assert wire.expect(0x702) == b"\x00"
    assert wire.sdo(2, upload(0x2010, 0))[4:] == struct.pack("<f", 20.0)  # type: ignore[index]


def test_restore_defaults_takes_effect_at_the_next_reset(bench: tuple[Bench, Wire]) -> None:
    """'load' (6C 6F 61 64) then reset: factory gains; node ID and bitrate are kept."""
    _, wire = bench
    wire.sdo(5, download(0x2010, 0, "<f", 99.0))
    wire.sdo(5, bytes([0x23, 0x10, 0x10, 0x01]) + b"save")
    assert wire.sdo(5, bytes([0x23, 0x11, 0x10, 0x01]) + b"load")[:1] == b"\x60"  # type: ignore[index]
    assert wire.sdo(5, upload(0x2010, 0))[4:] == struct.pack("<f", 99.0)  # type: ignore[index]
    wire.send(0x000, bytes([0x81, 5]))
    assert wire.expect(0x705) == b"\x00"
    assert wire.sdo(5, upload(0x2010, 0))[4:] == struct.pack("<f", 20.0)  # type: ignore[index]


def test_store_capability_reads_1(bench: tuple[Bench, Wire]) -> None:
    """0x1010:1 reads as the capability word (saves on command), not as the signature."""
    _, wire = bench
    wire.sdo(1, bytes([0x23, 0x10, 0x10, 0x01]) + b"save")
    assert wire.sdo(1, upload(0x1010, 1)) == bytes([0x43, 0x10, 0x10, 0x01, 1, 0, 0, 0])


def test_node_id_takes_effect_at_reset_communication(bench: tuple[Bench, Wire]) -> None:
    """A written 0x2001 is pending; after reset communication the node boots at the new ID."""
    _, wire = bench
    assert wire.sdo(6, download(0x2001, 0, "<B", 40))[:1] == b"\x60"  # type: ignore[index]
    assert wire.sdo(6, upload(0x1000, 0)) is not None  # still at 6
    wire.drain()
    wire.send(0x000, bytes([0x82, 6]))
    assert wire.expect(0x728) == b"\x00"
    assert wire.sdo(6, upload(0x1000, 0), ) is None
    assert wire.sdo(40, upload(0x2001, 0)) == bytes([0x4F, 0x01, 0x20, 0, 40, 0, 0, 0])


def test_segmented_upload_of_the_device_name(bench: tuple[Bench, Wire]) -> None:
    """0x1008 (longer than 4 bytes) comes as a segmented upload."""
    _, wire = bench
    first = wire.sdo(1, upload(0x1008, 0))
    assert first is not None and first[0] == 0x41
    size = struct.unpack_from("<I", first, 4)[0]
    wire.send(0x601, bytes([0x60, 0, 0, 0, 0, 0, 0, 0]))
    seg = wire.expect(0x581)
    assert seg is not None and seg[0] & 0xE0 == 0
    assert size == len("TK-A80 actuator")


def test_broadcast_reset_boots_every_node(bench: tuple[Bench, Wire]) -> None:
    """NMT reset to node 0 resets all six; six boot-ups arrive."""
    _, wire = bench
    wire.drain()
    wire.send(0x000, bytes([0x81, 0]))
    booted = {n for n in range(1, 7) if wire.expect(0x700 + n, timeout=0.3) == b"\x00"}
    assert booted == {1, 2, 3, 4, 5, 6}


def test_latency_delays_answers(tmp_path: Path) -> None:
    """latency_ms delays each SDO answer by about that much."""
    model = load_model()
    path = tmp_path / "s.json"
    bench_state = store.load(path, model)
    bench_state.actuators[0].latency_ms = 30
    store.save(path, bench_state)
    name = unique_channel()
    with sim_session(path, model, name=name):
        wire = Wire(name)
        try:
            t = time.monotonic()
            assert wire.sdo(1, upload(0x1000, 0)) is not None
            assert 0.025 <= time.monotonic() - t <= 0.2
        finally:
            wire.close()
