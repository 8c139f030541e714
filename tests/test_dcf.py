"""dump --format dcf: a CiA 306 DCF per node that canopen.import_od reads back (DESIGN §15)."""

from __future__ import annotations

import os
from pathlib import Path

import canopen
import pytest
from conftest import Recorder, Sim, check_schema

BITRATE = {0: 250_000, 1: 500_000, 2: 1_000_000}
MODES = {"position": 8, "velocity": 9, "torque": 10, "impedance": 32}


def imported(path: Path) -> canopen.ObjectDictionary:
    return canopen.import_od(str(path))  # canopen 2.4.1 fails on a Path (canopen-notes §6.2)


def test_dump_dcf_imports_with_the_node_id_bitrate_gains_and_mode(sim: Sim) -> None:
    """Every node's DCF gives back, through canopen, what the device holds."""
    assert sim("set-impedance", "3", "--kp", "35", "--kd", "2.1", "--tau-sat", "60"
               ).exit_code == 0
    assert sim("mode", "3", "impedance", "--yes").exit_code == 0
    assert sim("set", "4", "heartbeat=250").exit_code == 0
    r = sim("--json", "dump", "all", "--format", "dcf", "-o", "out/dcf")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["format"] == "dcf" and doc["file"] is None
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    files = [Path(f) for f in doc["files"]]
    assert [f.name for f in files] == [f"tk-node-{n}.dcf" for n in range(1, 7)]
    for node, f in zip(range(1, 7), files):
        state = sim.node(node)
        ram = state["ram"]
        od = imported(f)
        assert od.node_id == node
        assert od.bitrate == 1_000_000
        assert od[0x2001].value == node
        assert od[0x2002].value == 2
        assert od[0x2010].value == pytest.approx(float(ram["kp"]), rel=1e-6)
        assert od[0x2011].value == pytest.approx(float(ram["kd"]), rel=1e-6)
        assert od[0x2013].value == pytest.approx(float(ram["tau_sat"]), rel=1e-6)
        assert od[0x2020].value == int(ram["control_mode"])
        assert od[0x1017].value == int(ram["heartbeat"])
        assert od.device_information.product_name == doc["nodes"][node - 1]["model"]
        rated = {"TK-A80": 80.0, "TK-A40": 40.0}[doc["nodes"][node - 1]["model"]]
        assert od[0x2013].default == rated
        text = f.read_text()
        assert "[DeviceComissioning]" in text
        assert f"LSS_SerialNumber=0x{doc['nodes'][node - 1]['serial']:08X}" in text
    od3 = imported(files[2])
    assert od3[0x2010].value == pytest.approx(35.0)
    assert od3[0x2011].value == pytest.approx(2.1, rel=1e-6)
    assert od3[0x2013].value == pytest.approx(60.0)
    assert od3[0x2020].value == MODES["impedance"]
    assert imported(files[3])[0x1017].value == 250


def test_dump_dcf_human_output_lists_the_files(sim: Sim) -> None:
    r = sim("dump", "2,5", "--format", "dcf", "-o", "dcf")
    assert r.exit_code == 0, r.stderr
    assert "wrote 2 DCF(s) into dcf for node(s) 2,5" in r.stdout
    assert sorted(os.listdir("dcf")) == ["tk-node-2.dcf", "tk-node-5.dcf"]


def test_dump_dcf_needs_a_directory_and_touches_no_bus(sim: Sim, recorder: Recorder) -> None:
    r = sim("dump", "all", "--format", "dcf")
    assert r.exit_code == 2 and "-o DIR" in r.stderr
    Path("afile").write_text("x")
    r = sim("dump", "all", "--format", "dcf", "-o", "afile")
    assert r.exit_code == 2 and "not a directory" in r.stderr
    assert recorder.tool_frames() == []


def test_dump_dcf_writes_all_files_or_none(sim: Sim) -> None:
    """A DCF that cannot be replaced (a directory in its place) stops the dump before any
    file is written: the directory holds what it held."""
    Path("dcf").mkdir()
    (Path("dcf") / "tk-node-1.dcf").write_text("old")
    (Path("dcf") / "tk-node-4.dcf").mkdir()
    r = sim("dump", "1-6", "--format", "dcf", "-o", "dcf")
    assert r.exit_code == 2, r.stderr
    assert "nothing was written" in r.stderr
    assert sorted(os.listdir("dcf")) == ["tk-node-1.dcf", "tk-node-4.dcf"]
    assert (Path("dcf") / "tk-node-1.dcf").read_text() == "old"


def test_dump_dcf_of_a_silent_node_writes_the_others_and_exits_7(sim: Sim) -> None:
    sim.set(4, "mute=true")
    r = sim("--json", "dump", "3-5", "--format", "dcf", "-o", "dcf")
    assert r.exit_code == 7, r.stderr
    check_schema(r.json["error"]["result"])
    assert sorted(os.listdir("dcf")) == ["tk-node-3.dcf", "tk-node-5.dcf"]


def test_dump_dcf_on_two_buses_writes_a_directory_per_bus(two_buses: Sim) -> None:
    """`--bus all`: the dump runs on each bus; `{bus}` in -o gives each its directory, and
    each DCF has its bus's bitrate."""
    r = two_buses("--bus", "all", "dump", "all", "--format", "dcf", "-o", "dcf-{bus}",
                  "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert sorted(os.listdir("dcf-arm")) == [f"tk-node-{n}.dcf" for n in range(1, 7)]
    assert sorted(os.listdir("dcf-hand")) == [f"tk-node-{n}.dcf" for n in range(1, 4)]
    assert imported(Path("dcf-hand/tk-node-3.dcf")).bitrate == 500_000
    assert imported(Path("dcf-arm/tk-node-3.dcf")).bitrate == 1_000_000
    r = two_buses("--bus", "all", "dump", "all", "--format", "dcf", "-o", "dcf")
    assert r.exit_code == 2 and "{bus}" in r.stderr


def test_dump_dcf_of_a_robot_file_points_to_export(sim: Sim, recorder: Recorder) -> None:
    Path("robot.yaml").write_text("tkcli-robot: 1\nname: r\nbus: {bitrate: 1M}\n"
                                  "factory: {node_id: 1, bitrate: 1M}\n"
                                  "joints:\n  knee: {node_id: 3, model: TK-A80}\n")
    r = sim("dump", "robot.yaml", "--format", "dcf", "-o", "dcf")
    assert r.exit_code == 2 and "export ros2-canopen" in r.stderr
    assert recorder.tool_frames() == [] and not Path("dcf").exists()
