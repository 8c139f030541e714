"""The buses file ($XDG_CONFIG_HOME/tkcli/buses.yaml) and --bus / TKCLI_BUS (DESIGN §4)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import Recorder, Sim, check_schema, invoke


def write_buses(home: Path, text: str) -> Path:
    path = home / "config" / "tkcli" / "buses.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def good(channel: str) -> str:
    return f"""\
format: tkcli-buses
version: 1
buses:
  arm: {{interface: sim, channel: {channel}, bitrate: 1M}}
  hand: {{interface: sim, channel: {channel}, bitrate: 500k}}
"""


def test_bus_from_the_file_before_or_after_the_command(
        two_buses: Sim, isolated: Path, bus_recorders: dict[str, Recorder],
        monkeypatch: pytest.MonkeyPatch) -> None:
    write_buses(isolated, good(two_buses.channel))
    r = invoke("--bus", "hand", "scan", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert [n["node_id"] for n in r.json["nodes"]] == [1, 2, 3]
    assert bus_recorders["arm"].tool_frames() == []
    r = invoke("get", "6", "kp", "--bus", "arm", "--json")
    assert r.exit_code == 0, r.stderr
    monkeypatch.setenv("TKCLI_BUS", "hand")
    r = invoke("get", "3", "kp", "--json")
    assert r.exit_code == 0, r.stderr
    assert invoke("get", "6", "kp").exit_code == 4  # the hand has no node 6


def test_without_bus_the_file_is_not_read(sim: Sim, isolated: Path) -> None:
    write_buses(isolated, "not: [valid")
    assert sim("scan").exit_code == 0


@pytest.mark.parametrize("change, line, key, words", [
    (("  hand: {interface: sim, ", "  hand: {"), 5, "buses.hand.interface",
     "missing"),
    (("  hand:", "  arm:"), 5, "buses.arm", "duplicate key"),
    (("bitrate: 500k", "bitrate: 300k"), 5, "buses.hand.bitrate", "300"),
    (("interface: sim, channel", "interface: socketcann, channel"), 4,
     "buses.arm.interface", "socketcan"),
    (("bitrate: 1M}", "bitrate: 1M, speed: 3}"), 4, "buses.arm.speed", "unknown key"),
])
def test_bad_buses_files_exit_2_with_file_line_key_and_no_frame(
        two_buses: Sim, isolated: Path, bus_recorders: dict[str, Recorder],
        change: tuple[str, str], line: int, key: str, words: str) -> None:
    path = write_buses(isolated, good(two_buses.channel).replace(*change))
    r = invoke("--bus", "arm", "scan", "--json")
    assert r.exit_code == 2, r.stderr
    err = r.json["error"]
    check_schema(r.json)
    assert err["file"] == str(path) and err["line"] == line and err["key"] == key
    assert words in err["message"]
    assert all(rec.tool_frames() == [] for rec in bus_recorders.values())


def test_unknown_bus_exit_2_naming_the_file_and_its_buses(
        two_buses: Sim, isolated: Path, bus_recorders: dict[str, Recorder]) -> None:
    path = write_buses(isolated, good(two_buses.channel))
    r = invoke("--bus", "leg", "scan", "--json")
    assert r.exit_code == 2
    err = r.json["error"]
    assert err["file"] == str(path) and err["line"] == 3 and err["key"] == "buses.leg"
    assert "arm, hand" in err["message"]
    assert all(rec.tool_frames() == [] for rec in bus_recorders.values())
    r = invoke("--bus", "arm,leg", "scan")
    assert r.exit_code == 2 and "leg" in r.stderr


def test_no_buses_file_and_no_sim_is_exit_2(isolated: Path) -> None:
    r = invoke("--bus", "arm", "scan")
    assert r.exit_code == 2
    assert "buses.yaml" in r.stderr


def test_a_robot_file_gives_its_buses_the_same_way(tmp_path: Path) -> None:
    from tkcli.device.model import load_model
    from tkcli.ops import buses_file

    path = tmp_path / "robot.yaml"
    path.write_text("""\
tkcli-robot: 1
name: r
buses:
  arm: {interface: socketcan, channel: can0, bitrate: 1M}
  hand: {interface: sim, bitrate: 500k}
factory: {node_id: 1, bitrate: 1M}
joints:
  a: {node_id: 1, model: TK-A80, bus: arm}
  b: {node_id: 2, model: TK-A80, bus: hand}
""")
    got = buses_file.load(path, load_model())
    assert [(b.name, b.interface, b.channel, b.bitrate) for b in got.buses.values()] == \
        [("arm", "socketcan", "can0", 1_000_000), ("hand", "sim", None, 500_000)]
    with pytest.raises(Exception) as exc:
        got.get("leg")
    assert "leg" in str(exc.value) and "arm, hand" in str(exc.value)
