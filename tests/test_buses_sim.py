"""Several buses in one sim bench (DESIGN §8): init, status, -i sim --bus, set/inject, serve."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import Recorder, Sim, check_schema, invoke


def test_init_two_buses_each_own_bitrate_and_status(sim: Sim) -> None:
    r = sim.sim("init", "--bus", "arm:1-6", "--bus", "hand:1-3@500k", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert [(b["name"], b["bitrate"], b["actuator_count"]) for b in r.json["buses"]] == \
        [("arm", 1_000_000, 6), ("hand", 500_000, 3)]
    serials = [a["serial"] for a in r.json["actuators"]]
    assert len(set(serials)) == 9
    status = sim.sim("status")
    assert status.exit_code == 0
    assert "buses arm (6, 1Mbit/s), hand (3, 500kbit/s)" in status.stdout
    assert status.lines()[1].split()[0] == "bus"
    hand = sim.sim("status", "--bus", "hand", "--json")
    check_schema(hand.json)
    assert [a["bus"] for a in hand.json["actuators"]] == ["hand"] * 3


def test_factory_batches_per_bus(sim: Sim) -> None:
    r = sim.sim("init", "--bus", "arm:factory=3", "--bus", "hand:factory=2@500k", "--json")
    assert r.exit_code == 0, r.stderr
    assert [(a["bus"], a["node_id"]) for a in r.json["actuators"]] == \
        [("arm", 1)] * 3 + [("hand", 1)] * 2


def test_bad_bus_specs_exit_2(sim: Sim) -> None:
    for spec in ("arm", "arm:1-6@300k", "9x:1-3", "all:1-3", "arm:factory=0"):
        r = sim.sim("init", "--bus", spec)
        assert r.exit_code == 2, (spec, r.stderr)
    r = sim.sim("init", "--bus", "arm:1-3", "--bus", "arm:4-6")
    assert r.exit_code == 2 and "twice" in r.stderr
    r = sim.sim("init", "--bus", "arm:1-3", "--nodes", "1-3")
    assert r.exit_code == 2


def test_sim_bus_reaches_each_bus_and_only_it(two_buses: Sim,
                                                bus_recorders: dict[str, Recorder]) -> None:
    r = two_buses.on("hand")("scan", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert [n["node_id"] for n in r.json["nodes"]] == [1, 2, 3]
    assert bus_recorders["hand"].tool_frames()
    assert bus_recorders["arm"].tool_frames() == []
    # --bus after the command name, like --json
    r = two_buses("scan", "--bus", "arm", "--json")
    assert r.exit_code == 0, r.stderr
    assert [n["node_id"] for n in r.json["nodes"]] == [1, 2, 3, 4, 5, 6]
    human = two_buses.on("hand")("scan")
    assert "sim bus hand" in human.stdout


def test_sim_without_bus_on_several_exits_2_naming_them(two_buses: Sim,
                                                        bus_recorders: dict[str, Recorder]) \
        -> None:
    r = two_buses("scan")
    assert r.exit_code == 2
    assert "arm, hand" in r.stderr
    r = two_buses.on("leg")("scan")
    assert r.exit_code == 2 and "leg" in r.stderr and "arm, hand" in r.stderr
    assert all(rec.tool_frames() == [] for rec in bus_recorders.values())


def test_sim_set_and_inject_address_a_bus(two_buses: Sim) -> None:
    r = two_buses.sim("set", "3", "winding_temp=70")
    assert r.exit_code == 2 and "--bus" in r.stderr
    two_buses.on("hand").set(3, "winding_temp=70")
    assert two_buses.on("hand").node(3)["winding_temp_c"] == 70
    assert two_buses.on("arm").node(3)["winding_temp_c"] == 25
    r = two_buses.sim("inject", "--bus", "arm", "2", "over-current", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["nodes"][0]["bus"] == "arm"
    assert two_buses.on("arm").node(2)["fault"] is not None
    assert two_buses.on("hand").node(2)["fault"] is None
    r = two_buses.on("arm")("faults", "2")
    assert r.exit_code == 8
    assert two_buses.on("hand")("faults", "2").exit_code == 0


def test_sim_state_changes_land_on_the_bus_that_made_them(two_buses: Sim) -> None:
    r = two_buses.on("hand")("set", "2", "kp=12.5", "--yes")
    assert r.exit_code == 0, r.stderr
    assert two_buses.on("hand").node(2)["ram"]["kp"] == 12.5
    assert two_buses.on("arm").node(2)["ram"]["kp"] != 12.5


def test_old_state_file_still_loads(sim: Sim) -> None:
    assert sim.sim("init", "--nodes", "1-2").exit_code == 0
    doc = json.loads(Path(sim.state).read_text())
    assert doc["version"] == 1 and "buses" not in doc
    for a in doc["actuators"]:
        a.pop("bus", None)  # as a 0.1 file
    Path(sim.state).write_text(json.dumps(doc))
    r = sim("scan", "--json")
    assert r.exit_code == 0, r.stderr
    assert [n["node_id"] for n in r.json["nodes"]] == [1, 2]
    r = sim.sim("status", "--json")
    assert r.json["buses"] == [{"name": "default", "bitrate": 1_000_000,
                                "actuator_count": 2}]


def test_bad_buses_in_state_file_exit_2(two_buses: Sim) -> None:
    doc = json.loads(Path(two_buses.state).read_text())
    assert doc["version"] == 2
    doc["actuators"][0]["bus"] = "leg"
    Path(two_buses.state).write_text(json.dumps(doc))
    r = two_buses.sim("status")
    assert r.exit_code == 2 and "actuators[0].bus" in r.stderr


def test_library_link_per_bus(two_buses: Sim) -> None:
    with two_buses.link("hand") as link:
        assert link.config.bitrate == 500_000
        assert sorted(link.probe(range(1, 8))) == [1, 2, 3]


def test_serve_exposes_each_bus_on_its_url(two_buses: Sim) -> None:
    pytest.importorskip("can_remote")
    from tkcli.device.model import load_model
    from tkcli.render.sim import serve_document
    from tkcli.sim.serve import SimServer

    srv = SimServer(two_buses.state, load_model(), port=0, name=f"{two_buses.channel}-srv")
    srv.start()
    try:
        doc = serve_document(srv, two_buses.state)
        check_schema(doc)
        urls = {b["name"]: b["url"] for b in doc["buses"]}
        assert urls == {"arm": f"{srv.url}arm", "hand": f"{srv.url}hand"}
        r = invoke("-i", "remote", "-c", urls["hand"], "scan", "--json")
        assert r.exit_code == 0, r.stderr
        assert [n["node_id"] for n in r.json["nodes"]] == [1, 2, 3]
        r = invoke("-i", "remote", "-c", urls["arm"], "get", "6", "kp", "--json")
        assert r.exit_code == 0, r.stderr
        # a change made elsewhere on one bus reaches that bus only
        two_buses.on("hand").set(2, "winding_temp=66")
        srv.sync()
        temps = {(a.state.bus, a.state.node_id): a.state.winding_temp
                 for a in srv.bench.actuators} if srv.bench is not None else {}
        assert temps[("hand", 2)] > 60 and temps[("arm", 2)] < 30  # it cools meanwhile
    finally:
        srv.stop()


ROBOT = """\
tkcli-robot: 1
name: two-bus
buses:
  arm: {interface: sim, bitrate: 1M}
  hand: {interface: sim, bitrate: 500k}
