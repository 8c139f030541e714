"""dump, diff and apply against the virtual actuators: the write pipeline, the identity
guard, the plan that is what is sent (DESIGN §3.1, §7, §9)."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import yaml
from conftest import (
    FOREIGN_ID,
    SAVE_BYTES,
    Foreign,
    Recorder,
    Sim,
    backups,
    check_schema,
    load_backup,
    plan_frames,
)

KP_20 = bytes.fromhex("231020000000A041")  # 0x2010 = 20.0 (REAL32)


def ram(sim: Sim, node: int, name: str) -> float:
    return float(sim.node(node)["ram"][name])


def eeprom(sim: Sim, node: int, name: str) -> float:
    return float(sim.node(node)["eeprom"][name])


def dump_all(sim: Sim, name: str = "bus.yaml") -> Path:
    """The bench's six actuators, named (``all`` has tests of its own)."""
    r = sim("dump", "1-6", "-o", name)
    assert r.exit_code == 0, r.stderr
    return Path(name)


def bus_file(name: str, nodes: dict[int, str]) -> Path:
    """A bus file: node ID -> the YAML lines of its entry (indented by the caller)."""
    text = "format: tkcli-bus\nversion: 1\nnodes:\n" + "".join(
        f"  {n}:\n{body}" for n, body in nodes.items())
    path = Path(name)
    path.write_text(text, encoding="utf-8")
    return path


def gains(kp: float) -> str:
    return f"    impedance: {{kp: {kp}}}\n"


# -- dump ------------------------------------------------------------------------------------


def test_dump_diff_apply_round_trip(sim: Sim) -> None:
    """dump all -o; diff 0; kp changed -> diff 9 naming it; apply --save; diff 0 again."""
    path = dump_all(sim)
    doc = yaml.safe_load(path.read_text())
    assert doc["format"] == "tkcli-bus" and doc["version"] == 1
    assert sorted(doc["nodes"]) == [1, 2, 3, 4, 5, 6]
    assert doc["nodes"][3]["impedance"]["kp"] == 20.0
    assert doc["nodes"][3]["serial"] == sim.node(3)["serial"]
    assert sim("diff", "bus.yaml").exit_code == 0

    assert sim("set", "3", "kp=42").exit_code == 0
    r = sim("diff", "bus.yaml")
    assert r.exit_code == 9
    assert "node 3: kp: device 42, file 20" in r.stdout
    assert "1 difference(s) from bus.yaml: node 3: kp" in r.stderr

    r = sim("apply", "bus.yaml", "--yes", "--save")
    assert r.exit_code == 0, r.stderr
    assert "node 3: applied kp 42 -> 20 (verified); saved" in r.stdout
    assert "node 2: unchanged; saved" in r.stdout
    assert sim("diff", "bus.yaml").exit_code == 0
    sim.sim("power-cycle", "3")
    assert ram(sim, 3, "kp") == 20.0


def test_dump_to_stdout_is_a_valid_bus_file(sim: Sim) -> None:
    """Without -o the bus file itself goes to stdout, and diff accepts it as it is."""
    r = sim("dump", "2,4")
    assert r.exit_code == 0, r.stderr
    Path("out.yaml").write_text(r.stdout)
    assert sorted(yaml.safe_load(r.stdout)["nodes"]) == [2, 4]
    assert sim("diff", "out.yaml").exit_code == 0


def test_dump_json_carries_the_bus_file(sim: Sim) -> None:
    r = sim("dump", "1-2", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.dump/1" and doc["simulated"] is True
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2]
    assert doc["nodes"][0]["model"] == "TK-A80"
    assert doc["document"]["format"] == "tkcli-bus" and doc["file"] is None
    assert doc["document"]["nodes"]["1"]["impedance"]["kd"] == 1.5


def test_dump_of_a_silent_node_among_others_is_partial(sim: Sim) -> None:
    """A named node that does not answer is listed and left out; the file holds the rest."""
    sim.sim("init")
    sim.set(4, "mute=true")
    r = sim("dump", "3-5", "-o", "part.yaml", "--json")
    assert r.exit_code == 7, r.stderr
    check_schema(r.json)
    assert "node 4" in r.json["error"]["message"]
    result = r.json["error"]["result"]
    check_schema(result)
    assert [n["node_id"] for n in result["nodes"]] == [3, 5]
    assert sorted(yaml.safe_load(Path("part.yaml").read_text())["nodes"]) == [3, 5]


