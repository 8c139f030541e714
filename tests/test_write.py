"""set, mode, save: the one write pipeline, its plans, its identity guard."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import (
    FOREIGN_ID,
    SAVE_BYTES,
    Foreign,
    Recorder,
    Sim,
    backups,
    check_schema,
    load_backup,
    plan_frames,
)

# -- set -------------------------------------------------------------------------------------


def test_set_writes_reads_back_and_shows_before_after(sim: Sim) -> None:
    """`set 3 kp=35 kd=2` writes both, reads them back, shows before -> after, RAM only."""
    r = sim("set", "3", "kp=35", "kd=2")
    assert r.exit_code == 0, r.stderr
    assert "SIMULATED" in r.stdout
    rows = {ln.split()[1]: ln.split() for ln in r.lines()[2:4]}
    assert rows["kp"][2:5] == ["20", "->", "35"]
    assert rows["kd"][2:5] == ["1.5", "->", "2"]
    assert "verified" in rows["kp"]
    assert "not saved" in r.stdout
    a = sim.node(3)
    assert a["ram"]["kp"] == 35.0 and a["eeprom"]["kp"] == 20.0


def test_set_without_save_is_lost_at_power_cycle_and_with_save_kept(sim: Sim) -> None:
    assert sim("set", "3", "heartbeat=250").exit_code == 0
    sim.sim("power-cycle", "3")
    assert sim.node(3)["ram"]["heartbeat"] == 1000
    r = sim("set", "3", "heartbeat=250", "control_mode=impedance", "--save")
    assert r.exit_code == 0, r.stderr
    assert "saved to EEPROM (0x1010): node(s) 3" in r.stdout
    sim.sim("power-cycle", "3")
    assert sim.node(3)["ram"]["heartbeat"] == 250
    assert sim.node(3)["ram"]["control_mode"] == 32


def test_set_save_sends_one_save_after_the_verified_writes(sim: Sim,
                                                           recorder: Recorder) -> None:
    assert sim("set", "2", "kp=30", "--save").exit_code == 0
    frames = recorder.requests(2)
    saves = [i for i, f in enumerate(frames) if f[2] == SAVE_BYTES]
    assert len(saves) == 1
    kp_write = next(i for i, f in enumerate(frames) if f[2][:4] == bytes([0x23, 0x10, 0x20, 0]))
    assert frames[kp_write + 1][2][:4] == bytes([0x40, 0x10, 0x20, 0x00])  # read back
    assert kp_write < saves[0]


def test_set_save_leaves_a_backup_that_loads_as_a_bus_file(sim: Sim, isolated: Path) -> None:
    """The backup before --save is a tkcli-bus YAML with the node's OLD values."""
    assert sim("set", "3", "kp=35").exit_code == 0  # RAM value that the backup must show
    r = sim("set", "3", "kd=2", "--save")
    assert r.exit_code == 0, r.stderr
    files = backups(isolated)
    assert len(files) == 1
    assert str(files[0]) in r.stderr
    doc = load_backup(files[0])
    entry = doc["nodes"][3]
    assert entry["serial"] == sim.node(3)["serial"]
    assert entry["impedance"]["kp"] == 35.0
    assert entry["impedance"]["kd"] == 1.5  # before the change
    assert entry["baud"] == "1M" and entry["mode"] == "position"


@pytest.mark.parametrize("assignment, expected", [
    ("kp=600", "allowed: 0 to 500 Nm/rad"),
    ("kd=-1", "allowed: 0 to 50"),
    ("theta_ref=4", "allowed: -3.14159 to 3.14159 rad"),
    ("kp=nan", "not a finite number"),
    ("kp=inf", "not a finite number"),
    ("kp=abc", "not a number"),
    ("winding_temp=20", "read-only"),
    ("node_id=9", "set-node-id"),
    ("baud=1", "set-baud"),
    ("bogus=1", "unknown parameter"),
    ("kp", "not PARAM=VALUE"),
])
def test_set_rejects_bad_values_before_any_frame(sim: Sim, recorder: Recorder,
                                                 assignment: str, expected: str) -> None:
    """Every value is validated first: exit 2, one line naming the range, zero frames."""
    r = sim("set", "3", "heartbeat=500", assignment)
    assert r.exit_code == 2
    assert expected in r.stderr
    assert r.stderr.count("\n") == 1
    assert "see 'tkcli set -h'" in r.stderr  # the help of the command given, not of `sim`
    assert recorder.tool_frames() == []


