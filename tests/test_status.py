"""tkcli status against the virtual actuators and a foreign device."""

from __future__ import annotations

import json

from conftest import FOREIGN_ID, Foreign, Recorder, Sim, check_schema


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
    return [int.from_bytes(f[2][1:3], "little") for f in recorder.requests(node)
            if f[2][0] & 0xE0 in (0x40, 0x20) and int.from_bytes(f[2][1:3], "little") >= 0x2000]


def test_status_all_one_line_per_node(sim: Sim) -> None:
    """`status all`: a header and one line per node with NMT, drive, mode, temps, fault."""
    assert sim.sim("inject", "5", "over-current").exit_code == 0
    r = sim("status", "all")
    assert r.exit_code == 0, r.stderr
    lines = r.lines()
    assert "SIMULATED" in lines[0]
    rows = lines[2:]
    assert [int(x.split()[0]) for x in rows] == [1, 2, 3, 4, 5, 6]
    assert "Switch On Disabled" in rows[0] and "position" in rows[0] and "none" in rows[0]
    assert "Fault" in rows[4] and "0x3000 Over-current" in rows[4]


def test_status_json_entry_per_node(sim: Sim) -> None:
    """`status all --json`: one document, one entry per node, the keys of the contract."""
    assert sim.sim("inject", "5", "over-current").exit_code == 0
    r = sim("status", "all", "--json", "--listen", "0")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.status/1"
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    n = doc["nodes"][0]
    assert n["drive_state"] == "switch_on_disabled" and n["control_mode"] == "position"
    assert n["control_mode_value"] == 8 and n["statusword_hex"] == "0x0240"
    assert n["winding_temp_c"] == 25.0 and n["housing_temp_c"] == 25.0
    assert n["fault"] is None and n["faulted"] is False and n["error"] is None
    assert n["model"] == "TK-A80" and n["serial"] == sim.node(1)["serial"]
    n5 = doc["nodes"][4]
    assert n5["faulted"] is True and n5["drive_state"] == "fault"
    assert n5["fault"]["slug"] == "over-current" and n5["fault"]["code"] == 0x3000


def test_status_nmt_from_heartbeat(sim: Sim) -> None:
    """NMT state comes from the heartbeat: OPERATIONAL where the node is operational."""
    sim.set("1,2", "heartbeat=100")
    _set_nmt(sim, 2, "operational")
    r = sim("status", "1-2", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    by = {n["node_id"]: n for n in r.json["nodes"]}
    assert by[2]["nmt_state"] == "operational" and by[2]["nmt_source"] == "heartbeat"
    assert by[1]["nmt_state"] == "pre-operational"
    assert by[2]["heartbeat_ms"] == 100


def test_status_nmt_unknown_without_heartbeat(sim: Sim) -> None:
    """With heartbeats off the NMT state is '?' (null)."""
    sim.set(3, "heartbeat=0")
    r = sim("status", "3")
    assert r.exit_code == 0, r.stderr
    assert r.lines()[2].split()[1] == "?"
    r = sim("status", "3", "--json")
    check_schema(r.json)
    assert r.json["nodes"][0]["nmt_state"] is None
    assert r.json["nodes"][0]["nmt_source"] == "none"


def test_status_bad_nodes_zero_frames(sim: Sim, recorder: Recorder) -> None:
    """A bad NODES argument or --listen: exit 2, one line, nothing sent."""
    for args in (("0",), ("1-3", "--listen", "nan"), ("1-3", "--listen", "-1")):
        r = sim("status", *args)
        assert r.exit_code == 2, args
        assert r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


def test_status_stopped_node_from_heartbeat(sim: Sim) -> None:
    """A STOPPED node answers no SDO, but its heartbeat says 'stopped': shown, exit 0."""
    sim.set(3, "heartbeat=50")
    _set_nmt(sim, 3, "stopped")
    r = sim("--timeout", "0.05", "status", "3")
    assert r.exit_code == 0, r.stderr
    row = r.lines()[2]
    assert row.split()[1] == "stopped" and "no answer (no SDO in STOPPED)" in row
    r = sim("--timeout", "0.05", "status", "3", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["nodes"][0]["nmt_state"] == "stopped"
    assert r.json["nodes"][0]["kind"] == "unidentified"


def test_status_absent_node_exits_4_and_partial_exits_7(sim: Sim) -> None:
    r = sim("--timeout", "0.05", "status", "9", "--listen", "0.1")
    assert r.exit_code == 4
    assert "node 9 did not answer" in r.stderr
    r = sim("--timeout", "0.05", "status", "5-7", "--listen", "0.1", "--json")
    assert r.exit_code == 7
    check_schema(r.json)
    result = r.json["error"]["result"]
    check_schema(result)
    assert [(n["node_id"], n["error"] is None) for n in result["nodes"]] == \
        [(5, True), (6, True), (7, False)]


def test_status_of_a_foreign_device_is_its_nmt_state_only(sim: Sim, recorder: Recorder,
                                                          foreign: Foreign) -> None:
    """Another vendor's device: listed, not a TK actuator, none of its 0x2000-0x2040 or
    CiA 402 objects read (only its heartbeat time, 0x1017); exit 0."""
    r = sim("status", f"1,{FOREIGN_ID}", "--listen", "0.2")
    assert r.exit_code == 0, r.stderr
    row = r.lines()[3]
    assert row.split()[0] == str(FOREIGN_ID) and "not a TK actuator" in row
    assert "vendor 0x00000001" in row
    r = sim("status", "all", "--json", "--listen", "0.2")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    f = next(n for n in r.json["nodes"] if n["node_id"] == FOREIGN_ID)
    assert f["kind"] == "foreign" and f["tk"] is False
    assert f["statusword"] is None and f["drive_state"] is None and f["fault"] is None
    assert f["winding_temp_c"] is None and f["heartbeat_ms"] == 0
    assert _tk_reads(recorder, FOREIGN_ID) == []


def test_status_of_a_shared_id_is_ambiguous(sim: Sim, recorder: Recorder) -> None:
    """Two devices on ID 3: not read, both serials named, exit 9; the other nodes shown."""
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    r = sim("status", "2-4", "--listen", "0")
    assert r.exit_code == 9, r.stderr
    assert "DUPLICATE ID" in r.stdout
    for s in serials:
        assert str(s) in r.stdout and str(s) in r.stderr
    assert _tk_reads(recorder, 3) == []
    r = sim("status", "all", "--listen", "0", "--json")
    assert r.exit_code == 9
    result = r.json["error"]["result"]
    check_schema(result)
    n3 = next(n for n in result["nodes"] if n["node_id"] == 3)
    assert n3["kind"] == "shared" and n3["serials"] == serials


def test_status_invalid_answer_is_exit_5(sim: Sim) -> None:
    sim.set(3, "malformed=true")
    r = sim("status", "3", "--listen", "0")
    assert r.exit_code == 5, r.stderr
    assert "invalid answer from node 3" in r.stderr
    assert "internal error" not in r.stderr
