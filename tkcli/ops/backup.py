"""Backups before persistent changes (DESIGN §7): a bus file of the node as it was.

A backup is a valid input to ``tkcli apply``, so restoring one is ``tkcli apply FILE``.
The configuration is read while the job plans; ``run`` writes the file before the first
write to that node.
"""

from __future__ import annotations

import datetime
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from tkcli.device.codec import real32
from tkcli.device.model import DeviceModel, Value, format_bitrate
from tkcli.errors import TkError
from tkcli.link import Link

CONFIG_PARAMS = ("serial", "baud", "control_mode", "heartbeat", "kp", "kd", "theta_ref",
                 "tau_sat")


@dataclass(frozen=True)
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

    def value(self, name: str) -> Value:
        v: Value = getattr(self, name)
        return v

    def bus_entry(self, model: DeviceModel) -> dict[str, object]:
        entry: dict[str, object] = {}
        if self.serial is not None:
            entry["serial"] = self.serial
        entry["baud"] = format_bitrate(model.baud_table.get(self.baud))
        entry["mode"] = model.mode_names.get(self.control_mode, self.control_mode)
        entry["heartbeat"] = self.heartbeat
        entry["impedance"] = {"kp": real32(self.kp), "kd": real32(self.kd),
                              "theta_ref": real32(self.theta_ref),
                              "tau_sat": real32(self.tau_sat)}
        return entry


def config_from(node_id: int, values: Mapping[str, Value | TkError]) -> NodeConfig | TkError:
    """The configuration among already-read values (names of CONFIG_PARAMS), or the error."""
    for name in CONFIG_PARAMS:
        v = values.get(name)
        if isinstance(v, TkError):
            return v
    d = {k: values[k] for k in CONFIG_PARAMS}
    return NodeConfig(node_id, _int(d["serial"]), _int(d["baud"]), _int(d["control_mode"]),
                      _int(d["heartbeat"]), _float(d["kp"]), _float(d["kd"]),
                      _float(d["theta_ref"]), _float(d["tau_sat"]))


def _int(v: object) -> int:
    assert isinstance(v, int)
    return v


def _float(v: object) -> float:
    assert isinstance(v, (int, float))
    return float(v)


def read_configs(link: Link, nodes: Sequence[int]) -> dict[int, NodeConfig | TkError]:
    model = link.model
    params = [model.param(n) for n in CONFIG_PARAMS]
    raw = link.read_many(nodes, params)
    return {n: config_from(n, dict(zip(CONFIG_PARAMS, values))) for n, values in raw.items()}


def bus_document(model: DeviceModel, configs: Sequence[NodeConfig], comment: str) \
        -> dict[str, object]:
    return {
        "format": "tkcli-bus",
        "version": 1,
        "comment": comment,
        "nodes": {c.node_id: c.bus_entry(model) for c in configs},
    }


def save_backup(model: DeviceModel, cfg: NodeConfig, backup_dir: Path, reason: str) -> Path:
    """Write ``cfg`` to a new backup file named by serial and UTC time; returns its path."""
    import yaml

    from tkcli.files import write_atomic

    now = datetime.datetime.now(datetime.timezone.utc)
    stamp = now.strftime("%Y%m%dT%H%M%S.%fZ")
    name = f"{cfg.serial if cfg.serial is not None else 'node' + str(cfg.node_id)}-{stamp}.yaml"
    path = backup_dir / name
    doc = bus_document(model, [cfg], f"backup of node {cfg.node_id} before {reason}, "
                                     f"{now.isoformat(timespec='seconds')}")
    # libyaml's emitter when PyYAML has it: the same document, several times faster
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
    write_atomic(path, yaml.dump(doc, Dumper=dumper, sort_keys=False, allow_unicode=True))
    return path