def test_set_tau_sat_above_rated_torque_exits_2_without_writing(sim: Sim,
                                                                recorder: Recorder) -> None:
    """Node 4 is a TK-A40 (40 Nm): tau_sat=50 is exit 2 after identification, no write."""
    r = sim("set", "4", "tau_sat=50")
    assert r.exit_code == 2
    assert "rated torque of node 4 (TK-A40, 40 Nm)" in r.stderr
    assert recorder.downloads() == []
    assert sim("set", "4", "tau_sat=40").exit_code == 0


def test_refused_write_shows_abort_code_and_meaning(sim: Sim) -> None:
    """A model tkcli does not know: its own range check refuses, exit 5 with the abort."""
    assert sim.sim("init").exit_code == 0
    state = json.loads(sim.state.read_text())
    for a in state["actuators"]:
        if a["node_id"] == 3:
            a["product_code"] = 0xBEEF
    sim.state.write_text(json.dumps(state))
    r = sim("set", "3", "tau_sat=90")
    assert r.exit_code == 5
    assert "SDO abort 0x06090031" in r.stderr
    assert "Value of parameter written too high" in r.stderr
    r = sim("--json", "set", "3", "tau_sat=90")
    assert r.exit_code == 5
    err = r.json["error"]
    assert err["abort_code"] == 0x06090031 and err["abort_code_hex"] == "0x06090031"
    assert err["result"]["nodes"][0]["changes"][0]["written"] is False
    check_schema(r.json)
    check_schema(err["result"])


def test_read_back_mismatch_is_exit_6_and_nothing_saved(sim: Sim) -> None:
    """A device that confirms a write but keeps the old value: exit 6 naming both."""
    sim.set(3, "ignore_next_write=true")
    r = sim("set", "3", "kp=35", "--save")
    assert r.exit_code == 6, r.stderr
    assert "wrote 35 but read back 20" in r.stderr
    assert sim.node(3)["eeprom"]["kp"] == 20.0
    assert sim.node(3)["ram"]["kp"] == 20.0


def test_set_absent_node_is_exit_4(sim: Sim, recorder: Recorder) -> None:
    r = sim("--timeout", "0.05", "set", "42", "kp=3")
    assert r.exit_code == 4
    assert "node 42 did not answer" in r.stderr
    assert recorder.downloads() == []


