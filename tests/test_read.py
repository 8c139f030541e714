"""info, get, sdo and nmt against the virtual actuators."""

from __future__ import annotations

from conftest import Recorder, Sim


def test_info_shows_identity_configuration_and_state(sim: Sim) -> None:
    """info names the bus, the model, serial and firmware, and every parameter."""
    r = sim("info", "4")
    assert r.exit_code == 0
    assert "SIMULATED" in r.stdout
    assert "node 4: TK-A40, serial 24110116, firmware 2.4.1" in r.stdout
    for name in ("kp", "kd", "theta_ref", "tau_sat", "control_mode", "winding_temp",
                 "last_fault", "heartbeat"):
        assert f"\n{name} " in r.stdout


def test_info_json_per_node(sim: Sim) -> None:
    """info 1-2 --json: one entry per node with values, units and objects."""
    doc = sim("info", "1-2", "--json").json
    assert isinstance(doc, dict)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2]
    kp = doc["nodes"][0]["params"]["kp"]
    assert kp == {"value": 20.0, "display": "20.0", "unit": "Nm/rad", "object": "0x2010",
                  "access": "rw"}
    assert doc["nodes"][0]["identity"]["model"] == "TK-A80"


def test_info_all_finds_the_nodes(sim: Sim) -> None:
    """info all covers every node a probe finds."""
    doc = sim("info", "all", "--json").json
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]  # type: ignore[index]


def test_info_partial_when_one_node_is_absent(sim: Sim) -> None:
    """info 5-7 with 7 absent: the others are shown, exit 7."""
    from conftest import invoke

    r = invoke("-i", "sim", "-c", sim.channel, "--timeout", "0.05", "info", "5-7")
    assert r.exit_code == 7
    assert "node 5:" in r.stdout and "node 6:" in r.stdout
    assert "7" in r.stderr


def test_get_several_parameters(sim: Sim) -> None:
    """get with several names prints name = value unit, and names the bus."""
    r = sim("get", "3", "kp", "kd", "control_mode")
    assert r.exit_code == 0
    assert r.stdout.splitlines()[1:] == ["kp = 20.0 Nm/rad", "kd = 1.5 Nm·s/rad",
                                         "control_mode = position"]
    assert "SIMULATED" in r.stdout.splitlines()[0]


def test_get_si_units_for_position(sim: Sim) -> None:
    """Position comes in rad (scaled from counts by the model)."""
    assert sim.sim("set", "2", "position=1.25").exit_code == 0
    doc = sim("get", "2", "position", "--json").json
    assert isinstance(doc, dict)
    assert abs(doc["params"]["position"]["value"] - 1.25) < 1e-4
    assert doc["params"]["position"]["unit"] == "rad"


def test_sdo_read_by_index_and_name(sim: Sim) -> None:
    """sdo read of 0x1018:4 and of 'serial' agree; the EDS gives the type."""
    a = sim("sdo", "read", "3", "0x1018:4", "--json").json
    b = sim("sdo", "read", "3", "serial", "--json").json
    assert isinstance(a, dict) and isinstance(b, dict)
    assert a["value"] == b["value"] == 24110079
    assert a["type"] == "u32" and a["hex"] == "0x16FE3FF"


def test_sdo_write_reads_back(sim: Sim, recorder: Recorder) -> None:
    """sdo write: the download, then an upload of the same object to verify."""
    r = sim("sdo", "write", "3", "0x1017", "500", "--json")
    assert r.exit_code == 0
    assert r.json["verified"] is True  # type: ignore[index]
    frames = [f for f in recorder.tool_frames() if f[1] == 0x603]
    assert frames[0][2] == bytes([0x2B, 0x17, 0x10, 0x00, 0xF4, 0x01, 0, 0])
    assert frames[1][2] == bytes([0x40, 0x17, 0x10, 0x00, 0, 0, 0, 0])


def test_sdo_write_dry_run_sends_nothing(sim: Sim, recorder: Recorder) -> None:
    """--dry-run prints the exact frame and sends none."""
    r = sim("sdo", "write", "3", "0x1017", "500", "--dry-run")
    assert r.exit_code == 0
    assert "603#2B171000F4010000" in r.stdout
    assert recorder.tool_frames() == []


def test_sdo_write_save_makes_a_backup(sim: Sim, isolated: object) -> None:
    """A store (0x1010 save) is a persistent change: a backup file is written first."""
    from pathlib import Path

    import yaml

    assert isinstance(isolated, Path)
    assert sim("sdo", "write", "3", "kp", "42").exit_code == 0
    r = sim("sdo", "write", "3", "0x1010:1", "save")
    assert r.exit_code == 0
    backups = list((isolated / "state" / "tkcli" / "backups").glob("24110079-*.yaml"))
    assert len(backups) == 1
    doc = yaml.safe_load(backups[0].read_text())
    assert doc["format"] == "tkcli-bus" and doc["version"] == 1
    assert doc["nodes"][3]["impedance"]["kp"] == 42.0
    assert doc["nodes"][3]["serial"] == 24110079


def test_nmt_reset_reports_the_boot_up(sim: Sim, recorder: Recorder) -> None:
    """nmt reset 3 sends 000#8103 and reports node 3's boot-up."""
    r = sim("nmt", "reset", "3", "--json")
    assert r.exit_code == 0
    assert r.json["nodes"] == [{"node_id": 3, "booted": [3]}]  # type: ignore[index]
    assert [f[2] for f in recorder.tool_frames() if f[1] == 0] == [bytes([0x81, 3])]


def test_nmt_several_nodes_needs_yes_off_a_tty(sim: Sim, recorder: Recorder) -> None:
    """Off a terminal, a multi-node NMT command needs --yes; nothing is sent without it."""
    r = sim("nmt", "stop", "1-3")
    assert r.exit_code == 2 and "--yes" in r.stderr
    assert recorder.tool_frames() == []
    assert sim("nmt", "stop", "1-3", "--yes").exit_code == 0


def test_nmt_dry_run(sim: Sim, recorder: Recorder) -> None:
    """nmt --dry-run prints the frames and sends none."""
    r = sim("nmt", "start", "all", "--dry-run")
    assert r.exit_code == 0 and "000#0100" in r.stdout
    assert recorder.tool_frames() == []


def test_nmt_reset_of_absent_node_exits_4(sim: Sim) -> None:
    """No boot-up after a reset: exit 4 with a hint to scan."""
    r = sim("nmt", "reset", "9", "--boot-timeout", "0.2")
    assert r.exit_code == 4
    assert "no boot-up from node(s) 9" in r.stderr
