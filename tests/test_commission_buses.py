"""commission of a robot with several buses (DESIGN §12, §15): each bus's stages on its own
Link, the buses side by side, one record naming each joint's bus, the report per bus.

The bench: `sim init --bus arm:factory=3 --bus hand:factory=2 --lss` (two buses, each its
own channel, a factory batch of unconfigured actuators on each), on the instant wire with
1 ms per LSS answer and a 50 ms SDO timeout, as tests/test_commission.py does."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import Recorder, Sim, check_schema, stop_at

from tkcli.link import Link

FAST = ("--timeout", "0.05")
LSS_FAST = ("--lss-timeout", "0.001")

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
  finger_1: {node_id: 1, model: TK-A40, bus: hand, kp: 12.5, heartbeat: 50}
  finger_2: {node_id: 2, model: TK-A40, bus: hand}
"""
# bus -> node ID -> (kp, kd, mode, heartbeat) once commissioned
HELD = {"arm": {1: (35.0, 2.0, 32, 100), 2: (20.0, 1.5, 32, 100), 3: (20.0, 1.5, 8, 100)},
        "hand": {1: (12.5, 1.5, 32, 50), 2: (20.0, 1.5, 32, 100)}}
BAUD = {"arm": 1, "hand": 0}  # the index of 500k, 250k
BUSES = ["arm", "arm", "arm", "hand", "hand"]  # each joint's, in file order


def bench(sim: Sim, arm: int = 3, hand: int = 2, *extra: str) -> None:
    r = sim.sim("init", "--bus", f"arm:factory={arm}", "--bus", f"hand:factory={hand}",
                "--lss", "--wire", "instant", *extra)
    assert r.exit_code == 0, r.stderr


def robot(tmp_path: Path) -> Path:
    path = tmp_path / "biped.yaml"
    path.write_text(TWO_BUSES, encoding="utf-8")
    return path


def tk(sim: Sim, bus: str) -> dict[int, dict[str, Any]]:
    r = sim.sim("status", "--bus", bus, "--json")
    assert r.exit_code == 0, r.stderr
    return {a["node_id"]: a for a in r.json["actuators"] if a["kind"] == "tk"}


def commissioned(sim: Sim, bus: str) -> None:
    """After a power-cycle: every joint of the bus at its ID, rate, gains and mode."""
    assert sim.sim("power-cycle", "--bus", bus, "all").exit_code == 0
    held = tk(sim, bus)
    assert sorted(held) == sorted(HELD[bus])
    for n, (kp, kd, mode, heartbeat) in HELD[bus].items():
        e = held[n]["eeprom"]
        assert (float(e["kp"]), float(e["kd"])) == (kp, kd)
        assert (e["control_mode"], e["heartbeat"], e["baud"]) == (mode, heartbeat, BAUD[bus])
        assert held[n]["enable_count"] == 0  # nothing in commissioning enables a drive


@pytest.fixture
def recorders(sim: Sim) -> Iterator[dict[str, Recorder]]:
    recs = {name: Recorder(sim.bus_channel(name)) for name in ("arm", "hand")}
    yield recs
    for rec in recs.values():
        rec.close()


