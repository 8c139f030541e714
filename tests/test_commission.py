"""tkcli commission (DESIGN §12): a factory batch becomes a commissioned, recorded robot.

Commissioning runs use a short SDO timeout (--timeout 0.05): on the in-process sim a
timeout counts only once the sim has handled every frame it received, so this is safe on
a busy machine, and it keeps the empty bitrate's probe (nothing answers there until stage
3) from costing the default 0.3 s twice per run. The LSS run is on the instant wire with
1 ms per LSS answer, for the same reason (on the timed wire an answer takes its wire time,
so the LSS timeout from the bitrate is kept there: tests/test_lss.py, bench/).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import FOREIGN_ID, Foreign, Recorder, Sim, check_schema, plan_frames

SERIALS = [24110005, 24110042, 24110079, 24110116, 24110153, 24110190]  # the sim's first six
FAST = ("--timeout", "0.05")
LSS_FAST = ("--lss-timeout", "0.001")

ARM = """\
tkcli-robot: 1
name: arm-01
bus: {interface: sim, bitrate: 500k}
factory: {node_id: 1, bitrate: 1M}
defaults: {profile: default, mode: impedance, heartbeat: 100, firmware: ">=2.3.0"}
joints:
  shoulder_pan:  {node_id: 1, model: TK-A80}
  shoulder_lift: {node_id: 2, model: TK-A80, kp: 35, kd: 2.0, tau_sat: 60}
  elbow:         {node_id: 3, model: TK-A80}
  wrist_1:       {node_id: 4, model: TK-A40}
  wrist_2:       {node_id: 5, model: TK-A40, profile: soft}
  wrist_3:       {node_id: 6, model: TK-A40}
