"""The robot file (`tkcli-robot: 1`, DESIGN §12): validated whole, file, line and key in
every error."""

from __future__ import annotations

from pathlib import Path

import pytest

from tkcli.device.model import load_model
from tkcli.errors import ProfileError
from tkcli.ops.robot import load_robot, parse_firmware_range

GOOD = """\
tkcli-robot: 1
name: arm-01
bus: {interface: sim, bitrate: 500k}
factory: {node_id: 1, bitrate: 1M}
defaults: {profile: default, mode: impedance, heartbeat: 100, firmware: ">=2.4.0"}
joints:
  shoulder_pan:  {node_id: 1, model: TK-A80}
  shoulder_lift: {node_id: 2, model: TK-A80, kp: 35, kd: 2.0, tau_sat: 60}
  elbow:         {node_id: 3, model: TK-A80, serial: 24110079}
  wrist_1:       {node_id: 4, model: TK-A40, profile: soft, kd: 0.8}
devices:
  gripper: {node_id: 20}
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "robot.yaml"
    p.write_text(text, encoding="utf-8")
    return p


def test_a_robot_file_resolves_defaults_profiles_and_joint_values(tmp_path: Path) -> None:
    robot = load_robot(write(tmp_path, GOOD), load_model())
    assert robot.name == "arm-01"
    assert (robot.factory.node_id, robot.factory.bitrate) == (1, 1_000_000)
    assert robot.buses["default"].bitrate == 500_000
    lift = robot.joint("shoulder_lift")
    assert lift.settings.gains == {"kp": 35.0, "kd": 2.0, "tau_sat": 60.0}
    assert (lift.settings.mode, lift.settings.heartbeat) == (32, 100)
    wrist = robot.joint("wrist_1")
    assert wrist.settings.gains == {"kp": 5.0, "kd": 0.8}  # soft profile, then its own kd
    assert robot.joint("elbow").serial == 24110079
    assert robot.devices[0].node_id == 20
    assert robot.parking_id("default") == 63
    fw = robot.joint("elbow").settings.firmware
    assert fw is not None and fw.allows(0x00020401) and not fw.allows(0x00020302)


def test_unconfigured_factories_and_several_buses(tmp_path: Path) -> None:
    text = GOOD.replace("factory: {node_id: 1, bitrate: 1M}",
                        "factory: {node_id: unconfigured, bitrate: 1M}")
    text = text.replace("bus: {interface: sim, bitrate: 500k}",
                        "buses: {arm: {bitrate: 500k}, hand: {bitrate: 1M}}")
    text = text.replace("model: TK-A40, profile", "model: TK-A40, bus: hand, profile")
    text = text.replace("{node_id: 20}", "{node_id: 20, bus: arm}")
    text = "\n".join(ln if "node_id: 1," not in ln and "node_id: 2," not in ln
                     and "node_id: 3," not in ln else ln.replace("}", ", bus: arm}")
                     for ln in text.splitlines())
    robot = load_robot(write(tmp_path, text), load_model())
    assert robot.factory.node_id is None and robot.several_buses
    assert robot.joint("wrist_1").bus == "hand"


@pytest.mark.parametrize("old, new, line, key, words", [
    ("tkcli-robot: 1", "tkcli-robot: 2", 1, "tkcli-robot", "not supported"),
    ("tkcli-robot: 1\n", "", None, "tkcli-robot", "missing"),
    ("name: arm-01", "name: arm 01", 2, "name", "record files"),
    ("bus: {interface: sim, bitrate: 500k}", "bus: {interface: sim, bitrate: 125k}", 3,
     "bus.bitrate", "125k"),
    ("factory: {node_id: 1, bitrate: 1M}", "factory: {node_id: 0, bitrate: 1M}", 4,
     "factory.node_id", "ROS 2"),
    ("factory: {node_id: 1, bitrate: 1M}", "factory: {bitrate: 1M}", 4,
     "factory.node_id", "how fresh actuators arrive"),
    ('firmware: ">=2.4.0"', 'firmware: "newest"', 5, "defaults.firmware",
     "not a firmware range"),
    ("mode: impedance", "mode: impedence", 5, "defaults.mode", "not a control mode"),
    ("{node_id: 1, model: TK-A80}", "{node_id: 1, model: TK-A90}", 7,
     "joints.shoulder_pan.model", "unknown actuator model"),
    ("{node_id: 1, model: TK-A80}", "{node_id: 64, model: TK-A80}", 7,
     "joints.shoulder_pan.node_id", "1 to 63"),
    ("{node_id: 1, model: TK-A80}", "{node_id: 2, model: TK-A80}", 8,
     "joints.shoulder_lift.node_id", "already joint shoulder_pan's"),
    ("{node_id: 1, model: TK-A80}", "{node_id: 1, model: TK-A80, kq: 3}", 7,
     "joints.shoulder_pan.kq", "unknown key"),
    ("kp: 35,", "kp: 900,", 8, "joints.shoulder_lift.kp", "out of range"),
    ("model: TK-A40, profile: soft", "model: TK-A40, tau_sat: 60, profile: soft", 10,
     "joints.wrist_1.tau_sat", "rated torque"),
    ("profile: soft", "profile: squishy", 10, "joints.wrist_1.profile",
     "no gain profile named"),
    ("serial: 24110079", "serial: -4", 9, "joints.elbow.serial", "serial number"),
    ("factory: {node_id: 1, bitrate: 1M}", "factory: {node_id: 20, bitrate: 1M}", 12,
     "devices.gripper.node_id", "factory ID"),
    ("{node_id: 20}", "{node_id: 20, vendor: 3}", 12, "devices.gripper.vendor",
     "unknown key"),
    ("joints:", "joints:\n  extra: {node_id: 9, model: TK-A80, bus: hand}\n", 7,
     "joints.extra.bus", "unknown bus"),
])
def test_every_error_names_the_file_line_and_key(tmp_path: Path, old: str, new: str,
                                                 line: int | None, key: str,
                                                 words: str) -> None:
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ProfileError) as err:
        load_robot(path, load_model())
    msg = err.value.message
    assert msg.startswith(str(path)), msg
    if line is not None:
        assert f"line {line}:" in msg, msg
    assert f"key {key!r}" in msg, msg
    assert words in msg, msg
    assert err.value.exit_code == 2


def test_firmware_ranges() -> None:
    r = parse_firmware_range(">=2.3.0,<3")
    assert r.allows(0x00020302) and r.allows(0x00020401) and not r.allows(0x00030000)
    assert parse_firmware_range("2.4.1").allows(0x00020401)
    assert not parse_firmware_range("2.4.1").allows(0x00020400)
    assert parse_firmware_range("!=2.4.0").allows(0x00020401)
    with pytest.raises(ValueError):
        parse_firmware_range("~2.4")
