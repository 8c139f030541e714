"""Device answers are input too (DESIGN §7, issue 10): short, empty and malformed frames,
NaN and impossible values, a second device answering first, a random flood. Each is
"invalid answer" (exit 5, or 6 for a read-back) or the job's own per-node account, never
an internal error (exit 1) and never a value written into a file.

The misbehaving devices are on the bus, not inside the tool: the sim's switches, a
canopen LocalNode built from the shipped TK EDS whose tau_sat holds NaN, and raw
responders on the test's own virtual channel.
"""

from __future__ import annotations

import json
import random
import struct
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from conftest import Served, Sim, check_schema

NAN = struct.pack("<f", float("nan"))
FAKE_ID = 7


class Responder:
    """A raw device on the test's channel: ``reply(cob_id, data)`` returns the frames it
    answers a request with (none: it stays silent)."""

    def __init__(self, channel: str, reply: Callable[[int, bytes], list[tuple[int, bytes]]],
                 bitrate: int = 1_000_000) -> None:
        import can

        self._bus = can.Bus(interface="virtual", channel=f"{channel}@{bitrate}")
        self._reply = reply
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        import can

        while not self._stop.is_set():
            msg = self._bus.recv(0.01)
            if msg is None:
                continue
            for cob, data in self._reply(msg.arbitration_id, bytes(msg.data)):
                self._bus.send(can.Message(arbitration_id=cob, data=data,
                                           is_extended_id=False))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self._bus.shutdown()


def _request(data: bytes) -> tuple[int, int, int]:
    """(command, index, sub) of an SDO request."""
    return data[0], int.from_bytes(data[1:3], "little"), data[3]


@pytest.fixture
def responder(sim: Sim) -> Iterator[Callable[..., Responder]]:
    made: list[Responder] = []

    def make(reply: Callable[[int, bytes], list[tuple[int, bytes]]]) -> Responder:
        r = Responder(sim.channel, reply)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


@pytest.fixture
def fake_tk(sim: Sim) -> Iterator[object]:
    """A device that identifies as a TK actuator (the shipped EDS, its vendor ID) at node 7,
    whose tau_sat (0x2013) holds NaN: a broken firmware's answer."""
    import can
    import canopen

    from tkcli.device.model import load_model

    canopen.Network.NOTIFIER_CYCLE = 0.01
    network = canopen.Network(can.Bus(interface="virtual", channel=f"{sim.channel}@1000000"))
    network.connect()
    node = canopen.LocalNode(FAKE_ID, load_model().eds_path)
    network.add_node(node)
    node.sdo[0x2013].raw = 1.0  # creates the entry; the bytes are replaced below
    node.set_data(0x2013, 0, NAN, check_writable=False)
    node.set_data(0x1018, 4, struct.pack("<I", 99_000_001), check_writable=False)
    yield node
    network.disconnect()


# -- short, empty, malformed ------------------------------------------------------------------


@pytest.mark.parametrize("length", [0, 2])
def test_short_or_empty_answer_is_invalid_answer_exit_5(sim: Sim, responder: Callable[
        ..., Responder], length: int) -> None:
    """`sdo read 7 0x1008` answered with a 2-byte or DLC-0 frame: exit 5 "invalid answer
    from node 7", not a struct.error (exit 1)."""
    responder(lambda cob, data: [(0x580 + FAKE_ID, bytes(length))]
              if cob == 0x600 + FAKE_ID else [])
    r = sim("sdo", "read", FAKE_ID, "0x1008")
    assert r.exit_code == 5, r.stderr
    assert f"invalid answer from node {FAKE_ID}" in r.stderr
    assert f"{length}-byte frame" in r.stderr
    assert r.stderr.count("\n") == 1


def test_malformed_answers_of_a_sim_node_are_exit_5_for_reads(sim: Sim) -> None:
    """The sim's own switch: every answer 2 bytes long. get, info, sdo read: exit 5."""
    sim.set(3, "malformed=true")
    for args in (("get", "3", "kp"), ("info", "3"), ("sdo", "read", "3", "0x1008")):
        r = sim(*args)
        assert r.exit_code == 5, (args, r.stderr)
        assert "invalid answer from node 3" in r.stderr


