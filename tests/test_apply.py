"""dump, diff and apply against the virtual actuators (issue 5 acceptance)."""

from __future__ import annotations

from pathlib import Path

import yaml
from conftest import Recorder, Sim

SAVE_FRAME = bytes.fromhex("2310100173617665")  # 0x1010:1 = "save"


def downloads(recorder: Recorder) -> list[tuple[int, int, bytes]]:
    """SDO download requests (client command specifier 1: byte0 & 0xE0 == 0x20)."""
    return [f for f in recorder.tool_frames() if f[1] != 0 and f[2][0] & 0xE0 == 0x20]


def get(sim: Sim, node: int, param: str) -> str:
    r = sim("get", str(node), param)
    assert r.exit_code == 0, r.stderr
    return r.stdout.strip()


def dump_all(sim: Sim, name: str = "bus.yaml") -> Path:
    r = sim("dump", "all", "-o", name)
    assert r.exit_code == 0, r.stderr
    return Path(name)


def test_dump_diff_apply_round_trip(sim: Sim) -> None:
    """dump all -o; diff 0; kp changed -> diff 9 naming it; apply --save; diff 0 again."""
    path = dump_all(sim)
    doc = yaml.safe_load(path.read_text())
    assert doc["format"] == "tkcli-bus" and doc["version"] == 1
    assert sorted(doc["nodes"]) == [1, 2, 3, 4, 5, 6]
    assert doc["nodes"][3]["impedance"]["kp"] == 20.0
    assert sim("diff", "bus.yaml").exit_code == 0

    assert sim("sdo", "write", "3", "kp", "42").exit_code == 0
    r = sim("diff", "bus.yaml")
    assert r.exit_code == 9
    assert "node 3: kp: device 42.0, file 20.0" in r.stdout
    assert "node 3" in r.stderr and "42.0" in r.stderr

    r = sim("apply", "bus.yaml", "--yes", "--save")
    assert r.exit_code == 0, r.stderr
    assert "node 3 (serial" in r.stdout and "kp 42.0 -> 20.0" in r.stdout
    assert "node 3: applied kp 42.0 -> 20.0 (verified); saved" in r.stdout
    assert sim("diff", "bus.yaml").exit_code == 0
    # saved: a power cycle reloads 20.0 from EEPROM
    assert sim.sim("power-cycle", "3").exit_code == 0
    assert get(sim, 3, "kp") == "20.0"


def test_dump_to_stdout_is_a_valid_bus_file(sim: Sim) -> None:
    """Without -o the bus file goes to stdout, and diff accepts it as it is."""
    r = sim("dump", "2,4")
    assert r.exit_code == 0
    Path("out.yaml").write_text(r.stdout)
    assert sorted(yaml.safe_load(r.stdout)["nodes"]) == [2, 4]
    assert sim("diff", "out.yaml").exit_code == 0


def test_dump_json_carries_the_document(sim: Sim) -> None:
    """dump --json: one document with the bus file inside and the node list."""
    r = sim("dump", "1-2", "--json")
    doc = r.json
    assert isinstance(doc, dict)
    assert doc["nodes"] == [1, 2] and doc["document"]["format"] == "tkcli-bus"
    assert doc["simulated"] is True


def test_diff_json_lists_each_difference(sim: Sim) -> None:
    """diff --json: per node the parameter, device and file values; exit 9."""
    dump_all(sim)
    sim("sdo", "write", "5", "kd", "3.25")
    r = sim("diff", "bus.yaml", "--json")
    assert r.exit_code == 9
    doc = r.json
    assert isinstance(doc, dict) and doc["equal"] is False and doc["differences"] == 1
    node5 = next(n for n in doc["nodes"] if n["node_id"] == 5)
    assert node5["differences"] == [{"param": "kd", "device": 3.25, "file": 1.5,
                                     "device_display": "3.25", "file_display": "1.5",
                                     "note": None}]


def test_diff_tolerates_float32_rounding(sim: Sim) -> None:
    """A file saying kd 0.3 matches a device holding float32(0.3) = 0.30000001..."""
    sim("sdo", "write", "2", "kd", "0.3")
    Path("f.yaml").write_text("format: tkcli-bus\nversion: 1\nnodes:\n  2:\n"
                              "    impedance: {kd: 0.3}\n")
    assert sim("diff", "f.yaml").exit_code == 0
    r = sim("dump", "2")
    assert "kd: 0.3\n" in r.stdout


