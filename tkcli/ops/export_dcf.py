"""DCFs (CiA 306) of TK actuators: of live nodes (``dump --format dcf``) and of a robot
file's joints (``export ros2-canopen``), both through :mod:`tkcli.device.dcf`."""

from __future__ import annotations

import datetime
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from tkcli.device.dcf import DcfNode, dcf_text, file_name, rated_torque_entries, read_eds_text
from tkcli.device.model import DeviceModel, Value
from tkcli.errors import UsageError
from tkcli.ops.backup import NodeConfig

if TYPE_CHECKING:
    from tkcli.ops.identity import Identity
    from tkcli.ops.robot import Joint, Robot

GAINS = ("kp", "kd", "theta_ref", "tau_sat")


def node_of_config(model: DeviceModel, cfg: NodeConfig, *, bus: str,
                   product_code: int | None, product_name: str | None,
                   rated_nm: float | None = None) -> DcfNode:
    """A live node's DCF: every value of its configuration (the bus file's, as read)."""
    values: dict[str, Value] = {g: float(getattr(cfg, g)) for g in GAINS}
    values["control_mode"] = cfg.control_mode
    values["heartbeat"] = cfg.heartbeat
    bitrate = model.baud_table.get(cfg.baud)
    if bitrate is None:
        raise UsageError(f"node {cfg.node_id}: baud rate index {cfg.baud} is not a TK "
                         "bitrate; no DCF can say its rate", node=cfg.node_id)
    return DcfNode(cfg.node_id, bitrate, values, network=bus,
                   serial=cfg.serial, product_code=product_code, product_name=product_name,
                   description=f"Tendonkindle {product_name or 'TK actuator'}, node "
                               f"{cfg.node_id} as dumped by tkcli",
                   entries=rated_torque_entries(model, rated_nm) if rated_nm else {})


def node_of_joint(model: DeviceModel, robot: Robot, joint: Joint) -> DcfNode:
    """A joint's DCF: its node ID, its bus's bitrate and the values the robot file sets
    (defaults, profile, the joint's own); what the file leaves alone keeps the EDS default
    and no ParameterValue."""
    s = joint.settings
    actuator = model.model_for(joint.product_code)
    values: dict[str, Value] = dict(s.gains)
    if s.mode is not None:
        values["control_mode"] = s.mode
    if s.heartbeat is not None:
        values["heartbeat"] = s.heartbeat
    bus = robot.buses[joint.bus]
    net_number = list(robot.buses).index(joint.bus) + 1
    return DcfNode(joint.node_id, bus.bitrate, values, name=joint.name,
                   network=bus.name, net_number=net_number, serial=joint.serial,
                   product_code=joint.product_code, product_name=joint.model,
                   description=f"Tendonkindle {joint.model}, joint {joint.name} of robot "
                               f"{robot.name}",
                   entries=rated_torque_entries(model, actuator.rated_torque_nm)
                   if actuator is not None else {})


def texts(model: DeviceModel, nodes: Sequence[DcfNode], *, prefix: str = "",
          now: datetime.datetime | None = None) -> dict[str, str]:
    """File name (under ``prefix``) -> DCF text of each node."""
    eds = read_eds_text(model)
    now = now or datetime.datetime.now(datetime.timezone.utc)
    out: dict[str, str] = {}
    for node in nodes:
        name = file_name(node)
        out[prefix + name] = dcf_text(model, eds, node, dcf_name=name, now=now)
    return out


def write_dcfs(model: DeviceModel, directory: Path, bus: str,
               targets: Sequence[Identity], configs: Sequence[NodeConfig]) -> tuple[Path, ...]:
    """dump --format dcf: one DCF per node read, all written or none."""
    from tkcli.ops.export_files import write_files

    products = {t.node_id: t.model for t in targets}
    nodes = []
    for cfg in configs:
        actuator = products.get(cfg.node_id)
        nodes.append(node_of_config(
            model, cfg, bus=bus,
            product_code=actuator.product_code if actuator else None,
            product_name=actuator.name if actuator else None,
            rated_nm=actuator.rated_torque_nm if actuator else None))
    files = texts(model, nodes)
    try:
        return tuple(write_files(directory, files))
    except OSError as exc:
        raise UsageError(f"cannot write into {directory}: {exc.strerror or exc}",
                         hint="nothing was written; choose another -o directory") from None
