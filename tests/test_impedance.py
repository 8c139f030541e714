"""set-impedance: Kp, Kd, theta_ref, tau_sat validated, written, verified, shown."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import Recorder, Sim, backups, check_schema, load_backup


def gains(sim: Sim, node: int) -> dict[str, float]:
    r = sim("get", str(node), "kp", "kd", "theta_ref", "tau_sat", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    return {k: v["value"] for k, v in r.json["params"].items()}


@pytest.mark.parametrize("option, value, allowed", [
    ("--kp", "600", "allowed: 0 to 500 Nm/rad"),
    ("--kd", "-1", "allowed: 0 to 50 Nm·s/rad"),
    ("--theta-ref", "4", "allowed: -3.14159 to 3.14159 rad"),
    ("--kp", "nan", "allowed: 0 to 500 Nm/rad"),
    ("--kd", "inf", "allowed: 0 to 50 Nm·s/rad"),
    ("--tau-sat", "-3", "tau_sat=-3 is out of range"),
    ("--kp", "stiff", "not a number"),
])
def test_out_of_range_is_exit_2_with_the_range_and_zero_frames(
        sim: Sim, recorder: Recorder, option: str, value: str, allowed: str) -> None:
    """--kp 600, --kd -1, --theta-ref 4, --kp nan...: exit 2, the allowed range, no frame."""
    r = sim("set-impedance", "3", "--kd", "2", option, value)
    assert r.exit_code == 2
    assert allowed in r.stderr
    assert r.stderr.count("\n") == 1
    assert "see 'tkcli set-impedance -h'" in r.stderr
    assert recorder.tool_frames() == []


def test_tau_sat_above_rated_torque_is_exit_2_before_any_write(sim: Sim,
                                                               recorder: Recorder) -> None:
    """Node 4 is a TK-A40: --tau-sat 50 exits 2 naming 40 Nm; no write on any node."""
    r = sim("set-impedance", "3-4", "--kp", "30", "--tau-sat", "50", "--yes")
    assert r.exit_code == 2
    assert "above the rated torque of node 4 (TK-A40, 40 Nm)" in r.stderr
    assert recorder.downloads() == []
    assert sim("set-impedance", "4", "--tau-sat", "40").exit_code == 0
    assert sim("set-impedance", "3", "--tau-sat", "80").exit_code == 0  # a TK-A80


def test_unknown_model_lets_the_device_refuse(sim: Sim) -> None:
    """An actuator model tkcli has no file for: the device's own range check answers, exit
    5 with the abort code and its meaning."""
    assert sim.sim("init").exit_code == 0
    state = json.loads(sim.state.read_text())
    for a in state["actuators"]:
        if a["node_id"] == 2:
            a["product_code"] = 0x0000B120
    sim.state.write_text(json.dumps(state))
    r = sim("set-impedance", "2", "--tau-sat", "95")
    assert r.exit_code == 5
    assert "SDO abort 0x06090031 (Value of parameter written too high)" in r.stderr
    assert sim("set-impedance", "2", "--tau-sat", "75").exit_code == 0


def test_save_survives_power_cycle_and_without_save_it_does_not(sim: Sim) -> None:
    """--kp 35 --kd 2 --save survives a power-cycle; without --save the saved values return."""
    r = sim("set-impedance", "3", "--kp", "35", "--kd", "2", "--save")
    assert r.exit_code == 0, r.stderr
    sim.sim("power-cycle", "3")
    g = gains(sim, 3)
    assert (g["kp"], g["kd"]) == (35.0, 2.0)
    assert sim("set-impedance", "3", "--kp", "50", "--kd", "4").exit_code == 0
    assert gains(sim, 3)["kp"] == 50.0
    sim.sim("power-cycle", "3")
    g = gains(sim, 3)
    assert (g["kp"], g["kd"]) == (35.0, 2.0)


def test_before_after_table(sim: Sim) -> None:
    """Human output: one row per node and gain, before -> after, verified."""
    r = sim("set-impedance", "3", "--kp", "35", "--theta-ref", "-0.5")
    assert r.exit_code == 0, r.stderr
    lines = r.stdout.splitlines()
    assert "SIMULATED" in lines[0]
    assert lines[1].split()[:5] == ["node", "param", "before", "after", "unit"]
    assert lines[1].split()[:5] == ["node", "param", "before", "after", "unit"]
    assert lines[2].split()[:5] == ["3", "kp", "20", "->", "35"]
    assert lines[3].split()[:5] == ["3", "theta_ref", "0", "->", "-0.5"]
    assert "verified" in lines[2] and "verified" in lines[3]


def test_many_nodes_need_yes_and_run_in_parallel(sim: Sim, recorder: Recorder) -> None:
    """1-6 off a TTY needs --yes (exit 2, zero frames); with it all six are written."""
    r = sim("set-impedance", "1-6", "--kp", "30")
    assert r.exit_code == 2 and "--yes" in r.stderr
    assert recorder.tool_frames() == []
    r = sim("set-impedance", "all", "--kp", "30", "--kd", "3", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert all(c["read_back"] == {"kp": 30.0, "kd": 3.0}[c["param"]]
               for n in doc["nodes"] for c in n["changes"])


def test_nothing_to_set_is_exit_2(sim: Sim, recorder: Recorder) -> None:
    """No gain and no profile: exit 2, zero frames."""
    r = sim("set-impedance", "3")
    assert r.exit_code == 2 and "nothing to set" in r.stderr
    assert recorder.tool_frames() == []


def test_save_writes_a_backup_with_the_old_gains(sim: Sim, isolated: Path) -> None:
    """--save: a backup of the node's old configuration, loadable as a bus file."""
    assert sim("set-impedance", "5", "--kp", "12", "--save").exit_code == 0
    files = backups(isolated)
    assert len(files) == 1
    doc = load_backup(files[0])
    assert doc["format"] == "tkcli-bus"
    assert doc["nodes"][5]["impedance"] == {"kp": 20.0, "kd": 1.5, "theta_ref": 0.0,
                                            "tau_sat": 40.0}
    assert doc["nodes"][5]["serial"] == sim.node(5)["serial"]