def test_apply_dry_run_sends_no_write(sim: Sim, recorder: Recorder) -> None:
    """--dry-run prints the plan and the sequence; only reads go out, the device is unchanged."""
    dump_all(sim)
    sim("sdo", "write", "3", "kp", "42")
    recorder.clear()
    r = sim("apply", "bus.yaml", "--dry-run", "--save")
    assert r.exit_code == 0, r.stderr
    assert "kp 42.0 -> 20.0" in r.stdout
    assert "603#231020000000A041" in r.stdout  # the exact kp download it would send
    assert "603#2310100173617665" in r.stdout  # and the save
    assert downloads(recorder) == []
    assert any(f[1] == 0x603 for f in recorder.tool_frames())  # it did read
    assert get(sim, 3, "kp") == "42.0"


def test_apply_writes_only_differences_then_saves_once(sim: Sim, recorder: Recorder) -> None:
    """Frame-exact for node 3: the kp download, then one save; the other nodes one save each."""
    dump_all(sim)
    sim("sdo", "write", "3", "kp", "42")
    recorder.clear()
    r = sim("apply", "bus.yaml", "--yes", "--save")
    assert r.exit_code == 0, r.stderr
    d = downloads(recorder)
    assert [f[2] for f in d if f[1] == 0x603] == [bytes.fromhex("231020000000A041"), SAVE_FRAME]
    for n in (1, 2, 4, 5, 6):
        assert [f[2] for f in d if f[1] == 0x600 + n] == [SAVE_FRAME]


def test_apply_without_save_writes_no_eeprom_and_no_backup(
        sim: Sim, recorder: Recorder, isolated: Path) -> None:
    """Without --save nothing is stored: no 0x1010 frame, no backup, lost at power cycle."""
    dump_all(sim)
    sim("sdo", "write", "3", "kp", "42")
    sim("sdo", "write", "3", "0x1010:1", "save")
    backups = isolated / "state" / "tkcli" / "backups"
    before = set(backups.iterdir())
    recorder.clear()
    assert sim("apply", "bus.yaml", "--yes").exit_code == 0
    assert SAVE_FRAME not in [f[2] for f in downloads(recorder)]
    assert set(backups.iterdir()) == before
    sim.sim("power-cycle", "3")
    assert get(sim, 3, "kp") == "42.0"


def test_apply_save_writes_one_backup_per_node_that_restores(sim: Sim, isolated: Path) -> None:
    """--save backs up each node first; each backup is a bus file apply accepts."""
    dump_all(sim)
    sim("sdo", "write", "6", "kp", "42")
    r = sim("apply", "bus.yaml", "--yes", "--save")
    assert r.exit_code == 0
    files = sorted((isolated / "state" / "tkcli" / "backups").iterdir())
    assert len(files) == 6
    assert r.stderr.count("backup of node") == 6
    node6 = next(f for f in files if "node 6 " in f.read_text())
    assert yaml.safe_load(node6.read_text())["nodes"][6]["impedance"]["kp"] == 42.0
    r = sim("apply", str(node6), "--save")
    assert r.exit_code == 0, r.stderr
    assert get(sim, 6, "kp") == "42.0"


def test_backup_before_save_restores_old_gains(sim: Sim, isolated: Path) -> None:
    """A backup written before a save (sdo write 0x1010:1) restores the old gains via apply."""
    sim("sdo", "write", "3", "kp", "42")
    sim("sdo", "write", "3", "kd", "4")
    r = sim("sdo", "write", "3", "0x1010:1", "save")
    assert r.exit_code == 0
    backup = Path(r.stderr.split("backup of node 3: ")[1].split()[0])
    text = backup.read_text()
    assert "kp: 42.0" in text  # the RAM at save time: what the node held before the save
    # gains change again and are saved; the backup brings back 42 / 4
    sim("sdo", "write", "3", "kp", "7")
    sim("sdo", "write", "3", "0x1010:1", "save")
    r = sim("apply", str(backup), "--save")
    assert r.exit_code == 0, r.stderr
    assert "kp 7.0 -> 42.0" in r.stdout
    sim.sim("power-cycle", "3")
    assert (get(sim, 3, "kp"), get(sim, 3, "kd")) == ("42.0", "4.0")
    assert sim("diff", str(backup)).exit_code == 0


def test_muted_node_others_applied_exit_7(sim: Sim) -> None:
    """Node 4 muted: the others are applied and saved, exit 7, node 4 listed as unchanged."""
    Path("arm.yaml").write_text(
        "format: tkcli-bus\nversion: 1\nnodes:\n"
        + "".join(f"  {n}:\n    impedance: {{kp: 33.0}}\n" for n in range(1, 7)))
    assert sim.sim("set", "4", "mute=true").exit_code == 0
    r = sim("--timeout", "0.05", "apply", "arm.yaml", "--yes", "--save")
    assert r.exit_code == 7, r.stderr
    assert "node 4: FAILED" in r.stdout and "left: unchanged (nothing written)" in r.stdout
    assert "5 of 6 node(s) applied" in r.stderr and "node 4 failed" in r.stderr
    sim.sim("set", "4", "mute=false")
    for n in (1, 2, 3, 5, 6):
        assert get(sim, n, "kp") == "33.0"
    assert get(sim, 4, "kp") == "20.0"


