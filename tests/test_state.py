"""The sim state persists between invocations, like powered actuators on a bench; the sim
commands and their documents."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from conftest import Recorder, Sim, check_schema, invoke

# -- one bench across invocations -------------------------------------------------------------


def test_sim_set_then_get_in_another_invocation(sim: Sim) -> None:
    """After `sim set 3 winding_temp=70`, `get 3 winding_temp` prints 70.0."""
    assert sim.sim("set", "3", "winding_temp=70").exit_code == 0
    r = sim("get", "3", "winding_temp")
    assert r.exit_code == 0, r.stderr
    assert r.stdout == "70.0\n"


def test_sim_set_then_mode_in_another_invocation(sim: Sim) -> None:
    """A saved parameter set by `sim set` is what the next tkcli invocation reads."""
    assert sim.sim("set", "3", "control_mode=impedance").exit_code == 0
    r = sim("mode", "3")
    assert r.exit_code == 0, r.stderr
    assert r.stdout == "impedance\n"


def test_node_id_written_and_saved_comes_back_after_power_cycle(sim: Sim) -> None:
    """0x2001 + 0x1010 save in separate calls; power-cycle; the node answers at the new ID."""
    serial3 = sim.node(3)["serial"]
    assert sim("sdo", "write", "3", "0x2001", "9", "--yes").exit_code == 0
    # not active before a reset (strict reading of the reference)
    a = sim.node(3)
    assert a["pending_node_id"] == 9 and a["saved_node_id"] == 3
    assert sim("sdo", "write", "3", "0x1010:1", "save", "--yes").exit_code == 0
    r = sim.sim("power-cycle", "3")
    assert r.exit_code == 0 and "now at node ID 9" in r.stdout
    assert sim("mode", "9").exit_code == 0
    assert sim.node(9)["serial"] == serial3
    assert [n["node_id"] for n in sim.nodes()] == [1, 2, 9, 4, 5, 6]


def test_unsaved_change_is_lost_on_power_cycle(sim: Sim) -> None:
    """A RAM change survives invocations but not a power-cycle."""
    assert sim("set", "3", "kp=35").exit_code == 0
    assert sim.node(3)["ram"]["kp"] == 35.0
    assert sim("set", "3", "kd=2").exit_code == 0
    assert sim.node(3)["ram"]["kp"] == 35.0  # a second invocation kept it
    assert sim.sim("power-cycle", "3").exit_code == 0
    assert sim.node(3)["ram"]["kp"] == 20.0


def test_state_file_is_json_with_a_format_marker(sim: Sim) -> None:
    """The state file is written (atomically, by a command that changed the bench) and
    says what it is."""
    assert sim("mode", "3", "torque").exit_code == 0
    doc = json.loads(sim.state.read_text())
    assert doc["format"] == "tkcli-sim-state" and doc["version"] == 1
    assert len(doc["actuators"]) == 6
    leftovers = [p.name for p in sim.state.parent.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_sim_state_option_and_env_var(sim: Sim, tmp_path: Path,
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """--sim-state and TKCLI_SIM_STATE choose another bench."""
    other = tmp_path / "other.json"
    assert invoke("--sim-state", str(other), "sim", "init", "--nodes", "10").exit_code == 0
    assert invoke("--sim-state", str(other), "-i", "sim", "-c", sim.channel,
                  "mode", "10").exit_code == 0
    assert sim("--timeout", "0.05", "mode", "10").exit_code == 4  # the default bench
    monkeypatch.setenv("TKCLI_SIM_STATE", str(other))
    assert sim("mode", "10").exit_code == 0
    assert [a["node_id"] for a in sim.nodes()] == [10]


def test_factory_batch_puts_all_at_one_id(sim: Sim, recorder: Recorder) -> None:
    """`sim init --factory 3`: three actuators on ID 1; a write there is refused (exit 9)
    naming all three serials."""
    assert sim.sim("init", "--factory", "3").exit_code == 0
    acts = sim.nodes()
    assert [a["node_id"] for a in acts] == [1, 1, 1]
    serials = {a["serial"] for a in acts}
    assert len(serials) == 3
    r = sim("set", "1", "kp=30")
    assert r.exit_code == 9
    assert all(str(s) in r.stderr for s in serials)
    assert recorder.downloads() == []


def test_sim_reset_restores_the_default_bench(sim: Sim) -> None:
    """`sim reset` brings back 6 actuators at 1-6 with factory values."""
    assert sim.sim("init", "--nodes", "20-22").exit_code == 0
    assert sim.sim("set", "20", "kp=50").exit_code == 0
    r = sim.sim("reset", "--json")
    assert r.exit_code == 0
    check_schema(r.json)
    acts = sim.nodes()
    assert [a["node_id"] for a in acts] == [1, 2, 3, 4, 5, 6]
    assert {a["ram"]["kp"] for a in acts} == {20.0}


def test_concurrent_invocations_are_serialised(sim: Sim) -> None:
    """Two invocations at once on one state file both land (the lock serialises them)."""
    results: list[int] = []

    def write(node: int) -> None:
        results.append(sim("set", str(node), f"kp={30 + node}").exit_code)

    threads = [threading.Thread(target=write, args=(n,)) for n in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == [0, 0]
    assert sim.node(1)["ram"]["kp"] == 31.0
    assert sim.node(2)["ram"]["kp"] == 32.0


def test_sim_status_does_not_rewrite_the_state_file(sim: Sim) -> None:
    """`sim status` is read-only: the file's bytes and time stay as they were."""
    assert sim.sim("init", "--clock", "wall").exit_code == 0
    before = sim.state.read_bytes(), sim.state.stat().st_mtime_ns
    assert sim.sim("status").exit_code == 0
    assert (sim.state.read_bytes(), sim.state.stat().st_mtime_ns) == before


