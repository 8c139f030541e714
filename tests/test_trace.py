"""trace and --record: every frame of a command recorded, decoded back into its transactions.

The logs are the product's own (`--record` of real commands against the sim) or written
here with python-can's writers; decoding goes through `tkcli trace FILE`.
"""

from __future__ import annotations

import json
import os
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import FOREIGN_ID, Foreign, Recorder, Result, Sim, check_schema, invoke, plan_frames
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


def trace(*args: str | Path) -> Result:
    return invoke("trace", *[str(a) for a in args])


def events(path: Path, *args: str) -> list[dict[str, Any]]:
    """`trace FILE --json`: one schema-checked object per event."""
    r = trace(path, "--json", *args)
    assert r.exit_code == 0, r.stderr
    out = [json.loads(line) for line in r.stdout.splitlines()]
    for doc in out:
        check_schema(doc)
    return out


def sdo(evs: list[dict[str, Any]], node: int | None = None) -> list[dict[str, Any]]:
    return [e for e in evs if e["kind"] == "sdo" and (node is None or e["node_id"] == node)]


def writes(evs: list[dict[str, Any]], node: int) -> list[dict[str, Any]]:
    return [e for e in sdo(evs, node) if e["action"] == "write"]


def change_frames(evs: list[dict[str, Any]], node: int | None) -> list[str]:
    """The request frames of the writes of ``node`` (its NMT commands too), in order: what
    a dry run lists as the frames that change something. None: NMT broadcasts."""
    out: list[str] = []
    for e in evs:
        if e["kind"] == "nmt" and e["node_id"] == node:
            out += e["frames"]
        elif node is not None and e["kind"] == "sdo" and e["node_id"] == node and \
                e["action"] == "write":
            out += [f for f in e["frames"] if int(f.split("#")[0], 16) == 0x600 + node]
    return out


def planned(plan: dict[str, Any], node: int | None) -> list[str]:
    """The frames of a dry run's steps of ``node`` (None: the bus-wide ones) that change
    something, in order."""
    return plan_frames(plan, node) if node is not None else \
        [f for s in plan["steps"] if s["node_id"] is None and
         s["kind"] in ("write", "save", "restore", "nmt") for f in s["frames"]]


def write_log(path: Path, frames: list[tuple[float, int, bytes]], **flags: Any) -> Path:
    """A log in the format of ``path``'s extension, through python-can's own writer."""
    import can

    with can.Logger(str(path)) as log:
        for t, cob, data in frames:
            log.on_message_received(can.Message(timestamp=1_700_000_000.0 + t,
                                                arbitration_id=cob, data=data,
                                                is_extended_id=False, **flags))
    return path


def _reported(doc: Any, node: int | None = None) -> Iterator[tuple[int, str, Any]]:
    """(node, parameter, value on the wire) of every write a command's document reports."""
    if isinstance(doc, list):
        for item in doc:
            yield from _reported(item, node)
        return
    if not isinstance(doc, dict):
        return
    node = doc.get("node_id", node) if isinstance(doc.get("node_id"), int) else node
    assert node is None or isinstance(node, int)
    for c in doc.get("changes") or []:
        if c["written"] and node is not None:
            yield node, c["param"], c["value"]
    for cw in doc.get("controlwords") or []:
        if node is not None:
            yield node, "controlword", int(cw, 16)
    for key, value in doc.items():
        if key not in ("changes", "controlwords", "before", "values"):
            yield from _reported(value, node)


# -- --record, then trace: exactly the command's transactions ------------------------------


WRITE_COMMANDS = [
    ("set", (), ("set", "3", "kp=33", "kd=2.5", "--save")),
    ("set-impedance", (), ("set-impedance", "2-3", "--kp", "35", "--tau-sat", "60")),
    ("mode", (), ("mode", "2,4", "impedance", "--save")),
    ("save", (), ("save", "1-2")),
    ("restore-defaults", (), ("restore-defaults", "5")),
    ("faults --clear", ("inject", "3", "over-current", "--latch-only"),
     ("faults", "3", "--clear")),
    ("apply", (), ("apply", "stiff", "--nodes", "1,6", "--save")),
    ("nmt", (), ("nmt", "reset", "4")),
    ("nmt broadcast", (), ("nmt", "preop", "all", "--broadcast")),
    ("sdo write", (), ("sdo", "write", "3", "0x2011", "2.5")),
    ("set-node-id", (), ("set-node-id", "3", "9")),
    ("set-baud all", (), ("set-baud", "all", "500k")),
]