def test_mid_apply_failure_reports_state_left(sim: Sim, isolated: Path) -> None:
    """A node going silent after its first write: others done; it reports written, not saved."""
    from tkcli.device.model import load_model
    from tkcli.link import BusConfig, Link
    from tkcli.ops import apply as A
    from tkcli.ops.profiles import load_file
    from tkcli.sim.session import sim_session

    sim("scan")  # create the default bench
    Path("f.yaml").write_text("format: tkcli-bus\nversion: 1\nnodes:\n"
                              + "".join(f"  {n}:\n    mode: impedance\n"
                                        "    impedance: {kp: 60.0, kd: 2.0}\n"
                                        for n in (1, 2, 3)))
    model = load_model()
    with sim_session(sim.state, model, name=sim.channel + "-lib") as bench:
        link = Link(BusConfig("sim", bench.name, bench.state.bitrate, 0.05, simulated=True),
                    model)
        link.open()
        try:
            plan = A.make_plan(link, load_file("f.yaml", model), None, save=True)
            real_write = link.write

            def write(node: int, param: object, value: object) -> None:
                real_write(node, param, value)  # type: ignore[arg-type]
                if node == 2:
                    next(a for a in bench.actuators if a.state.node_id == 2).state.mute = True

            link.write = write  # type: ignore[method-assign]
            results, interrupted = A.execute(link, plan, backup_dir=isolated / "b")
        finally:
            link.close()
    assert not interrupted
    by = {r.node_id: r for r in results}
    assert by[1].status == by[3].status == "applied" and by[1].saved and by[3].saved
    assert by[2].status == "failed" and not by[2].saved and by[2].written == ["kp"]
    assert by[2].left_in() == ("wrote kp; not written: kd, control_mode; "
                               "NOT saved (the written values are lost at the next reset)")


def test_pinned_serial_mismatch_skips_that_node(sim: Sim) -> None:
    """A node holding another actuator than its pin is skipped; the rest applied; exit 7."""
    path = dump_all(sim)
    doc = yaml.safe_load(path.read_text())
    doc["nodes"][2]["serial"] = 99
    for n in doc["nodes"].values():
        n["impedance"]["kd"] = 2.0
    path.write_text(yaml.safe_dump(doc))
    r = sim("apply", "bus.yaml", "--yes")
    assert r.exit_code == 7
    assert "node 2: SKIPPED: serial" in r.stdout and "pin 99" in r.stdout
    assert get(sim, 2, "kd") == "1.5" and get(sim, 1, "kd") == "2.0"
    r = sim("diff", "bus.yaml", "--nodes", "2")
    assert r.exit_code == 9 and "serial" in r.stdout


def test_multi_node_apply_needs_yes_off_a_terminal(sim: Sim, recorder: Recorder) -> None:
    """Several nodes without --yes off a TTY: exit 2 with the hint, before the first frame."""
    dump_all(sim)
    recorder.clear()
    r = sim("apply", "bus.yaml")
    assert r.exit_code == 2 and "--yes" in r.stderr
    assert recorder.tool_frames() == []
    assert sim("apply", "bus.yaml", "--nodes", "3").exit_code == 0  # one node: no question


def test_gain_profile_applies_to_nodes(sim: Sim) -> None:
    """apply soft --nodes 1-2 writes the soft gains there; diff of the profile is then 0."""
    r = sim("apply", "soft", "--yes")
    assert r.exit_code == 2 and "--nodes" in r.stderr
    r = sim("apply", "soft", "--nodes", "1-2", "--yes")
    assert r.exit_code == 0, r.stderr
    assert (get(sim, 1, "kp"), get(sim, 2, "kd"), get(sim, 3, "kp")) == ("5.0", "0.5", "20.0")
    assert sim("diff", "soft", "--nodes", "1-2").exit_code == 0
    assert sim("diff", "stiff", "--nodes", "1").exit_code == 9


def test_mode_and_heartbeat_applied(sim: Sim) -> None:
    """The example arm file sets mode, heartbeat and gains on all six nodes; diff is 0."""
    r = sim("apply", "arm-6dof", "--yes")
    assert r.exit_code == 0, r.stderr
    assert get(sim, 2, "control_mode") == "impedance"
    assert get(sim, 5, "heartbeat") == "100"
    assert sim("diff", "arm-6dof").exit_code == 0


