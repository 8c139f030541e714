"""A robot file's joints as bus files, one per bus (DESIGN §12, §15): what ``apply`` and
``diff`` of a robot file hold each bus to, and what ``dump`` of a robot file reads."""

from __future__ import annotations

from pathlib import Path

from tkcli.ops.profiles import BusFile, NodeSpec
from tkcli.ops.robot import Robot

MARKER_LINE = "tkcli-robot:"


def is_robot_file(path: str | Path) -> bool:
    """The file's first meaningful line is the robot marker (``tkcli-robot: 1``)."""
    p = Path(path)
    if p.suffix not in (".yaml", ".yml") or not p.is_file():
        return False
    try:
        with p.open(encoding="utf-8", errors="replace") as f:
            for _ in range(20):
                line = f.readline()
                if not line:
                    return False
                text = line.strip()
                if text and not text.startswith("#"):
                    return text.startswith(MARKER_LINE)
    except OSError:
        return False
    return False


def bus_files(robot: Robot) -> dict[str, BusFile]:
    """Per bus of the robot (in the file's order), the bus file of its joints: gains,
    mode, heartbeat, and the serial where the joint is pinned."""
    out: dict[str, BusFile] = {}
    for bus in robot.buses:
        nodes: dict[int, NodeSpec] = {}
        for j in robot.joints_on(bus):
            spec = j.spec()
            spec.serial = j.serial
            nodes[j.node_id] = spec
        out[bus] = BusFile(robot.source, dict(sorted(nodes.items())),
                           f"robot {robot.name}, bus {bus}")
    return out


def joint_names(robot: Robot, bus: str) -> dict[int, str]:
    """Node ID -> joint name on ``bus``."""
    return {j.node_id: j.name for j in robot.joints_on(bus)}