def test_a_two_bus_robot_is_commissioned_from_factory_batches_on_both_buses(
        sim: Sim, tmp_path: Path) -> None:
    bench(sim)
    r = sim(*FAST, "commission", robot(tmp_path), *LSS_FAST, "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["status"] == "commissioned" and doc["exit_code"] == 0
    assert [j["bus"] for j in doc["joints"]] == BUSES
    assert all(j["verified"] and j["assigned_by"] == "lss" and j["status"] == "at_id"
               for j in doc["joints"])
    assert [s["status"] for s in doc["stages"]] == ["done"] * 7
    assert [b["name"] for b in doc["buses"]] == ["arm", "hand"]
    assert all([s["status"] for s in b["stages"]] == ["done"] * 6 for b in doc["buses"])
    assert [b["bitrate"] for b in doc["buses"]] == [500_000, 250_000]
    assert doc["bitrate"] is None  # the buses run at different rates
    record = json.loads(Path(doc["files"]["record"]).read_text(encoding="utf-8"))
    check_schema(record)
    assert record == doc  # the record is the --json document
    report = Path(doc["files"]["report"]).read_text(encoding="utf-8")
    assert "### Bus arm" in report and "### Bus hand" in report
    assert "| finger_1 | hand | 1 |" in report
    for name in ("arm", "hand"):
        trace = Path(doc["files"][f"trace.{name}"]).read_text(encoding="utf-8").splitlines()
        assert len(trace) > 20 and {ln.split()[-1] for ln in trace} == {"T", "R"}
    # the hand-off: bus.yml and the DCFs name the very actuators commissioned
    r = sim("export", "ros2-canopen", robot(tmp_path), "-o", "ros2", "--record",
            doc["files"]["record"], "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    serials = {j["name"]: j["serial"] for j in doc["joints"]}
    for name in ("arm", "hand"):
        nodes = yaml.safe_load((Path("ros2") / name / "bus.yml").read_text())["nodes"]
        assert {k: v["serial_number"] for k, v in nodes.items()} == \
            {k: serials[k] for k in nodes}
        for joint, entry in nodes.items():
            dcf = (Path("ros2") / name / entry["dcf"]).read_text()
            assert f"LSS_SerialNumber=0x{serials[joint]:08X}" in dcf
    other = tmp_path / "other.yaml"
    other.write_text(TWO_BUSES.replace("name: biped-01", "name: biped-02"), encoding="utf-8")
    r = sim("export", "ros2-canopen", other, "-o", "other", "--record", doc["files"]["record"])
    assert r.exit_code == 2 and "not 'biped-02'" in r.stderr and not Path("other").exists()
    for name in ("arm", "hand"):
        commissioned(sim, name)
        conf = doc["files"][f"configuration.{name}"]
        r = sim.on(name)("-b", {"arm": "500k", "hand": "250k"}[name], "diff", conf)
        assert r.exit_code == 0, r.stdout + r.stderr  # the configuration held


def test_one_failing_bus_is_exit_7_naming_it_and_the_other_bus_is_commissioned(
        sim: Sim, tmp_path: Path) -> None:
    """The hand's batch is one actuator short: its stage 2 fails, the arm goes on; the human
    report has a stage table per bus and the joints with their bus."""
    bench(sim, 3, 1)
    r = sim(*FAST, "commission", robot(tmp_path), *LSS_FAST, "--yes")
    assert r.exit_code == 7, r.stderr
    assert "bus hand: stage 2 (assign)" in r.stderr and "bus(es) arm done" in r.stderr
    out = r.stdout
    assert "commission biped-01 (full) on 2 buses" in out
    assert out.index("bus arm:") < out.index("bus hand:") < out.index("stage 7 (record): done")
    line = next(t for t in r.lines() if t.startswith("finger_1"))
    assert line.split()[:3] == ["finger_1", "hand", "1"]
    commissioned(sim, "arm")
    doc = json.loads(sorted((tmp_path / "records").glob("*.json"))[-1].read_text())
    check_schema(doc)
    assert {b["name"]: b["status"] for b in doc["buses"]} == \
        {"arm": "commissioned", "hand": "failed"}
    assert doc["exit_code"] == 7 and doc["stages"][1]["status"] == "failed"


def test_a_resumed_run_finishes_the_failed_bus_and_skips_the_done_one(
        sim: Sim, tmp_path: Path) -> None:
    bench(sim, 3, 2, "--unplugged")
    serials = sorted(a["serial"] for a in sim.nodes())
    hand = sorted(a["serial"] for a in sim.nodes() if a["bus"] == "hand")
    for serial in serials:
        if serial != hand[-1]:
            assert sim.sim("plug", str(serial)).exit_code == 0
    first = sim(*FAST, "commission", robot(tmp_path), *LSS_FAST, "--yes", "--json")
    assert first.exit_code == 7, first.stderr
    result = first.json["error"]["result"]
    assert {b["name"]: b["status"] for b in result["buses"]} == \
        {"arm": "commissioned", "hand": "failed"}, first.stderr
    record = result["files"]["record"]
    assert sim.sim("plug", str(hand[-1])).exit_code == 0
    r = sim(*FAST, "commission", robot(tmp_path), *LSS_FAST, "--yes", "--json", "--resume", record)
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    arm, hand_bus = doc["buses"]
    assert [s["status"] for s in arm["stages"]][1:] == ["skipped"] * 5, arm["stages"]
    assert [s["status"] for s in hand_bus["stages"]] == ["done"] * 6
    assert doc["files"]["record"] == record and len(doc["attempts"]) == 2
    for name in ("arm", "hand"):
        commissioned(sim, name)


def test_a_dry_run_reads_only_and_shows_each_bus(sim: Sim, tmp_path: Path,
                                                 recorders: dict[str, Recorder]) -> None:
    bench(sim)
    r = sim(*FAST, "commission", robot(tmp_path), *LSS_FAST, "--dry-run", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    texts = [s["text"] for s in r.json["steps"]]
    assert any(t.startswith("bus arm (") for t in texts)
    assert any(t.startswith("bus hand (") for t in texts)
    assert recorders["arm"].sent() == [] and recorders["hand"].sent() == []
    assert not (tmp_path / "records").exists()


def test_next_steps_assign_one_actuator_per_bus_side_by_side(sim: Sim, tmp_path: Path) -> None:
    """Without LSS, one joint at a time on each bus: every `--next` run assigns the one
    factory-fresh actuator plugged into each bus; then one run finishes both buses."""
    text = TWO_BUSES.replace("factory: {node_id: unconfigured, bitrate: 1M}",
                             "factory: {node_id: 1, bitrate: 1M}")
    path = robot(tmp_path)
    path.write_text(text, encoding="utf-8")
    r = sim.sim("init", "--bus", "arm:factory=3", "--bus", "hand:factory=2", "--unplugged",
                "--wire", "instant")
    assert r.exit_code == 0, r.stderr
    by_bus: dict[str, list[int]] = {"arm": [], "hand": []}
    for a in sim.nodes():
        by_bus[a["bus"]].append(a["serial"])
    left = None
    for step in range(3):
        for serials in by_bus.values():
            if step < len(serials):
                assert sim.sim("plug", str(sorted(serials)[step])).exit_code == 0
        r = sim(*FAST, "commission", path, "--next", "--yes", "--json")
        assert r.exit_code == 0, r.stderr
        check_schema(r.json)
        left = r.json["joints_left"]
    assert left == [] and r.json["status"] == "assigned"
    r = sim(*FAST, "commission", path, "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert {j["assigned_by"] for j in r.json["joints"]} <= {"found", "set-node-id"}
    for name in ("arm", "hand"):
        commissioned(sim, name)


def test_the_library_commissions_a_robot_on_several_buses(sim: Sim, tmp_path: Path) -> None:
    from tkcli import api

    bench(sim)
    result = api.commission_robot(robot(tmp_path), lss_timeout=0.001, timeout=0.05,
                                  sim_state=sim.state, sim_channel=sim.channel,
                                  records_dir=tmp_path / "records",
                                  backup_dir=tmp_path / "backups", environ={})
    assert result.status == "commissioned"
    assert sorted(result.results) == ["arm", "hand"]
    for name in ("arm", "hand"):
        commissioned(sim, name)


def test_a_next_step_on_two_buses_sends_each_bus_exactly_its_planned_frames(
        sim: Sim, tmp_path: Path, recorders: dict[str, Recorder]) -> None:
    text = TWO_BUSES.replace("factory: {node_id: unconfigured, bitrate: 1M}",
                             "factory: {node_id: 1, bitrate: 1M}")
    path = robot(tmp_path)
    path.write_text(text, encoding="utf-8")
    r = sim.sim("init", "--bus", "arm:factory=3", "--bus", "hand:factory=2", "--unplugged",
                "--wire", "instant")
    assert r.exit_code == 0, r.stderr
    first = {a["bus"]: a["serial"] for a in sorted(sim.nodes(), key=lambda a: -a["serial"])}
    for serial in first.values():
        assert sim.sim("plug", str(serial)).exit_code == 0
    dry = sim(*FAST, "commission", path, "--next", "--dry-run", "--json")
    assert dry.exit_code == 0, dry.stderr
    check_schema(dry.json)
    assert recorders["arm"].sent() == [] and recorders["hand"].sent() == []
    planned: dict[str, list[str]] = {}
    bus = None
    for step in dry.json["steps"]:  # each bus's steps follow its "bus NAME (...)" note
        text = step["text"]
        if step["kind"] == "note" and text.startswith("bus ") and text.endswith("):"):
            bus = text.split()[1]
            continue
        if bus is not None and step["kind"] in {"write", "save", "restore", "nmt"}:
            planned.setdefault(bus, []).extend(step["frames"])
    assert sorted(planned) == ["arm", "hand"]
    r = sim(*FAST, "commission", path, "--next", "--yes")
    assert r.exit_code == 0, r.stderr
    for name in ("arm", "hand"):
        assert recorders[name].sent() == planned[name]


def test_an_interrupt_stops_both_buses_with_an_account_per_bus_and_resume_finishes(
        sim: Sim, tmp_path: Path) -> None:
    """The library's Ctrl-C (the stop event) set when a bus enters stage 4: exit 130, each
    bus says how far it got; --resume finishes both."""
    from tkcli import buses
    from tkcli.device.model import load_model
    from tkcli.ops import commission as one
    from tkcli.ops import commission_buses as job
    from tkcli.ops.robot import load_robot

    bench(sim)
    path = robot(tmp_path)
    model = load_model()
    rb = load_robot(path, model)
    named = [buses.sim_bus(n, sim.channel, spec.bitrate) for n, spec in rb.buses.items()]
    options = one.Options(lss_timeout=0.001, records_dir=tmp_path / "records")
    with buses.open_buses(named, model, timeout=0.05, sim_state=sim.state) as opened:
        links = {n: link for n, link in opened.items() if isinstance(link, Link)}
        result = job.run(links, job.plan(links, rb, options), stop_at("configure"))
    err = result.failure()
    assert err is not None and err.exit_code == 130
    assert "bus arm: " in err.message and "bus hand: " in err.message
    record = result.files["record"]
    doc = json.loads(Path(record).read_text(encoding="utf-8"))
    check_schema(doc)
    assert doc["status"] == "interrupted"
    r = sim(*FAST, "commission", path, *LSS_FAST, "--yes", "--json", "--resume", record)
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    for name in ("arm", "hand"):
        commissioned(sim, name)


def test_a_bus_that_cannot_be_opened_stops_before_anything_is_sent(
        sim: Sim, tmp_path: Path, recorders: dict[str, Recorder]) -> None:
    bench(sim)
    path = robot(tmp_path)
    path.write_text(TWO_BUSES.replace("  hand: {interface: sim, bitrate: 250k}\n",
                                      "  hand: {interface: sim, bitrate: 250k}\n"
                                      "  leg: {interface: sim, bitrate: 1M}\n")
                    + "  knee: {node_id: 1, model: TK-A80, bus: leg}\n", encoding="utf-8")
    r = sim(*FAST, "commission", path, *LSS_FAST, "--yes")
    assert r.exit_code == 2, r.stderr  # the sim bench has no bus leg
    assert "no bus 'leg'" in r.stderr
    assert recorders["arm"].tool_frames() == [] and recorders["hand"].tool_frames() == []
    assert not (tmp_path / "records").exists()


def test_a_records_directory_that_cannot_be_written_is_exit_2_before_any_frame(
        sim: Sim, tmp_path: Path, recorders: dict[str, Recorder]) -> None:
    bench(sim)
    (tmp_path / "taken").write_text("a file, not a directory\n")
    r = sim(*FAST, "commission", robot(tmp_path), *LSS_FAST, "--yes", "--records",
            tmp_path / "taken")
    assert r.exit_code == 2, r.stderr
    assert "cannot write the trace" in r.stderr
    assert recorders["arm"].tool_frames() == [] and recorders["hand"].tool_frames() == []
