"""apply / diff of a robot file whose joints are on several buses: the whole robot at
once, buses in parallel (DESIGN §12, §15)."""

from __future__ import annotations

from pathlib import Path

from conftest import Recorder, Sim, check_schema, plan_frames

ROBOT = """\
tkcli-robot: 1
name: two-bus
buses:
  arm: {interface: sim, bitrate: 1M}
  hand: {interface: sim, bitrate: 500k}
factory: {node_id: 1, bitrate: 1M}
defaults: {mode: impedance, heartbeat: 100}
joints:
  shoulder: {node_id: 1, model: TK-A80, bus: arm, kp: 35}
  elbow: {node_id: 2, model: TK-A80, bus: arm, kd: 2.5}
  finger_1: {node_id: 1, model: TK-A80, bus: hand, kp: 12}
  finger_2: {node_id: 3, model: TK-A80, bus: hand, kp: 11}
"""


def robot_file(tmp_path: Path) -> Path:
    path = tmp_path / "robot.yaml"
    path.write_text(ROBOT)
    return path


def test_apply_of_a_two_bus_robot_writes_both_buses(
        two_buses: Sim, tmp_path: Path, bus_recorders: dict[str, Recorder]) -> None:
    path = robot_file(tmp_path)
    r = two_buses("diff", path, "--json")
    assert r.exit_code == 9, r.stderr
    check_schema(r.json)
    dry = two_buses("apply", path, "--dry-run", "--save", "--json")
    assert dry.exit_code == 0, dry.stderr
    check_schema(dry.json)
    for part in dry.json["buses"]:
        check_schema(part["document"])
    assert all(rec.sent() == [] for rec in bus_recorders.values())
    r = two_buses("apply", path, "--yes", "--save", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    for part in r.json["buses"]:
        check_schema(part["document"])
    # the frames each bus got are that bus's plan
    for part in dry.json["buses"]:
        sent = bus_recorders[part["bus"]].sent()
        for node in (1, 2, 3):
            plan = plan_frames(part["document"], node)
            assert [f for f in sent if f.startswith(f"60{node}#")] == plan, \
                (part["bus"], node)
    arm, hand = two_buses.on("arm"), two_buses.on("hand")
    assert arm.node(1)["eeprom"]["kp"] == 35 and arm.node(2)["eeprom"]["kd"] == 2.5
    assert hand.node(1)["eeprom"]["kp"] == 12 and hand.node(3)["eeprom"]["kp"] == 11
    assert hand.node(2)["eeprom"]["kp"] != 12  # not a joint: untouched
    assert arm.node(3)["eeprom"]["kp"] != 35
    r = two_buses("diff", path)
    assert r.exit_code == 0, r.stdout + r.stderr
    rows = [ln.split() for ln in r.stdout.splitlines()]
    assert ["bus", "node", "model", "serial", "equal"] in rows
    assert rows[-1][:3] == ["hand", "3", "TK-A80"] and rows[-1][-1] == "yes"


def test_apply_of_a_robot_with_a_bus_missing_from_the_bench_is_exit_2(
        sim: Sim, tmp_path: Path) -> None:
    assert sim.sim("init", "--bus", "arm:1-6").exit_code == 0
    r = sim("apply", robot_file(tmp_path), "--yes")
    assert r.exit_code == 2 and "hand" in r.stderr


def test_dump_of_a_two_bus_robot_reads_its_joints_on_each_bus(
        two_buses: Sim, tmp_path: Path) -> None:
    import yaml

    path = robot_file(tmp_path)
    r = two_buses("dump", path, "-o", tmp_path / "one.yaml")
    assert r.exit_code == 2 and "{bus}" in r.stderr
    r = two_buses("dump", path, "-o", tmp_path / "dump-{bus}.yaml", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    for part in r.json["buses"]:
        check_schema(part["document"])
    assert [(n["bus"], n["node_id"]) for n in r.json["nodes"]] == \
        [("arm", 1), ("arm", 2), ("hand", 1), ("hand", 3)]
    arm = yaml.safe_load((tmp_path / "dump-arm.yaml").read_text())
    assert sorted(arm["nodes"]) == [1, 2]
    # the dumped files diff clean against their buses
    assert two_buses.on("arm")("diff", tmp_path / "dump-arm.yaml").exit_code == 0
    human = two_buses("dump", path)
    assert human.exit_code == 0, human.stderr
    assert "# bus arm" in human.stdout and "# bus hand" in human.stdout