def test_json_on_failure_is_one_document(sim: Sim) -> None:
    """--json with an absent node: exactly one document, the error (exit 4)."""
    r = sim("--timeout", "0.05", "--json", "set-impedance", "41", "--kp", "3")
    assert r.exit_code == 4
    doc = r.json
    check_schema(doc)
    assert doc["error"]["type"] == "no_response"


def test_profile_by_name_and_options_over_it(sim: Sim) -> None:
    """--profile soft writes its kp and kd; an option beside it wins for its gain."""
    r = sim("set-impedance", "3", "--profile", "soft", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["profile"] == "soft"
    g = gains(sim, 3)
    assert (g["kp"], g["kd"]) == (5.0, 0.5)
    assert sim("set-impedance", "3", "--profile", "stiff", "--kd", "7").exit_code == 0
    g = gains(sim, 3)
    assert (g["kp"], g["kd"]) == (150.0, 7.0)


def test_profile_file_and_bad_profiles(sim: Sim, recorder: Recorder, tmp_path: Path) -> None:
    """A gain profile file is applied; an unknown name or a bad file is exit 2, zero frames;
    a profile tau_sat above the node's rated torque is exit 2 too."""
    good = tmp_path / "mine.yaml"
    good.write_text("format: tkcli-gains\nversion: 1\nname: mine\n"
                    "impedance: {kp: 11.0, tau_sat: 30.0}\n")
    assert sim("set-impedance", "4", "--profile", str(good)).exit_code == 0
    g = gains(sim, 4)
    assert (g["kp"], g["tau_sat"]) == (11.0, 30.0)
    recorder.clear()
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: tkcli-gains\nversion: 1\nname: bad\nimpedance: {kp: 900}\n")
    for profile in ("squishy", str(bad), str(tmp_path / "missing.yaml")):
        r = sim("set-impedance", "4", "--profile", profile)
        assert r.exit_code == 2, profile
    assert recorder.tool_frames() == []
    big = tmp_path / "big.yaml"
    big.write_text("format: tkcli-gains\nversion: 1\nname: big\nimpedance: {tau_sat: 60}\n")
    r = sim("set-impedance", "4", "--profile", str(big))
    assert r.exit_code == 2 and "40 Nm" in r.stderr
    assert recorder.downloads() == []


def test_enabled_drive_is_warned_about(sim: Sim) -> None:
    """Gains written to an enabled drive act at once: tkcli says so on stderr."""
    assert sim.sim("set", "2", "enabled=true").exit_code == 0
    r = sim("set-impedance", "2", "--kp", "25")
    assert r.exit_code == 0, r.stderr
    assert "warning: the drive of node 2 is enabled" in r.stderr
    r = sim("set-impedance", "3", "--kp", "25")
    assert "warning" not in r.stderr


def test_all_means_every_tk_actuator(sim: Sim) -> None:
    """With a generic CANopen device on the bus, `all` writes the six TK actuators only."""
    assert sim.sim("init", "--generic", "20").exit_code == 0
    r = sim("set-impedance", "all", "--kd", "2.5", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert [n["node_id"] for n in r.json["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert [s["node_id"] for s in r.json["skipped"]] == [20]
