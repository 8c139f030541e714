"""scan: finding, identifying and flagging nodes (issue 2; identity guard of issue 9)."""

from __future__ import annotations

import json

from conftest import FOREIGN_ID, Foreign, Recorder, Sim, check_schema, invoke


def _by_id(doc: dict[str, object]) -> dict[int, dict[str, object]]:
    nodes = doc["nodes"]
    assert isinstance(nodes, list)
    return {n["node_id"]: n for n in nodes}


def _set_nmt(sim: Sim, node: int, state: str) -> None:
    """The NMT state of a simulated actuator, written into the sim state file (as the sim
    keeps it between invocations)."""
    if not sim.state.exists():
        assert sim.sim("init").exit_code == 0
    doc = json.loads(sim.state.read_text())
    for a in doc["actuators"]:
        if a["node_id"] == node:
            a["nmt"] = state
    sim.state.write_text(json.dumps(doc))


def _tk_reads(recorder: Recorder, node: int) -> list[int]:
    """The objects of 0x2000 and up (TK and CiA 402) that the tool asked ``node`` for."""
    return [int.from_bytes(f[2][1:3], "little") for f in recorder.requests(node)
            if f[2][0] & 0xE0 in (0x40, 0x20) and int.from_bytes(f[2][1:3], "little") >= 0x2000]


