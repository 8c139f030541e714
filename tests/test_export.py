"""export ros2-canopen: bus.yml per bus in ros2_canopen's documented keys, a DCF per joint
that canopen.import_od reads back, the namespace table; no bus opened (DESIGN §15)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import canopen
import pytest
import yaml
from conftest import check_schema, invoke

from tkcli.ops import export_ros2

# The keys ros2_canopen documents, transcribed here from its manual, independently of the
# code's lists: "Bus Configuration File" (user-guide/configuration.rst: Options, Master and
# Device sections) and "Cia402 Driver", "Bus Configuration Parameters"
# (user-guide/cia402-driver.rst), ros-industrial/ros2_canopen.
DOCUMENTED_SECTIONS = {"options", "master", "defaults", "nodes"}
DOCUMENTED_OPTIONS = {"dcf_path"}
DOCUMENTED_MASTER = {
    "node_id", "driver", "package", "namespace", "baudrate", "vendor_id", "product_code",
    "revision_number", "serial_number", "heartbeat_multiplier", "heartbeat_consumer",
    "heartbeat_producer", "emcy_inhibit_time", "sync_period", "sync_window", "sync_overflow",
    "error_behavior", "nmt_inhibit_time", "start", "start_nodes", "start_all_nodes",
    "reset_all_nodes", "stop_all_nodes", "boot_time", "boot_timeout"}
DOCUMENTED_DEVICE = {
    "driver", "package", "namespace", "enable_lazy_load", "dcf", "dcf_path", "node_id",
    "revision_number", "serial_number", "heartbeat_multiplier", "heartbeat_consumer",
    "heartbeat_producer", "error_behavior", "rpdo", "tpdo", "boot", "mandatory",
    "reset_communication", "software_file", "software_version", "configuration_file",
    "restore_configuration", "sdo_timeout_ms", "sdo"}
DOCUMENTED_CIA402 = {
    "polling", "period", "switching_state", "scale_pos_to_dev", "offset_pos_to_dev",
    "scale_vel_to_dev", "scale_pos_from_dev", "offset_pos_from_dev", "scale_vel_from_dev",
    "position_mode", "velocity_mode", "torque_mode"}

TWO_BUSES = """\
tkcli-robot: 1
name: arm-01
buses:
  arm: {interface: socketcan, channel: can0, bitrate: 1M}
  hand: {interface: socketcan, channel: can1, bitrate: 500k}
factory: {node_id: 1, bitrate: 1M}
defaults: {mode: impedance, heartbeat: 100}
joints:
  shoulder_pan:  {node_id: 1, model: TK-A80, bus: arm}
  shoulder_lift: {node_id: 2, model: TK-A80, kp: 35, kd: 2.1, tau_sat: 60, bus: arm}
  elbow:         {node_id: 3, model: TK-A80, serial: 24110079, bus: arm}
  wrist_1:       {node_id: 1, model: TK-A40, bus: hand, mode: position, kp: 12.5}
  wrist_2:       {node_id: 2, model: TK-A40, bus: hand, heartbeat: 50}
devices:
  gripper: {bus: hand, node_id: 127}