def test_dump_refuses_an_output_that_is_not_a_regular_file(sim: Sim, recorder: Recorder) -> None:
    import os

    os.mkfifo("pipe")
    r = sim("dump", "3", "-o", "pipe")
    assert r.exit_code == 2 and "not a regular file" in r.stderr
    assert recorder.tool_frames() == []


def test_dump_writes_through_a_symlink_keeping_the_mode(sim: Sim) -> None:
    """-o names a symlink: its target is replaced (the link stays), with the target's mode."""
    import os
    import stat

    real = Path("configs") / "arm.yaml"
    real.parent.mkdir()
    real.write_text("old\n")
    real.chmod(0o640)
    Path("arm.yaml").symlink_to(real)
    r = sim("dump", "1-2", "-o", "arm.yaml")
    assert r.exit_code == 0, r.stderr
    assert "wrote arm.yaml: 2 node(s) (1-2)" in r.stdout
    assert Path("arm.yaml").is_symlink()
    assert sorted(yaml.safe_load(real.read_text())["nodes"]) == [1, 2]
    assert stat.S_IMODE(real.stat().st_mode) == 0o640
    r = sim("dump", "3", "-o", "new.yaml")
    assert r.exit_code == 0, r.stderr
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(Path("new.yaml").stat().st_mode) == 0o666 & ~umask


