"""The simulated wire (DESIGN §8): bit times, arbitration, collisions, error frames at a
mismatched bitrate, a full transmit queue; and the tool on it.

Timing is checked in the wire's own accounting on a bus clock of the test's own (its
``sleep`` moves time at once), never against the wall clock: which frame had the medium
when, for how many bits. A frame to be read is waited for with a generous bound only.
"""

from __future__ import annotations

import errno
import threading
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from conftest import Recorder, Sim, check_schema, invoke

from tkcli.device.canbits import frame_bits
from tkcli.errors import BusError
from tkcli.sim.wire import ERR_BIT, ERR_STUFF, TX_QUEUE, Wire, WirePort

BOUND = 5.0  # s: how long a frame that must come may take (never measured)
PROBE = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])


class BusClock:
    """Bus time that jumps when the medium sleeps: every frame's slot is exact."""

    def __init__(self) -> None:
        self.t = 0.0
        self._lock = threading.Lock()

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        with self._lock:
            self.t += max(0.0, seconds)

    def wait(self, cond: threading.Condition, seconds: float) -> None:
        cond.wait(seconds)


@pytest.fixture
def wire() -> Iterator[Wire]:
    w = Wire("test-wire", clock=BusClock())
    w.keep_log = True
    yield w
    w.stop()


def received(port: WirePort, count: int) -> list[can.Message]:
    out = []
    while len(out) < count:
        msg = port.recv(BOUND)
        assert msg is not None, f"only {len(out)} of {count} frames arrived"
        out.append(msg)
    return out


def test_bit_count_of_a_known_frame() -> None:
    """ID 0x000 with no data: 34 dominant bits from SOF to CRC (the CRC of zeros is 0),
    a stuff bit after every 5 of them (6), then 13 bits of delimiters, EOF, intermission."""
    assert frame_bits(0x000, b"") == 34 + 6 + 13
    # every frame lies between no stuffing and the worst case of CAN 2.0A
    for cob, data in [(0x601, PROBE), (0x7FF, b"\xff" * 8), (0x000, b"\x00" * 8),
                      (0x181, b"\x55" * 8), (0x70A, b"\x7f")]:
        n = len(data)
        assert 47 + 8 * n <= frame_bits(cob, data) <= 47 + 8 * n + (34 + 8 * n - 1) // 4


def test_each_frame_holds_the_medium_for_its_bit_time(wire: Wire) -> None:
    """Three frames at 250 kbit/s: each occupies bits/250000 s, one after the other."""
    rx = wire.open_port(250_000)
    tx = wire.controller("tool", 250_000)
    frames = [(0x601, PROBE), (0x602, PROBE), (0x000, bytes([0x81, 0]))]
    for cob, data in frames:
        wire.send(tx, cob, data)
    wire.start()
    got = received(rx, 3)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == frames
    log = wire.stats.log
    assert [(r, c, d) for r, c, d, *_ in log] == [(250_000, c, d) for c, d in frames]
    for (_, cob, data, bits, start, end), prev in zip(log, [None, *log]):
        assert bits == frame_bits(cob, data)
        assert end - start == pytest.approx(bits / 250_000)
        if prev is not None:
            assert start == pytest.approx(prev[5])  # back to back: no gap, no overlap
    assert wire.stats.bits == sum(frame_bits(c, d) for c, d in frames)
    assert wire.stats.busy_s == pytest.approx(wire.stats.bits / 250_000)


def test_arbitration_lowest_cob_id_first(wire: Wire) -> None:
    """Frames waiting together go out lowest COB-ID first, whoever queued them first; one
    controller's own frames keep their order (its queue is FIFO)."""
    rx = wire.open_port(1_000_000)
    a = wire.controller("a", 1_000_000)
    b = wire.controller("b", 1_000_000)
    c = wire.controller("c", 1_000_000)
    wire.send(a, 0x701, b"\x05")
    wire.send(b, 0x581, PROBE)
    wire.send(c, 0x080, b"\x00" * 8)
    wire.send(a, 0x001, b"\x00")  # behind a's 0x701 in a's queue
    wire.start()
    order = [m.arbitration_id for m in received(rx, 4)]
    assert order == [0x080, 0x581, 0x701, 0x001]


