"""Backups before persistent changes (DESIGN §7): a bus file of the node as it is now.

A backup is a valid input to ``tkcli apply``, so restoring one is ``tkcli apply FILE``.
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tkcli.device.model import DeviceModel, format_bitrate
from tkcli.errors import TkError
from tkcli.link import Link

CONFIG_PARAMS = ("serial", "baud", "control_mode", "heartbeat", "kp", "kd", "theta_ref",
                 "tau_sat")


@dataclass
class NodeConfig:
    node_id: int
    serial: int | None
    baud: int
    control_mode: int
    heartbeat: int
    kp: float
    kd: float
    theta_ref: float
    tau_sat: float

    def bus_entry(self, model: DeviceModel) -> dict[str, object]:
        entry: dict[str, object] = {}
        if self.serial is not None:
            entry["serial"] = self.serial
        entry["baud"] = format_bitrate(model.baud_table.get(self.baud))
        entry["mode"] = model.mode_names.get(self.control_mode, self.control_mode)
        entry["heartbeat"] = self.heartbeat
        entry["impedance"] = {"kp": self.kp, "kd": self.kd, "theta_ref": self.theta_ref,
                              "tau_sat": self.tau_sat}
        return entry


def read_configs(link: Link, nodes: list[int]) -> dict[int, NodeConfig | TkError]:
    model = link.model
    params = [model.param(n) for n in CONFIG_PARAMS]
    raw = link.read_many(nodes, params)
    out: dict[int, NodeConfig | TkError] = {}
    for n, values in raw.items():
        err = next((v for v in values if isinstance(v, TkError)), None)
        if err is not None:
            out[n] = err
            continue
        d: dict[str, Any] = dict(zip(CONFIG_PARAMS, values))
        out[n] = NodeConfig(n, int(d["serial"]), int(d["baud"]), int(d["control_mode"]),
                            int(d["heartbeat"]), float(d["kp"]), float(d["kd"]),
                            float(d["theta_ref"]), float(d["tau_sat"]))
    return out


def bus_document(model: DeviceModel, configs: list[NodeConfig], comment: str) \
        -> dict[str, object]:
    return {
        "format": "tkcli-bus",
        "version": 1,
        "comment": comment,
        "nodes": {c.node_id: c.bus_entry(model) for c in configs},
    }


def write_backup(link: Link, node_id: int, backup_dir: Path, reason: str) -> Path:
    """Read the node's configuration and write it to a new backup file; returns its path."""
    cfg = read_configs(link, [node_id])[node_id]
    if isinstance(cfg, TkError):
        raise cfg
    return save_backup(link.model, cfg, backup_dir, reason)


def save_backup(model: DeviceModel, cfg: NodeConfig, backup_dir: Path, reason: str) -> Path:
    import yaml

    from tkcli.files import write_atomic

    now = datetime.datetime.now(datetime.timezone.utc)
    stamp = now.strftime("%Y%m%dT%H%M%S.%fZ")
    name = f"{cfg.serial if cfg.serial is not None else 'node' + str(cfg.node_id)}-{stamp}.yaml"
    path = backup_dir / name
    doc = bus_document(model, [cfg], f"backup of node {cfg.node_id} before {reason}, "
                                     f"{now.isoformat(timespec='seconds')}")
    write_atomic(path, yaml.safe_dump(doc, sort_keys=False, allow_unicode=True))
    return path
