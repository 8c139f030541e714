"""set-node-id: the verified node-ID transaction (DESIGN §5, §7), its guard and rollback."""

from __future__ import annotations

from pathlib import Path

import pytest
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
    stop_at,
)

FAST = ("--timeout", "0.05")
WRITE_ID_9 = bytes.fromhex("2f01200009000000")


@pytest.fixture(autouse=True)
def short_heartbeat(sim: Sim) -> None:
    """A 100 ms heartbeat: set-node-id listens one heartbeat period for the new ID."""
    sim.set("1-6", "heartbeat=100")


def ids(sim: Sim) -> dict[int, int]:
    """Active node ID -> serial of every simulated actuator."""
    return {a["node_id"]: a["serial"] for a in sim.nodes()}


def test_set_node_id_moves_the_node_and_survives_a_power_cycle(sim: Sim) -> None:
    serial = ids(sim)[1]
    r = sim("set-node-id", "1", "9", "--yes")
    assert r.exit_code == 0, r.stderr
    assert "SIMULATED" in r.stdout
    assert f"node 1 (serial {serial}) is now node 9: verified" in r.stdout
    now = ids(sim)
    assert 1 not in now and now[9] == serial
    assert sim.node(9)["saved_node_id"] == 9
    assert sim.sim("power-cycle", "9").exit_code == 0
    now = ids(sim)
    assert 1 not in now and now[9] == serial


def test_set_node_id_frame_exact(sim: Sim, recorder: Recorder) -> None:
    """Write 0x2001, read back, save 0x1010:1 'save', NMT reset to the OLD ID, boot-up on
    0x700+new, then serial and 0x2001 read on the new ID: in that order, nothing between."""
    r = sim("set-node-id", "1", "9", "--yes")
    assert r.exit_code == 0, r.stderr
    seq = [(cob, data.hex(" ")) for _, cob, data in recorder.frames
           if cob == 0 or 0x601 <= cob <= 0x67F or (cob == 0x709 and data == b"\x00")]
    start = seq.index((0x601, "2f 01 20 00 09 00 00 00"))
    assert seq[start:] == [
        (0x601, "2f 01 20 00 09 00 00 00"),  # write 0x2001 = 9
        (0x601, "40 01 20 00 00 00 00 00"),  # read back
        (0x601, "23 10 10 01 73 61 76 65"),  # 0x1010:1 = "save"
        (0x000, "81 01"),                    # NMT reset node, to the OLD ID
        (0x709, "00"),                       # boot-up on the new ID
        (0x609, "40 18 10 04 00 00 00 00"),  # serial on the new ID
        (0x609, "40 01 20 00 00 00 00 00"),  # 0x2001 on the new ID
    ]
    # before anything was written: the identity of node 1 first, and the new ID probed
    assert seq[0] == (0x601, "40 18 10 04 00 00 00 00")
    assert (0x609, "40 00 10 00 00 00 00 00") in seq[:start]


def test_frames_sent_equal_the_plan(sim: Sim, recorder: Recorder) -> None:
    """The dry run lists exactly the writes, the save and the NMT reset that are sent."""
    r = sim("set-node-id", "2", "12", "--dry-run", "--json")
    assert r.exit_code == 0, r.stderr
    plan = r.json
    check_schema(plan)
    assert recorder.sent() == []
    assert plan_frames(plan) == ["602#2F0120000C000000", "602#2310100173617665", "000#8102"]
    r = sim("set-node-id", "2", "12", "--yes")
    assert r.exit_code == 0, r.stderr
    assert recorder.sent() == plan_frames(plan)
    assert [s["kind"] for s in plan["steps"] if s["kind"] in ("listen", "wait", "note")] \
        == ["listen", "note", "listen", "wait", "note"]