# -- sim status ------------------------------------------------------------------------------


def test_sim_status_shows_pending_node_id(sim: Sim) -> None:
    """`sim status` shows hidden state, such as a written but not yet active node ID."""
    assert sim("sdo", "write", "2", "node_id", "12", "--yes").exit_code == 0
    a2 = sim.node(2)
    assert a2["pending_node_id"] == 12 and a2["saved_node_id"] == 2
    assert "(->12)" in sim.sim("status").stdout


def test_sim_status_json_has_the_one_key_per_meaning(sim: Sim) -> None:
    """The document names things as every tkcli document does: node_id, serial, model,
    firmware_version, nmt_state, drive_state, fault (decoded or null), temperatures in °C."""
    assert sim.sim("inject", "4", "encoder").exit_code == 0
    r = sim.sim("status", "--json")
    assert r.exit_code == 0
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.sim-status/1" and doc["simulated"] is True
    by = {a["node_id"]: a for a in doc["actuators"]}
    assert by[1]["fault"] is None and by[1]["faulted"] is False
    assert by[4]["fault"]["hex"] == "0x4000" and by[4]["faulted"] is True
    assert by[4]["drive_state"] == "fault" and by[4]["drive_state_name"] == "Fault"
    assert [h["code"] for h in by[4]["history"]] == [0x4000]
    assert by[1]["firmware_version"] == "2.4.1" and by[1]["firmware_hex"] == "0x00020401"
    assert by[1]["winding_temp_c"] == 25.0 and by[1]["supply_voltage_v"] == 48.0
    assert by[1]["nmt_state"] == "pre-operational" and by[1]["model"] == "TK-A80"


def test_sim_status_shows_every_switch(sim: Sim) -> None:
    """Each switch set by `sim set` shows in the knobs column, spelled as `sim set` takes it,
    and in the document under its own key."""
    switches = ["refuse_next_save=silent", "ignore_next_write=true", "drop_next_nmt=true",
                "malformed=next", "reboot_mid_transfer=true", "overcurrent=true",
                "encoder_ok=false", "mute=on-reset", "garble=true", "latency_ms=5",
                "has_history_object=false", "load_torque=3", "ambient_temp=30"]
    assert sim.sim("set", "3", *switches).exit_code == 0
    row = next(ln for ln in sim.sim("status").stdout.splitlines() if ln.startswith("3 "))
    for s in switches:
        assert s in row, s
    a = sim.node(3)
    assert a["refuse_next_save"] == "silent" and a["malformed"] == "next"
    assert a["ignore_next_write"] is True and a["encoder_ok"] is False
    row1 = next(ln for ln in sim.sim("status").stdout.splitlines() if ln.startswith("1 "))
    assert row1.rstrip().endswith("0.000")  # a fresh actuator: no knobs