def test_set_json_is_one_document(sim: Sim) -> None:
    r = sim("set", "3", "kp=35.1", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.set/1"
    c = doc["nodes"][0]["changes"][0]
    assert c["param"] == "kp" and c["before"] == 20.0 and c["read_back"] == 35.1
    assert c["verified"] is True and doc["simulated"] is True


def test_invalid_answer_is_exit_5_never_an_internal_error(sim: Sim) -> None:
    """A 2-byte answer to the read-back: "invalid answer from node 3", exit 5."""
    sim.set(3, "malformed=true")
    r = sim("set", "3", "kp=35")
    assert r.exit_code == 5, r.stderr
    assert "invalid answer from node 3" in r.stderr
    assert "internal error" not in r.stderr


# -- mode ------------------------------------------------------------------------------------


def test_mode_reads_and_sets(sim: Sim) -> None:
    assert sim("mode", "3").stdout.strip() == "position"
    r = sim("mode", "3", "impedance")
    assert r.exit_code == 0, r.stderr
    assert "impedance" in r.stdout and "verified" in r.stdout
    assert sim("mode", "3").stdout.strip() == "impedance"
    assert sim("mode", "3", "9").exit_code == 0
    assert sim("mode", "3").stdout.strip() == "velocity"


def test_mode_many_nodes_needs_yes_off_a_tty(sim: Sim, recorder: Recorder) -> None:
    r = sim("mode", "1-6", "torque")
    assert r.exit_code == 2 and "--yes" in r.stderr
    assert recorder.tool_frames() == []
    assert sim("mode", "all", "torque", "--yes").exit_code == 0
    r = sim("mode", "all", "--json")
    check_schema(r.json)
    assert [n["control_mode"] for n in r.json["nodes"]] == ["torque"] * 6


def test_mode_rejects_unknown_mode(sim: Sim, recorder: Recorder) -> None:
    r = sim("mode", "3", "fast")
    assert r.exit_code == 2
    assert "position (8), velocity (9), torque (10), impedance (32)" in r.stderr
    assert recorder.tool_frames() == []


def test_mode_save_backs_up_and_persists(sim: Sim, isolated: Path) -> None:
    assert sim("mode", "3", "torque", "--save").exit_code == 0
    assert load_backup(backups(isolated)[0])["nodes"][3]["mode"] == "position"
    sim.sim("power-cycle", "3")
    assert sim("mode", "3").stdout.strip() == "torque"


# -- save ------------------------------------------------------------------------------------


def test_save_backs_up_then_saves_once(sim: Sim, recorder: Recorder, isolated: Path) -> None:
    assert sim("set", "3", "kp=42").exit_code == 0
    recorder.clear()
    r = sim("save", "3")
    assert r.exit_code == 0, r.stderr
    assert "saved to EEPROM (0x1010): node(s) 3" in r.stdout
    assert [f for f in recorder.tool_frames() if f[2] == SAVE_BYTES] == \
        [(1_000_000, 0x603, SAVE_BYTES)]
    assert len(backups(isolated)) == 1
    sim.sim("power-cycle", "3")
    assert sim.node(3)["ram"]["kp"] == 42.0


def test_save_all_needs_yes_and_saves_every_node(sim: Sim, recorder: Recorder,
                                                 isolated: Path) -> None:
    assert sim("save", "all").exit_code == 2
    assert recorder.tool_frames() == []
    r = sim("save", "all", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert [n["saved"] for n in r.json["nodes"]] == [True] * 6
    assert len([f for f in recorder.tool_frames() if f[2] == SAVE_BYTES]) == 6
    assert len(backups(isolated)) == 6


def test_refused_save_is_reported_and_never_retried(sim: Sim, recorder: Recorder) -> None:
    """The device refuses the store (0x06060000): exit 5 naming 0x1010, sent once."""
    sim.set(3, "refuse_next_save=true")
    r = sim("set-impedance", "3", "--kp", "35", "--save")
    assert r.exit_code == 5, r.stderr
    assert "node 3" in r.stderr and "0x1010" in r.stderr and "0x06060000" in r.stderr
    assert len(recorder.downloads(node=3, index=0x1010)) == 1
    assert sim.node(3)["eeprom"]["kp"] == 20.0


def test_unconfirmed_save_is_reported_not_retried(sim: Sim, recorder: Recorder) -> None:
    """A save whose answer is lost: exit 4, "may or may not be stored", sent once."""
    sim.set(3, "refuse_next_save=silent")
    r = sim("--timeout", "0.1", "save", "3")
    assert r.exit_code == 4, r.stderr
    assert "may or may not be stored" in r.stderr and "not repeated" in r.stderr
    assert len(recorder.downloads(node=3, index=0x1010)) == 1


# -- plans: the dry run is what is sent --------------------------------------------------------


@pytest.mark.parametrize("args", [
    ("set", "3", "kp=35", "kd=2", "--save"),
    ("set", "5", "control_mode=impedance"),
    ("mode", "1-3", "impedance", "--yes"),
    ("mode", "all", "torque", "--save", "--yes"),
    ("save", "all", "--yes"),
    ("set-impedance", "all", "--kp", "3", "--kd", "0.25", "--yes"),
    ("set-impedance", "2,4", "--profile", "stiff", "--save", "--yes"),
])
def test_frames_sent_equal_the_plan(sim: Sim, recorder: Recorder, args: tuple[str, ...]) -> None:
    """The writes, saves and NMT frames a command sends are exactly its dry run's, per node
    and in order; the dry run itself sends none of them."""
    r = sim(*args, "--dry-run", "--json")
    assert r.exit_code == 0, r.stderr
    plan = r.json
    check_schema(plan)
    assert plan["dry_run"] is True
    assert recorder.sent() == []
    r = sim(*args)
    assert r.exit_code == 0, r.stderr
    sent = recorder.sent()
    nodes = sorted({s["node_id"] for s in plan["steps"] if s["node_id"]})
    assert nodes
    for n in nodes:
        cob = f"{0x600 + n:03X}#"
        assert [f for f in sent if f.startswith(cob)] == plan_frames(plan, n)
    assert sorted(sent) == sorted(plan_frames(plan))


def test_dry_run_human_shows_exact_frames(sim: Sim, recorder: Recorder) -> None:
    r = sim("set", "3", "kp=35", "--save", "--dry-run")
    assert r.exit_code == 0, r.stderr
    assert "dry run: nothing is sent" in r.stdout
    assert "603#2310200000000C42" in r.stdout  # kp = 35.0 as REAL32
    assert "603#2310100173617665" in r.stdout  # 0x1010:1 'save'
    assert "backup" in r.stdout
    assert recorder.downloads() == []


# -- the identity guard (DESIGN §3.1) ---------------------------------------------------------


@pytest.mark.parametrize("args", [
    ("set", FOREIGN_ID, "kp=5"),
    ("set", FOREIGN_ID, "control_mode=velocity", "--save"),
    ("set-impedance", FOREIGN_ID, "--kp", "5", "--yes"),
    ("set-impedance", f"3,{FOREIGN_ID}", "--kp", "5", "--yes"),
    ("mode", FOREIGN_ID, "velocity", "--yes"),
    ("save", FOREIGN_ID, "--yes"),
])
def test_write_to_a_foreign_device_is_refused(sim: Sim, recorder: Recorder, foreign: Foreign,
                                              args: tuple[str, ...]) -> None:
    """A device of another vendor whose 0x2010-0x2020 collide: exit 9 naming its identity,
    zero downloads to it, and a list that names it is refused whole."""
    before = foreign.value(0x2010)
    r = sim(*args)
    assert r.exit_code == 9, r.stderr
    assert f"node {FOREIGN_ID} is not a TK actuator: vendor 0x00000001, product 0x00001234" \
        in r.stderr
    assert recorder.downloads() == []
    assert foreign.value(0x2010) == before
    r = sim(*args, "--json")
    assert r.json["error"]["type"] == "not_tk"


def test_all_skips_a_foreign_device_and_says_so(sim: Sim, recorder: Recorder,
                                                foreign: Foreign) -> None:
    r = sim("set-impedance", "all", "--kp", "7", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert [(s["node_id"], s["failed"]) for s in doc["skipped"]] == [(FOREIGN_ID, False)]
    assert recorder.downloads(node=FOREIGN_ID) == []
    r = sim("mode", "all", "torque", "--yes")
    assert r.exit_code == 0, r.stderr
    assert f"node {FOREIGN_ID}: skipped: not a TK actuator" in r.stdout


@pytest.mark.parametrize("args", [
    ("set", 3, "kp=33", "--save"),
    ("set-impedance", 3, "--kp", "33"),
    ("set-impedance", "all", "--kp", "33", "--yes"),
    ("mode", 3, "torque"),
    ("save", 3),
])
def test_write_to_a_shared_id_is_refused_naming_both_serials(
        sim: Sim, recorder: Recorder, args: tuple[str, ...]) -> None:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    assert len(serials) == 2
    r = sim(*args)
    assert r.exit_code == 9, r.stderr
    assert "node ID 3 is answered by 2 devices" in r.stderr
    for s in serials:
        assert str(s) in r.stderr
    assert recorder.downloads() == []
    assert all(a["eeprom"]["kp"] == 20.0 and a["ram"]["kp"] == 20.0 for a in sim.nodes())