"""
# (node ID, kp, kd, tau_sat) every joint of ARM holds once commissioned; tau_sat: untouched
# (the model's rated torque, 80 Nm or 40 Nm)
HELD = {1: (20.0, 1.5, 80.0), 2: (35.0, 2.0, 60.0), 3: (20.0, 1.5, 80.0),
        4: (20.0, 1.5, 40.0), 5: (5.0, 0.5, 40.0), 6: (20.0, 1.5, 40.0)}
BAUD_500K = 1


def robot(tmp_path: Path, text: str = ARM, name: str = "arm.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def records(tmp_path: Path, ext: str = "json") -> list[Path]:
    """In the order they were written (runs within one second share the UTC stamp)."""
    return sorted((tmp_path / "records").glob(f"*.{ext}"), key=lambda p: p.stat().st_mtime_ns)


def last_record(tmp_path: Path) -> dict[str, Any]:
    doc = json.loads(records(tmp_path)[-1].read_text(encoding="utf-8"))
    check_schema(doc)
    return doc


def no_enables(sim: Sim) -> None:
    """Nothing in commissioning enables a drive (DESIGN §12)."""
    assert [a["enable_count"] for a in sim.nodes()] == [0] * len(sim.nodes())


@pytest.fixture(autouse=True)
def nothing_enabled(sim: Sim) -> Iterator[None]:
    """After every test here: no drive was ever enabled."""
    yield
    no_enables(sim)


def commissioned(sim: Sim) -> None:
    """Every joint of ARM at its ID and 500k, with its gains and mode, saved."""
    by_id = {a["node_id"]: a for a in sim.nodes() if a["kind"] == "tk"}
    assert sorted(by_id) == [1, 2, 3, 4, 5, 6]
    for n, (kp, kd, tau) in HELD.items():
        a = by_id[n]
        assert a["baud"] == BAUD_500K and a["eeprom"]["baud"] == BAUD_500K
        assert a["eeprom"]["node_id"] == n
        assert (a["eeprom"]["kp"], a["eeprom"]["kd"], a["eeprom"]["tau_sat"]) == \
            pytest.approx((kp, kd, tau))
        assert a["eeprom"]["control_mode"] == 32 and a["eeprom"]["heartbeat"] == 100


# -- the --next loop, the record, the diff ----------------------------------------------------


def test_six_next_steps_then_commission_gives_a_verified_recorded_robot(
        sim: Sim, tmp_path: Path) -> None:
    path = robot(tmp_path)
    assert sim.sim("init", "--factory", "6", "--unplugged").exit_code == 0
    for i in range(6):
        assert sim.sim("plug", "--next").exit_code == 0
        r = sim(*FAST, "commission", path, "--next", "--yes", "--json")
        assert r.exit_code == 0, r.stderr
        check_schema(r.json)
        assert r.json["mode"] == "next"
        assert len(r.json["joints_left"]) == max(0, 5 - i - (1 if i == 5 else 0))
    # the joint of the factory ID came last: it waited at the parking ID 63
    assert r.json["status"] == "assigned"
    steps = [json.loads(p.read_text())["stages"][1]["summary"] for p in records(tmp_path)]
    assert "parking ID" in steps[2] and "from the parking ID" in steps[5]
    r = sim(*FAST, "commission", path, "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["status"] == "commissioned" and doc["exit_code"] == 0
    assert [s["status"] for s in doc["stages"]] == ["done"] * 7
    assert all(s["duration_s"] is not None for s in doc["stages"])
    assert {j["serial"] for j in doc["joints"]} == set(SERIALS)
    assert all(j["verified"] and j["status"] == "at_id" for j in doc["joints"])
    assert any("mixed firmware" in w for w in doc["warnings"])
    assert doc == last_record(tmp_path)  # the record is the --json document
    report = records(tmp_path, "md")[-1].read_text(encoding="utf-8")
    assert all(str(s) in report for s in SERIALS)
    assert "| 7 | record | done |" in report
    trace = Path(doc["files"]["trace"]).read_text(encoding="utf-8").splitlines()
    assert len(trace) > 100 and all(" can0 " in ln for ln in trace)  # candump format
    # sent and received (an error frame of the rate change carries no direction)
    assert {ln.split()[-1] for ln in trace if not ln.split()[2].startswith("2000")} == \
        {"T", "R"}
    assert sim.sim("power-cycle", "all").exit_code == 0
    commissioned(sim)
    r = sim("-b", "500k", "diff", doc["files"]["configuration"])
    assert r.exit_code == 0, r.stdout + r.stderr
    no_enables(sim)


def test_a_next_step_sends_exactly_the_planned_frames(sim: Sim, recorder: Recorder,
                                                      tmp_path: Path) -> None:
    path = robot(tmp_path)
    assert sim.sim("init", "--factory", "2", "--unplugged").exit_code == 0
    assert sim.sim("plug", "--next").exit_code == 0
    dry = sim(*FAST, "commission", path, "--next", "--dry-run", "--json")
    assert dry.exit_code == 0, dry.stderr
    check_schema(dry.json)
    assert recorder.sent() == []  # a dry run reads only
    r = sim(*FAST, "commission", path, "--next", "--yes")
    assert r.exit_code == 0, r.stderr
    assert recorder.sent() == plan_frames(dry.json)
    assert sim.node(2)["serial"] == SERIALS[0]
    no_enables(sim)


def test_next_without_an_actuator_says_what_to_connect(sim: Sim, tmp_path: Path) -> None:
    assert sim.sim("init", "--factory", "6", "--unplugged").exit_code == 0
    r = sim(*FAST, "commission", robot(tmp_path), "--next", "--yes", "--json")
    assert r.exit_code == 4
    check_schema(r.json)  # the error document, the record inside it
    assert r.json["error"]["result"]["stages"][1]["status"] == "failed"
    assert "no factory-fresh actuator on node ID 1" in r.stderr
    assert "shoulder_pan" in r.stderr
    assert last_record(tmp_path)["stages"][1]["status"] == "failed"


def test_two_fresh_actuators_on_the_factory_id_without_lss(sim: Sim, tmp_path: Path) -> None:
    assert sim.sim("init", "--factory", "2").exit_code == 0
    r = sim(*FAST, "commission", robot(tmp_path), "--next", "--yes")
    assert r.exit_code == 9
    assert "2 factory-fresh actuators answer on the factory ID 1" in r.stderr
    assert str(SERIALS[0]) in r.stderr and str(SERIALS[1]) in r.stderr


# -- LSS ---------------------------------------------------------------------------------------


def test_with_lss_one_run_assigns_all_six_and_the_other_vendor_is_never_touched(
        sim: Sim, tmp_path: Path) -> None:
    text = ARM.replace("factory: {node_id: 1, bitrate: 1M}",
                       "factory: {node_id: unconfigured, bitrate: 1M}")
    assert sim.sim("init", "--factory", "6", "--lss", "--generic", "unconfigured",
                   "--wire", "instant").exit_code == 0
    r = sim(*FAST, "commission", robot(tmp_path, text), *LSS_FAST, "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert {j["assigned_by"] for j in r.json["joints"]} == {"lss"}
    commissioned(sim)
    foreign = next(a for a in sim.nodes() if a["kind"] == "generic")
    assert foreign["node_id"] is None
    assert (foreign["lss_selected"], foreign["lss_configured"], foreign["lss_stored"]) == \
        (0, 0, 0)
    no_enables(sim)


# -- refusals by joint name ------------------------------------------------------------------

ON_BENCH = ARM.replace("bitrate: 500k}", "bitrate: 1M}")  # the default bench: IDs 1-6, 1M


@pytest.mark.parametrize("old, new, words", [
    ("wrist_1:       {node_id: 4, model: TK-A40}", "wrist_1:       {node_id: 4, model: TK-A80}",
     "joint wrist_1: node 4 at 1Mbit/s is a TK-A40"),
    ('firmware: ">=2.3.0"', 'firmware: ">=2.4.0"', "joint wrist_3: firmware 2.3.2"),
])
def test_wrong_model_and_firmware_are_named_by_joint(sim: Sim, recorder: Recorder,
                                                     tmp_path: Path, old: str, new: str,
                                                     words: str) -> None:
    assert old in ON_BENCH
    r = sim(*FAST, "commission", robot(tmp_path, ON_BENCH.replace(old, new)), "--yes")
    assert r.exit_code == 9, r.stderr
    assert words in r.stderr
    assert recorder.downloads() == []  # stage 1 stops before anything is written
    doc = last_record(tmp_path)
    assert doc["stages"][0]["status"] == "failed" and doc["exit_code"] == 9


def test_a_duplicate_on_a_joint_id_is_named_by_joint(sim: Sim, recorder: Recorder,
                                                     tmp_path: Path) -> None:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    r = sim(*FAST, "commission", robot(tmp_path, ON_BENCH), "--yes")
    assert r.exit_code == 9
    assert "joint elbow: node ID 3 at 1Mbit/s is answered by 2 devices" in r.stderr
    assert recorder.downloads() == []


def test_an_undeclared_foreign_device_stops_stage_one(sim: Sim, recorder: Recorder,
                                                      foreign: Foreign,
                                                      tmp_path: Path) -> None:
    r = sim(*FAST, "commission", robot(tmp_path, ON_BENCH), "--yes")
    assert r.exit_code == 9
    assert f"node {FOREIGN_ID} at 1Mbit/s is not a TK actuator" in r.stderr
    assert "declare it under devices:" in r.stderr
    assert recorder.downloads() == []


def test_a_declared_device_is_gone_around_and_a_rate_change_needs_cut_off(
        sim: Sim, recorder: Recorder, foreign: Foreign, tmp_path: Path) -> None:
    text = ARM + f"devices:\n  gripper: {{node_id: {FOREIGN_ID}}}\n"
    path = robot(tmp_path, text)
    r = sim(*FAST, "commission", path, "--yes")
    assert r.exit_code == 9, r.stderr
    assert "would cut off the declared device(s) gripper" in r.stderr
    assert "--cut-off-devices" in r.stderr
    r = sim(*FAST, "commission", path, "--yes", "--cut-off-devices", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["devices"][0]["found"] is True
    assert recorder.downloads(FOREIGN_ID) == [] and recorder.requests(FOREIGN_ID) != []
    assert all(f[1] != 0 or f[2][1] != FOREIGN_ID for f in recorder.nmt())
    commissioned(sim)
    no_enables(sim)


# -- bad input: exit 2, nothing on the bus -----------------------------------------------------


@pytest.mark.parametrize("args, words", [
    (["--yes", "-b", "500k"], "leave out -b"),
    ([], "pass --yes"),
    (["--yes", "--resume", "nope.json"], "no such record file"),
])
def test_bad_input_is_refused_before_any_frame(sim: Sim, recorder: Recorder, tmp_path: Path,
                                               args: list[str], words: str) -> None:
    path = robot(tmp_path)
    extra = [a for a in args if a in ("-b", "500k")]
    rest = [a for a in args if a not in extra]
    r = sim(*extra, "commission", path, *rest)
    assert r.exit_code == 2, r.stderr
    assert words in r.stderr
    assert recorder.tool_frames() == []


def test_a_record_of_another_robot_is_refused(sim: Sim, tmp_path: Path) -> None:
    assert sim(*FAST, "commission", robot(tmp_path, ON_BENCH), "--yes").exit_code == 0
    other = robot(tmp_path, ON_BENCH.replace("name: arm-01", "name: arm-02"), "other.yaml")
    r = sim(*FAST, "commission", other, "--yes", "--resume", records(tmp_path)[-1])
    assert r.exit_code == 2 and "not 'arm-02'" in r.stderr


def test_the_library_commissions_too(sim: Sim, tmp_path: Path) -> None:
    from tkcli import api

    with api.connect("sim", sim.channel, timeout=0.05, sim_state=sim.state,
                     backup_dir=tmp_path / "backups", environ={}) as bus:
        result = bus.commission(robot(tmp_path, ON_BENCH), records_dir=tmp_path / "records")
    assert result.status == "commissioned"
    assert [j.serial for j in result.joints] == SERIALS
    assert last_record(tmp_path)["status"] == "commissioned"
    no_enables(sim)