def test_identical_answers_on_one_id_are_one_frame(wire: Wire) -> None:
    """Two devices sending the same frame at once: one frame on the wire, as on a real
    bus (which is why a probe answer cannot count devices)."""
    rx = wire.open_port(1_000_000)
    for who in ("dev-a", "dev-b"):
        wire.send(wire.controller(who, 1_000_000), 0x583, PROBE)
    wire.send(wire.controller("other", 1_000_000), 0x584, PROBE)
    wire.start()
    got = received(rx, 2)
    assert [m.arbitration_id for m in got] == [0x583, 0x584]
    assert wire.stats.collisions == 0 and wire.stats.frames == 2


def test_different_answers_on_one_id_collide_then_both_arrive(wire: Wire) -> None:
    """Two devices answering one ID with different serials: bit errors (an error frame
    to every port each time) until both are error passive (16 collisions of 8 counts),
    then the dominant frame, then the other."""
    rx = wire.open_port(1_000_000)
    low = bytes([0x43, 0x18, 0x10, 0x04, 0x10, 0, 0, 0])
    high = bytes([0x43, 0x18, 0x10, 0x04, 0x90, 0, 0, 0])
    wire.send(wire.controller("dev-a", 1_000_000), 0x583, high)
    wire.send(wire.controller("dev-b", 1_000_000), 0x583, low)
    wire.start()
    got = received(rx, 18)
    errors, frames = got[:16], got[16:]
    assert all(m.is_error_frame and m.data[2] == ERR_BIT for m in errors)
    assert [bytes(m.data) for m in frames] == [low, high]
    assert wire.stats.collisions == 16


