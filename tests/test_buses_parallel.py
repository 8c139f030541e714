"""--bus a,b / --bus all: node-addressed commands on several buses in parallel (§15)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import Recorder, Sim, check_schema, invoke


def test_scan_on_two_buses_lists_each_bus_nodes_with_their_bus(
        two_buses: Sim, bus_recorders: dict[str, Recorder]) -> None:
    r = two_buses.on("arm,hand")("scan", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    for part in r.json["buses"]:
        check_schema(part["document"])
    assert [(n["bus"], n["node_id"]) for n in r.json["nodes"]] == \
        [("arm", i) for i in range(1, 7)] + [("hand", i) for i in range(1, 4)]
    assert r.json["command"] == "scan" and r.json["exit_code"] == 0
    assert all(rec.tool_frames() for rec in bus_recorders.values())
    human = two_buses.on("all")("scan")
    assert human.exit_code == 0, human.stderr
    header = next(ln for ln in human.lines() if ln.startswith("bus "))
    assert header.split()[:2] == ["bus", "node"]
    rows = [ln.split() for ln in human.lines() if ln.startswith(("arm ", "hand "))]
    assert [(row[0], row[1]) for row in rows if row[1].isdigit()] == \
        [("arm", str(i)) for i in range(1, 7)] + [("hand", str(i)) for i in range(1, 4)]


def test_faults_all_buses_with_a_fault_on_one_exits_8_naming_bus_and_node(
        two_buses: Sim) -> None:
    two_buses.sim("inject", "--bus", "hand", "2", "over-current", "--latch-only")
    r = two_buses.on("all")("faults", "--json")
    assert r.exit_code == 8
    check_schema(r.json)
    err = r.json["error"]
    assert err["bus"] == "hand" and err["node"] == 2 and err["exit_code"] == 8
    assert "bus hand" in err["message"] and "node 2" in err["message"]
    result = err["result"]
    check_schema(result)
    assert [p["exit_code"] for p in result["buses"]] == [0, 8]
    human = two_buses.on("all")("faults")
    assert human.exit_code == 8 and "bus hand" in human.stderr
    # --clear on every bus: the bare code clears, and both buses report
    r = two_buses.on("all")("faults", "--clear", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert two_buses.on("hand").node(2)["fault"] is None


def test_status_get_info_on_several_buses(two_buses: Sim) -> None:
    for args in (("status",), ("get", "3", "kp"), ("info", "1")):
        r = two_buses.on("arm,hand")(*args, "--json")
        assert r.exit_code == 0, (args, r.stderr)
        check_schema(r.json)
        assert {n["bus"] for n in r.json["nodes"]} == {"arm", "hand"}
        for part in r.json["buses"]:
            check_schema(part["document"])


def test_writes_on_all_buses_need_all(two_buses: Sim,
                                      bus_recorders: dict[str, Recorder]) -> None:
    r = two_buses.on("all")("mode", "3", "impedance", "--yes")
    assert r.exit_code == 2 and "address all" in r.stderr
    r = two_buses.on("all")("set", "3", "kp=5", "--yes")
    assert r.exit_code == 2
    assert all(rec.tool_frames() == [] for rec in bus_recorders.values())
    r = two_buses.on("all")("mode", "all", "impedance", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    for part in r.json["buses"]:
        check_schema(part["document"])
    for bus, node in (("arm", 6), ("hand", 3)):
        r = two_buses.on(bus)("mode", node, "--json")
        assert r.json["nodes"][0]["control_mode"] == "impedance", bus


@pytest.mark.parametrize("args", [("set-node-id", "3", "9", "--yes"),
                                  ("set-baud", "all", "500k", "--yes"),
                                  ("monitor", "1"), ("nmt", "start", "all", "--yes")])
def test_commands_that_work_on_one_bus_refuse_several(
        two_buses: Sim, bus_recorders: dict[str, Recorder], args: tuple[str, ...]) -> None:
    r = two_buses.on("arm,hand")(*args)
    assert r.exit_code == 2, r.stderr
    assert "one bus at a time" in r.stderr
    assert all(rec.tool_frames() == [] for rec in bus_recorders.values())


def test_auto_bitrate_on_several_buses_is_exit_2(two_buses: Sim,
                                                 bus_recorders: dict[str, Recorder]) -> None:
    r = invoke("-i", "sim", "-c", two_buses.channel, "-b", "auto", "--bus", "all", "scan")
    assert r.exit_code == 2 and "-b auto" in r.stderr
    assert all(rec.frames == [] for rec in bus_recorders.values())


def test_a_bus_that_cannot_be_opened_exits_7_with_the_others_results(
        two_buses: Sim, isolated: Path) -> None:
    path = isolated / "config" / "tkcli" / "buses.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"""\