@pytest.mark.parametrize("name, setup, args", WRITE_COMMANDS, ids=[c[0] for c in WRITE_COMMANDS])
def test_record_then_trace_gives_exactly_the_commands_transactions(
        sim: Sim, tmp_path: Path, name: str, setup: tuple[str, ...],
        args: tuple[str, ...]) -> None:
    """Per node, the frames of the decoded writes and NMT commands are exactly the dry
    run's (so every one went out, in order, and nothing else changed anything); every
    transfer is paired and ok; each decoded value is the one the command reported."""
    if setup:
        assert sim.sim(*setup).exit_code == 0
    dry = sim(*args, "--dry-run", "--json")
    assert dry.exit_code == 0, dry.stderr
    plan = dry.json
    check_schema(plan)
    log = tmp_path / "run.log"
    r = sim("--record", log, *args, "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    done = r.json
    check_schema(done)
    evs = events(log)
    assert evs, "nothing was recorded"
    # every frame of the log is in exactly one event (--all: every heartbeat too)
    import can

    logged = [f"{m.arbitration_id:03X}#{bytes(m.data).hex().upper()}" if not m.is_error_frame
              else "000#" for m in can.LogReader(str(log))]
    assert sorted(f for e in events(log, "--all") for f in e["frames"]) == sorted(logged)
    for node in [None, *range(1, 10)]:
        assert change_frames(evs, node) == planned(plan, node), f"node {node}"
    assert any(planned(plan, n) for n in [None, *range(1, 10)])
    for e in sdo(evs):
        # every transfer paired; the only unanswered ones are probes of free IDs
        assert e["result"] == "ok" or (e["result"] == "no answer" and
                                       e["action"] == "read"), e["text"]
        assert e["action"] in ("read", "write"), e["text"]
    # the values: each write of a named parameter carries what the command reported
    reported = list(_reported(done))
    if name == "sdo write":
        reported = [(done["node_id"], done["name"], done["value"])]
    for node in range(1, 10):
        mine = [(node, p, v) for n, p, v in reported if n == node]
        seen = [(node, e["name"], e["raw"] if e["raw"] is not None else e["value"])
                for e in writes(evs, node)
                if e["name"] not in (None, "Save all parameters", "Restore all default "
                                                                  "parameters")]
        assert seen == mine, f"node {node}"


LSS_QUERIES = {0x51, 0x5A, 0x5B, 0x5C, 0x5D, 0x5E}  # fastscan, inquiries: change nothing


def lss_changes(evs: list[dict[str, Any]]) -> list[str]:
    """The frames of the decoded LSS master services that change something, and NMT."""
    return [f for e in evs if (e["kind"] == "lss" and e["from"] == "master" and
                               e["cs"] not in LSS_QUERIES) or e["kind"] == "nmt"
            for f in e["frames"]]


def test_record_of_lss_store_gives_its_lss_frames(sim: Sim, tmp_path: Path) -> None:
    assert sim.sim("init", "--factory", "3", "--lss", "--wire", "instant").exit_code == 0
    args = ("lss", "store", "24110042", "--lss-timeout", "0.001")
    assert sim("lss", "scan", "--lss-timeout", "0.001").exit_code == 0
    dry = sim(*args, "--dry-run", "--json")
    assert dry.exit_code == 0, dry.stderr
    log = tmp_path / "store.log"
    assert sim("--record", log, *args, "--yes").exit_code == 0
    evs = events(log)
    assert lss_changes(evs) == plan_frames(dry.json)
    assert [e["text"] for e in evs if e["kind"] == "lss" and e["from"] == "slave"] == [
        "LSS slave: switch state selective: confirmed",
        "LSS slave: store configuration: answer 0"]


def test_record_of_lss_assign_gives_its_lss_frames_and_the_node_it_made(
        sim: Sim, tmp_path: Path) -> None:
    """`lss assign`: the decoded LSS services that change something (and NMT) are the
    dry run's frames, in order; the confirmed configure node-ID names the device LSS
    selected (TK vendor), so the verify read at the new ID is node_id = 9 with no 0x1018:1
    read there."""
    assert sim.sim("init", "--factory", "3", "--lss", "--wire", "instant").exit_code == 0
    args = ("--timeout", "0.05", "lss", "assign", "24110042", "9", "--lss-timeout", "0.001")
    assert sim(*args[:2], "lss", "scan", "--lss-timeout", "0.001").exit_code == 0
    dry = sim(*args, "--dry-run", "--json")
    assert dry.exit_code == 0, dry.stderr
    check_schema(dry.json)
    log = tmp_path / "lss.log"
    r = sim("--record", log, *args, "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    evs = events(log)
    assert lss_changes(evs) == plan_frames(dry.json)
    (told,) = [e for e in evs if e["kind"] == "lss" and e.get("identity")]
    assert told["identity"] == "serial 24110042 (a TK-A80) is node 9 from now on"
    (node_id,) = [e for e in sdo(evs, 9) if e["object"] == "0x2001"]
    assert (node_id["name"], node_id["value"], node_id["result"]) == ("node_id", 9, "ok")
    assert not [e for e in sdo(evs, 9) if e["object"] == "0x1018:1"]


def test_record_of_commission_decodes_like_its_own_trace(sim: Sim, tmp_path: Path) -> None:
    """A commissioning by LSS (fastscan) with --record: the file decodes into the same
    transactions as the candump trace commission writes itself; error frames (the rate
    change) are error frames in both; every joint is known as a TK actuator from its
    fastscan, so its TK objects are named."""
    robot = tmp_path / "arm.yaml"
    robot.write_text("""\
tkcli-robot: 1
name: arm-01
bus: {interface: sim, bitrate: 500k}
factory: {node_id: unconfigured, bitrate: 1M}
defaults: {profile: default, mode: impedance, heartbeat: 100}
joints:
  a: {node_id: 1, model: TK-A80}
  b: {node_id: 2, model: TK-A80, kp: 35}
  c: {node_id: 3, model: TK-A80}
""", encoding="utf-8")
    assert sim.sim("init", "--factory", "3", "--lss", "--wire", "instant").exit_code == 0
    log = tmp_path / "run.log"
    r = sim("--timeout", "0.05", "--record", log, "commission", robot, "--lss-timeout",
            "0.001", "--records", tmp_path / "records", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    own = Path(r.json["files"]["trace"])

    def decoded(path: Path) -> list[tuple[str, int | None, str]]:
        return [(e["kind"], e["node_id"], e["text"]) for e in events(path)
                if e["kind"] in ("sdo", "nmt", "lss", "error")]

    mine, theirs = decoded(log), decoded(own)
    assert theirs and mine[-len(theirs):] == theirs  # --record also has what came before
    assert ("error", None, "error frame") in theirs  # the medium during the rate change
    assert not [e for e in events(own, "--kind", "raw")]
    told = [e["identity"] for e in events(log, "--kind", "lss") if e.get("identity")]
    assert sorted(int(t.split(" is node ")[1].split()[0]) for t in told) == [1, 2, 3]
    assert all("(a TK-A" in t for t in told)
    kp = [e for e in sdo(events(log), 2) if e["object"] == "0x2010" and
          e["action"] == "write"]
    assert kp and kp[0]["name"] == "kp" and kp[0]["value"] == 35.0


def test_recorded_transactions_read_the_same_in_every_format(sim: Sim,
                                                             tmp_path: Path) -> None:
    """--record FILE writes the format of its extension (python-can's writers); trace
    decodes the same transactions from each."""
    decoded = {}
    for ext in (".log", ".asc", ".blf", ".trc", ".csv"):
        assert sim.sim("init").exit_code == 0  # the same change each time
        log = tmp_path / f"run{ext}"
        r = sim("--record", log, "set-impedance", "3", "--kp", "35", "--yes")
        assert r.exit_code == 0, r.stderr
        decoded[ext] = [(e["kind"], e["node_id"], e["text"]) for e in events(log)
                        if e["kind"] == "sdo"]
    first = decoded[".log"]
    assert any("write kp (0x2010) = 35.0 Nm/rad: ok" in text for _, _, text in first)
    for ext, got in decoded.items():
        assert got == first, ext


def test_record_of_a_batch_has_every_lines_frames(sim: Sim, tmp_path: Path) -> None:
    script = tmp_path / "lines.tk"
    script.write_text("set 3 kp=33\nmode 4 torque --yes\n")
    log = tmp_path / "batch.log"
    r = sim("--record", log, "batch", script)
    assert r.exit_code == 0, r.stderr
    texts = [e["text"] for e in events(log) if e["kind"] == "sdo"]
    assert "write kp (0x2010) = 33.0 Nm/rad: ok" in texts
    assert "write control_mode (0x2020) = torque: ok" in texts


def test_record_survives_a_failing_command(sim: Sim, tmp_path: Path) -> None:
    """A command that fails (node 9 is absent: exit 4) still leaves its frames, the
    request that went unanswered included."""
    log = tmp_path / "fail.log"
    r = sim("--record", log, "--timeout", "0.05", "get", "9", "kp")
    assert r.exit_code == 4, r.stderr
    text = log.read_text()
    assert " 609#4018100400000000 T" in text  # sent, marked T; answers are R
    unanswered = [e for e in sdo(events(log), 9) if e["result"] != "ok"]
    assert unanswered and unanswered[0]["object"] == "0x1018:4"
    assert unanswered[0]["result"] in ("no answer", "abort")


def test_record_from_the_environment_keeps_mode_and_follows_a_symlink(
        sim: Sim, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "real.asc"
    target.write_text("old")
    target.chmod(0o640)
    link = tmp_path / "link.asc"
    link.symlink_to(target)
    monkeypatch.setenv("TKCLI_RECORD", str(link))
    r = sim("get", "3", "kp")
    assert r.exit_code == 0, r.stderr
    assert link.is_symlink() and (target.stat().st_mode & 0o777) == 0o640
    # the variable still set: a file trace opens no bus, so it records nothing over it
    shown = trace(link).stdout
    assert "read kp (0x2010) = 20.0 Nm/rad: ok" in shown and "write" not in shown
    assert "read kp" in trace(target).stdout
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_record_is_finished_on_ctrl_c(sim: Sim, tmp_path: Path) -> None:
    """A live trace with --record, ended by SIGINT (exit 0): the file is in place and
    holds the frames it showed (the first heartbeat's state change)."""
    import select
    import signal
    import subprocess
    import sys

    log = tmp_path / "live.asc"
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "-i", "sim", "-c", sim.channel,
                             "--record", str(log), "trace", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, TKCLI_SIM_STATE=str(sim.state)))
    try:
        assert proc.stdout is not None
        # the first heartbeat comes within its period; the bound only keeps a broken
        # trace from hanging the test (the pipe's buffer is empty before the first line)
        assert select.select([proc.stdout], [], [], 60)[0], "no event within the bound"
        first = json.loads(proc.stdout.readline())
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "trace interrupted" in err
    check_schema(first)
    shown = [first] + [json.loads(line) for line in rest.splitlines()]
    recorded = events(log, "--all")
    assert recorded and first["frames"][0] in [f for e in recorded for f in e["frames"]]
    assert len([f for e in recorded for f in e["frames"]]) >= len(shown)


@pytest.mark.parametrize("record, message", [
    ("run.txt", "unknown format '.txt'; allowed: .log, .asc, .blf, .trc, .csv"),
    ("dir.log", "is a directory"),
    ("new/dir/run.log", None),
])
def test_bad_record_target_is_refused_before_the_bus(sim: Sim, recorder: Recorder,
                                                     tmp_path: Path, record: str,
                                                     message: str | None) -> None:
    (tmp_path / "dir.log").mkdir()
    r = sim("--record", tmp_path / record, "set", "3", "kp=33")
    if message is None:  # a path whose directories do not exist yet: made
        assert r.exit_code == 0, r.stderr
        return
    assert r.exit_code == 2
    assert message in r.stderr
    assert recorder.tool_frames() == []


def test_record_of_a_bus_that_does_not_open_leaves_the_file_alone(tmp_path: Path) -> None:
    """The recording starts just before the bus opens; a bus that fails to open (here an
    unusable sim state file) leaves an earlier recording as it was, and no temp file."""
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    log = tmp_path / "keep.log"
    log.write_text("(1.0) can0 080# R\n")
    r = invoke("-i", "sim", "--sim-state", bad, "--record", log, "get", "3", "kp")
    assert r.exit_code == 2 and "not a usable sim state file" in r.stderr
    assert log.read_text() == "(1.0) can0 080# R\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".keep.log")] == []


def test_record_of_one_named_bus_and_refused_for_several(
        two_buses: Sim, bus_recorders: dict[str, Recorder], tmp_path: Path) -> None:
    """--bus hand --record: that bus's frames (its node 3 at 500k); --bus arm,hand
    --record is exit 2 before any frame (one file records one bus)."""
    log = tmp_path / "hand.log"
    r = two_buses.on("hand")("--record", log, "set", "3", "kp=33", "--yes")
    assert r.exit_code == 0, r.stderr
    assert "write kp (0x2010) = 33.0 Nm/rad: ok" in [e["text"] for e in sdo(events(log), 3)]
    for rec in bus_recorders.values():
        rec.clear()
    both = tmp_path / "both.log"
    r = two_buses.on("arm,hand")("--record", both, "get", "3", "kp")
    assert r.exit_code == 2 and "one file records one bus" in r.stderr
    assert not both.exists()
    assert [rec.tool_frames() for rec in bus_recorders.values()] == [[], []]


def test_record_with_a_file_trace_is_a_usage_error(tmp_path: Path) -> None:
    log = write_log(tmp_path / "a.log", [(0.0, 0x080, b"")])
    r = invoke("--record", tmp_path / "b.log", "trace", log)
    assert r.exit_code == 2
    assert "can.logconvert" in r.stderr


# -- what the decoder makes of it -------------------------------------------------------------


def test_segmented_upload_of_the_device_name_is_reassembled(sim: Sim, tmp_path: Path) -> None:
    log = tmp_path / "name.log"
    r = sim("--record", log, "sdo", "read", "3", "0x1008", "--json")
    assert r.exit_code == 0, r.stderr
    name = r.json["value"]
    assert len(name) > 4
    (read,) = [e for e in sdo(events(log), 3) if e["object"] == "0x1008"]
    assert read["segmented"] is True and read["size"] == len(name)
    assert read["value"] == name and read["result"] == "ok"
    assert len(read["frames"]) > 4  # initiate, its answer, then segment pairs
    assert f"read device_name (0x1008) = {name!r} [segmented, {len(name)} bytes]: ok" in \
        trace(log).stdout


def test_sdo_abort_is_decoded_with_its_text(sim: Sim, tmp_path: Path) -> None:
    log = tmp_path / "abort.log"
    assert sim("--record", log, "sdo", "read", "3", "0x2099").exit_code == 5
    (e,) = [e for e in sdo(events(log), 3) if e["object"] == "0x2099"]
    assert e["result"] == "abort" and e["abort_code"] == 0x06020000
    assert e["abort_code_hex"] == "0x06020000" and e["aborted_by"] == "device"
    assert "read 0x2099: abort 0x06020000 Object does not exist in the object dictionary" \
        in trace(log).stdout


# a fault latches EMCY_AFTER s of sim time after the bench starts: well after the tool's
# bus is open (the frame would go to nobody before), and well inside the watch
EMCY_AFTER, WATCH = "0.5", "2.5"
FAULTS = ["over-temperature", "over-voltage", "under-voltage", "over-current", "encoder",
          "fieldbus-timeout", "position-limit"]


def test_emcy_of_each_injected_fault_is_decoded_with_cause_and_recovery(
        sim: Sim, tmp_path: Path) -> None:
    """Each fault latches while a recorded `faults --watch` runs; the trace names the TK
    fault with its cause and recovery (the node's identity answer comes later in the log:
    trace reads identities from the whole file first)."""
    from tkcli.device.model import load_model

    model = load_model()
    assert sim.sim("init", "--nodes", "1-7").exit_code == 0
    for node, slug in enumerate(FAULTS, start=1):
        assert sim.sim("inject", node, slug, "--after", EMCY_AFTER).exit_code == 0
    log = tmp_path / "emcy.log"
    r = sim("--record", log, "faults", "all", "--watch", "--duration", WATCH, "--poll", "0")
    assert r.exit_code == 8, r.stderr
    evs = [e for e in events(log, "--kind", "emcy") if not e["reset"]]
    human = trace(log, "--kind", "emcy").stdout
    seen = {e["fault"]["slug"]: e for e in evs if e["fault"]}
    assert sorted(seen) == sorted(FAULTS)
    for slug, e in seen.items():
        fault = model.fault_by_name(slug)
        assert e["fault"]["cause"] == fault.cause and e["fault"]["recovery"] == fault.recovery
        assert f"TK fault {fault.hex} {fault.name}; cause: {fault.cause}; recovery: " \
               f"{fault.recovery}" in human
        assert e["error_register"] == fault.error_register


def test_emcy_of_older_firmware_forms_is_decoded(sim: Sim, tmp_path: Path) -> None:
    """Firmware that puts the TK code itself in the EMCY code (node 3: it is said so), and
    firmware that sends the CiA code alone (node 4: the TK fault found from it): the same
    TK fault."""
    from tkcli.device.model import load_model

    fault = load_model().fault_by_name("over-current")
    sim.set(3, "emcy_form=tk")
    sim.set(4, "emcy_form=bare")
    for node in (3, 4):
        assert sim.sim("inject", node, "over-current", "--after", EMCY_AFTER).exit_code == 0
    log = tmp_path / "emcy.log"
    r = sim("--record", log, "faults", "3,4", "--watch", "--duration", WATCH, "--poll", "0")
    assert r.exit_code == 8, r.stderr
    tk, bare = [e for e in events(log, "--kind", "emcy") if not e["reset"]]
    for em in (tk, bare):
        assert em["fault"]["slug"] == "over-current" and em["fault"]["cause"] == fault.cause
    assert tk["node_id"] == 3 and tk["form"] == "tk" and tk["error_code"] == fault.code
    assert tk["error_class"] is None and "(the TK code itself)" in tk["text"]
    assert bare["node_id"] == 4 and bare["form"] == "standard"
    assert bare["manufacturer_hex"] == "0000000000" and bare["error_class"] == "current"


def test_foreign_node_is_decoded_as_cia301_only(sim: Sim, foreign: Foreign,
                                                tmp_path: Path) -> None:
    """Another vendor's device whose 0x2010 collides with kp: its identity answers are
    named, its 0x2010 is bytes (never 'kp'), an EMCY of it is CiA 301 only."""
    log = tmp_path / "foreign.log"
    assert sim("--record", log, "scan").exit_code == 0
    assert sim("--record", tmp_path / "read.log", "sdo", "read", FOREIGN_ID,
               "0x2010").exit_code == 0
    evs = sdo(events(log), FOREIGN_ID)
    vendor = next(e for e in evs if e["object"] == "0x1018:1")
    assert vendor["value"] == "0x00000001"
    assert vendor["identity"] == (f"node {FOREIGN_ID} is not a TK actuator (vendor "
                                  "0x00000001): CiA 301 only")
    assert all(e["index"] < 0x2000 for e in evs)  # scan reads only CiA 301 objects there
    (raw,) = [e for e in sdo(events(tmp_path / "read.log"), FOREIGN_ID)
              if e["object"] == "0x2010"]
    assert raw["name"] is None and raw["dictionary"] == "raw" and raw["unit"] is None
    assert raw["value"] == foreign.value(0x2010).hex().upper()
    # a TK-looking EMCY of the foreign node is not taken as a TK fault
    emcy = tmp_path / "emcy.log"
    write_log(emcy, [(0.0, 0x600 + FOREIGN_ID, bytes.fromhex("4018100100000000")),
                     (0.001, 0x580 + FOREIGN_ID, bytes.fromhex("4318100101000000")),
                     (0.002, 0x80 + FOREIGN_ID, bytes.fromhex("1043090010000000"))])
    (em,) = events(emcy, "--kind", "emcy")
    assert em["fault"] is None and em["error_class"] == "temperature"
    assert em["form"] == "cia301"


def test_a_scans_probes_of_free_ids_are_one_event(sim: Sim, tmp_path: Path) -> None:
    log = tmp_path / "scan.log"
    assert sim("--record", log, "scan").exit_code == 0
    (sweep,) = [e for e in sdo(events(log)) if e["result"] == "no answer"]
    assert sweep["node_id"] is None and sweep["nodes"] == list(range(7, 128))
    assert sweep["text"] == ("read device_type (0x1000) of nodes 7-127: no answer "
                             "(121 nodes: free IDs, or silent)")
    assert [e["nodes"] for e in events(log, "--node", "50") if "nodes" in e] == \
        [list(range(7, 128))]
    st = json.loads(trace(log, "--stats", "--json").stdout)
    assert st["errors"] == {"sdo_unanswered_probes": 121}


def test_a_lone_unanswered_read_holds_nothing_back(tmp_path: Path) -> None:
    """An unanswered read, then only PDOs for a long time: they are not kept waiting
    (memory stays bounded), and the order stays the order of time."""
    frames = [(0.0, 0x605, bytes.fromhex("4000100000000000"))]
    frames += [(0.001 * i, 0x183, b"\x01\x02") for i in range(1, 3000)]
    r = trace(write_log(tmp_path / "lone.log", frames), "--json")
    docs = [json.loads(line) for line in r.stdout.splitlines()]
    assert docs[0]["kind"] == "sdo" and docs[0]["result"] == "no answer"
    assert [d["t"] for d in docs] == sorted(d["t"] for d in docs) and len(docs) == 3000


def test_unidentified_node_is_not_read_as_tk_unless_named(tmp_path: Path) -> None:
    """A kp write of node 3 with no identity answer in the log: bytes, with a hint; with
    --tk 3 it is kp = 35.0 Nm/rad."""
    log = write_log(tmp_path / "anon.log", [
        (0.0, 0x603, bytes.fromhex("2310200000000C42")),
        (0.001, 0x583, bytes.fromhex("6010200000000000"))])
    (e,) = events(log)
    assert e["name"] is None and e["value"] == "00000C42"
    assert "--tk 3" in e["note"]
    (e,) = events(log, "--tk", "3")
    assert e["name"] == "kp" and e["value"] == 35.0 and e["unit"] == "Nm/rad"
    assert e["text"] == "write kp (0x2010) = 35.0 Nm/rad: ok"


def test_node_id_change_carries_the_identity_by_serial(sim: Sim, tmp_path: Path) -> None:
    """After set-node-id 3 -> 9 the actuator answers its serial at 9: the trace knows it is
    the same TK actuator, so 0x2001 read back there is node_id = 9."""
    log = tmp_path / "id.log"
    assert sim("--record", log, "set-node-id", "3", "9", "--yes").exit_code == 0
    at9 = sdo(events(log), 9)
    serial = next(e for e in at9 if e["object"] == "0x1018:4")
    assert serial["identity"] == f"node 9 is serial {serial['value']}, seen before at " \
                                 "node 3 (a TK actuator)"
    (node_id,) = [e for e in at9 if e["object"] == "0x2001"]
    assert node_id["name"] == "node_id" and node_id["value"] == 9


def test_services_of_cia301_and_305(tmp_path: Path) -> None:
    """NMT, boot-up, heartbeat changes, SYNC, TIME, LSS, an error frame, other frames."""
    frames = [
        (0.000, 0x000, bytes([0x81, 0x05])),
        (0.001, 0x705, b"\x00"),
        (0.002, 0x705, b"\x7f"),
        (0.003, 0x705, b"\x7f"),  # no change: only with --all
        (0.004, 0x000, bytes([0x01, 0x00])),
        (0.005, 0x705, b"\x05"),
        (0.006, 0x080, b"\x07"),
        (0.007, 0x100, struct.pack("<IH", 3_600_000, 14_976)),
        (0.008, 0x7E5, bytes([0x11, 0x07, 0, 0, 0, 0, 0, 0])),
        (0.009, 0x7E4, bytes([0x11, 0x00, 0, 0, 0, 0, 0, 0])),
        (0.010, 0x7FF, b"\x01\x02"),
    ]
    log = write_log(tmp_path / "svc.log", frames)
    r = trace(log)
    assert r.exit_code == 0, r.stderr
    assert "  hb    node 5   boot-up" in r.stdout and "  sync  -        SYNC counter 7" in \
        r.stdout
    texts = [e["text"] for e in events(log)]
    assert texts == [
        "NMT reset (0x81) -> node 5", "boot-up", "heartbeat: pre-operational (was boot-up)",
        "NMT start (0x01) -> all nodes", "heartbeat: operational (was pre-operational)",
        "SYNC counter 7", "TIME 2025-01-01T01:00:00Z", "LSS master: configure node-ID 7",
        "LSS slave: configure node-ID: answer 0", "7FF#0102"]
    assert len(events(log, "--all", "--kind", "hb")) == 4
    assert [e["node_id"] for e in events(log, "--node", "5")] == [5, 5, 5, None, 5]
    assert [e["t"] for e in events(log, "--since", "0.0055", "--until", "0.0075")] == \
        [0.006, 0.007]


def test_pdo_through_a_mapping_written_in_the_trace(tmp_path: Path) -> None:
    """TPDO1 of a TK actuator: first through the TK EDS's default mapping, then mapped to
    statusword + position by SDO writes in the log (position in rad through the actuator
    model); a node not identified as TK: its bytes."""
    from tkcli.device.model import load_model

    am = load_model().models[0xA080]

    def write(t: float, index: int, sub: int, value: int, size: int) -> list[tuple[float, int,
                                                                                bytes]]:
        cmd = 0x23 | ((4 - size) << 2)
        return [(t, 0x601, struct.pack("<BHB", cmd, index, sub) + value.to_bytes(4, "little")),
                (t + 0.0001, 0x581, struct.pack("<BHB4x", 0x60, index, sub))]

    frames = [(0.0, 0x601, bytes.fromhex("4018100100000000")),
              (0.0001, 0x581, bytes.fromhex("431810014B050000")),
              (0.0002, 0x601, bytes.fromhex("4018100200000000")),
              (0.0003, 0x581, bytes.fromhex("4318100280A00000")),
              (0.0004, 0x181, struct.pack("<HB", 0x0237, 8)),  # the TK EDS's default
              (0.0005, 0x182, struct.pack("<HB", 0x0237, 8))]  # node 2: not identified
    frames += write(0.001, 0x1A00, 0, 0, 1) + write(0.002, 0x1A00, 1, 0x60410010, 4)
    frames += write(0.003, 0x1A00, 2, 0x60640020, 4) + write(0.004, 0x1A00, 0, 2, 1)
    frames += [(0.005, 0x181, struct.pack("<Hi", 0x0237, 1000)),
               (0.006, 0x181, b"\x37")]  # too short for the mapping
    pdos = events(write_log(tmp_path / "pdo.log", frames), "--kind", "pdo")
    assert [(x["name"], x["value"]) for x in pdos[0]["values"]] == \
        [("statusword", "0x0237"), ("op_mode_display", 8)]
    assert pdos[1]["values"] is None and pdos[1]["data_hex"] == "370208"
    assert "mapping unknown" in pdos[1]["text"]
    del pdos[1]
    v = pdos[1]["values"]
    assert [x["name"] for x in v] == ["statusword", "position"]
    assert v[0]["value"] == "0x0237" and v[0]["text"] == "0x0237 (Operation Enabled)"
    assert v[1]["value"] == round(am.position_to_si(1000), 6) and v[1]["unit"] == "rad"
    assert pdos[2]["values"] is None and "the mapping needs 6" in pdos[2]["problem"]


def test_unpaired_duplicate_and_unanswered_transfers(tmp_path: Path) -> None:
    frames = [
        (0.000, 0x583, bytes.fromhex("4310200000000C42")),  # answer, no request seen
        (0.010, 0x603, bytes.fromhex("4000100000000000")),
        (0.011, 0x583, bytes.fromhex("4300100092010200")),
        (0.012, 0x583, bytes.fromhex("4300100092010200")),  # a second device answers
        (0.020, 0x604, bytes.fromhex("4000100000000000")),  # never answered
        (2.000, 0x603, bytes.fromhex("2B17100064000000")),
        (2.001, 0x583, bytes.fromhex("8017100031000906")),
    ]
    evs = events(write_log(tmp_path / "odd.log", frames))
    got = [(e["node_id"], e["result"], e.get("duplicate", False)) for e in evs]
    assert got == [(3, "unpaired", False), (3, "ok", False), (3, "unpaired", True),
                   (4, "no answer", False), (3, "abort", False)]
    assert "two devices on node 3?" in evs[2]["detail"]
    assert evs[3]["detail"] == "no answer within 1 s"
    assert evs[4]["abort_code"] == 0x06090031 and evs[4]["value"] == 100
    st = json.loads(trace(tmp_path / "odd.log", "--stats", "--json").stdout)
    check_schema(st)
    assert st["errors"] == {"sdo_aborts": 1, "sdo_duplicate_answers": 1, "sdo_unanswered": 1}


def test_segmented_download_and_a_bad_toggle(tmp_path: Path) -> None:
    data = b"ABCDEFGHIJ"
    frames = [(0.0, 0x601, struct.pack("<BHBI", 0x21, 0x1008, 0, len(data))),
              (0.001, 0x581, struct.pack("<BHB4x", 0x60, 0x1008, 0)),
              (0.002, 0x601, b"\x00" + data[:7]),
              (0.003, 0x581, b"\x20" + b"\0" * 7),
              (0.004, 0x601, bytes([0x10 | (4 << 1) | 1]) + data[7:] + b"\0" * 4),
              (0.005, 0x581, b"\x30" + b"\0" * 7),
              # an upload whose second segment repeats the toggle bit
              (0.010, 0x601, struct.pack("<BHB4x", 0x40, 0x1008, 0)),
              (0.011, 0x581, struct.pack("<BHBI", 0x41, 0x1008, 0, 14)),
              (0.012, 0x601, b"\x60" + b"\0" * 7),
              (0.013, 0x581, b"\x00" + b"ABCDEFG"),
              (0.014, 0x601, b"\x70" + b"\0" * 7),
              (0.015, 0x581, b"\x01" + b"HIJKLMN")]
    evs = events(write_log(tmp_path / "seg.log", frames))
    assert evs[0]["action"] == "write" and evs[0]["segmented"] is True
    assert evs[0]["value"] == "ABCDEFGHIJ" and evs[0]["result"] == "ok"
    assert evs[1]["result"] == "invalid" and evs[1]["detail"] == "toggle bit not alternated"


@pytest.mark.parametrize("ext", [".log", ".asc", ".blf", ".trc", ".csv"])
def test_every_format_python_can_writes_is_read(tmp_path: Path, ext: str) -> None:
    frames = [(0.0, 0x603, bytes.fromhex("4018100400000000")),
              (0.0015, 0x583, bytes.fromhex("43181004FFE36F01")),
              (0.01, 0x703, b"\x7f")]
    evs = events(write_log(tmp_path / f"x{ext}", frames))
    assert [(e["kind"], e["t"]) for e in evs] == [("sdo", 0.0), ("hb", 0.01)]
    assert evs[0]["value"] == 24110079


def test_stats_bus_load_agrees_with_the_wire_time_of_the_frames(tmp_path: Path) -> None:
    """--stats: per node and kind counts; bus load within 5% of the frames' bits (each
    computed here bit by bit: CRC-15, stuffing, intermission) at the given bitrate."""
    frames: list[tuple[float, int, bytes]] = []
    for i in range(2000):  # 2 s at 1 kHz: SYNC, a TPDO and an SDO pair of node 2
        t = i / 1000
        frames.append((t, 0x080, b""))
        frames.append((t + 0.0001, 0x182, struct.pack("<Hi", 0x0237, i * 37)))
        if i % 4 == 0:
            frames.append((t + 0.0002, 0x602, bytes.fromhex("4030200000000000")))
            frames.append((t + 0.0003, 0x582, struct.pack("<BHBf", 0x43, 0x2030, 0, 25 + i)))
    log = write_log(tmp_path / "load.log", frames)
    rate = 250_000
    r = invoke("-b", "250k", "trace", log, "--stats", "--json", "--interval", "0.5")
    assert r.exit_code == 0, r.stderr
    st = r.json
    check_schema(st)
    assert st["frames"] == len(frames) and st["bitrate"] == rate
    nodes = {n["node_id"]: n["kinds"] for n in st["nodes"]}
    assert nodes[None] == {"sync": {"frames": 2000, "bytes": 0}}
    assert nodes[2] == {"pdo": {"frames": 2000, "bytes": 12000},
                        "sdo": {"frames": 1000, "bytes": 8000}}
    bits = sum(_wire_bits(cob, data) for _, cob, data in frames)
    duration = frames[-1][0] - frames[0][0]
    expected = 100 * bits / (rate * duration)
    assert abs(st["load_mean_pct"] - expected) <= 0.05 * expected
    assert len(st["load"]) == 4
    for bucket in st["load"]:
        inside = [f for f in frames if bucket["t"] <= f[0] < bucket["t"] + 0.5]
        want = 100 * sum(_wire_bits(c, d) for _, c, d in inside) / (rate * bucket["width_s"])
        assert abs(bucket["load_pct"] - want) <= 0.05 * want
    human = invoke("-b", "250k", "trace", log, "--stats").stdout
    assert "bus load at 250kbit/s: mean" in human
    assert "bitrate unknown" in invoke("trace", log, "--stats").stdout


def test_stats_bus_load_agrees_with_the_wire_time_sims_accounting() -> None:
    """A live trace --stats on the timed wire (DESIGN §8) while another controller sends
    4000 frames at 1 Mbit/s: the trace counts the bits the wire itself counted, and its
    bus load is the wire's busy time over the trace's span, within 5%."""
    import threading

    from tkcli.device.model import load_model
    from tkcli.link import BusConfig, Link
    from tkcli.ops import trace as job
    from tkcli.ops.job import JobContext
    from tkcli.sim.wire import Wire

    rate = 1_000_000
    wire = Wire(f"stats-{os.getpid()}", mode="timed")
    wire.start()
    link = Link(BusConfig("sim", wire.name, rate, simulated=True), load_model())
    link.opener = wire.open_port
    link.listen_only = True  # a listen-only port: the trace's adapter in silent mode
    link.open()
    try:
        ctx = JobContext(stop=threading.Event())
        stream = job.run(link, job.plan_live(link, job.Options(stats=True)), ctx)
        events: list[Any] = []
        reader = threading.Thread(target=lambda: events.extend(stream), daemon=True)
        reader.start()
        before = (wire.stats.frames, wire.stats.bits, wire.stats.busy_s)
        tester = wire.controller("tester", rate, queue_len=None)
        for i in range(4000):
            wire.send(tester, 0x181 + i % 6, struct.pack("<Hi", 0x0237, i * 977))
        deadline = time.monotonic() + 120  # only a broken wire takes this long
        while not (wire.idle() and link.quiet()) and time.monotonic() < deadline:
            time.sleep(0.01)
        frames, bits, busy = (a - b for a, b in zip(
            (wire.stats.frames, wire.stats.bits, wire.stats.busy_s), before))
        ctx.stop.set()
        reader.join(60)
    finally:
        link.close()
        wire.stop()
    from tkcli.render.trace import stats_doc

    result = stream.result
    doc = stats_doc(result)  # what --stats --json prints
    check_schema(doc)
    assert frames == 4000 == doc["frames"] == result.frames and doc["bitrate"] == rate
    assert doc["bits"] == bits
    wire_load = 100 * busy / result.duration_s
    assert abs(doc["load_mean_pct"] - wire_load) <= 0.05 * wire_load
    assert len(events) == 4000 and {e.kind for e in events} == {"pdo"}


def _wire_bits(cob: int, data: bytes) -> int:
    """A standard data frame on the wire, bit by bit (the test's own reckoning)."""
    bits = [0] + [(cob >> i) & 1 for i in range(10, -1, -1)] + [0, 0, 0]
    bits += [(len(data) >> i) & 1 for i in range(3, -1, -1)]
    for byte in data:
        bits += [(byte >> i) & 1 for i in range(7, -1, -1)]
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    bits += [(crc >> i) & 1 for i in range(14, -1, -1)]
    stuffed, run, last = 0, 0, None
    for b in bits:
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            stuffed += 1
            last, run = 1 - b, 1  # the stuff bit starts the next run
    return len(bits) + stuffed + 10 + 3


_COBS = [0x000, 0x080, 0x100, 0x7E4, 0x7E5, 0x181, 0x281, 0x201, 0x581, 0x582, 0x601, 0x602,
         0x701, 0x702, 0x081, 0x082, 0x7FF]
_SDO_HEADS = [0x40, 0x41, 0x43, 0x4B, 0x4F, 0x60, 0x70, 0x00, 0x10, 0x01, 0x11, 0x20, 0x30,
              0x23, 0x2B, 0x21, 0x80, 0xA0, 0xC0]


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from(_COBS), st.sampled_from(_SDO_HEADS),
                          st.sampled_from([0x1018, 0x2010, 0x1A00, 0x1008, 0x6041]),
                          st.binary(max_size=8), st.booleans()), max_size=60),
       st.booleans())