def test_pending_injected_fault_shows_in_status(sim: Sim) -> None:
    """`sim inject --after` is listed as pending until simulated time reaches it."""
    assert sim.sim("inject", "2", "over-current", "--after", "5").exit_code == 0
    a = sim.node(2)
    assert a["fault"] is None
    assert a["pending_faults"][0]["due_in_s"] == 5 and \
        a["pending_faults"][0]["fault"]["hex"] == "0x3000"
    assert "0x3000 due in 5 s" in sim.sim("status").stdout
    assert sim.sim("advance", "6").exit_code == 0
    a = sim.node(2)
    assert a["fault"]["hex"] == "0x3000" and a["pending_faults"] == []


# -- the other sim commands ------------------------------------------------------------------


@pytest.mark.parametrize("args", [
    ["init", "--nodes", "1-3", "--generic", "20", "--duplicate", "3"],
    ["status"],
    ["set", "3", "winding_temp=50", "mute=on-reset", "kp=30"],
    ["inject", "1-2", "over-voltage"],
    ["inject", "3", "0x7777", "--after", "1"],
    ["power-cycle", "all"],
    ["reset"],
    ["advance", "1.5"],
], ids=lambda a: "-".join(a[:2]))
def test_every_sim_document_fits_its_schema(sim: Sim, args: list[str]) -> None:
    """Each sim command's --json document is tkcli.sim-<sub>/1 and validates."""
    r = sim.sim(*args, "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    assert doc["schema"] == f"tkcli.sim-{args[0]}/1"
    assert doc["simulated"] is True and doc["state_file"] == str(sim.state)
    check_schema(doc)


def test_sim_set_document(sim: Sim) -> None:
    """`sim set --json` names the nodes (ID and serial) and each value as it was taken."""
    doc = sim.sim("set", "2-3", "winding_temp=50", "mute=on-reset", "baud=500k",
                  "--json").json
    assert [n["node_id"] for n in doc["nodes"]] == [2, 3]
    assert doc["set"] == {"winding_temp": 50.0, "mute": "on-reset", "baud": 1.0}


def test_sim_inject_document_decodes_the_fault(sim: Sim) -> None:
    doc = sim.sim("inject", "3", "over-temperature", "--json").json
    assert doc["fault"]["hex"] == "0x1000" and doc["fault"]["name"] == "Over-temperature"
    assert doc["latched"] is True and doc["after_s"] == 0
    assert sim.node(3)["fault"]["code"] == 0x1000


def test_power_cycle_document_says_where_the_node_went(sim: Sim) -> None:
    """A saved new node ID applies at the power-cycle; the document has both IDs."""
    assert sim.sim("init").exit_code == 0
    state = json.loads(sim.state.read_text())
    state["actuators"][2]["eeprom"]["node_id"] = 30.0
    sim.state.write_text(json.dumps(state))
    doc = sim.sim("power-cycle", "3", "--json").json
    assert doc["nodes"] == [{"node_id": 30, "previous_node_id": 3,
                             "serial": state["actuators"][2]["serial"]}]


def test_advance_moves_simulated_time(sim: Sim) -> None:
    before = sim.sim("status", "--json").json["sim_time_s"]
    doc = sim.sim("advance", "300", "--json").json
    assert doc["advanced_s"] == 300 and doc["sim_time_s"] == pytest.approx(before + 300)


def test_init_human_line(sim: Sim) -> None:
    r = sim.sim("init", "--nodes", "1-3", "--bitrate", "500k")
    assert r.stdout == f"sim bench: 3 simulated device(s) at node IDs 1-3, 500kbit/s; {sim.state}\n"
    assert sim.nodes()[0]["bitrate"] == 500_000


# -- bad input: exit 2, one line, nothing changed --------------------------------------------


@pytest.mark.parametrize(("args", "expected"), [
    (["set", "3", "flux=1"], "unknown sim key 'flux'"),
    (["set", "3", "winding_temp=hot"], "not a number"),
    (["set", "3", "winding_temp=nan"], "not a finite number"),
    (["set", "3", "winding_temp=300"], "allowed: -40 to 200"),
    (["set", "3", "mute=maybe"], "allowed: true, false, on-reset"),
    (["set", "3", "refuse_next_save=2"], "allowed: true, false, silent"),
    (["set", "3", "kp"], "is not key=value"),
    (["set", "3", "kp=600"], "allowed: 0 to 500"),
    (["set", "9", "mute=true"], "no simulated actuator at node ID 9"),
    (["set", "200", "mute=true"], "node ID 200 is out of range"),
    (["inject", "3", "meltdown"], "unknown fault 'meltdown'"),
    (["inject", "3", "encoder", "--after", "nan"], "not a finite number"),
    (["advance", "nan"], "not a finite number"),
    (["advance", "--", "-1"], "out of range"),
    (["init", "--bitrate", "125k"], "the TK actuator supports 250k, 500k, 1M"),
    (["init", "--nodes", "all"], "'all' is not allowed here"),
    (["init", "--nodes", "0"], "out of range"),
    (["init", "--generic", "300"], "out of range"),
])
def test_bad_input_is_exit_2_and_changes_nothing(sim: Sim, args: list[str],
                                                 expected: str) -> None:
    """Validated before anything changes: exit 2, one line naming what is allowed, the help
    of the sim command given."""
    assert sim.sim("set", "3", "kp=30").exit_code == 0
    before = sim.state.read_bytes()
    r = sim.sim(*args)
    assert r.exit_code == 2
    assert expected in r.stderr
    assert r.stderr.count("\n") == 1
    if "no simulated actuator" not in expected:  # found only once the bench is loaded
        assert f"see 'tkcli sim {args[0]} -h'" in r.stderr
    assert sim.state.read_bytes() == before


# -- the state file is input too --------------------------------------------------------------


@pytest.mark.parametrize(("path", "value", "expected"), [
    (("actuators", 2, "winding_temp"), "hot", "actuators[2].winding_temp: 'hot' is not a "
                                              "finite number"),
    (("actuators", 2, "supply_voltage"), float("nan"), "actuators[2].supply_voltage"),
    (("actuators", 0, "fault"), 0x12345, "actuators[0].fault: 74565 is out of range"),
    (("actuators", 1, "node_id"), 200, "actuators[1].node_id"),
    (("actuators", 1, "mute"), "sometimes", "actuators[1].mute"),
    (("actuators", 1, "ram", "kp"), None, "actuators[1].ram.kp"),
    (("actuators", 3, "nmt"), "asleep", "actuators[3].nmt"),
    (("sim_time",), "later", "sim_time"),
])
def test_state_file_with_impossible_values_is_exit_2_naming_the_key(
        sim: Sim, path: tuple[str | int, ...], value: object, expected: str) -> None:
    """A state file that parses but holds nonsense: exit 2 naming the key, for sim commands
    and -i sim alike (never an internal error)."""
    assert sim.sim("init").exit_code == 0
    state = json.loads(sim.state.read_text())
    target = state
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    sim.state.write_text(json.dumps(state))
    for r in (sim.sim("status"), sim("mode", "3")):
        assert r.exit_code == 2, r.stderr
        assert expected in r.stderr
        assert "sim init" in r.stderr  # the way out
        assert r.stderr.count("\n") == 1


def test_state_path_that_is_not_a_file_is_exit_2(sim: Sim) -> None:
    """A directory (or FIFO, device) given as the state file: exit 2, not a traceback."""
    sim.state.parent.mkdir(parents=True, exist_ok=True)
    sim.state.mkdir()
    r = sim.sim("status")
    assert r.exit_code == 2
    assert "not a regular file" in r.stderr