factory: {node_id: 1, bitrate: 1M}
joints:
  shoulder: {node_id: 1, model: TK-A80, bus: arm}
  elbow: {node_id: 2, model: TK-A80, bus: arm}
  finger: {node_id: 3, model: TK-A80, bus: hand}
"""


def test_robot_buses_open_in_parallel_one_link_each(two_buses: Sim, tmp_path: Path,
                                                    bus_recorders: dict[str, Recorder]) \
        -> None:
    from tkcli import buses
    from tkcli.cli.buses import of_robot
    from tkcli.cli.runtime import Runtime
    from tkcli.device.model import load_model
    from tkcli.ops.robot import load_robot

    path = tmp_path / "robot.yaml"
    path.write_text(ROBOT)
    model = load_model()
    robot = load_robot(path, model)
    rt = Runtime(interface="sim", channel=two_buses.channel, sim_state=two_buses.state)
    named = of_robot(rt, robot)
    assert [(b.name, b.bitrate) for b in named] == [("arm", 1_000_000), ("hand", 500_000)]
    with buses.open_buses(named, model, sim_state=two_buses.state) as links:
        found = buses.on_each(links, lambda name, link: sorted(link.probe(range(1, 8))))
    assert found == {"arm": [1, 2, 3, 4, 5, 6], "hand": [1, 2, 3]}
    assert bus_recorders["arm"].tool_frames() and bus_recorders["hand"].tool_frames()


def test_a_bus_that_cannot_be_opened_is_its_error(two_buses: Sim) -> None:
    from tkcli import buses
    from tkcli.device.model import load_model
    from tkcli.errors import BusError

    named = [buses.sim_bus("hand", two_buses.channel),
             buses.NamedBus("gone", "socketcan", "tkcli-no-such-can9")]
    with buses.open_buses(named, load_model(), sim_state=two_buses.state) as links:
        assert isinstance(links["gone"], BusError)
        found = buses.on_each(links, lambda name, link: sorted(link.probe(range(1, 8))))
    assert found["hand"] == [1, 2, 3] and isinstance(found["gone"], BusError)


def test_plug_next_on_a_bus(sim: Sim) -> None:
    r = sim.sim("init", "--bus", "arm:factory=2", "--bus", "hand:factory=2", "--unplugged")
    assert r.exit_code == 0, r.stderr
    r = sim.sim("plug", "--next", "--bus", "hand", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    plugged = [(a["bus"], a["plugged"]) for a in sim.nodes()]
    assert plugged == [("arm", False), ("arm", False), ("hand", True), ("hand", False)]