def test_wrong_toggle_in_a_segmented_upload_is_exit_5(sim: Sim, responder: Callable[
        ..., Responder]) -> None:
    """A segmented upload (0x1008) whose segment repeats the toggle bit: exit 5 naming it."""
    def reply(cob: int, data: bytes) -> list[tuple[int, bytes]]:
        if cob != 0x600 + FAKE_ID:
            return []
        cmd = data[0]
        if cmd == 0x40:  # initiate: segmented, 20 bytes
            return [(0x580 + FAKE_ID, bytes([0x41]) + data[1:4] + struct.pack("<I", 20))]
        if cmd & 0xE0 == 0x60:  # segment request: always answer with toggle 1
            return [(0x580 + FAKE_ID, bytes([0x10]) + b"ABCDEFG")]
        return []

    responder(reply)
    r = sim("sdo", "read", FAKE_ID, "0x1008", "--type", "str")
    assert r.exit_code == 5, r.stderr
    assert "toggle bit not alternated" in r.stderr


# -- NaN and impossible values -----------------------------------------------------------------


def test_nan_answer_never_reaches_a_file(sim: Sim, fake_tk: object) -> None:
    """A TK node whose tau_sat answers NaN: `get` is exit 5, `dump 7 -o` writes no file,
    `dump all -o` writes the others and lists node 7 (exit 7); no `.nan` anywhere."""
    r = sim("get", FAKE_ID, "tau_sat")
    assert r.exit_code == 5, r.stderr
    assert "not a finite number" in r.stderr

    r = sim("dump", FAKE_ID, "-o", "one.yaml")
    assert r.exit_code == 5, r.stderr
    assert not Path("one.yaml").exists()

    r = sim("dump", "all", "-o", "all.yaml", "--json")
    assert r.exit_code == 7, r.stderr
    check_schema(r.json)
    assert f"node {FAKE_ID}" in r.stderr
    text = Path("all.yaml").read_text()
    assert "nan" not in text.lower()
    assert sorted(int(k) for k in _nodes(text)) == [1, 2, 3, 4, 5, 6]
    # and the file it wrote is one apply takes
    assert sim("apply", "all.yaml", "--dry-run").exit_code == 0


def _nodes(text: str) -> list[object]:
    import yaml

    return list(yaml.safe_load(text)["nodes"])


def test_impossible_value_is_invalid_answer(sim: Sim, fake_tk: object) -> None:
    """A kp of -6.26e18 (outside the 0-500 the device enforces on every write): exit 5
    naming the value and the range, the value never printed as if it were one."""
    fake_tk.set_data(0x2010, 0, struct.pack("<f", -6.26e18),  # type: ignore[attr-defined]
                     check_writable=False)
    r = sim("get", FAKE_ID, "kp")
    assert r.exit_code == 5, r.stderr
    assert "kp reads -6.26e+18, which the device never holds" in r.stderr
    assert "kp = ?" in r.stdout  # no value, the reason beside it


def test_fake_duplicate_answering_first_is_never_printed(
        sim: Sim, responder: Callable[..., Responder]) -> None:
    """A fake device on ID 3 answers kp first with garbage (the real node is 30 ms slower):
    exit 5, and the garbage never reaches stdout."""
    sim.set(3, "latency_ms=30")

    def reply(cob: int, data: bytes) -> list[tuple[int, bytes]]:
        if cob == 0x603 and _request(data)[1:] == (0x2010, 0):
            return [(0x583, bytes([0x43, 0x10, 0x20, 0x00]) + struct.pack("<f", -6.26e18))]
        return []

    responder(reply)
    r = sim("get", "3", "kp")
    assert r.exit_code == 5, r.stderr
    assert "invalid answer from node 3" in r.stderr
    assert "e+18" not in r.stdout


def test_second_answer_makes_a_read_ambiguous(sim: Sim, responder: Callable[..., Responder])\
        -> None:
    """A fake duplicate that answers kp first with a plausible 42.0 (it stays silent on the
    identity reads, so the guard cannot see it): the real answer arrives too, and `get`
    says "ambiguous" (exit 5) instead of printing the first."""
    sim.set(3, "latency_ms=10")

    def reply(cob: int, data: bytes) -> list[tuple[int, bytes]]:
        if cob == 0x603 and _request(data)[1:] == (0x2010, 0):
            return [(0x583, bytes([0x43, 0x10, 0x20, 0x00]) + struct.pack("<f", 42.0))]
        return []

    responder(reply)
    for args in (("get", "3", "kp"), ("get", "3", "kp", "--json")):
        r = sim(*args)
        assert r.exit_code == 5, r.stderr
        assert "ambiguous: 2 answers to one request" in r.stderr
        assert "42" not in r.stdout
    r = sim("get", "3", "kd")  # what only one device answers is read as usual
    assert r.exit_code == 0 and r.stdout.strip() == "1.5"


# -- a random flood ----------------------------------------------------------------------------


