"""set, mode, save, restore-defaults: verified writes, saves, backups, dry runs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import Recorder, Sim

SAVE_BYTES = bytes([0x23, 0x10, 0x10, 0x01, 0x73, 0x61, 0x76, 0x65])
LOAD_BYTES = bytes([0x23, 0x11, 0x10, 0x01, 0x6C, 0x6F, 0x61, 0x64])


def sim_node(sim: Sim, node_id: int) -> dict[str, Any]:
    """The hidden state of the simulated actuator now at ``node_id``."""
    r = sim.sim("status", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    assert isinstance(doc, dict)
    for a in doc["actuators"]:
        if a["node_id"] == node_id:
            return dict(a)
    raise AssertionError(f"no simulated actuator at {node_id}")


def backups(home: Path) -> list[Path]:
    d = home / "state" / "tkcli" / "backups"
    return sorted(d.glob("*.yaml")) if d.is_dir() else []


def load_backup(path: Path) -> dict[str, Any]:
    """A backup as YAML, after checking that tkcli's own bus-file loader accepts it."""
    from tkcli.device.model import load_model
    from tkcli.ops.profiles import load_bus_file

    assert load_bus_file(path, load_model()).nodes
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert isinstance(doc, dict)
    return doc


def writes(recorder: Recorder) -> list[tuple[int, int, bytes]]:
    """SDO download requests (writes) among the tool's frames."""
    return [f for f in recorder.tool_frames() if 0x601 <= f[1] <= 0x67F
            and f[2][0] & 0xE0 == 0x20]


# -- set -------------------------------------------------------------------------------------


def test_set_writes_reads_back_and_shows_before_after(sim: Sim) -> None:
    """`set 3 kp=35 kd=2` writes both, reads them back, shows before -> after, RAM only."""
    r = sim("set", "3", "kp=35", "kd=2")
    assert r.exit_code == 0, r.stderr
    assert "SIMULATED" in r.stdout
    rows = {ln.split()[1]: ln.split() for ln in r.stdout.splitlines()[2:4]}
    assert rows["kp"][2:5] == ["20", "->", "35"]
    assert rows["kd"][2:5] == ["1.5", "->", "2"]
    assert "verified" in rows["kp"]
    assert "not saved" in r.stdout
    a = sim_node(sim, 3)
    assert a["ram"]["kp"] == 35.0 and a["eeprom"]["kp"] == 20.0


def test_set_without_save_is_lost_at_power_cycle_and_with_save_kept(sim: Sim) -> None:
    """Without --save the value is gone after a power-cycle; with --save it stays."""
    assert sim("set", "3", "heartbeat=250").exit_code == 0
    sim.sim("power-cycle", "3")
    assert sim("get", "3", "heartbeat").stdout.strip() == "1000"
    r = sim("set", "3", "heartbeat=250", "control_mode=impedance", "--save")
    assert r.exit_code == 0, r.stderr
    assert "saved to EEPROM (0x1010): node(s) 3" in r.stdout
    sim.sim("power-cycle", "3")
    assert sim("get", "3", "heartbeat").stdout.strip() == "250"
    assert sim("get", "3", "control_mode").stdout.strip() == "impedance"


def test_set_save_sends_one_save_after_the_writes(sim: Sim, recorder: Recorder) -> None:
    """--save: the writes with read-backs first, then exactly one 0x1010:1 'save'."""
    assert sim("set", "2", "kp=30", "--save").exit_code == 0
    frames = [f for f in recorder.tool_frames() if f[1] == 0x602]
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
    assert doc["format"] == "tkcli-bus" and doc["version"] == 1
    entry = doc["nodes"][3]
    assert entry["serial"] == sim_node(sim, 3)["serial"]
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
    assert recorder.tool_frames() == []


def test_set_tau_sat_above_rated_torque_exits_2_without_writing(sim: Sim,
                                                                recorder: Recorder) -> None:
    """Node 4 is a TK-A40 (40 Nm): tau_sat=50 is exit 2 after identification, no write."""
    r = sim("set", "4", "tau_sat=50")
    assert r.exit_code == 2
    assert "rated torque of node 4 (TK-A40, 40 Nm)" in r.stderr
    assert writes(recorder) == []
    assert sim("set", "4", "tau_sat=40").exit_code == 0


def test_refused_write_shows_abort_code_and_meaning(sim: Sim) -> None:
    """A model tkcli does not know: its own range check refuses, exit 5 with the abort."""
    state = json.loads(sim.state.read_text()) if sim.state.exists() else None
    if state is None:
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
    err = r.json["error"]  # type: ignore[index]
    assert err["abort_code"] == 0x06090031 and err["abort_code_hex"] == "0x06090031"
    assert err["result"]["nodes"][0]["changes"][0]["written"] is False