def test_diff_tolerates_float32_rounding(sim: Sim) -> None:
    """A file saying kd 0.3 matches a device holding float32(0.3) = 0.30000001..."""
    assert sim("set", "2", "kd=0.3").exit_code == 0
    bus_file("f.yaml", {2: "    impedance: {kd: 0.3}\n"})
    assert sim("diff", "f.yaml").exit_code == 0
    assert "kd: 0.3\n" in sim("dump", "2").stdout
    r = sim("apply", "f.yaml", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["nodes"][0]["status"] == "unchanged"  # the same comparison: no write


# -- diff ------------------------------------------------------------------------------------


def test_diff_json_lists_each_difference(sim: Sim) -> None:
    """diff --json: exit 9, the error document with the comparison inside."""
    dump_all(sim)
    assert sim("set", "5", "kd=3.25").exit_code == 0
    r = sim("diff", "bus.yaml", "--json")
    assert r.exit_code == 9
    check_schema(r.json)
    assert r.json["error"]["type"] == "mismatch" and r.json["error"]["differences"] == 1
    doc = r.json["error"]["result"]
    check_schema(doc)
    assert doc["equal"] is False and doc["difference_count"] == 1
    node5 = next(n for n in doc["nodes"] if n["node_id"] == 5)
    assert node5["differences"] == [{
        "kind": "value", "param": "kd", "object": "0x2011", "unit": "Nm·s/rad",
        "device": 3.25, "file": 1.5, "device_display": "3.25", "file_display": "1.5",
        "note": None, "error": None}]
    assert "kp" in node5["matching"]


def test_diff_of_an_equal_bus_is_one_document(sim: Sim) -> None:
    dump_all(sim)
    r = sim("diff", "bus.yaml", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["schema"] == "tkcli.diff/1" and r.json["equal"] is True


def test_unreachable_node_in_diff(sim: Sim) -> None:
    """diff of a file naming a node that is not there: exit 9 naming it; all absent: exit 4."""
    bus_file("x.yaml", {3: "    mode: position\n", 9: "    mode: position\n"})
    r = sim("diff", "x.yaml")
    assert r.exit_code == 9 and "node 9: no answer" in r.stdout
    bus_file("y.yaml", {9: "    mode: position\n"})
    r = sim("--timeout", "0.05", "diff", "y.yaml", "--json")
    assert r.exit_code == 4
    check_schema(r.json)


# -- apply: plan and pipeline ----------------------------------------------------------------


def test_apply_dry_run_sends_no_write(sim: Sim, recorder: Recorder) -> None:
    """--dry-run prints the plan and the exact frames; only reads go out."""
    dump_all(sim)
    assert sim("set", "3", "kp=42").exit_code == 0
    recorder.clear()
    r = sim("apply", "bus.yaml", "--dry-run", "--save")
    assert r.exit_code == 0, r.stderr
    assert "dry run: nothing is sent" in r.stdout
    assert "node 3 (serial" in r.stdout and "kp 42 -> 20" in r.stdout
    assert "node 2 (serial" in r.stdout and "no changes" in r.stdout
    assert "603#231020000000A041" in r.stdout  # the kp download it would send
    assert "603#2310100173617665" in r.stdout  # and the save
    assert recorder.downloads() == []
    assert recorder.requests(3)  # it did read
    assert ram(sim, 3, "kp") == 42.0


@pytest.mark.parametrize("args, prepare", [
    (("apply", "bus.yaml", "--yes", "--save"), ("set", "3", "kp=42")),
    (("apply", "bus.yaml", "--nodes", "2-3", "--yes"), ("mode", "2", "torque")),
    (("apply", "arm-6dof", "--yes", "--save"), None),
    (("apply", "stiff", "--nodes", "all", "--yes"), None),
    (("apply", "soft", "--nodes", "4", "--save"), None),
])
def test_frames_sent_equal_the_plan(sim: Sim, recorder: Recorder, args: tuple[str, ...],
                                    prepare: tuple[str, ...] | None) -> None:
    """The writes and saves apply sends are exactly its dry run's, per node and in order."""
    dump_all(sim)
    if prepare is not None:
        assert sim(*prepare).exit_code == 0
    recorder.clear()
    r = sim(*args, "--dry-run", "--json")
    assert r.exit_code == 0, r.stderr
    plan = r.json
    check_schema(plan)
    assert plan["dry_run"] is True and plan["command"] == "apply"
    assert recorder.sent() == []
    r = sim(*args)
    assert r.exit_code == 0, r.stderr
    sent = recorder.sent()
    nodes = sorted({s["node_id"] for s in plan["steps"] if s["node_id"]})
    assert nodes
    for n in nodes:
        cob = f"{0x600 + n:03X}#"
        assert [f for f in sent if f.startswith(cob)] == plan_frames(plan, n)
    assert sorted(sent) == sorted(plan_frames(plan))
    assert plan_frames(plan)


def test_apply_writes_only_differences_then_saves_once(sim: Sim, recorder: Recorder) -> None:
    """Node 3: the kp download, then one save; the other nodes one save each."""
    dump_all(sim)
    assert sim("set", "3", "kp=42").exit_code == 0
    recorder.clear()
    r = sim("apply", "bus.yaml", "--yes", "--save")
    assert r.exit_code == 0, r.stderr
    assert [f[2] for f in recorder.downloads(node=3)] == [KP_20, SAVE_BYTES]
    for n in (1, 2, 4, 5, 6):
        assert [f[2] for f in recorder.downloads(node=n)] == [SAVE_BYTES]


def test_write_order_is_heartbeat_gains_then_mode(sim: Sim, recorder: Recorder) -> None:
    bus_file("o.yaml", {2: "    mode: impedance\n    heartbeat: 250\n"
                           "    impedance: {tau_sat: 30, kp: 40, kd: 2}\n"})
    r = sim("apply", "o.yaml")
    assert r.exit_code == 0, r.stderr
    order = [int.from_bytes(f[2][1:3], "little") for f in recorder.downloads(node=2)]
    assert order == [0x1017, 0x2010, 0x2011, 0x2013, 0x2020]


def test_apply_without_save_writes_no_eeprom_and_no_backup(
        sim: Sim, recorder: Recorder, isolated: Path) -> None:
    """Without --save nothing is stored: no 0x1010 frame, no backup, lost at power cycle."""
    dump_all(sim)
    assert sim("set", "3", "kp=42", "--save").exit_code == 0
    before = backups(isolated)
    recorder.clear()
    assert sim("apply", "bus.yaml", "--yes").exit_code == 0
    assert recorder.downloads(index=0x1010) == []
    assert backups(isolated) == before
    assert ram(sim, 3, "kp") == 20.0
    sim.sim("power-cycle", "3")
    assert ram(sim, 3, "kp") == 42.0


def test_apply_save_writes_one_backup_per_node_that_restores(sim: Sim,
                                                             isolated: Path) -> None:
    """--save backs up each node first; each backup is a bus file apply accepts."""
    dump_all(sim)
    assert sim("set", "6", "kp=42").exit_code == 0
    r = sim("apply", "bus.yaml", "--yes", "--save")
    assert r.exit_code == 0, r.stderr
    files = backups(isolated)
    assert len(files) == 6
    assert r.stderr.count("backup of node") == 6
    node6 = next(f for f in files if 6 in load_backup(f)["nodes"])
    assert load_backup(node6)["nodes"][6]["impedance"]["kp"] == 42.0
    r = sim("apply", str(node6), "--save")
    assert r.exit_code == 0, r.stderr
    assert "kp 20 -> 42" in r.stdout
    sim.sim("power-cycle", "6")
    assert ram(sim, 6, "kp") == 42.0
    assert sim("diff", str(node6)).exit_code == 0


def test_apply_json_is_one_document(sim: Sim) -> None:
    dump_all(sim)
    assert sim("set", "1", "theta_ref=0.5").exit_code == 0
    r = sim("apply", "bus.yaml", "--nodes", "1,2", "--yes", "--save", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.apply/1" and doc["file"] == "bus.yaml"
    n1, n2 = doc["nodes"]
    assert n1["status"] == "applied" and n1["saved"] is True and n1["backup"]
    assert [(c["param"], c["before"], c["value"], c["read_back"], c["verified"])
            for c in n1["changes"]] == [("theta_ref", 0.5, 0.0, 0.0, True)]
    assert n2["changes"] == [] and n2["saved"] is True
    assert doc["compared"][1]["node_id"] == 2 and "kp" in doc["compared"][1]["matching"]


def test_multi_node_apply_needs_yes_off_a_terminal(sim: Sim, recorder: Recorder) -> None:
    """Several nodes without --yes off a TTY: exit 2 with the hint, before the first frame."""
    dump_all(sim)
    recorder.clear()
    r = sim("apply", "bus.yaml")
    assert r.exit_code == 2 and "--yes" in r.stderr
    assert recorder.tool_frames() == []
    assert sim("apply", "bus.yaml", "--nodes", "3").exit_code == 0  # one node: no question


def test_nodes_outside_the_file_are_refused_before_the_bus(sim: Sim, recorder: Recorder) -> None:
    dump_all(sim)
    recorder.clear()
    for args in (("apply", "--yes"), ("diff",)):
        r = sim(*args, "bus.yaml", "--nodes", "3,9")
        assert r.exit_code == 2 and "node(s) 9 are not in bus.yaml" in r.stderr
    assert recorder.tool_frames() == []


def test_gain_profile_applies_to_nodes(sim: Sim, recorder: Recorder) -> None:
    """apply soft --nodes 1-2 writes the soft gains there; diff of the profile is then 0."""
    r = sim("apply", "soft", "--yes")
    assert r.exit_code == 2 and "--nodes" in r.stderr
    assert recorder.tool_frames() == []
    r = sim("apply", "soft", "--nodes", "1-2", "--yes")
    assert r.exit_code == 0, r.stderr
    assert (ram(sim, 1, "kp"), ram(sim, 2, "kd"), ram(sim, 3, "kp")) == (5.0, 0.5, 20.0)
    assert sim("diff", "soft", "--nodes", "1-2").exit_code == 0
    assert sim("diff", "stiff", "--nodes", "1").exit_code == 9


def test_mode_and_heartbeat_applied(sim: Sim) -> None:
    """The example arm file sets mode, heartbeat and gains on all six nodes; diff is 0."""
    r = sim("apply", "arm-6dof", "--yes")
    assert r.exit_code == 0, r.stderr
    assert ram(sim, 2, "control_mode") == 32 and ram(sim, 5, "heartbeat") == 100
    assert sim("diff", "arm-6dof").exit_code == 0


def test_baud_difference_is_refused_pointing_at_set_baud(sim: Sim, recorder: Recorder) -> None:
    """A file with another baud: diff 9, apply exit 2 naming set-baud, nothing written."""
    bus_file("b.yaml", {3: "    baud: 500k\n" + gains(10), 4: gains(10)})
    r = sim("diff", "b.yaml")
    assert r.exit_code == 9 and "node 3: baud: device 1M, file 500k" in r.stdout
    recorder.clear()
    for extra in ((), ("--dry-run",)):
        r = sim("apply", "b.yaml", "--yes", *extra)
        assert r.exit_code == 2, r.stderr
        assert "tkcli set-baud 3 500k" in r.stderr and "nothing was written" in r.stderr
    assert recorder.downloads() == []


def test_pinned_serial_mismatch_skips_that_node(sim: Sim, recorder: Recorder) -> None:
    """A node holding another actuator than its pin is skipped; the rest applied; exit 7.
    When every pin names another actuator: exit 9, nothing written."""
    path = dump_all(sim)
    doc = yaml.safe_load(path.read_text())
    doc["nodes"][2]["serial"] = 99
    for n in doc["nodes"].values():
        n["impedance"]["kd"] = 2.0
    path.write_text(yaml.safe_dump(doc))
    recorder.clear()
    r = sim("apply", "bus.yaml", "--yes")
    assert r.exit_code == 7, r.stderr
    assert "node 2: SKIPPED: serial" in r.stdout and "pin 99" in r.stdout
    assert recorder.downloads(node=2) == []
    assert ram(sim, 2, "kd") == 1.5 and ram(sim, 1, "kd") == 2.0
    r = sim("apply", "bus.yaml", "--nodes", "2", "--json")
    assert r.exit_code == 9, r.stderr
    check_schema(r.json)
    check_schema(r.json["error"]["result"])
    r = sim("diff", "bus.yaml", "--nodes", "2")
    assert r.exit_code == 9 and "node 2: serial: serial" in r.stdout and "pin 99" in r.stdout


def test_plan_says_when_a_drive_is_enabled(sim: Sim) -> None:
    """An enabled joint is flagged in the plan (its new gains act at once) and warned of."""
    sim.sim("init")
    sim.set(2, "enabled=true")
    r = sim("apply", "stiff", "--nodes", "1,2", "--dry-run")
    assert r.exit_code == 0, r.stderr
    line2 = next(ln for ln in r.lines() if "node 2 (serial" in ln)
    line1 = next(ln for ln in r.lines() if "node 1 (serial" in ln)
    assert "drive ENABLED" in line2 and "drive ENABLED" not in line1
    r = sim("apply", "stiff", "--nodes", "2", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["compared"][0]["drive_state"] == "operation_enabled"
    assert "warning: the drive of node 2 is enabled" in r.stderr


# -- failures during the run -------------------------------------------------------------------


def test_silent_node_in_the_file_refuses_the_whole_apply(sim: Sim, recorder: Recorder) -> None:
    """Every named node must answer before anything is written; --nodes leaves one out."""
    bus_file("arm.yaml", {n: gains(33.0) for n in range(1, 7)})
    sim.sim("init")
    sim.set(4, "mute=true")
    r = sim("apply", "arm.yaml", "--yes", "--save")
    assert r.exit_code == 7, r.stderr
    assert "node 4" in r.stderr and "nothing was written" in r.stderr
    assert recorder.downloads() == []
    r = sim("apply", "arm.yaml", "--nodes", "1-3,5-6", "--yes")
    assert r.exit_code == 0, r.stderr
    assert [ram(sim, n, "kp") for n in range(1, 7)] == [33.0] * 3 + [20.0] + [33.0] * 2


def test_mid_apply_failure_reports_state_left(sim: Sim, recorder: Recorder) -> None:
    """Node 2 confirms its first write but keeps the old value: it stops there (exit 7 for
    the job, nothing saved on it); nodes 1 and 3 are applied and saved."""
    bus_file("f.yaml", {n: "    mode: impedance\n    impedance: {kp: 60.0, kd: 2.0}\n"
                        for n in (1, 2, 3)})
    sim.sim("init")
    sim.set(2, "ignore_next_write=true")
    r = sim("apply", "f.yaml", "--yes", "--save", "--json")
    assert r.exit_code == 7, r.stderr
    check_schema(r.json)
    doc = r.json["error"]["result"]
    check_schema(doc)
    by = {n["node_id"]: n for n in doc["nodes"]}
    assert by[1]["status"] == by[3]["status"] == "applied" and by[1]["saved"]
    assert by[2]["status"] == "failed" and not by[2]["saved"]
    assert by[2]["error"]["type"] == "verify"
    assert by[2]["state"] == ("nothing verified; written but not verified: kp; not written: "
                              "kd, control_mode")
    assert recorder.downloads(node=2, index=0x1010) == []
    assert eeprom(sim, 2, "kp") == 20.0 and eeprom(sim, 1, "kp") == 60.0


def test_refused_save_is_reported_and_never_retried(sim: Sim, recorder: Recorder) -> None:
    sim.sim("init")
    sim.set(3, "refuse_next_save=true")
    r = sim("apply", "stiff", "--nodes", "3", "--save")
    assert r.exit_code == 5, r.stderr
    assert "0x1010" in r.stderr and "0x06060000" in r.stderr
    assert len(recorder.downloads(node=3, index=0x1010)) == 1
    assert eeprom(sim, 3, "kp") == 20.0


def test_stop_during_apply_stops_at_a_safe_point(sim: Sim, isolated: Path) -> None:
    """The job's stop event (what Ctrl-C sets) while the first write is on the wire: that
    write is confirmed and read back, every later request is not sent; the result says
    how far each node got and is interrupted (exit 130)."""
    from tkcli import bus as connect
    from tkcli.device.model import load_model
    from tkcli.errors import Interrupted
    from tkcli.link import BusConfig
    from tkcli.link.link import Frame
    from tkcli.ops import apply as job
    from tkcli.ops.job import JobContext
    from tkcli.ops.profiles import load_file

    sim.sim("init")
    model = load_model()
    stop = threading.Event()

    def on_frame(direction: str, frame: Frame) -> None:
        if direction == "tx" and frame.data[:1] == b"\x23" and frame.cob_id > 0x600:
            stop.set()  # the first write has just gone out

    config = BusConfig("sim", sim.channel, simulated=True)
    with connect.open_link(config, model, sim_state=sim.state) as link:
        plan = job.plan(link, load_file("stiff", model), [1, 2, 3], save=True)
        link.observers.append(on_frame)
        result = job.run(link, plan, JobContext(backup_dir=isolated / "b", stop=stop))
    assert result.interrupted
    # the node whose backup was written first wrote first (backups overlap the bus)
    (first,) = [o for o in result.outcomes if o.written]
    rest = [o for o in result.outcomes if o is not first]
    assert first.status == "interrupted" and first.written == ["kp"] and not first.saved
    assert first.changes[0].verified  # its read-back still went out
    assert all(o.status == "interrupted" and o.written == [] for o in rest)
    err = result.failure()
    assert isinstance(err, Interrupted) and err.exit_code == 130
    assert f"node {rest[0].node_id}: unchanged (nothing written)" in err.message
    assert [eeprom(sim, n, "kp") for n in (1, 2, 3)] == [20.0] * 3
    assert ram(sim, first.node_id, "kp") != 20.0
    assert all(ram(sim, o.node_id, "kp") == 20.0 for o in rest)


# -- the identity guard ------------------------------------------------------------------------


@pytest.mark.parametrize("args", [
    ("apply", "f.yaml", "--yes"),
    ("apply", "f.yaml", "--yes", "--save", "--dry-run"),
    ("apply", "soft", "--nodes", f"3,{FOREIGN_ID}", "--yes"),
    ("apply", "soft", "--nodes", str(FOREIGN_ID)),
])
def test_apply_naming_a_foreign_device_is_refused_whole(
        sim: Sim, recorder: Recorder, foreign: Foreign, args: tuple[str, ...]) -> None:
    """A file or --nodes naming another vendor's device whose 0x2010 collides: exit 9
    naming its identity, zero downloads to any node."""
    bus_file("f.yaml", {3: gains(5), FOREIGN_ID: gains(5)})
    before = foreign.value(0x2010)
    r = sim(*args)
    assert r.exit_code == 9, r.stderr
    assert f"node {FOREIGN_ID} is not a TK actuator: vendor 0x00000001, product 0x00001234" \
        in r.stderr
    assert recorder.downloads() == []
    assert foreign.value(0x2010) == before
    assert ram(sim, 3, "kp") == 20.0
    r = sim(*args, "--json")
    assert r.json["error"]["type"] == "not_tk"
    check_schema(r.json)


def test_gain_profile_on_all_skips_a_foreign_device(sim: Sim, recorder: Recorder,
                                                    foreign: Foreign) -> None:
    r = sim("apply", "soft", "--nodes", "all", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert [(s["node_id"], s["failed"]) for s in doc["skipped"]] == [(FOREIGN_ID, False)]
    assert recorder.downloads(node=FOREIGN_ID) == []
    r = sim("apply", "stiff", "--nodes", "all", "--yes")
    assert r.exit_code == 0, r.stderr
    assert f"node {FOREIGN_ID}: SKIPPED: not a TK actuator" in r.stdout


def test_diff_reports_a_foreign_device_as_a_difference(sim: Sim, recorder: Recorder,
                                                       foreign: Foreign) -> None:
    """diff of a file naming the foreign node: "not a TK actuator", exit 9, and none of its
    0x2000-0x2040 objects is read; with --nodes all it is skipped."""
    dump_all(sim)
    bus_file("f.yaml", {3: gains(20), FOREIGN_ID: gains(20)})
    recorder.clear()
    r = sim("diff", "f.yaml")
    assert r.exit_code == 9
    assert f"node {FOREIGN_ID}: not a TK actuator (vendor 0x00000001" in r.stdout
    assert "node 3" not in r.stdout.split("compared with")[1].split("\n", 1)[1]
    tk_reads = [f for f in recorder.requests(FOREIGN_ID)
                if 0x2000 <= int.from_bytes(f[2][1:3], "little") <= 0x2040]
    assert tk_reads == []
    r = sim("diff", "f.yaml", "--json")
    check_schema(r.json)
    check_schema(r.json["error"]["result"])
    kinds = {n["node_id"]: [d["kind"] for d in n["differences"]]
             for n in r.json["error"]["result"]["nodes"]}
    assert kinds == {3: [], FOREIGN_ID: ["not_tk"]}
    r = sim("diff", "default", "--nodes", "all", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert [s["node_id"] for s in r.json["skipped"]] == [FOREIGN_ID]


def test_dump_refuses_a_foreign_device_and_all_skips_it(sim: Sim, recorder: Recorder,
                                                        foreign: Foreign) -> None:
    r = sim("dump", str(FOREIGN_ID))
    assert r.exit_code == 9
    assert f"node {FOREIGN_ID} is not a TK actuator" in r.stderr
    r = sim("dump", "all", "-o", "all.yaml", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert [s["node_id"] for s in r.json["skipped"]] == [FOREIGN_ID]
    assert sorted(yaml.safe_load(Path("all.yaml").read_text())["nodes"]) == [1, 2, 3, 4, 5, 6]
    r = sim("dump", "all")
    assert f"node {FOREIGN_ID}: skipped: not a TK actuator" in r.stderr
    tk_reads = [f for f in recorder.requests(FOREIGN_ID)
                if 0x2000 <= int.from_bytes(f[2][1:3], "little") <= 0x2040]
    assert tk_reads == []


@pytest.mark.parametrize("args", [
    ("apply", "f.yaml", "--yes", "--save"),
    ("apply", "soft", "--nodes", "3"),
    ("apply", "soft", "--nodes", "all", "--yes"),
    ("dump", "3"),
])
def test_shared_id_is_refused_naming_both_serials(sim: Sim, recorder: Recorder,
                                                  args: tuple[str, ...]) -> None:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    assert len(serials) == 2
    bus_file("f.yaml", {2: gains(33), 3: gains(33)})
    r = sim(*args)
    assert r.exit_code == 9, r.stderr
    assert "node ID 3 is answered by 2 devices" in r.stderr
    for s in serials:
        assert str(s) in r.stderr
    assert recorder.downloads() == []
    assert all(a["ram"]["kp"] == 20.0 for a in sim.nodes())


def test_diff_reports_a_shared_id(sim: Sim) -> None:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    bus_file("f.yaml", {3: gains(20)})
    r = sim("diff", "f.yaml")
    assert r.exit_code == 9
    assert "node 3: answered by 2 devices" in r.stdout


def test_help_has_examples() -> None:
    from conftest import invoke

    for cmd in ("dump", "diff", "apply"):
        r = invoke(cmd, "-h")
        assert r.exit_code == 0 and "Examples:" in r.stdout and "tkcli -i sim" in r.stdout