def test_baud_difference_is_refused_pointing_at_set_baud(sim: Sim, recorder: Recorder) -> None:
    """A file with another baud: diff 9, apply exit 2 naming set-baud, nothing written."""
    Path("b.yaml").write_text("format: tkcli-bus\nversion: 1\nnodes:\n"
                              "  3:\n    baud: 500k\n    impedance: {kp: 10}\n"
                              "  4:\n    impedance: {kp: 10}\n")
    r = sim("diff", "b.yaml")
    assert r.exit_code == 9 and "node 3: baud: device 1M, file 500k" in r.stdout
    recorder.clear()
    r = sim("apply", "b.yaml", "--yes")
    assert r.exit_code == 2
    assert "tkcli set-baud 3 500k" in r.stderr and "nothing was written" in r.stderr
    assert downloads(recorder) == []


def test_apply_json_is_one_document_per_node_status(sim: Sim) -> None:
    """apply --json: one document; per node status, changes with written/verified, saved."""
    dump_all(sim)
    sim("sdo", "write", "1", "theta_ref", "0.5")
    r = sim("apply", "bus.yaml", "--nodes", "1,2", "--yes", "--save", "--json")
    assert r.exit_code == 0
    doc = r.json
    assert isinstance(doc, dict)
    n1, n2 = doc["nodes"]
    assert n1["status"] == "applied" and n1["saved"] is True and n1["backup"]
    assert n1["changes"] == [{"param": "theta_ref", "current": 0.5, "target": 0.0,
                              "current_display": "0.5", "target_display": "0.0",
                              "written": True, "verified": True}]
    assert n2["status"] == "unchanged" and n2["changes"] == []


def test_unreachable_node_in_diff(sim: Sim) -> None:
    """diff of a file naming a node that is not there: exit 9 naming it; all absent: exit 4."""
    Path("x.yaml").write_text("format: tkcli-bus\nversion: 1\nnodes:\n  3: {}\n  9: {}\n")
    r = sim("--timeout", "0.05", "diff", "x.yaml")
    assert r.exit_code == 9 and "node 9: no answer" in r.stdout
    Path("y.yaml").write_text("format: tkcli-bus\nversion: 1\nnodes:\n  9: {}\n")
    assert sim("--timeout", "0.05", "diff", "y.yaml").exit_code == 4


def test_help_has_examples() -> None:
    """dump, diff and apply each show an example in -h."""
    from conftest import invoke

    for cmd in ("dump", "diff", "apply"):
        r = invoke(cmd, "-h")
        assert r.exit_code == 0 and "Examples:" in r.stdout and "tkcli -i sim" in r.stdout


def test_plan_warns_when_a_drive_is_enabled(sim: Sim) -> None:
    """An enabled joint is flagged in the plan: its new gains act at once."""
    sim("scan")
    assert sim.sim("set", "2", "enabled=true").exit_code == 0
    r = sim("apply", "stiff", "--nodes", "1,2", "--dry-run")
    assert r.exit_code == 0, r.stderr
    line2 = next(ln for ln in r.stdout.splitlines() if ln.strip().startswith("node 2"))
    line1 = next(ln for ln in r.stdout.splitlines() if ln.strip().startswith("node 1"))
    assert "drive ENABLED" in line2 and "drive ENABLED" not in line1
    doc = sim("apply", "stiff", "--nodes", "2", "--dry-run", "--json").json
    assert doc["nodes"][0]["drive_state"] == "operation_enabled"  # type: ignore[index]


def test_ctrl_c_stops_at_a_safe_point_and_reports(sim: Sim, isolated: Path) -> None:
    """Ctrl-C during apply: the node at work finishes its write + read-back, the rest stop."""
    import _thread
    import threading

    from tkcli.device.model import load_model
    from tkcli.link import BusConfig, Link
    from tkcli.ops import apply as A
    from tkcli.ops.profiles import load_file
    from tkcli.sim.session import sim_session

    sim("scan")
    model = load_model()
    with sim_session(sim.state, model, name=sim.channel + "-lib") as bench:
        link = Link(BusConfig("sim", bench.name, bench.state.bitrate, 0.3, simulated=True),
                    model)
        link.open()
        try:
            plan = A.make_plan(link, load_file("stiff", model), [1, 2, 3], save=True)
            real_write = link.write
            fired = []

            def write(node: int, param: object, value: object) -> None:
                real_write(node, param, value)  # type: ignore[arg-type]
                if not fired:
                    fired.append(node)
                    _thread.interrupt_main()  # what Ctrl-C does to the main thread
                    assert stop.wait(5)  # the main thread has seen it

            link.write = write  # type: ignore[method-assign]
            stop = threading.Event()
            results, interrupted = A.execute(link, plan, backup_dir=isolated / "b", workers=1,
                                             stop=stop)
        finally:
            link.close()
    assert interrupted
    first, *rest = results
    assert first.status == "interrupted" and first.written == ["kp"] and not first.saved
    assert first.changes[0].verified  # its read-back ran: the stop came after it
    assert all(r.status == "interrupted" and r.written == [] for r in rest)
    assert rest[0].left_in() == "unchanged (nothing written)"