def test_any_frames_decode_into_schema_valid_events(tmp_path: Path, frames: list[Any],
                                                    tk: bool) -> None:
    """Garbage in (half-transfers, wrong toggles, short frames, odd NMT targets): every
    event is still a valid tkcli.trace/1 object and the command exits 0."""
    log = []
    for i, (cob, head, index, data, sdo_like) in enumerate(frames):
        if sdo_like and 0x581 <= cob <= 0x67F:
            data = bytes([head]) + struct.pack("<H", index) + (data + bytes(5))[:5]
        log.append((i * 0.001, cob, data))
    path = write_log(tmp_path / "fuzz.log", log)
    evs = events(path, *(("--tk", "all") if tk else ()))
    assert all(e["t"] >= 0 for e in evs)


# -- bad input ----------------------------------------------------------------------------------


def test_trace_refuses_b_auto_which_would_probe(sim: Sim, recorder: Recorder) -> None:
    r = sim("-b", "auto", "trace", "--until", "1")
    assert r.exit_code == 2 and "a trace sends nothing" in r.stderr
    assert recorder.tool_frames() == []


@pytest.mark.parametrize("args, message", [
    (("nothing.log",), "cannot read nothing.log"),
    (("x.pcap",), "allowed suffixes"),
    (("dir.log",), "is not a regular file"),
    (("fifo.log",), "is not a regular file"),
    (("bad.log",), "bad.log line 2: not a candump -L frame"),
    (("ok.log", "--kind", "sdo,bogus"), "unknown kind bogus; allowed: nmt, hb, sdo"),
    (("ok.log", "--since", "2", "--until", "1"), "--until 1 is before --since 2"),
    (("ok.log", "--until", "nan"), "not a finite number"),
])
def test_bad_trace_input_is_exit_2(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   args: tuple[str, ...], message: str) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "dir.log").mkdir()
    os.mkfifo(tmp_path / "fifo.log")
    (tmp_path / "bad.log").write_text("(1.0) can0 603#40\n(2.0) can0 60Z#40\n")
    write_log(tmp_path / "ok.log", [(0.0, 0x080, b"")])
    r = trace(*args)
    assert r.exit_code == 2, r.stdout + r.stderr
    assert message in r.stderr