"""

# robot file joint -> (bus, node ID, bitrate, kp, kd, tau_sat, mode, heartbeat); None: the
# robot file leaves it alone (no ParameterValue: the EDS default)
EXPECTED: dict[str, tuple[str, int, int, float | None, float | None, float | None, int, int]] = {
    "shoulder_pan": ("arm", 1, 1_000_000, None, None, None, 32, 100),
    "shoulder_lift": ("arm", 2, 1_000_000, 35.0, 2.1, 60.0, 32, 100),
    "elbow": ("arm", 3, 1_000_000, None, None, None, 32, 100),
    "wrist_1": ("hand", 1, 500_000, 12.5, None, None, 8, 100),
    "wrist_2": ("hand", 2, 500_000, None, None, None, 32, 50),
}


def export(*args: str) -> Any:
    return invoke("export", "ros2-canopen", *args)


def robot_file(text: str = TWO_BUSES, name: str = "robot.yaml") -> Path:
    path = Path(name)
    path.write_text(text, encoding="utf-8")
    return path


def test_the_documented_key_lists_are_the_codes() -> None:
    assert set(export_ros2.SECTIONS) == DOCUMENTED_SECTIONS
    assert set(export_ros2.OPTIONS_KEYS) == DOCUMENTED_OPTIONS
    assert set(export_ros2.MASTER_KEYS) == DOCUMENTED_MASTER
    assert set(export_ros2.DEVICE_KEYS) == DOCUMENTED_DEVICE
    assert set(export_ros2.CIA402_KEYS) == DOCUMENTED_CIA402


def test_two_buses_give_two_bus_configurations_with_a_dcf_per_joint() -> None:
    """No -i: nothing to open, and nothing is (the export reads the robot file only)."""
    r = export(str(robot_file()), "-o", "out", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert sorted(os.listdir("out")) == ["arm", "hand", "joints.md"]
    by_bus: dict[str, list[str]] = {"arm": [], "hand": []}
    for joint, (bus, *_rest) in EXPECTED.items():
        by_bus[bus].append(joint)
    for bus, joints in by_bus.items():
        bus_yml = yaml.safe_load((Path("out") / bus / "bus.yml").read_text())
        assert set(bus_yml) == DOCUMENTED_SECTIONS
        assert set(bus_yml["options"]) <= DOCUMENTED_OPTIONS
        assert set(bus_yml["master"]) <= DOCUMENTED_MASTER
        assert set(bus_yml["defaults"]) <= DOCUMENTED_DEVICE | DOCUMENTED_CIA402
        assert list(bus_yml["nodes"]) == joints  # one node entry per joint, in order
        master = bus_yml["master"]
        assert master["driver"] == "ros2_canopen::MasterDriver"
        assert master["package"] == "canopen_master_driver"
        assert master["baudrate"] == EXPECTED[joints[0]][2] // 1000  # kbit/s
        assert bus_yml["defaults"]["driver"] == "ros2_canopen::Cia402Driver"
        assert bus_yml["defaults"]["package"] == "canopen_402_driver"
        ids = {entry["node_id"] for entry in bus_yml["nodes"].values()}
        assert master["node_id"] not in ids
        for joint, entry in bus_yml["nodes"].items():
            assert set(entry) <= DOCUMENTED_DEVICE | DOCUMENTED_CIA402
            _bus, node_id, bitrate, kp, kd, tau_sat, mode, heartbeat = EXPECTED[joint]
            assert entry["node_id"] == node_id
            dcf = Path("out") / bus / entry["dcf"]
            assert dcf.is_file()
            od = canopen.import_od(str(dcf))
            assert od.node_id == node_id
            assert od.bitrate == bitrate
            assert od[0x2001].value == node_id
            assert od[0x2002].value == {250_000: 0, 500_000: 1, 1_000_000: 2}[bitrate]
            assert od[0x2020].value == mode
            assert od[0x1017].value == heartbeat
            rated = 80.0 if od.device_information.product_name == "TK-A80" else 40.0
            assert od[0x2013].default == rated  # tau_sat: "model max", 0 to rated torque
            assert f"[2013]\nParameterName=Impedance tau_sat\nObjectType=0x7\n" \
                f"DataType=0x0008\nAccessType=rw\nDefaultValue={rated}\n" in dcf.read_text()
            for index, want in ((0x2010, kp), (0x2011, kd), (0x2013, tau_sat)):
                if want is None:
                    assert od[index].value is None  # the robot file leaves it alone
                else:
                    assert od[index].value == pytest.approx(want, rel=1e-6)
    hand = yaml.safe_load((Path("out") / "hand" / "bus.yml").read_text())
    assert hand["master"]["node_id"] == 126  # 127 is the gripper's
    elbow = yaml.safe_load((Path("out") / "arm" / "bus.yml").read_text())["nodes"]["elbow"]
    assert elbow["serial_number"] == 24110079
    rows = {j["joint"]: j for j in doc["joints"]}
    assert rows["wrist_1"]["namespace"] == "/tk_joint_1/"
    assert rows["elbow"]["namespace"] == "/tk_joint_3/"
    assert [(j["joint"], j["bus"], j["node_id"]) for j in doc["joints"]] == \
        [(k, v[0], v[1]) for k, v in EXPECTED.items()]
    assert len(doc["warnings"]) == 2  # /tk_joint_1/ and /tk_joint_2/ on both buses
    assert doc["warnings"][0].startswith(
        "/tk_joint_1/ is the firmware namespace of joints shoulder_pan (arm), wrist_1 (hand)")
    table = (Path("out") / "joints.md").read_text()
    assert "| elbow | arm | 3 | TK-A80 | `/tk_joint_3/` |" in table
    assert sorted(doc["files"]) == sorted(
        str(p) for p in Path("out").rglob("*") if p.is_file())


def test_human_output_has_the_namespace_table() -> None:
    r = export(str(robot_file()), "-o", "out")
    assert r.exit_code == 0, r.stderr
    assert "arm/bus.yml: master node ID 127, 3 joint(s)" in r.stdout
    line = next(t for t in r.lines() if t.startswith("wrist_2"))
    assert line.split()[:5] == ["wrist_2", "hand", "2", "TK-A40", "/tk_joint_2/"]
    assert "warning: /tk_joint_2/ is the firmware namespace of joints shoulder_lift (arm), " \
        "wrist_2 (hand)" in r.stderr


def test_one_bus_is_named_after_the_robot() -> None:
    text = ("tkcli-robot: 1\nname: leg-7\nbus: {bitrate: 500k}\n"
            "factory: {node_id: 1, bitrate: 1M}\n"
            "joints:\n  knee: {node_id: 5, model: TK-A40, kp: 40}\n")
    r = export(str(robot_file(text)), "-o", "cfg", "--master-id", "1")
    assert r.exit_code == 0, r.stderr
    bus_yml = yaml.safe_load(Path("cfg/leg-7/bus.yml").read_text())
    assert bus_yml["master"]["node_id"] == 1
    assert bus_yml["nodes"] == {"knee": bus_yml["nodes"]["knee"]}
    od = canopen.import_od(str(Path("cfg/leg-7") / bus_yml["nodes"]["knee"]["dcf"]))
    assert (od.node_id, od.bitrate, od[0x2010].value) == (5, 500_000, 40.0)


def test_a_bad_robot_file_is_exit_2_with_file_line_and_key_and_writes_nothing() -> None:
    bad = TWO_BUSES.replace("kd: 2.1", "kd: 99")
    r = export(str(robot_file(bad)), "-o", "out", "--json")
    assert r.exit_code == 2
    error = r.json["error"]
    check_schema(r.json)
    assert error["file"] == "robot.yaml" and error["line"] == 10
    assert error["key"] == "joints.shoulder_lift.kd"
    assert not Path("out").exists()
    r = export(str(robot_file(TWO_BUSES.replace("bus: hand, heartbeat", "bus: leg, heartbeat"))),
               "-o", "out")
    assert r.exit_code == 2 and "joints.wrist_2.bus" in r.stderr and "line 13" in r.stderr
    assert not Path("out").exists()


def test_a_master_id_that_a_joint_uses_is_exit_2() -> None:
    r = export(str(robot_file()), "-o", "out", "--master-id", "3")
    assert r.exit_code == 2 and "joint elbow" in r.stderr
    assert not Path("out").exists()


def test_the_files_are_written_all_or_none() -> None:
    """A file that cannot be replaced (a directory in its place) stops the export before
    anything is written: the directory holds what it held."""
    (Path("out") / "hand" / "bus.yml").mkdir(parents=True)
    (Path("out") / "joints.md").write_text("old\n")
    r = export(str(robot_file()), "-o", "out")
    assert r.exit_code == 2 and "nothing was written" in r.stderr
    assert sorted(str(p) for p in Path("out").rglob("*")) == \
        ["out/hand", "out/hand/bus.yml", "out/joints.md"]
    assert (Path("out") / "joints.md").read_text() == "old\n"
    Path("file").write_text("x")
    r = export(str(robot_file()), "-o", "file")
    assert r.exit_code == 2 and "not a directory" in r.stderr


def test_the_library_exports_too() -> None:
    from tkcli import api

    result = api.export_ros2_canopen(robot_file(), "lib", environ={})
    assert [b.name for b in result.plan.buses] == ["arm", "hand"]
    assert Path("lib/hand/bus.yml").is_file() and Path("lib/joints.md").is_file()


def test_a_symlinked_file_is_written_through_keeping_the_link() -> None:
    Path("real").mkdir()
    (Path("real") / "joints.md").write_text("old\n")
    Path("out").mkdir()
    (Path("out") / "joints.md").symlink_to(Path("..") / "real" / "joints.md")
    r = export(str(robot_file()), "-o", "out")
    assert r.exit_code == 0, r.stderr
    assert (Path("out") / "joints.md").is_symlink()
    assert (Path("real") / "joints.md").read_text().startswith("# arm-01: joints")
