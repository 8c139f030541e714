"""commission of a robot with several buses (DESIGN §12, §15): each bus's stages on its own
Link, the buses side by side, one record naming each joint's bus, the report per bus."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from conftest import Sim, check_schema, invoke

from tkcli.link import Link

FAST_LSS = 0.001

TWO_BUSES = """\
tkcli-robot: 1
name: biped-01
buses:
  arm: {interface: sim, bitrate: 500k}
  hand: {interface: sim, bitrate: 250k}
factory: {node_id: unconfigured, bitrate: 1M}
defaults: {mode: impedance, heartbeat: 100}
joints:
  shoulder: {node_id: 1, model: TK-A80, bus: arm, kp: 35, kd: 2.0}
  elbow:    {node_id: 2, model: TK-A80, bus: arm}
  wrist:    {node_id: 3, model: TK-A80, bus: arm, mode: position}
  finger_1: {node_id: 1, model: TK-A80, bus: hand, kp: 12.5, heartbeat: 50}
  finger_2: {node_id: 2, model: TK-A80, bus: hand}
"""
# bus -> node ID -> (kp, kd, mode, heartbeat) once commissioned
HELD = {"arm": {1: (35.0, 2.0, 32, 100), 2: (20.0, 1.5, 32, 100), 3: (20.0, 1.5, 8, 100)},
        "hand": {1: (12.5, 1.5, 32, 50), 2: (20.0, 1.5, 32, 100)}}
BAUD = {"arm": 1, "hand": 0}  # 500k, 250k


def bench(sim: Sim, tmp_path: Path, name: str, count: int) -> Sim:
    """A bench of its own (own channel and state file) with a factory batch (LSS)."""
    s = sim if name == "arm" else Sim(f"{sim.channel}-{name}", tmp_path / f"{name}.json")
    r = invoke("--sim-state", str(s.state), "sim", "init", "--factory", str(count), "--lss",
               "--wire", "instant")
    assert r.exit_code == 0, r.stderr
    return s


def actuators(s: Sim) -> list[dict[str, Any]]:
    r = invoke("--sim-state", str(s.state), "sim", "status", "--json")
    assert r.exit_code == 0, r.stderr
    return [a for a in r.json["actuators"] if a["kind"] == "tk"]


@contextlib.contextmanager
def links(benches: dict[str, Sim], rates: dict[str, int]) -> Iterator[dict[str, Link]]:
    from tkcli import bus as connect
    from tkcli.device.model import load_model

    model = load_model()
    with contextlib.ExitStack() as stack:
        out = {}
        for name, s in benches.items():
            config = connect.resolve("sim", s.channel, rates[name], 0.05, environ={})
            out[name] = stack.enter_context(connect.open_link(config, model,
                                                              sim_state=s.state))
        yield out


def test_two_buses_are_commissioned_from_factory_batches_in_one_run(sim: Sim,
                                                                     tmp_path: Path) -> None:
    from tkcli.ops import commission as one
    from tkcli.ops import commission_buses as job
    from tkcli.ops.job import JobContext
    from tkcli.ops.robot import load_robot
    from tkcli.render import commission as render

    path = tmp_path / "biped.yaml"
    path.write_text(TWO_BUSES, encoding="utf-8")
    benches = {"arm": bench(sim, tmp_path, "arm", 3), "hand": bench(sim, tmp_path, "hand", 2)}
    with links(benches, {"arm": 500_000, "hand": 250_000}) as by_bus:
        robot = load_robot(path, next(iter(by_bus.values())).model)
        options = one.Options(lss_timeout=FAST_LSS, records_dir=tmp_path / "records")
        plan = job.plan(by_bus, robot, options)
        assert plan.parallel and plan.buses == ["arm", "hand"]
        result = job.run(by_bus, plan, JobContext())
    assert result.failure() is None, result.failure()
    assert result.status == "commissioned"
    doc = render.document(result)
    check_schema(doc)
    assert [j["bus"] for j in doc["joints"]] == ["arm", "arm", "arm", "hand", "hand"]
    assert all(j["verified"] and j["assigned_by"] == "lss" for j in doc["joints"])
    assert [s["status"] for s in doc["stages"]] == ["done"] * 7
    assert [b["name"] for b in doc["buses"]] == ["arm", "hand"]
    assert all([s["status"] for s in b["stages"]] == ["done"] * 6 for b in doc["buses"])
    record = json.loads(Path(doc["files"]["record"]).read_text())
    check_schema(record)
    assert record["joints"] == doc["joints"]
    report = Path(doc["files"]["report"]).read_text()
    assert "### Bus arm" in report and "### Bus hand" in report
    for name in ("arm", "hand"):
        trace = Path(doc["files"][f"trace.{name}"]).read_text().splitlines()
        assert len(trace) > 20
    for name, s in benches.items():
        assert invoke("--sim-state", str(s.state), "sim", "power-cycle", "all").exit_code == 0
        held = {a["node_id"]: a for a in actuators(s)}
        assert sorted(held) == sorted(HELD[name])
        for n, (kp, kd, mode, heartbeat) in HELD[name].items():
            e = held[n]["eeprom"]
            assert (float(e["kp"]), float(e["kd"])) == (kp, kd)
            assert (e["control_mode"], e["heartbeat"]) == (mode, heartbeat)
            assert e["baud"] == BAUD[name]
        assert all(a["enable_count"] == 0 for a in actuators(s))


def test_one_failing_bus_is_exit_7_naming_it_and_the_other_is_commissioned(
        sim: Sim, tmp_path: Path) -> None:
    """The hand's batch has one actuator too few: its stage 2 fails, the arm goes on."""
    from tkcli.ops import commission as one
    from tkcli.ops import commission_buses as job
    from tkcli.ops.job import JobContext
    from tkcli.ops.robot import load_robot
    from tkcli.render import commission as render

    path = tmp_path / "biped.yaml"
    path.write_text(TWO_BUSES, encoding="utf-8")
    benches = {"arm": bench(sim, tmp_path, "arm", 3), "hand": bench(sim, tmp_path, "hand", 1)}
    with links(benches, {"arm": 500_000, "hand": 250_000}) as by_bus:
        robot = load_robot(path, next(iter(by_bus.values())).model)
        options = one.Options(lss_timeout=FAST_LSS, records_dir=tmp_path / "records")
        result = job.run(by_bus, job.plan(by_bus, robot, options), JobContext())
    err = result.failure()
    assert err is not None and err.exit_code == 7
    assert err.message.startswith("bus hand: ") and "bus(es) arm done" in err.message
    doc = render.document(result)
    check_schema(doc)
    statuses = {b["name"]: b["status"] for b in doc["buses"]}
    assert statuses == {"arm": "commissioned", "hand": "failed"}
    assert doc["exit_code"] == 7
    assert sorted(a["node_id"] for a in actuators(benches["arm"])) == [1, 2, 3]