def test_live_trace_of_the_sim_listens_and_sends_nothing(sim: Sim,
                                                         recorder: Recorder) -> None:
    """`-i sim trace --until`: listen-only on the sim's bus (its heartbeats), zero frames
    sent; --stats knows the bus's bitrate."""
    sim.set("1-6", "latency_ms=0")
    r = sim("trace", "--until", "0.3", "--stats", "--json")
    assert r.exit_code == 0, r.stderr
    assert "listening (nothing is sent) for 0.3 s" in r.stderr
    st = r.json
    check_schema(st)
    assert st["source"] == "live" and st["bitrate"] == 1_000_000 and st["simulated"] is True
    assert recorder.tool_frames() == []
    from tkcli import api

    with api.connect("sim", sim.channel, sim_state=sim.state, environ={}) as bus:
        stream = bus.trace(until=0.2)
        assert all(e.kind in ("hb", "emcy") for e in stream)
        assert stream.result.source == "live" and stream.result.failure() is None
        assert recorder.tool_frames() == []
        assert bus.get(3, "kp").readings[0].value == 20.0  # the bus sends again afterwards


def test_library_trace_of_a_file(sim: Sim, tmp_path: Path) -> None:
    """tkcli.api.trace: the same decoder from Python, no bus needed."""
    from tkcli import api

    log = tmp_path / "lib.log"
    assert sim("--record", log, "set", "3", "kp=33").exit_code == 0
    stream = api.trace(log, nodes=[3], kinds=["sdo"])
    texts = [e.fields["value_text"] for e in stream if e.fields["action"] == "write"]
    assert texts == ["33.0 Nm/rad"]
    assert stream.result.frames > 10 and stream.result.failure() is None