def test_frame_at_another_bitrate_is_an_error_frame(wire: Wire) -> None:
    """A port at 500k sees a 1M frame only as an error frame; the 1M port gets the frame;
    the sender gets error flags back from the active port at 500k; a listen-only port sees
    the error too but signals nothing."""
    at_1m = wire.open_port(1_000_000)
    at_500k = wire.open_port(500_000)
    listener = wire.open_port(250_000, listen_only=True)
    sender = wire.open_port(1_000_000)
    wire.start()
    sender.send(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
    assert bytes(received(at_1m, 1)[0].data) == b"\x05"
    for port in (at_500k, listener, sender):
        msg = received(port, 1)[0]
        assert msg.is_error_frame and msg.data[2] == ERR_STUFF
    assert wire.stats.error_frames == 2


def test_listen_only_port_cannot_send(wire: Wire) -> None:
    port = wire.open_port(500_000, listen_only=True)
    with pytest.raises(can.CanOperationError):
        port.send(can.Message(arbitration_id=0x601, data=PROBE, is_extended_id=False))
    assert wire.stats.frames == 0


def test_full_transmit_queue_raises_as_socketcan_does(wire: Wire) -> None:
    """The 11th frame into a queue of 10 that cannot drain: CanOperationError ENOBUFS."""
    port = wire.open_port(1_000_000)
    msg = can.Message(arbitration_id=0x601, data=PROBE, is_extended_id=False)
    for _ in range(TX_QUEUE):
        port.send(msg)
    with pytest.raises(can.CanOperationError) as info:
        port.send(msg)
    assert info.value.error_code == errno.ENOBUFS
    assert wire.stats.overflows == 1
    assert wire.busy()  # frames owed: a timeout must not count


def test_link_waits_out_a_full_queue_and_says_exit_3_when_it_never_drains() -> None:
    """The tool's send paces itself on ENOBUFS; a queue that never drains (nobody takes
    frames) is a bus error, exit 3."""
    from tkcli.device.model import load_model
    from tkcli.link import BusConfig, Link
    from tkcli.link.frames import sdo_upload

    stuck = Wire("test-stuck")  # never started: nothing leaves the queue
    link = Link(BusConfig("sim", "test-stuck", 1_000_000, 0.01, simulated=True), load_model())
    link.opener = stuck.open_port
    with link:
        for n in range(1, TX_QUEUE + 1):
            link.send(sdo_upload(n, 0x1000, 0))
        with pytest.raises(BusError) as info:
            link.send(sdo_upload(11, 0x1000, 0))
    assert info.value.exit_code == 3 and "transmit queue stays full" in info.value.message

    live = Wire("test-live")
    live.start()
    try:
        link = Link(BusConfig("sim", "test-live", 1_000_000, 0.3, simulated=True),
                    load_model())
        link.opener = live.open_port
        with link:
            for n in range(1, 128):
                link.send(sdo_upload(n, 0x1000, 0))
        assert live.stats.overflows > 0  # the burst filled the queue; pacing took over
    finally:
        live.stop()
    assert live.stats.frames == 127


def test_instant_wire_counts_bits_without_taking_time() -> None:
    w = Wire("test-instant", mode="instant")
    rx = w.open_port(1_000_000)
    w.send(w.controller("x", 1_000_000), 0x601, PROBE)
    assert rx.recv(0) is not None  # delivered within send
    assert w.stats.bits == frame_bits(0x601, PROBE)


# -- the tool on the timed wire ----------------------------------------------------------------


def test_sim_init_wire_instant_is_kept_in_the_state(sim: Sim) -> None:
    r = sim.sim("init", "--wire", "instant", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["wire"] == "instant"
    status = sim.sim("status", "--json").json
    assert status["wire"] == "instant"
    assert sim("scan").exit_code == 0
    assert sim.sim("init").exit_code == 0
    assert sim.sim("status", "--json").json["wire"] == "timed"


def test_duplicate_id_found_although_the_probe_answers_merge(sim: Sim) -> None:
    """On the timed wire the two devices' identical probe answers are one frame; their
    serials collide and both arrive: the scan still exits 9 naming both."""
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    r = sim("scan", "--json")
    assert r.exit_code == 9, r.stderr
    result = r.json["error"]["result"]
    check_schema(result)
    node3 = next(n for n in result["nodes"] if n["node_id"] == 3)
    assert node3["shared"] is True and node3["serials"] == serials


def test_wrong_bitrate_scan_sees_error_frames_and_exits_4(sim: Sim) -> None:
    """-b 500k on a 1M bench: the actuators answer every probe with error flags; nothing
    is found, exit 4, and the hint says the bus runs at another bitrate (-b auto)."""
    r = invoke("-i", "sim", "-c", sim.channel, "-b", "500k", "scan", "--range", "1-10")
    assert r.exit_code == 4
    assert "error frames" in r.stderr and "-b auto" in r.stderr


def test_thread_switch_interval_restored_after_overlapping_wires() -> None:
    """The timed wire shortens the interpreter's switch interval while any runs, and the
    last one to stop puts the caller's value back."""
    import sys

    before = sys.getswitchinterval()
    a, b = Wire("test-switch-a"), Wire("test-switch-b")
    a.start()
    b.start()
    a.stop()
    assert sys.getswitchinterval() <= 0.001
    b.stop()
    assert sys.getswitchinterval() == before


def test_a_node_whose_backup_cannot_be_written_gets_no_frame(sim: Sim, recorder: Recorder,
                                                              isolated: Path) -> None:
    """Backups are written while the bus serves the nodes already backed up; a node's
    first write waits for its own backup, so a backup that fails leaves that node
    untouched (no download at all) and says why."""
    state = isolated / "state" / "tkcli"
    state.mkdir(parents=True, exist_ok=True)
    (state / "backups").write_text("not a directory", encoding="utf-8")
    r = sim("set-impedance", "1-3", "--kp", "31", "--save", "--yes")
    assert r.exit_code != 0
    assert "cannot write the backup of node" in r.stderr
    for n in (1, 2, 3):
        assert recorder.downloads(n) == []
        assert sim.node(n)["ram"]["kp"] == 20.0