def test_dry_run_human_names_the_sequence(sim: Sim, recorder: Recorder) -> None:
    r = sim("set-node-id", "1", "9", "--dry-run")
    assert r.exit_code == 0, r.stderr
    assert "dry run: nothing is sent" in r.stdout
    for text in ("601#2F01200009000000", "601#2310100173617665", "000#8101",
                 "wait up to 3 s for the boot-up 709#00", "one heartbeat period"):
        assert text in r.stdout
    assert recorder.sent() == []


def test_set_node_id_json(sim: Sim, isolated: Path) -> None:
    """--json: one document; the backup is a bus file of the node at its old ID."""
    serial = sim.node(4)["serial"]
    r = sim("set-node-id", "4", "20", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.set-node-id/1"
    assert doc["node_id"] == 4 and doc["new_node_id"] == 20 and doc["serial"] == serial
    assert doc["verified"] is True and doc["boot_up_heard"] is True
    assert doc["write"]["saved"] is True and doc["rollback"] is None
    assert doc["model"] == "TK-A40" and doc["error"] is None
    files = backups(isolated)
    assert [str(f) for f in files] == [doc["backup"]]
    b = load_backup(files[0])
    assert b["format"] == "tkcli-bus" and b["nodes"][4]["serial"] == serial


# -- before anything is written ------------------------------------------------------------


def test_new_id_in_use_writes_nothing(sim: Sim, recorder: Recorder) -> None:
    """`set-node-id 2 3` (3 is in use): exit 2 naming its serial, no write, node 2 unchanged."""
    r = sim("set-node-id", "2", "3", "--yes")
    assert r.exit_code == 2
    assert f"node ID 3 is already in use on sim (simulated actuators @ 1Mbit/s) (serial " \
           f"{sim.node(3)['serial']})" in r.stderr
    assert recorder.downloads() == []
    assert sim.node(2)["pending_node_id"] == 2


def test_a_stopped_node_is_not_taken_for_a_free_id(sim: Sim, recorder: Recorder) -> None:
    """A STOPPED node answers no SDO probe; its heartbeat shows the ID is taken."""
    assert sim("nmt", "stop", "3").exit_code == 0
    recorder.clear()
    r = sim("set-node-id", "2", "3", "--yes")
    assert r.exit_code == 2, r.stderr
    assert "node ID 3 is already in use" in r.stderr and "stopped" in r.stderr
    assert recorder.downloads() == []


@pytest.mark.parametrize("bad", ["64", "0", "127", "x"])
def test_new_id_out_of_range_sends_nothing(sim: Sim, recorder: Recorder, bad: str) -> None:
    r = sim("set-node-id", "2", bad, "--yes")
    assert r.exit_code == 2, bad
    assert "allowed: 1-63" in r.stderr and r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


def test_same_id_and_missing_yes_send_nothing(sim: Sim, recorder: Recorder) -> None:
    r = sim("set-node-id", "2", "2", "--yes")
    assert r.exit_code == 2 and "already has ID 2" in r.stderr
    r = sim("set-node-id", "1", "9")
    assert r.exit_code == 2 and "--yes" in r.stderr
    assert recorder.tool_frames() == []


def test_foreign_node_is_refused_with_zero_downloads(sim: Sim, recorder: Recorder,
                                                     foreign: Foreign) -> None:
    """Node 18 is another vendor's device whose 0x2001 means something else: exit 9."""
    before = foreign.value(0x2001)
    r = sim("set-node-id", FOREIGN_ID, "30", "--yes")
    assert r.exit_code == 9, r.stderr
    assert f"node {FOREIGN_ID} is not a TK actuator: vendor 0x00000001, product 0x00001234" \
        in r.stderr
    assert recorder.downloads() == []
    assert foreign.value(0x2001) == before
    r = sim("set-node-id", FOREIGN_ID, "30", "--yes", "--json")
    assert r.json["error"]["type"] == "not_tk"
    check_schema(r.json)


def test_shared_id_is_refused_naming_both_serials(sim: Sim, recorder: Recorder) -> None:
    """Two devices at the old ID: an SDO write would hit both, so nothing is written."""
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    r = sim("set-node-id", "3", "9", "--yes")
    assert r.exit_code == 9, r.stderr
    assert "node ID 3 is answered by 2 devices" in r.stderr
    assert all(str(s) in r.stderr for s in serials)
    assert recorder.downloads() == []


def test_absent_node_is_exit_4(sim: Sim, recorder: Recorder) -> None:
    r = sim(*FAST, "set-node-id", "42", "9", "--yes")
    assert r.exit_code == 4
    assert "node 42 did not answer" in r.stderr and "nothing was written" in r.stderr
    assert recorder.downloads() == []


def test_enabled_drive_is_not_reset_without_allow_enabled(sim: Sim,
                                                         recorder: Recorder) -> None:
    """The reset would drop the torque of an enabled drive: exit 9, nothing sent."""
    sim.set(3, "enabled=true")
    r = sim("set-node-id", "3", "13", "--yes")
    assert r.exit_code == 9, r.stderr
    assert "the drive of node(s) 3 is enabled" in r.stderr and "--allow-enabled" in r.stderr
    assert recorder.sent() == []
    r = sim("set-node-id", "3", "13", "--yes", "--allow-enabled")
    assert r.exit_code == 0, r.stderr
    assert sim.node(13)["serial"]


# -- failures before the reset: the old ID goes back -----------------------------------------


def test_refused_save_puts_the_old_id_back(sim: Sim, recorder: Recorder) -> None:
    """The device refuses the store (abort 0x06060000): exit 5 naming it, 0x2001 written
    back (no second save: the refused one stored nothing), no reset."""
    sim.set(3, "refuse_next_save=true")
    r = sim("set-node-id", "3", "13", "--yes")
    assert r.exit_code == 5, r.stderr
    assert "SDO abort 0x06060000" in r.stderr
    assert "0x2001 = 3 was written back: node 3 keeps its ID" in r.stderr
    assert recorder.nmt() == []
    writes = [f[2] for f in recorder.downloads(node=3)]
    assert writes == [bytes.fromhex("2f0120000d000000"), SAVE_BYTES,
                      bytes.fromhex("2f01200003000000")]
    a = sim.node(3)
    assert a["pending_node_id"] == 3 and a["saved_node_id"] == 3


def test_unconfirmed_save_is_overwritten_by_the_old_id(sim: Sim, recorder: Recorder) -> None:
    """A save whose answer is lost may have stored the new ID: the old one is written back
    and saved over it; exit 4, the first save never repeated."""
    sim.set(3, "refuse_next_save=silent")
    r = sim("set-node-id", "3", "13", "--yes", "--json")
    assert r.exit_code == 4, r.stderr
    doc = r.json
    check_schema(doc)
    result = doc["error"]["result"]
    check_schema(result)
    assert result["rollback"] == {"resave": True, "done": True, "error": None}
    assert "written back and saved: node 3 keeps its ID" in doc["error"]["message"]
    assert len(recorder.downloads(node=3, index=0x1010)) == 2  # the lost one, the rollback's
    assert recorder.nmt() == []
    a = sim.node(3)
    assert a["pending_node_id"] == 3 and a["saved_node_id"] == 3


def test_write_not_taken_is_exit_6_and_rolled_back(sim: Sim, recorder: Recorder) -> None:
    sim.set(2, "ignore_next_write=true")
    r = sim("set-node-id", "2", "10", "--yes")
    assert r.exit_code == 6, r.stderr
    assert "wrote 10 but read back 2" in r.stderr
    assert recorder.downloads(node=2, index=0x1010) == []
    assert recorder.nmt() == []
    assert sim.node(2)["saved_node_id"] == 2


def test_interrupt_before_the_save_rolls_back(sim: Sim, recorder: Recorder,
                                             isolated: Path) -> None:
    """Ctrl-C (the job's stop event) after the write: the read-back still goes out, the save
    does not, the old ID is written back; exit 130 with what was done; no reset."""
    from tkcli.ops import node_id

    with sim.link() as link:
        plan = node_id.plan(link, 2, 10)
        result = node_id.run(link, plan, stop_at("save", isolated / "b"))
    err = result.failure()
    assert err is not None and err.exit_code == 130
    assert "0x2001 = 2 was written back: node 2 keeps its ID" in err.message
    assert result.rollback is not None and result.rollback.done
    assert not result.rollback.resave and not result.reset_sent
    assert recorder.downloads(node=2, index=0x1010) == []
    assert recorder.nmt() == []
    assert [f[2][:2] for f in recorder.requests(2)][-4:] == [
        b"\x2f\x01", b"\x40\x01", b"\x2f\x01", b"\x40\x01"]  # write, read back, twice
    a = sim.node(2)
    assert a["pending_node_id"] == 2 and a["saved_node_id"] == 2
    assert len(list((isolated / "b").glob("*.yaml"))) == 1  # where the caller said
    assert backups(isolated) == []


def test_interrupt_before_anything_is_written(sim: Sim, recorder: Recorder) -> None:
    from tkcli.ops import node_id

    with sim.link() as link:
        result = node_id.run(link, node_id.plan(link, 2, 10), stop_at("write"))
    err = result.failure()
    assert err is not None and err.exit_code == 130
    assert "nothing was written: node 2 keeps its ID" in err.message
    assert recorder.downloads() == []


# -- after the reset: verified, or found -----------------------------------------------------


def test_node_that_does_not_come_back_is_exit_6_saying_where(sim: Sim) -> None:
    """A node that goes silent at the reset: exit 6, last seen at its old ID; it was saved."""
    serial = sim.node(2)["serial"]
    sim.set(2, "mute=on-reset")
    r = sim("set-node-id", "2", "10", "--yes", "--boot-timeout", "0.05")
    assert r.exit_code == 6, r.stderr
    assert f"node 2 (serial {serial}) did not reappear at node ID 10" in r.stderr
    assert "last seen at node ID 2 before the reset" in r.stderr
    a = sim.node(10)
    assert a["saved_node_id"] == 10 and a["mute"] is True
    r = sim("set-node-id", "3", "11", "--yes")
    assert r.exit_code == 0, r.stderr  # the other nodes are unaffected


def test_lost_reset_finds_the_node_at_its_old_id(sim: Sim) -> None:
    """The NMT frame never reaches the node: not at the new ID, so tkcli searches 1-127 and
    says where it answers now, and that it moves at its next reset (exit 6)."""
    serial = sim.node(5)["serial"]
    sim.set(5, "drop_next_nmt=true")
    r = sim("--json", "set-node-id", "5", "12", "--yes", "--boot-timeout", "0.05")
    assert r.exit_code == 6, r.stderr
    assert "it answers at node ID 5 now" in r.stderr
    assert "moves to 12 at its next reset" in r.stderr
    err = r.json["error"]
    check_schema(r.json)
    check_schema(err["result"])
    assert err["found_at"] == [5] and err["serial"] == serial
    assert err["result"]["reset_sent"] is True and err["result"]["verified"] is False
    assert sim("nmt", "reset", "5").exit_code == 0  # as the hint says
    assert sim.node(12)["serial"] == serial


def test_write_to_frame_counts(sim: Sim, recorder: Recorder) -> None:
    """One write of the new ID, one save, one reset: nothing is retried."""
    assert sim("set-node-id", "1", "9", "--yes").exit_code == 0
    assert [f[2] for f in recorder.downloads(node=1, index=0x2001)] == [WRITE_ID_9]
    assert len(recorder.downloads(node=1, index=0x1010)) == 1
    assert [f[2] for f in recorder.nmt()] == [bytes([0x81, 1])]