format: tkcli-buses
version: 1
buses:
  arm: {{interface: sim, channel: {two_buses.channel}}}
  gone: {{interface: socketcan, channel: tkcli-no-such-can9}}
""")
    r = invoke("--bus", "all", "scan", "--json")
    assert r.exit_code == 7, r.stderr
    check_schema(r.json)
    result = r.json["error"]["result"]
    check_schema(result)
    by_bus = {p["bus"]: p for p in result["buses"]}
    assert by_bus["gone"]["exit_code"] == 3 and by_bus["gone"]["document"] is None
    assert by_bus["gone"]["error"]["type"] == "bus"
    assert [n["node_id"] for n in result["nodes"] if n["bus"] == "arm"] == [1, 2, 3, 4, 5, 6]
    assert "bus gone" in r.json["error"]["message"]


def test_worst_exit_code_rule() -> None:
    from tkcli.cli.fanout import worst

    assert worst([0, 0]) == 0
    assert worst([0, 8]) == 8
    assert worst([9, 0]) == 9
    assert worst([0, 3]) == 7
    assert worst([4, 4]) == 4
    assert worst([4, 5]) == 7
    assert worst([8, 130]) == 130


def test_dump_on_two_buses_one_file_each(two_buses: Sim, tmp_path: Path) -> None:
    r = two_buses.on("all")("dump", "all", "-o", tmp_path / "one.yaml")
    assert r.exit_code == 2 and "{bus}" in r.stderr
    r = two_buses.on("all")("dump", "all", "-o", tmp_path / "dump-{bus}.yaml", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    for part in r.json["buses"]:
        check_schema(part["document"])
    import yaml

    arm = yaml.safe_load((tmp_path / "dump-arm.yaml").read_text())
    hand = yaml.safe_load((tmp_path / "dump-hand.yaml").read_text())
    assert sorted(arm["nodes"]) == [1, 2, 3, 4, 5, 6] and sorted(hand["nodes"]) == [1, 2, 3]


def test_batch_refuses_bus(two_buses: Sim, tmp_path: Path) -> None:
    script = tmp_path / "lines.txt"
    script.write_text("scan\n")
    r = invoke("--bus", "arm", "batch", script)
    assert r.exit_code == 2 and "batch" in r.stderr
    script.write_text("--bus arm scan\n")
    r = invoke("-i", "sim", "-c", two_buses.channel, "batch", script)
    assert r.exit_code != 0 and "--bus arm in a batch" in r.stdout + r.stderr


def test_dry_run_on_several_buses_sends_nothing(two_buses: Sim,
                                                bus_recorders: dict[str, Recorder]) -> None:
    r = two_buses.on("all")("save", "all", "--dry-run")
    assert r.exit_code == 0, r.stderr
    assert "arm bus: sim bus arm" in r.stdout and "hand bus: sim bus hand" in r.stdout
    r = two_buses.on("all")("save", "all", "--dry-run", "--json")
    check_schema(r.json)
    for part in r.json["buses"]:
        check_schema(part["document"])
    assert all(rec.sent() == [] for rec in bus_recorders.values())