def test_read_back_mismatch_is_exit_6(sim: Sim, monkeypatch: pytest.MonkeyPatch) -> None:
    """A device that keeps another value than written: exit 6 naming both, no save."""
    from tkcli.link import Link

    real = Link.read

    def liar(self: Link, node_id: int, ref: Any) -> Any:
        value = real(self, node_id, ref)
        return value + 1.0 if getattr(ref, "name", "") == "kp" else value

    monkeypatch.setattr(Link, "read", liar)
    r = sim("set", "3", "kp=35", "--save")
    assert r.exit_code == 6
    assert "wrote 35 but read back 36" in r.stderr
    monkeypatch.undo()
    assert sim_node(sim, 3)["eeprom"]["kp"] == 20.0


def test_set_absent_node_is_exit_4(sim: Sim) -> None:
    """A node that does not answer: exit 4, nothing written."""
    r = sim("--timeout", "0.05", "set", "42", "kp=3")
    assert r.exit_code == 4
    assert "node 42 did not answer" in r.stderr


def test_set_json_is_one_document(sim: Sim) -> None:
    """--json: one document with before, value, read_back per parameter."""
    r = sim("set", "3", "kp=35.1", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    assert isinstance(doc, dict)
    c = doc["nodes"][0]["changes"][0]
    assert c["param"] == "kp" and c["before"] == 20.0 and c["read_back"] == 35.1
    assert c["verified"] is True and doc["simulated"] is True


def test_backup_restores_with_apply(sim: Sim, isolated: Path) -> None:
    """`apply BACKUP --save` brings the node back to what it was before the change."""
    assert sim("set", "3", "kp=35", "control_mode=torque", "--save").exit_code == 0
    backup = backups(isolated)[0]
    r = sim("apply", str(backup), "--save", "--yes")
    assert r.exit_code == 0, r.stderr
    sim.sim("power-cycle", "3")
    assert sim("get", "3", "kp").stdout.strip() == "20.0"
    assert sim("mode", "3").stdout.strip() == "position"


def test_mode_save_backs_up_and_persists(sim: Sim, isolated: Path) -> None:
    """`mode 3 torque --save`: a backup with the old mode, and the mode survives a reset."""
    assert sim("mode", "3", "torque", "--save").exit_code == 0
    assert load_backup(backups(isolated)[0])["nodes"][3]["mode"] == "position"
    sim.sim("power-cycle", "3")
    assert sim("mode", "3").stdout.strip() == "torque"


# -- dry runs --------------------------------------------------------------------------------


@pytest.mark.parametrize("args", [
    ("set", "3", "kp=35", "--save"),
    ("mode", "1-3", "impedance"),
    ("mode", "all", "torque", "--save"),
    ("save", "all"),
    ("restore-defaults", "3"),
    ("set-impedance", "all", "--kp", "3"),
    ("set-node-id", "1", "9"),
    ("set-baud", "all", "500k"),
])
def test_dry_run_sends_nothing_and_prints_the_sequence(sim: Sim, recorder: Recorder,
                                                       args: tuple[str, ...]) -> None:
    """--dry-run on every write command: the numbered sequence, zero frames, no --yes."""
    r = sim(*args, "--dry-run")
    assert r.exit_code == 0, r.stderr
    assert r.stdout.startswith("dry run: nothing is sent")
    assert "  1. " in r.stdout
    assert recorder.tool_frames() == []


def test_dry_run_of_set_shows_exact_frames(sim: Sim) -> None:
    """The plan names each frame: kp=35.0 is 603#2310200000000C42, the save 73 61 76 65."""
    r = sim("set", "3", "kp=35", "--save", "--dry-run")
    assert "603#2310200000000C42" in r.stdout
    assert "603#2310100173617665" in r.stdout
    r = sim("set", "3", "kp=35", "--dry-run", "--json")
    steps = r.json["steps"]  # type: ignore[index]
    assert r.json["dry_run"] is True and len(steps) == 3  # type: ignore[index]


# -- mode ------------------------------------------------------------------------------------


def test_mode_reads_and_sets(sim: Sim) -> None:
    """`mode 3` prints the bare mode; `mode 3 impedance` writes and reads back 0x2020."""
    assert sim("mode", "3").stdout.strip() == "position"
    r = sim("mode", "3", "impedance")
    assert r.exit_code == 0, r.stderr
    assert "impedance" in r.stdout and "verified" in r.stdout
    assert sim("get", "3", "control_mode").stdout.strip() == "impedance"
    assert sim("mode", "3", "9").exit_code == 0
    assert sim("mode", "3").stdout.strip() == "velocity"


def test_mode_many_nodes_needs_yes_off_a_tty(sim: Sim, recorder: Recorder) -> None:
    """Setting several nodes off a TTY without --yes: exit 2 naming --yes, zero frames."""
    r = sim("mode", "1-6", "torque")
    assert r.exit_code == 2 and "--yes" in r.stderr
    assert recorder.tool_frames() == []
    r = sim("mode", "all", "torque", "--yes")
    assert r.exit_code == 0, r.stderr
    r = sim("mode", "all", "--json")
    names = [n["control_mode_name"] for n in r.json["nodes"]]  # type: ignore[index]
    assert names == ["torque"] * 6


def test_mode_rejects_unknown_mode(sim: Sim, recorder: Recorder) -> None:
    """An unknown mode: exit 2 listing the four modes, nothing sent."""
    r = sim("mode", "3", "fast")
    assert r.exit_code == 2
    assert "position (8), velocity (9), torque (10), impedance (32)" in r.stderr
    assert recorder.tool_frames() == []


# -- save ------------------------------------------------------------------------------------


def test_save_backs_up_then_saves_once(sim: Sim, recorder: Recorder, isolated: Path) -> None:
    """`save 3`: a backup, then one 0x1010:1 'save'; the RAM value survives a power-cycle."""
    assert sim("set", "3", "kp=42").exit_code == 0
    recorder.clear()
    r = sim("save", "3")
    assert r.exit_code == 0, r.stderr
    assert "node 3: saved to EEPROM" in r.stdout
    assert [f for f in recorder.tool_frames() if f[2] == SAVE_BYTES] == \
        [(1_000_000, 0x603, SAVE_BYTES)]
    assert len(backups(isolated)) == 1
    sim.sim("power-cycle", "3")
    assert sim("get", "3", "kp").stdout.strip() == "42.0"


def test_save_all_needs_yes_and_saves_every_node(sim: Sim, recorder: Recorder,
                                                 isolated: Path) -> None:
    """`save all` needs --yes off a TTY; with it every node saves once, with a backup each."""
    assert sim("save", "all").exit_code == 2
    assert recorder.tool_frames() == []
    r = sim("save", "all", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    assert [n["saved"] for n in r.json["nodes"]] == [True] * 6  # type: ignore[index]
    assert len([f for f in recorder.tool_frames() if f[2] == SAVE_BYTES]) == 6
    assert len(backups(isolated)) == 6


def test_save_unconfirmed_is_reported_not_retried(sim: Sim, recorder: Recorder,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """A save whose answer is lost is reported (exit 4) and sent only once."""
    from tkcli.link import Link
    from tkcli.ops import configure

    real = Link.download

    def lose_answer(self: Link, node_id: int, index: int, sub: int, data: bytes) -> None:
        real(self, node_id, index, sub, data)
        if index == configure.STORE_INDEX:
            from tkcli.errors import NoResponse

            raise NoResponse("no answer", node=node_id)

    monkeypatch.setattr(Link, "download", lose_answer)
    r = sim("save", "3")
    assert r.exit_code == 4
    assert "may or may not be stored" in r.stderr and "not repeated" in r.stderr
    assert len([f for f in recorder.tool_frames() if f[2] == SAVE_BYTES]) == 1


# -- restore-defaults ------------------------------------------------------------------------


def test_restore_defaults_loads_resets_and_reports(sim: Sim, recorder: Recorder,
                                                   isolated: Path) -> None:
    """restore-defaults: backup, 0x1011 'load', NMT reset, boot-up, factory values shown."""
    assert sim("set", "3", "kp=44", "control_mode=torque", "--save").exit_code == 0
    recorder.clear()
    assert sim("restore-defaults", "3").exit_code == 2  # needs --yes off a TTY
    assert recorder.tool_frames() == []
    r = sim("restore-defaults", "3", "--yes")
    assert r.exit_code == 0, r.stderr
    assert "defaults restored" in r.stdout
    rows = {ln.split()[1]: ln.split()[2] for ln in r.stdout.splitlines()
            if ln.startswith("3 ")}
    assert rows["kp"] == "20" and rows["control_mode"] == "position"
    frames = recorder.tool_frames()
    load = frames.index((1_000_000, 0x603, LOAD_BYTES))
    reset = frames.index((1_000_000, 0x000, bytes([0x81, 3])))
    assert load < reset
    assert (1_000_000, 0x703, b"\x00") in recorder.frames  # the boot-up it waited for
    doc = load_backup(backups(isolated)[-1])
    assert doc["nodes"][3]["impedance"]["kp"] == 44.0  # the backup holds the old values
    sim.sim("power-cycle", "3")
    assert sim("get", "3", "kp").stdout.strip() == "20.0"
    assert sim("get", "3", "node_id").stdout.strip() == "3"  # ID and bitrate kept


def test_restore_defaults_json(sim: Sim) -> None:
    """--json: per node loaded, boot_up_heard, the values in force and the backup path."""
    r = sim("restore-defaults", "2", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    n = r.json["nodes"][0]  # type: ignore[index]
    assert n["loaded"] and n["boot_up_heard"] and n["values"]["kd"] == 1.5
    assert Path(n["backup"]).is_file()
