"""export ros2-canopen: what ros2_canopen needs to drive a commissioned robot (DESIGN §15).

Per bus of the robot file one bus configuration, as ros2_canopen's configuration package
lays them out (``config/{bus_config_name}/bus.yml`` beside the slaves' DCFs; one master
per bus: ros2_canopen runs one master per CAN interface), plus one joint table for the
whole robot::

    DIR/joints.md                       joint -> bus -> node ID -> /tk_joint_N/
    DIR/<bus>/bus.yml                   options, master, defaults, nodes
    DIR/<bus>/<joint>-node-<N>.dcf      the joint's DCF (tkcli.device.dcf)

The bus configuration name is the bus's name in the robot file (``buses: {arm: ...}``), or
the robot's name when the file has one ``bus:``. No bus is opened: everything comes from the
robot file, which is validated whole first (exit 2 with file, line and key; nothing
written), and the files are written all or none.

The keys of bus.yml are only those ros2_canopen documents (the lists below, with their
source); ``tests/test_export.py`` checks every key written against them.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tkcli.device.dcf import file_name
from tkcli.device.model import DeviceModel, format_bitrate
from tkcli.errors import TkError, UsageError
from tkcli.ops.export_dcf import node_of_joint, texts
from tkcli.ops.robot import BusSpec, Joint, Robot

# -- ros2_canopen's documented bus.yml keys -------------------------------------------------
# Source: ros2_canopen manual, "Configuration Package" / "Bus Configuration File",
# https://ros-industrial.github.io/ros2_canopen/manual/rolling/user-guide/configuration.html
# (repository ros-industrial/ros2_canopen, canopen/sphinx/user-guide/configuration.rst),
# and for the CiA 402 driver's own keys "Cia402 Driver" / "Bus Configuration Parameters",
# .../user-guide/cia402-driver.html (canopen/sphinx/user-guide/cia402-driver.rst).
DOCS = "https://ros-industrial.github.io/ros2_canopen/manual/rolling/user-guide/configuration.html"
CIA402_DOCS = \
    "https://ros-industrial.github.io/ros2_canopen/manual/rolling/user-guide/cia402-driver.html"
SECTIONS = ("options", "master", "defaults", "nodes")
OPTIONS_KEYS = ("dcf_path",)
MASTER_KEYS = (
    "node_id", "driver", "package", "namespace", "baudrate", "vendor_id", "product_code",
    "revision_number", "serial_number", "heartbeat_multiplier", "heartbeat_consumer",
    "heartbeat_producer", "emcy_inhibit_time", "sync_period", "sync_window", "sync_overflow",
    "error_behavior", "nmt_inhibit_time", "start", "start_nodes", "start_all_nodes",
    "reset_all_nodes", "stop_all_nodes", "boot_time", "boot_timeout")
DEVICE_KEYS = (
    "driver", "package", "namespace", "enable_lazy_load", "dcf", "dcf_path", "node_id",
    "revision_number", "serial_number", "heartbeat_multiplier", "heartbeat_consumer",
    "heartbeat_producer", "error_behavior", "rpdo", "tpdo", "boot", "mandatory",
    "reset_communication", "software_file", "software_version", "configuration_file",
    "restore_configuration", "sdo_timeout_ms", "sdo")
CIA402_KEYS = (
    "polling", "period", "switching_state", "scale_pos_to_dev", "offset_pos_to_dev",
    "scale_vel_to_dev", "scale_pos_from_dev", "offset_pos_from_dev", "scale_vel_from_dev",
    "position_mode", "velocity_mode", "torque_mode")
NODE_KEYS = DEVICE_KEYS + CIA402_KEYS  # a node entry and the defaults section

# The TK is a CiA 402 drive (0x6040/0x6041/0x6060/0x6061, the cyclic-sync modes 8/9/10,
# the default PDOs of the shipped EDS carry exactly what the driver's state machine reads),
# so the joints get ros2_canopen's CiA 402 driver, not the proxy driver (which would only
# forward raw PDOs/SDOs): it gives the joint_states, the mode services and the
# ros2_control system interface. The simple (non-lifecycle) driver: the documentation
# says not to mix lifecycle and simple drivers, and the master below is the simple one.
MASTER_DRIVER = "ros2_canopen::MasterDriver"
MASTER_PACKAGE = "canopen_master_driver"
JOINT_DRIVER = "ros2_canopen::Cia402Driver"
JOINT_PACKAGE = "canopen_402_driver"
DCF_PATH = "@BUS_CONFIG_PATH@"  # the documented variable: cmake fills in the config path
SYNC_PERIOD_US = 10_000  # TPDO2-4 (position, velocity, torque) go at each SYNC
PERIOD_MS = 10  # the 402 state machine's refresh: "similar to sync period of master"
CYCLIC_MODES = {"position_mode": 8, "velocity_mode": 9, "torque_mode": 10}
TABLE_FILE = "joints.md"


def namespace(node_id: int) -> str:
    """The firmware's ROS 2 layout: /tk_joint_N/ where N is the node ID (TK firmware API
    reference, "ROS 2 Topic Layout")."""
    return f"/tk_joint_{node_id}/"


@dataclass(frozen=True)
class JointRow:
    joint: str
    bus: str  # the bus configuration's name
    node_id: int
    model: str
    namespace: str  # /tk_joint_N/
    driver_node: str  # the ros2_canopen driver node (the joint's name in bus.yml)
    dcf: str  # relative to the output directory


@dataclass(frozen=True)
class BusExport:
    name: str  # the bus configuration's name (directory)
    bus: BusSpec
    master_id: int
    document: dict[str, Any]  # bus.yml
    path: str  # bus.yml, relative to the output directory


@dataclass(frozen=True)
class ExportPlan:
    robot: Robot
    directory: Path
    buses: tuple[BusExport, ...]
    rows: tuple[JointRow, ...]
    files: dict[str, str]  # relative path -> content
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class ExportResult:
    plan: ExportPlan
    written: tuple[Path, ...]

    def failure(self) -> TkError | None:
        return None


def bus_config_name(robot: Robot, bus: str) -> str:
    return bus if robot.several_buses else robot.name


def master_id(robot: Robot, bus: str, wanted: int | None) -> int:
    """The master's node ID on ``bus``: ``wanted``, else the highest ID 1-127 that no joint
    or device of the robot uses there (127 on most robots)."""
    used = {j.node_id: f"joint {j.name}" for j in robot.joints_on(bus)}
    used.update({d.node_id: f"device {d.name}" for d in robot.devices_on(bus)})
    if wanted is not None:
        if wanted in used:
            raise UsageError(f"--master-id {wanted} is {used[wanted]}'s node ID on bus "
                             f"{bus}; choose an ID no joint or device uses")
        return wanted
    return max(n for n in range(1, 128) if n not in used)


def with_serials(robot: Robot, serials: dict[int, str], source: str) -> Robot:
    """The robot with each joint's serial from a commissioning record (serial -> joint),
    so that bus.yml's ``serial_number`` and the DCF's ``LSS_SerialNumber`` name the very
    actuator commissioned; a joint the robot file pins must agree."""
    by_joint = {name: serial for serial, name in serials.items()}
    joints = []
    for j in robot.joints:
        got = by_joint.get(j.name)
        if got is not None and j.serial is not None and got != j.serial:
            raise UsageError(f"{source}: joint {j.name} was commissioned with serial {got}, "
                             f"but {robot.source} pins serial {j.serial}",
                             hint="give the record of this robot's last commissioning")
        joints.append(dataclasses.replace(j, serial=got if got is not None else j.serial))
    return dataclasses.replace(robot, joints=tuple(joints))


def plan(robot: Robot, directory: Path, model: DeviceModel, *,
         master: int | None = None, now: datetime.datetime | None = None) -> ExportPlan:
    """Everything to write, computed before a file is touched."""
    from tkcli.ops.export_files import check_directory

    check_directory(directory)
    now = now or datetime.datetime.now(datetime.timezone.utc)
    files: dict[str, str] = {}
    rows: list[JointRow] = []
    buses: list[BusExport] = []
    for bus_name, spec in robot.buses.items():
        joints = robot.joints_on(bus_name)
        if not joints:
            continue
        config = bus_config_name(robot, bus_name)
        nodes = [node_of_joint(model, robot, j) for j in joints]
        files.update(texts(model, nodes, prefix=f"{config}/", now=now))
        mid = master_id(robot, bus_name, master)
        document = bus_yml(robot, spec, joints, mid, model)
        path = f"{config}/bus.yml"
        files[path] = _header(robot, spec, config, now) + _yaml(document)
        buses.append(BusExport(config, spec, mid, document, path))
        rows += [JointRow(j.name, config, j.node_id, j.model, namespace(j.node_id),
                          f"/{j.name}", f"{config}/{file_name(n)}")
                 for j, n in zip(joints, nodes)]
    warnings = shared_namespaces(rows)
    files[TABLE_FILE] = table_text(robot, rows, buses, warnings)
    return ExportPlan(robot, directory, tuple(buses), tuple(rows), files, warnings)


def shared_namespaces(rows: Sequence[JointRow]) -> tuple[str, ...]:
    """Node IDs are per bus, the firmware's namespaces are not: joints on two buses with
    one node ID publish under one /tk_joint_N/."""
    by_ns: dict[str, list[JointRow]] = {}
    for r in rows:
        by_ns.setdefault(r.namespace, []).append(r)
    return tuple(
        f"{ns} is the firmware namespace of joints "
        + ", ".join(f"{r.joint} ({r.bus})" for r in same)
        + ": node ID " + str(same[0].node_id) + " on several buses; their firmware topics "
        "collide unless the firmware's namespaces are remapped (ros2_canopen's driver nodes "
        "are named after the joints and do not)"
        for ns, same in by_ns.items() if len(same) > 1)


def bus_yml(robot: Robot, spec: BusSpec, joints: Sequence[Joint], mid: int,
            model: DeviceModel) -> dict[str, Any]:
    """One bus's configuration, in ros2_canopen's documented keys only."""
    nodes: dict[str, dict[str, Any]] = {}
    for j in joints:
        dcf = file_name(node_of_joint(model, robot, j))
        entry: dict[str, Any] = {"node_id": j.node_id, "dcf": dcf}
        if j.serial is not None:
            entry["serial_number"] = j.serial
        if j.settings.heartbeat:
            entry["heartbeat_producer"] = j.settings.heartbeat
        actuator = model.model_for(j.product_code)
        if actuator is not None:
            entry.update(_scales(actuator.data))
        nodes[j.name] = entry
    return {
        "options": {"dcf_path": DCF_PATH},
        "master": {"node_id": mid, "driver": MASTER_DRIVER, "package": MASTER_PACKAGE,
                   "baudrate": spec.bitrate // 1000, "sync_period": SYNC_PERIOD_US},
        "defaults": {"driver": JOINT_DRIVER, "package": JOINT_PACKAGE, "polling": False,
                     "period": PERIOD_MS, **CYCLIC_MODES},
        "nodes": nodes,
    }


def _scales(data: dict[str, Any]) -> dict[str, float]:
    """SI (rad, rad/s) to device counts and back, from the actuator model file."""
    out: dict[str, float] = {}
    for key, what in (("position_counts_per_rev", "pos"),
                      ("velocity_counts_per_rev_per_s", "vel")):
        counts = data.get(key)
        if isinstance(counts, (int, float)) and counts > 0:
            out[f"scale_{what}_to_dev"] = float(counts) / (2 * math.pi)
            out[f"scale_{what}_from_dev"] = (2 * math.pi) / float(counts)
    return out


def _header(robot: Robot, spec: BusSpec, config: str, now: datetime.datetime) -> str:
    where = " ".join(x for x in (spec.interface, spec.channel) if x) or "(interface not set)"
    return (f"# ros2_canopen bus configuration {config}: robot {robot.name}, bus "
            f"{spec.name} on {where} at {format_bitrate(spec.bitrate)}bit/s\n"
            f"# written by tkcli export ros2-canopen from {robot.source}, "
            f"{now.isoformat(timespec='seconds')}\n"
            f"# keys: {DOCS}\n")


def _yaml(document: dict[str, Any]) -> str:
    import yaml

    return str(yaml.safe_dump(document, sort_keys=False, default_flow_style=False))


def table_text(robot: Robot, rows: Sequence[JointRow], buses: Sequence[BusExport],
               warnings: Sequence[str] = ()) -> str:
    """The joint -> node ID -> /tk_joint_N/ table, as Markdown."""
    lines = [f"# {robot.name}: joints, node IDs and ROS 2 namespaces", "",
             "The firmware publishes each joint under /tk_joint_N/, N its node ID (TK "
             "firmware API reference, \"ROS 2 Topic Layout\"). ros2_canopen's driver node "
             "of each joint is named after it (bus.yml, one master per bus).", "",
             "| joint | bus | node ID | model | firmware namespace | ros2_canopen node "
             "| DCF |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r.joint} | {r.bus} | {r.node_id} | {r.model} | `{r.namespace}` | "
              f"`{r.driver_node}` | {r.dcf} |" for r in rows]
    lines += ["", "| bus | interface | channel | bitrate | master node ID | bus.yml |",
              "|---|---|---|---|---|---|"]
    lines += [f"| {b.name} | {b.bus.interface or '-'} | {b.bus.channel or '-'} | "
              f"{format_bitrate(b.bus.bitrate)} | {b.master_id} | {b.path} |" for b in buses]
    if warnings:
        lines += ["", *(f"Warning: {w}." for w in warnings)]
    return "\n".join(lines) + "\n"


def run(export: ExportPlan) -> ExportResult:
    """Write every file, all or none."""
    from tkcli.ops.export_files import write_files

    try:
        written = write_files(export.directory, export.files)
    except OSError as exc:
        raise UsageError(f"cannot write into {export.directory}: {exc.strerror or exc}",
                         hint="nothing was written; choose another -o directory") from None
    return ExportResult(export, tuple(written))