class Flood:
    """Random frames (random IDs, lengths and bytes; SDO answers of the nodes included) as
    fast as one thread sends them."""

    def __init__(self, channel: str, seed: int) -> None:
        import can

        self._bus = can.Bus(interface="virtual", channel=f"{channel}@1000000")
        self._rng = random.Random(seed)
        self._stop = threading.Event()
        self.running = threading.Event()  # set once the flood is under way
        self.sent = 0
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        import can

        rng = self._rng
        while not self._stop.is_set():
            cob = rng.choice([rng.randrange(0x800), 0x580 + rng.randrange(1, 7)])
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
            self._bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
            self.sent += 1
            if self.sent == 20:
                self.running.set()
            self._stop.wait(0.0005)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self._bus.shutdown()


BUS_FILE = """format: tkcli-bus
version: 1
nodes:
""" + "".join(f"  {n}:\n    impedance:\n      kp: {40 + n}.0\n" for n in range(1, 7))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_flood_during_apply_save_is_never_exit_1(sim: Sim, seed: int) -> None:
    """`apply --save` while random frames flood the bus: whatever the flood breaks is a
    per-node account (0, 5, 6 or 7), never an internal error; what the account calls
    saved is in the EEPROM."""
    Path("arm.yaml").write_text(BUS_FILE)
    flood = Flood(sim.channel, seed)
    try:
        assert flood.running.wait(30), "the flood did not start"
        r = sim("apply", "arm.yaml", "--yes", "--save", "--json")
    finally:
        flood.close()
    assert r.exit_code != 1, r.stderr
    assert "internal error" not in r.stderr
    doc = r.json
    check_schema(doc)
    result = doc if r.exit_code == 0 else doc["error"].get("result")
    if result is None:
        return  # refused whole before any write (the identity reads were hit)
    eeprom = {n["node_id"]: n["eeprom"] for n in sim.nodes()}
    for o in result["nodes"]:
        if o["saved"]:
            assert eeprom[o["node_id"]]["kp"] == 40 + o["node_id"], o


# -- a rogue client through `tkcli sim serve` ----------------------------------------------------


ROGUE = r"""
import random, struct, sys, time
import can
bus = can.Bus(interface="remote", channel=sys.argv[1])
rng = random.Random(7)
deadline = time.monotonic() + float(sys.argv[2])
n = 0
while time.monotonic() < deadline:
    msg = bus.recv(0.0005)
    if msg is not None and 0x601 <= msg.arbitration_id <= 0x67F and rng.random() < 0.3:
        node = msg.arbitration_id - 0x600
        kind = rng.randrange(3)
        if kind == 0:    # malformed: too short
            data = bytes(rng.randrange(4))
        elif kind == 1:  # a segment with the wrong toggle
            data = bytes([0x10 | rng.randrange(0, 8, 2)]) + bytes(7)
        else:            # an answer to the right object with a garbage value
            value = struct.pack("<f", rng.uniform(-1e18, 1e18))
            data = bytes([0x43]) + bytes(msg.data[1:4]) + value
        bus.send(can.Message(arbitration_id=0x580 + node, data=data, is_extended_id=False))
    if rng.random() < 0.5:  # the flood
        bus.send(can.Message(arbitration_id=rng.randrange(0x800),
                             data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))),
                             is_extended_id=False))
    n += 1
bus.shutdown()
print(n)
"""


def test_rogue_client_through_sim_serve_never_makes_a_command_exit_1(
        served: Served) -> None:
    """A second client of `sim serve` answers requests with malformed frames, wrong toggle
    bits and garbage values, and floods random frames, while `scan`, `get` and
    `apply --save` run: each ends with its own code (a clean 0, 4, 5, 6, 7 or 9), never 1,
    never a traceback."""
    Path("arm.yaml").write_text(BUS_FILE)
    rogue = subprocess.Popen([sys.executable, "-c", ROGUE, served.url, "30"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        codes = []
        for args in (["scan"], ["get", "3", "kp"], ["apply", "arm.yaml", "--yes", "--save"],
                     ["scan", "--json"]):
            proc = subprocess.run([sys.executable, "-m", "tkcli", "-i", "remote", "-c", served.url,
                                   "--timeout", "0.2", *args], capture_output=True, text=True,
                                  timeout=120)
            assert proc.returncode != 1, (args, proc.stderr)
            assert "Traceback" not in proc.stderr, (args, proc.stderr)
            if "--json" in args:
                check_schema(json.loads(proc.stdout))
            codes.append(proc.returncode)
        assert set(codes) <= {0, 4, 5, 6, 7, 9}, codes
    finally:
        rogue.kill()
        rogue.communicate(timeout=20)
