"""restore-defaults: backup, 0x1011 'load' once, NMT reset (listening first), the values in
force reported; node ID and bitrate kept (DESIGN §5, §7)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import (
    FOREIGN_ID,
    LOAD_BYTES,
    Foreign,
    Recorder,
    Sim,
    backups,
    check_schema,
    load_backup,
    plan_frames,
    stop_at,
)

FAST = ("--timeout", "0.05")


def test_restore_defaults_loads_resets_and_reports(sim: Sim, recorder: Recorder,
                                                   isolated: Path) -> None:
    """Backup, 0x1011 'load', NMT reset, boot-up, factory values shown; ID and rate kept."""
    assert sim("set", "3", "kp=44", "control_mode=torque", "--save").exit_code == 0
    recorder.clear()
    r = sim("restore-defaults", "3", "--yes")
    assert r.exit_code == 0, r.stderr
    assert "SIMULATED" in r.stdout
    assert "node 3: defaults restored and in force after the reset" in r.stdout
    rows = {ln.split()[1]: ln.split()[2:] for ln in r.lines() if ln.startswith("3 ")}
    assert rows["kp"][:2] == ["20", "Nm/rad"] and rows["kp"][-1] == "44)"
    assert rows["control_mode"][0] == "position"
    frames = recorder.tool_frames()
    load = frames.index((1_000_000, 0x603, LOAD_BYTES))
    reset = frames.index((1_000_000, 0x000, bytes([0x81, 3])))
    assert load < reset
    assert len([f for f in frames if f[2] == LOAD_BYTES]) == 1  # once, never repeated
    assert (1_000_000, 0x703, b"\x00") in recorder.frames  # the boot-up it waited for
    doc = load_backup(backups(isolated)[-1])
    assert doc["nodes"][3]["impedance"]["kp"] == 44.0  # the backup holds the old values
    assert doc["nodes"][3]["mode"] == "torque"
    sim.sim("power-cycle", "3")
    a = sim.node(3)
    assert a["ram"]["kp"] == 20.0 and a["ram"]["control_mode"] == 8
    assert a["node_id"] == 3 and a["saved_node_id"] == 3 and a["baud"] == 2  # kept


def test_restore_defaults_json(sim: Sim) -> None:
    assert sim("set", "2", "kd=3", "--save").exit_code == 0
    r = sim("restore-defaults", "2", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.restore-defaults/1"
    n = doc["nodes"][0]
    assert n["loaded"] and n["reset_sent"] and n["boot_up_heard"] and n["ok"]
    assert n["values"]["kd"] == 1.5 and n["before"]["kd"] == 3.0
    assert n["values"]["tau_sat"] == 80.0 and n["values"]["control_mode"] == "position"
    assert n["values"]["control_mode_value"] == 8 and "baud" not in n["before"]
    assert Path(n["backup"]).is_file()


@pytest.mark.parametrize("nodes", ["2,4", "all"])
def test_frames_sent_equal_the_plan(sim: Sim, recorder: Recorder, nodes: str) -> None:
    r = sim("restore-defaults", nodes, "--dry-run", "--json")
    assert r.exit_code == 0, r.stderr
    plan = r.json
    check_schema(plan)
    assert recorder.sent() == []
    ids = [2, 4] if nodes == "2,4" else [1, 2, 3, 4, 5, 6]
    assert plan_frames(plan) == [f"60{n}#231110016C6F6164" for n in ids] + \
        [f"000#81{n:02X}" for n in ids]
    r = sim("restore-defaults", nodes, "--yes")
    assert r.exit_code == 0, r.stderr
    assert recorder.sent() == plan_frames(plan)


def test_needs_yes_off_a_tty_and_dry_run_sends_nothing(sim: Sim, recorder: Recorder) -> None:
    r = sim("restore-defaults", "3")
    assert r.exit_code == 2 and "--yes" in r.stderr
    r = sim("restore-defaults", "3", "--dry-run")
    assert r.exit_code == 0, r.stderr
    assert "603#231110016C6F6164" in r.stdout and "000#8103" in r.stdout
    assert "listen for the boot-up frames 703#00" in r.stdout
    assert recorder.sent() == []


def test_foreign_node_is_refused_and_skipped_by_all(sim: Sim, recorder: Recorder,
                                                    foreign: Foreign) -> None:
    r = sim("restore-defaults", FOREIGN_ID, "--yes")
    assert r.exit_code == 9, r.stderr
    assert f"node {FOREIGN_ID} is not a TK actuator: vendor 0x00000001" in r.stderr
    assert recorder.sent() == []
    r = sim("restore-defaults", "all", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert [n["node_id"] for n in r.json["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert [(s["node_id"], s["failed"]) for s in r.json["skipped"]] == [(FOREIGN_ID, False)]
    assert recorder.downloads(node=FOREIGN_ID) == []
    assert f"000#81{FOREIGN_ID:02X}" not in recorder.sent()


def test_shared_id_is_refused_naming_both_serials(sim: Sim, recorder: Recorder) -> None:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    r = sim("restore-defaults", "3", "--yes")
    assert r.exit_code == 9, r.stderr
    assert "node ID 3 is answered by 2 devices" in r.stderr
    assert all(str(s) in r.stderr for s in serials)
    assert recorder.sent() == []


def test_enabled_drive_is_refused(sim: Sim, recorder: Recorder) -> None:
    sim.set(3, "enabled=true")
    r = sim("restore-defaults", "3", "--yes")
    assert r.exit_code == 9, r.stderr
    assert "the drive of node(s) 3 is enabled" in r.stderr
    assert recorder.sent() == []


def test_node_silent_after_the_reset_is_reported(sim: Sim) -> None:
    """A node that goes silent at the reset: exit 4, loaded and reset, does not answer."""
    sim.set(3, "mute=on-reset")
    r = sim("restore-defaults", "3", "--yes", "--boot-timeout", "0.05", "--json")
    assert r.exit_code == 4, r.stderr
    check_schema(r.json)
    check_schema(r.json["error"]["result"])
    n = r.json["error"]["result"]["nodes"][0]
    assert n["loaded"] and n["reset_sent"] and not n["boot_up_heard"]
    assert "does not answer at its ID now" in r.json["error"]["message"]


def test_lost_reset_is_exit_6_and_the_defaults_wait(sim: Sim, recorder: Recorder) -> None:
    """The NMT frame never reaches the node: no boot-up, so the defaults are not in force
    yet: exit 6 saying so; the next reset applies them."""
    assert sim("set", "3", "kp=44", "--save").exit_code == 0
    sim.set(3, "drop_next_nmt=true")
    r = sim("restore-defaults", "3", "--yes", "--boot-timeout", "0.1")
    assert r.exit_code == 6, r.stderr
    assert "no boot-up was heard" in r.stderr and "nmt reset 3" in r.stderr
    assert sim.node(3)["ram"]["kp"] == 44.0
    assert sim("nmt", "reset", "3").exit_code == 0
    assert sim.node(3)["ram"]["kp"] == 20.0


def test_interrupt_after_the_load_sends_no_reset(sim: Sim, recorder: Recorder,
                                                isolated: Path) -> None:
    """Ctrl-C (the job's stop event) once the loads are confirmed: no reset is sent, and
    the result says the defaults take effect at the next reset (exit 130)."""
    from tkcli.ops import restore

    assert sim("set", "2", "kp=44", "--save").exit_code == 0
    recorder.clear()
    with sim.link() as link:
        plan = restore.plan(link, [1, 2])
        result = restore.run(link, plan, stop_at("loaded", isolated / "b"))
    err = result.failure()
    assert err is not None and err.exit_code == 130
    assert err.message.count("'load' confirmed, NOT reset") == 2
    assert len([f for f in recorder.tool_frames() if f[2] == LOAD_BYTES]) == 2
    assert recorder.nmt() == []
    assert sim.node(2)["ram"]["kp"] == 44.0
    sim.sim("power-cycle", "2")
    assert sim.node(2)["ram"]["kp"] == 20.0  # the load was pending


def test_absent_node_is_exit_4(sim: Sim, recorder: Recorder) -> None:
    r = sim(*FAST, "restore-defaults", "42", "--yes")
    assert r.exit_code == 4
    assert "node 42 did not answer" in r.stderr
    assert recorder.sent() == []
