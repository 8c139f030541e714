"""set-node-id: the verified node-ID transaction (DESIGN §5, §7)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import Recorder, Sim
from test_write import backups, load_backup, sim_node, writes

FAST = ("--timeout", "0.05")


def scan_ids(sim: Sim) -> dict[int, int]:
    """node ID -> serial, from `scan --json`."""
    r = sim("scan", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    assert isinstance(doc, dict)
    return {n["node_id"]: n["serial"] for n in doc["nodes"]}


def test_set_node_id_moves_the_node_and_survives_a_power_cycle(sim: Sim) -> None:
    """`set-node-id 1 9 --yes`: scan shows 9 with node 1's serial and no 1; after a
    power-cycle of 9 it is still 9."""
    serial = scan_ids(sim)[1]
    r = sim("set-node-id", "1", "9", "--yes")
    assert r.exit_code == 0, r.stderr
    assert f"node 1 (serial {serial}) is now node 9: verified" in r.stdout
    ids = scan_ids(sim)
    assert 1 not in ids and ids[9] == serial
    assert sim.sim("power-cycle", "9").exit_code == 0
    ids = scan_ids(sim)
    assert 1 not in ids and ids[9] == serial


def test_set_node_id_frame_exact(sim: Sim, recorder: Recorder) -> None:
    """Write 0x2001, read back, save 0x1010:1 'save', NMT reset to the old ID, boot-up on
    0x700+new, then serial and 0x2001 read on the new ID: in that order, nothing between."""
    r = sim("set-node-id", "1", "9", "--yes")
    assert r.exit_code == 0, r.stderr
    recorder.tool_frames()  # lets the last frames arrive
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
    # before anything was written, the new ID was probed (and found free)
    assert (0x609, "40 00 10 00 00 00 00 00") in seq[:start]


def test_set_node_id_to_an_id_in_use_writes_nothing(sim: Sim, recorder: Recorder) -> None:
    """`set-node-id 2 3 --yes` (3 is in use): exit 2, no write frame, node 2 unchanged."""
    r = sim("set-node-id", "2", "3", "--yes")
    assert r.exit_code == 2
    assert "node ID 3 is already in use" in r.stderr
    assert writes(recorder) == []
    assert sim_node(sim, 2)["pending_node_id"] == 2


def test_set_node_id_out_of_range_sends_nothing(sim: Sim, recorder: Recorder) -> None:
    """NEW_ID outside 1-63 (64, 0, 127, 'x') or equal to NODE: exit 2, zero frames."""
    for bad in ("64", "0", "127", "x"):
        r = sim("set-node-id", "2", bad, "--yes")
        assert r.exit_code == 2, bad
        assert "allowed: 1-63" in r.stderr
    r = sim("set-node-id", "2", "2", "--yes")
    assert r.exit_code == 2 and "already has ID 2" in r.stderr
    assert recorder.tool_frames() == []


def test_set_node_id_needs_yes_off_a_tty(sim: Sim, recorder: Recorder) -> None:
    """Without --yes off a terminal: exit 2 naming --yes, zero frames."""
    r = sim("set-node-id", "1", "9")
    assert r.exit_code == 2
    assert "--yes" in r.stderr
    assert recorder.tool_frames() == []


def test_node_that_does_not_come_back_is_exit_6_saying_where(sim: Sim) -> None:
    """A node that goes silent at the reset: exit 6, last seen at its old ID; it was saved."""
    serial = sim_node(sim, 2)["serial"]
    assert sim.sim("set", "2", "mute=on-reset").exit_code == 0
    r = sim(*FAST, "set-node-id", "2", "10", "--yes", "--boot-timeout", "0.05")
    assert r.exit_code == 6
    assert f"node 2 (serial {serial}) did not reappear at node ID 10" in r.stderr
    assert "last seen at node ID 2" in r.stderr
    a = sim_node(sim, 10)
    assert a["saved_node_id"] == 10 and a["mute"] is True
    r = sim(*FAST, "--json", "set-node-id", "3", "11", "--yes", "--boot-timeout", "0.05")
    assert r.exit_code == 0  # the other nodes are unaffected


def test_node_found_elsewhere_is_reported(sim: Sim, monkeypatch: pytest.MonkeyPatch) -> None:
    """A reset that never reaches the node: not at the new ID, so tkcli searches 1-127 and
    says where the node answers now (exit 6)."""
    from tkcli.link import Link

    serial = sim_node(sim, 5)["serial"]
    monkeypatch.setattr(Link, "nmt", lambda self, node_id, command: None)  # frame lost
    r = sim(*FAST, "--json", "set-node-id", "5", "12", "--yes", "--boot-timeout", "0.05")
    assert r.exit_code == 6
    assert "it answers at node ID 5 now" in r.stderr
    err = r.json["error"]  # type: ignore[index]
    assert err["found_at"] == [5] and err["serial"] == serial


def test_duplicate_old_id_is_refused(sim: Sim, recorder: Recorder) -> None:
    """Two devices at the old ID: an SDO write would hit both, so nothing is written."""
    assert sim.sim("init", "--duplicate", "1").exit_code == 0
    r = sim("set-node-id", "1", "9", "--yes")
    assert r.exit_code == 2
    assert "answered by 2 devices" in r.stderr
    assert writes(recorder) == []


def test_absent_node_is_exit_4(sim: Sim, recorder: Recorder) -> None:
    """An old ID nobody answers: exit 4, nothing written."""
    r = sim(*FAST, "set-node-id", "42", "9", "--yes")
    assert r.exit_code == 4
    assert "node 42 does not answer" in r.stderr
    assert writes(recorder) == []


def test_set_node_id_backup_has_the_old_configuration(sim: Sim, isolated: Path) -> None:
    """The backup before the change is a bus file of the node at its old ID."""
    serial = sim_node(sim, 4)["serial"]
    r = sim("set-node-id", "4", "20", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    assert isinstance(doc, dict)
    assert doc["verified"] is True and doc["boot_up_heard"] is True
    assert doc["old_node_id"] == 4 and doc["new_node_id"] == 20
    files = backups(isolated)
    assert [str(f) for f in files] == [doc["backup"]]
    b = load_backup(files[0])
    assert b["format"] == "tkcli-bus" and b["nodes"][4]["serial"] == serial


def test_failed_save_puts_the_old_id_back(sim: Sim, monkeypatch: pytest.MonkeyPatch) -> None:
    """A save the device refuses: exit 5 with the abort, 0x2001 written back, no reset."""
    from tkcli.errors import DeviceRefused
    from tkcli.ops import configure

    def refuse(link: object, node_id: int) -> None:
        raise DeviceRefused(f"node {node_id} refused write of 0x1010:1: SDO abort 0x06060000 "
                            "(Access failed due to a hardware error)", node=node_id,
                            abort_code=0x06060000)

    monkeypatch.setattr(configure, "save", refuse)
    r = sim("set-node-id", "3", "13", "--yes")
    assert r.exit_code == 5
    assert "SDO abort 0x06060000" in r.stderr
    assert "0x2001 = 3 was written back: node 3 keeps its ID" in r.stderr
    a = sim_node(sim, 3)
    assert a["pending_node_id"] == 3 and a["saved_node_id"] == 3