def test_scan_json_is_one_document_with_an_entry_per_node(sim: Sim) -> None:
    """--json prints exactly one JSON document, one entry per node, with the keys of the
    JSON contract."""
    r = sim("scan", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.scan/1" and doc["simulated"] is True
    nodes = doc["nodes"]
    assert [n["node_id"] for n in nodes] == [1, 2, 3, 4, 5, 6]
    first = nodes[0]
    assert first["tk"] is True and first["kind"] == "tk" and first["model"] == "TK-A80"
    assert first["vendor_id_hex"] == "0x0000054B"
    assert first["firmware_version"] == "2.4.1" and first["firmware_hex"] == "0x00020401"
    assert first["control_mode"] == "position" and first["control_mode_value"] == 8
    assert first["fault"] is None and first["faulted"] is False
    assert first["drive_state"] == "switch_on_disabled" and first["statusword_hex"] == "0x0240"
    assert first["error"] is None
    assert len({n["serial"] for n in nodes}) == 6


def test_scan_json_after_command_name_or_before(sim: Sim) -> None:
    """`tkcli --json scan` and `tkcli scan --json` give the same document shape."""
    a = sim("scan", "--json").json
    b = invoke("-i", "sim", "-c", sim.channel, "--json", "scan").json
    check_schema(b)
    assert [n["serial"] for n in a["nodes"]] == [n["serial"] for n in b["nodes"]]


def test_scan_human_table(sim: Sim) -> None:
    r = sim("scan")
    assert r.exit_code == 0, r.stderr
    lines = r.lines()
    assert "SIMULATED" in lines[0]
    assert lines[1].split() == ["node", "device", "serial", "firmware", "mode", "fault",
                                "notes"]
    assert lines[-1].startswith("6 node(s) found (6 TK actuator(s)) in 1-127")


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
    err = r.json["error"]
    check_schema(r.json)
    check_schema(err["result"])
    assert err["missing"] == [7] and err["unexpected"] == []
    assert err["result"]["expect"] == {"expected": [1, 2, 3, 4, 5, 6, 7], "missing": [7],
                                       "unexpected": [], "ok": False}


def test_expect_unexpected_node_exits_9(sim: Sim) -> None:
    """A node that is there but not expected is reported as unexpected."""
    r = sim("scan", "--expect", "1-5")
    assert r.exit_code == 9
    assert "unexpected: 6" in r.stderr


def test_nodes_anywhere_in_1_to_127(sim: Sim) -> None:
    """IDs at the edges of the range are found."""
    assert sim.sim("init", "--nodes", "1,64,127").exit_code == 0
    doc = sim("scan", "--json").json
    assert [n["node_id"] for n in doc["nodes"]] == [1, 64, 127]


def test_nothing_found_exits_4_with_a_bitrate_hint(sim: Sim) -> None:
    """A scan that found nothing is no success: exit 4, and the hint names -b auto."""
    r = sim("scan", "--range", "100-110")
    assert r.exit_code == 4
    assert "no node answered" in r.stderr and "-b auto" in r.stderr
    assert "0 node(s) found" in r.stdout
    r = sim("scan", "--range", "100-110", "--json")
    assert r.exit_code == 4
    check_schema(r.json)
    assert r.json["error"]["type"] == "no_response"
    assert r.json["error"]["result"]["nodes"] == []


def test_two_actuators_sharing_one_id_exit_9_with_both_serials(sim: Sim,
                                                               recorder: Recorder) -> None:
    """A duplicate ID is flagged with both serials (human and JSON) and exits 9; nothing
    but the identity is asked of that ID."""
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    assert len(serials) == 2
    r = sim("scan")
    assert r.exit_code == 9, r.stderr
    assert "DUPLICATE ID: 2 devices" in r.stdout
    for s in serials:
        assert str(s) in r.stdout and str(s) in r.stderr
    assert "node ID 3 is answered by 2 devices" in r.stderr
    assert _tk_reads(recorder, 3) == []
    r = sim("scan", "--json")
    assert r.exit_code == 9
    check_schema(r.json)
    result = r.json["error"]["result"]
    check_schema(result)
    node3 = _by_id(result)[3]
    assert node3["kind"] == "shared" and node3["shared"] is True
    assert node3["serials"] == serials
    assert node3["firmware_version"] is None and node3["model"] is None
    assert _by_id(result)[4]["kind"] == "tk"


def test_generic_canopen_device_is_shown_as_such(sim: Sim) -> None:
    """A CiA 301 device that is not a TK actuator is listed, marked, not hidden, and its
    presence does not change the exit code."""
    assert sim.sim("init", "--generic", "20").exit_code == 0
    r = sim("scan", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    g = _by_id(r.json)[20]
    assert g["kind"] == "foreign" and g["tk"] is False
    assert g["device_type_hex"] == "0x00000191"
    assert g["firmware_version"] is None and g["control_mode"] is None
    assert g["error"] is None
    assert "CiA 301 device (not TK)" in sim("scan").stdout


def test_foreign_device_shows_cia301_only(sim: Sim, recorder: Recorder,
                                          foreign: Foreign) -> None:
    """Another vendor's device whose 0x2000 is a string "hello" and 0x2001 an INTEGER16:
    scan reads none of its 0x2000-0x2040 and never shows them as firmware or node ID."""
    r = sim("scan")
    assert r.exit_code == 0, r.stderr
    row = next(ln for ln in r.lines() if ln.split()[:1] == [str(FOREIGN_ID)])
    assert "not TK" in row and "Gripper G2" in row and "vendor 0x00000001" in row
    assert "108.101.104" not in r.stdout
    assert "777001" in row  # its serial (0x1018:4, CiA 301)
    assert _tk_reads(recorder, FOREIGN_ID) == []
    doc = sim("scan", "--json").json
    check_schema(doc)
    f = _by_id(doc)[FOREIGN_ID]
    assert f["kind"] == "foreign" and f["device_name"] == "Gripper G2"
    assert f["firmware_version"] is None and f["firmware_hex"] is None
    assert f["statusword"] is None and f["fault"] is None
    assert _tk_reads(recorder, FOREIGN_ID) == []


def test_invalid_answers_exit_7_never_an_internal_error(sim: Sim) -> None:
    """A node answering 2-byte frames is found, listed as not identified ("invalid
    answer"), and the scan exits 7: the others are shown."""
    sim.set(3, "malformed=true")
    r = sim("scan")
    assert r.exit_code == 7, r.stderr
    assert "invalid answer from node 3" in r.stderr
    assert "internal error" not in r.stderr
    r = sim("scan", "--json")
    check_schema(r.json["error"]["result"])
    n3 = _by_id(r.json["error"]["result"])[3]
    assert n3["kind"] == "unidentified" and n3["error"]["type"] == "invalid_answer"


def test_node_at_another_bitrate_is_not_seen(sim: Sim) -> None:
    """A node whose active bitrate differs is silent; at its own bitrate it answers."""
    assert sim.sim("set", "4", "baud=1").exit_code == 0  # 500 kbit/s
    doc = sim("scan", "--json").json
    assert 4 not in _by_id(doc)
    other = invoke("-i", "sim", "-c", sim.channel, "-b", "500k", "scan", "--json").json
    check_schema(other)
    assert [n["node_id"] for n in other["nodes"]] == [4]


def test_scan_probes_every_id_once(sim: Sim, recorder: Recorder) -> None:
    """The scan starts with one 0x1000 upload request to each of 1-127, in order."""
    assert sim("scan").exit_code == 0
    frames = recorder.tool_frames()
    probe = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])
    assert [(f[1] - 0x600, f[2]) for f in frames[:127]] == [(i, probe) for i in range(1, 128)]
    assert all(f[0] == 1_000_000 for f in frames)
    assert recorder.downloads() == []


def test_bad_range_exits_2_without_frames(sim: Sim, recorder: Recorder) -> None:
    """--range 0-200 is refused before the bus is touched."""
    r = sim("scan", "--range", "0-200")
    assert r.exit_code == 2
    assert "allowed: 1-127" in r.stderr
    assert r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


def test_stopped_node_found_by_its_heartbeat(sim: Sim) -> None:
    """A STOPPED node does not answer SDO; the scan still lists it from its heartbeat, as
    stopped (that is its state, not a failure)."""
    sim.set(5, "heartbeat=10")
    _set_nmt(sim, 5, "stopped")
    r = sim("scan", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    n5 = _by_id(r.json)[5]
    assert "sdo" not in n5["heard"] and "heartbeat" in n5["heard"]
    assert n5["nmt_state"] == "stopped" and n5["kind"] == "unidentified"
    assert "STOPPED" in sim("scan").stdout
