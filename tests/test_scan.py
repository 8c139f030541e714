"""scan: finding, identifying and flagging nodes (issue 2 acceptance)."""

from __future__ import annotations

from conftest import Recorder, Sim


def test_scan_json_is_one_document_with_an_entry_per_node(sim: Sim) -> None:
    """--json prints exactly one JSON document, one entry per node, with stable keys."""
    r = sim("scan", "--json")
    assert r.exit_code == 0
    doc = r.json
    assert isinstance(doc, dict)
    assert doc["simulated"] is True
    nodes = doc["nodes"]
    assert [n["node_id"] for n in nodes] == [1, 2, 3, 4, 5, 6]
    first = nodes[0]
    assert first["tk"] is True and first["kind"] == "tk"
    assert first["vendor_id_hex"] == "0x0000054B"
    assert first["firmware_version"] == "2.4.1"
    assert first["control_mode_name"] == "position"
    assert first["last_fault"] == 0 and first["last_fault_hex"] == "0x0000"
    assert len({n["serial"] for n in nodes}) == 6


def test_scan_json_after_command_name_or_before(sim: Sim) -> None:
    """`tkcli --json scan` and `tkcli scan --json` give the same document shape."""
    a = sim("scan", "--json").json
    from conftest import invoke

    b = invoke("-i", "sim", "-c", sim.channel, "--json", "scan").json
    assert isinstance(a, dict) and isinstance(b, dict)
    assert [n["serial"] for n in a["nodes"]] == [n["serial"] for n in b["nodes"]]


def test_expect_matching_set_exits_0(sim: Sim) -> None:
    """--expect 1-6 on the default bench is a match."""
    assert sim("scan", "--expect", "1-6").exit_code == 0


def test_expect_missing_node_exits_9_naming_it(sim: Sim) -> None:
    """--expect 1-7 exits 9 and names node 7 as missing (human and JSON)."""
    r = sim("scan", "--expect", "1-7")
    assert r.exit_code == 9
    assert "missing: 7" in r.stderr
    r = sim("scan", "--expect", "1-7", "--json")
    assert r.exit_code == 9
    doc = r.json
    assert isinstance(doc, dict)
    assert doc["expect"]["missing"] == [7] and doc["expect"]["unexpected"] == []


def test_expect_unexpected_node_exits_9(sim: Sim) -> None:
    """A node that is there but not expected is reported as unexpected."""
    r = sim("scan", "--expect", "1-5")
    assert r.exit_code == 9
    assert "unexpected: 6" in r.stderr


def test_nodes_anywhere_in_1_to_127(sim: Sim) -> None:
    """IDs at the edges of the range are found."""
    assert sim.sim("init", "--nodes", "1,64,127").exit_code == 0
    doc = sim("scan", "--json").json
    assert isinstance(doc, dict)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 64, 127]


def test_two_actuators_sharing_one_id_are_flagged(sim: Sim) -> None:
    """A duplicate ID is reported with both serials."""
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    doc = sim("scan", "--json").json
    assert isinstance(doc, dict)
    node3 = next(n for n in doc["nodes"] if n["node_id"] == 3)
    assert node3["duplicate"] is True
    assert len(set(node3["serials"])) == 2
    human = sim("scan").stdout
    assert "DUPLICATE ID: 2 devices" in human


def test_generic_canopen_device_is_shown_as_such(sim: Sim) -> None:
    """A CiA 301 device that is not a TK actuator is listed, marked, not hidden."""
    assert sim.sim("init", "--generic", "20").exit_code == 0
    r = sim("scan", "--json")
    assert r.exit_code == 0
    doc = r.json
    assert isinstance(doc, dict)
    g = next(n for n in doc["nodes"] if n["node_id"] == 20)
    assert g["kind"] == "canopen" and g["tk"] is False
    assert g["device_type_hex"] == "0x00000191"
    assert g["errors"] == []
    assert "CiA 301 device (not TK)" in sim("scan").stdout


def test_node_at_another_bitrate_is_not_seen(sim: Sim) -> None:
    """A node whose active bitrate differs is silent; at its own bitrate it answers."""
    assert sim.sim("set", "4", "baud=1").exit_code == 0  # 500 kbit/s
    doc = sim("scan", "--json").json
    assert isinstance(doc, dict)
    assert 4 not in [n["node_id"] for n in doc["nodes"]]
    from conftest import invoke

    other = invoke("-i", "sim", "-c", sim.channel, "-b", "500k", "scan", "--json").json
    assert isinstance(other, dict)
    assert [n["node_id"] for n in other["nodes"]] == [4]


def test_scan_probes_every_id_once(sim: Sim, recorder: Recorder) -> None:
    """The scan starts with one 0x1000 upload request to each of 1-127, in order."""
    assert sim("scan").exit_code == 0
    frames = recorder.tool_frames()
    probe = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])
    assert [(f[1] - 0x600, f[2]) for f in frames[:127]] == [(i, probe) for i in range(1, 128)]
    assert all(f[0] == 1_000_000 for f in frames)


def test_bad_range_exits_2_without_frames(sim: Sim, recorder: Recorder) -> None:
    """--range 0-200 is refused before the bus is touched."""
    r = sim("scan", "--range", "0-200")
    assert r.exit_code == 2
    assert "allowed: 1-127" in r.stderr
    assert recorder.tool_frames() == []


def test_stopped_node_found_by_its_heartbeat(sim: Sim) -> None:
    """A STOPPED node does not answer SDO; the scan still lists it from its heartbeat."""
    assert sim("sdo", "write", "5", "heartbeat", "20").exit_code == 0
    assert sim("nmt", "stop", "5").exit_code == 0
    doc = sim("scan", "--json").json
    assert isinstance(doc, dict)
    n5 = next(n for n in doc["nodes"] if n["node_id"] == 5)
    assert "sdo" not in n5["heard"] and "heartbeat" in n5["heard"]
    assert n5["nmt_state"] == "stopped"
