"""The tool-side safety rules of DESIGN §5 and §7 that issue 10 adds or completes.

- restore-defaults keeps node ID and bitrate: also on firmware whose 0x1011 'load' resets
  them (sim knob ``load_resets_id``), where the node is found by its serial and given them
  back, except where another device shares the ID it landed on;
- ``--include-id-and-bitrate`` restores them as a set-node-id transaction: one node, the
  factory ID probed free first, verified there, rolled back before the load on failure;
- a reset of an enabled drive is refused (exit 9) by set-baud as by the other resets.
"""

from __future__ import annotations

import pytest
from conftest import LOAD_BYTES, Recorder, Sim, check_schema, plan_frames


def _by_serial(sim: Sim) -> dict[int, dict[str, object]]:
    return {int(str(a["serial"])): a for a in sim.nodes()}


def _serial_at(sim: Sim, node: int) -> int:
    return int(str(sim.node(node)["serial"]))


# -- restore-defaults keeps node ID and bitrate ------------------------------------------------


def test_firmware_whose_load_resets_the_id_gets_it_back(sim: Sim) -> None:
    """The load put node 3 at the factory ID 1 (free here): found by its serial there,
    0x2001 = 3 written back and saved, reset, verified at 3 with the factory gains."""
    assert sim.sim("init", "--nodes", "2-6").exit_code == 0
    sim.set(3, "kp=40", "load_resets_id=true")
    serial = _serial_at(sim, 3)
    # the boot-up on ID 3 never comes (it boots on ID 1): a short wait for it
    r = sim("restore-defaults", "3", "--yes", "--json", "--boot-timeout", "0.3")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    (node,) = doc["nodes"]
    assert node["status"] == "restored" and node["put_back"] is True
    assert node["now_node_id"] == 3 and node["values"]["kp"] == 20.0
    a = _by_serial(sim)[serial]
    assert a["node_id"] == 3
    assert a["eeprom"]["node_id"] == 3 and a["eeprom"]["kp"] == 20.0  # type: ignore[index]


def test_load_that_lands_on_an_occupied_id_is_reported_not_written(sim: Sim,
                                                                   recorder: Recorder) -> None:
    """The factory ID 1 belongs to node 1: after the reset node 3 shares it. Nothing is
    written to ID 1 (it would move both); exit 9 naming both serials and where it is."""
    sim.set(3, "load_resets_id=true")
    first, third = _serial_at(sim, 1), _serial_at(sim, 3)
    r = sim("restore-defaults", "3", "--yes", "--json", "--boot-timeout", "0.3")
    assert r.exit_code == 9, r.stderr
    check_schema(r.json)
    assert f"node ID 1 now, which another device uses too (serials {first}, {third})" \
        in r.stderr
    assert recorder.downloads(node=1) == []
    (node,) = r.json["error"]["result"]["nodes"]
    assert node["found_at"] == [1] and node["status"] == "failed"


# -- --include-id-and-bitrate ----------------------------------------------------------------


def test_include_moves_the_node_to_the_factory_id_verified(sim: Sim, recorder: Recorder) -> None:
    """Node 3 (kp 40, at 1M) with ID 1 free: 0x2001 = 1 written, read back, saved, then the
    load and the reset; verified by its serial at node 1. The frames are the plan's."""
    assert sim.sim("init", "--nodes", "2-6").exit_code == 0
    sim.set(3, "kp=40", "heartbeat=100")  # the free-ID check listens one heartbeat period
    serial = _serial_at(sim, 3)
    dry = sim("restore-defaults", "3", "--include-id-and-bitrate", "--dry-run", "--json")
    assert dry.exit_code == 0, dry.stderr
    check_schema(dry.json)
    recorder.clear()
    r = sim("restore-defaults", "3", "--include-id-and-bitrate", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["include_id_and_bitrate"] is True
    (node,) = r.json["nodes"]
    assert node["now_node_id"] == 1 and node["values"]["kp"] == 20.0
    assert node["prepared"]["saved"] is True
    assert recorder.sent() == plan_frames(dry.json)
    a = _by_serial(sim)[serial]
    assert a["node_id"] == 1 and a["eeprom"]["node_id"] == 1  # type: ignore[index]
    human = sim("-b", "1M", "info", "1")
    assert human.exit_code == 0 and str(serial) in human.stdout


def test_include_is_refused_where_the_factory_id_is_taken(sim: Sim, recorder: Recorder) -> None:
    """Node 1 exists: exit 2 naming it, nothing written."""
    r = sim("restore-defaults", "3", "--include-id-and-bitrate", "--yes")
    assert r.exit_code == 2, r.stderr
    assert "node ID 1 is already in use" in r.stderr
    assert recorder.downloads() == []


@pytest.mark.parametrize("nodes", ["all", "2-3", "2,4"])
def test_include_takes_one_node(sim: Sim, recorder: Recorder, nodes: str) -> None:
    r = sim("restore-defaults", nodes, "--include-id-and-bitrate", "--yes")
    assert r.exit_code == 2, r.stderr
    assert "one node at a time" in r.stderr
    assert recorder.tool_frames() == []


def test_include_from_another_bitrate_ends_at_the_factory_rate(sim: Sim) -> None:
    """A bench at 500k: node 3 ends as node 1 at 1M (the factory rate), verified there."""
    assert sim.sim("init", "--nodes", "2-6", "--bitrate", "500k").exit_code == 0
    serial = _serial_at(sim, 3)
    r = sim("restore-defaults", "3", "--include-id-and-bitrate", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    (node,) = r.json["nodes"]
    assert node["now_node_id"] == 1 and node["now_bitrate"] == 1_000_000
    a = _by_serial(sim)[serial]
    assert a["node_id"] == 1 and a["baud"] == 2  # the index of 1M


def test_include_failing_before_the_load_rolls_back(sim: Sim, recorder: Recorder) -> None:
    """The save of the factory ID is refused: 0x2001 = 3 goes back, no load, no reset;
    the node stays node 3."""
    assert sim.sim("init", "--nodes", "2-6").exit_code == 0
    sim.set(3, "refuse_next_save=true")
    r = sim("restore-defaults", "3", "--include-id-and-bitrate", "--yes", "--json")
    assert r.exit_code == 5, r.stderr
    check_schema(r.json)
    assert all(f[2] != LOAD_BYTES for f in recorder.downloads(node=3))
    assert recorder.nmt() == []
    a = sim.node(3)
    assert a["eeprom"]["node_id"] == 3 and a["ram"]["node_id"] == 3


# -- enabled drives ------------------------------------------------------------------------------


def test_set_baud_of_an_enabled_drive_is_refused_unless_allowed(sim: Sim,
                                                                recorder: Recorder) -> None:
    sim.set(3, "enabled=true")
    r = sim("set-baud", "3", "500k", "--yes")
    assert r.exit_code == 9, r.stderr
    assert "enabled" in r.stderr and "--allow-enabled" in r.stderr
    assert recorder.downloads() == [] and recorder.nmt() == []
    r = sim("set-baud", "3", "500k", "--yes", "--allow-enabled")
    assert r.exit_code == 0, r.stderr
