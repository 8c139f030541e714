"""scan's edges (issue 10 "Exit 0 that is not true", issue 15 item 5): heard-only nodes,
the wrong bitrate, duplicates, the bus time and floor, --expect-firmware."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import can
import pytest
from conftest import Recorder, Sim, check_schema

DEFAULT_FIRMWARE = {"2.4.1": [1, 2, 4, 5], "2.4.0": [3], "2.3.2": [6]}


@pytest.fixture
def spoofer(sim: Sim) -> Iterator[None]:
    """Heartbeats of IDs 7-127 (pre-operational) on the bench's 1M channel, all the time:
    frames that no node sends."""
    bus = can.Bus(interface="virtual", channel=f"{sim.channel}@1000000")
    stop = threading.Event()

    def spoof() -> None:
        while not stop.is_set():
            for n in range(7, 128):
                bus.send(can.Message(arbitration_id=0x700 + n, data=b"\x7f",
                                     is_extended_id=False))
            stop.wait(0.05)

    t = threading.Thread(target=spoof, daemon=True)
    t.start()
    yield
    stop.set()
    t.join(5)
    bus.shutdown()


def test_spoofed_heartbeats_are_heard_only_never_found(sim: Sim, spoofer: None) -> None:
    """121 heartbeats from IDs nobody answers on: not "127 node(s) found", not exit 0;
    they are listed as heard only (probed twice), the six actuators as found."""
    r = sim("scan", "--json")
    assert r.exit_code == 7, r.stderr
    doc = r.json["error"]["result"]
    check_schema(doc)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert [h["node_id"] for h in doc["heard_only"]] == list(range(7, 128))
    assert all(h["heard"] == ["heartbeat"] for h in doc["heard_only"])
    r = sim("scan")
    assert r.exit_code == 7
    assert "6 node(s) found" in r.stdout and "127 node(s)" not in r.stdout
    assert "heard only" in r.stdout and "heard only" in r.stderr


def test_scan_at_the_wrong_rate_after_set_baud_all_exits_4_with_the_hint(sim: Sim) -> None:
    """After `set-baud all 500k` without -b the tool still opens the bench's 1M: nothing
    answers, exit 4, the hint names -b auto; at 500k everything is found."""
    r = sim("set-baud", "all", "500k", "--yes")
    assert r.exit_code == 0, r.stderr
    r = sim("scan", "--json")
    assert r.exit_code == 4
    check_schema(r.json)
    assert r.json["error"]["type"] == "no_response"
    assert "-b auto" in (r.json["error"]["hint"] or "")
    assert r.json["error"]["result"]["nodes"] == []


def test_scan_reports_bus_time_beside_its_floor(sim: Sim, recorder: Recorder) -> None:
    """The floor is the wire time of the scan's own frames (every probe and request it
    sent, every SDO answer) plus its listen windows; the bus time is at least that."""
    from tkcli.device.canbits import frame_bits

    r = sim("scan", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    bus = r.json["bus_time"]
    ours = [f for f in recorder.frames if 0x580 < f[1] < 0x680]  # requests and answers
    assert bus["frames"] == len(ours)
    assert bus["bits"] == sum(frame_bits(f[1], f[2]) for f in ours)
    assert bus["bitrate"] == 1_000_000
    assert bus["wire_s"] == pytest.approx(bus["bits"] / 1_000_000, abs=1e-6)
    assert bus["floor_s"] == pytest.approx(bus["wire_s"] + bus["waits_s"], abs=1e-6)
    assert bus["waits_s"] > 0 and bus["bus_time_s"] >= bus["wire_s"]
    assert "floor" in sim("scan").stdout


def test_mixed_firmware_warns_in_the_human_output(sim: Sim) -> None:
    r = sim("scan")
    assert r.exit_code == 0, r.stderr
    assert "firmware versions differ" in r.stderr
    assert "2.4.1 on node(s) 1-2,4-5" in r.stderr and "2.3.2 on node(s) 6" in r.stderr
    doc = sim("scan", "--json").json
    check_schema(doc)
    assert doc["firmware_versions"] == DEFAULT_FIRMWARE


@pytest.mark.parametrize(("spec", "outside"), [
    (">=2.4.0", [6]),
    ("==2.4.1", [3, 6]),
    (">=2.3,<2.4.1", [1, 2, 4, 5]),
    (">=2.3.0", []),
])
def test_expect_firmware(sim: Sim, spec: str, outside: list[int]) -> None:
    """Exit 9 listing every TK actuator outside SPEC; inside it, exit 0."""
    r = sim("scan", "--expect-firmware", spec, "--json")
    if not outside:
        assert r.exit_code == 0, r.stderr
        check_schema(r.json)
        assert r.json["expect_firmware"] == {"spec": spec, "outside": [], "ok": True}
        return
    assert r.exit_code == 9, r.stderr
    err = r.json["error"]
    check_schema(r.json)
    assert err["type"] == "mismatch" and err["outside"] == outside
    assert err["result"]["expect_firmware"]["outside"] == outside
    human = sim("scan", "--expect-firmware", spec)
    assert human.exit_code == 9
    for n in outside:
        assert f"node {n}: firmware" in human.stderr


@pytest.mark.parametrize("spec", ["2.4", "=>2.4.0", "latest", ">=2.4.0,", ">=2.300.0"])
def test_bad_firmware_spec_exits_2_without_frames(sim: Sim, recorder: Recorder,
                                                  spec: str) -> None:
    r = sim("scan", "--expect-firmware", spec)
    if spec == "2.4":  # a bare version means ==2.4.0
        assert r.exit_code == 9
        return
    assert r.exit_code == 2, r.stderr
    assert ("firmware" in r.stderr and "allowed" in r.stderr) or "0 to 255" in r.stderr
    assert recorder.tool_frames() == []
