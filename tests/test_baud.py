"""set-baud: one coordinated, verified bitrate change that rolls back before the reset."""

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

ALL = [1, 2, 3, 4, 5, 6]
NEW_500K = bytes.fromhex("2f02200001000000")
OLD_1M = bytes.fromhex("2f02200002000000")


def rates(sim: Sim) -> dict[int, tuple[int, int, int]]:
    """node ID -> (active, RAM, EEPROM) baud index, from the sim's hidden state."""
    return {a["node_id"]: (a["baud"], int(a["ram"]["baud"]), int(a["eeprom"]["baud"]))
            for a in sim.nodes()}


def unchanged(sim: Sim) -> bool:
    return all(v == (2, 2, 2) for v in rates(sim).values())


def test_set_baud_all_moves_every_node_to_the_new_rate(sim: Sim) -> None:
    """`set-baud all 500k --yes`: every node is verified at 500k, saved; the user is told
    which -b to use."""
    r = sim("set-baud", "all", "500k", "--yes")
    assert r.exit_code == 0, r.stderr
    assert "SIMULATED" in r.stdout
    assert r.stdout.count("verified at 500kbit/s") == 6
    assert "use -b 500k (or TKCLI_BITRATE=500k)" in r.stderr
    assert all(v == (1, 1, 1) for v in rates(sim).values())
    sim.sim("power-cycle", "all")
    assert all(v == (1, 1, 1) for v in rates(sim).values())  # saved, not just active


def test_set_baud_and_back_json(sim: Sim) -> None:
    """From 500k back to 1M with `-b 500k`; the tool reopens and verifies at 1M."""
    assert sim("set-baud", "all", "500k", "--yes").exit_code == 0
    r = sim("-b", "500k", "set-baud", "all", "1M", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.set-baud/1"
    assert doc["reopened"] is True and doc["use_bitrate"] == "1M" and doc["all"] is True
    assert doc["old_bitrate"] == 500_000 and doc["bitrate"] == 1_000_000
    assert [n["verified"] for n in doc["nodes"]] == [True] * 6
    assert [n["old_index"] for n in doc["nodes"]] == [1] * 6
    assert unchanged(sim)


def test_frames_sent_equal_the_plan(sim: Sim, recorder: Recorder) -> None:
    """Writes, saves and resets sent are exactly the dry run's, in its order: all writes,
    then all saves, then all resets."""
    r = sim("set-baud", "all", "250k", "--dry-run", "--json")
    assert r.exit_code == 0, r.stderr
    plan = r.json
    check_schema(plan)
    assert recorder.sent() == []
    planned = plan_frames(plan)
    assert planned[:6] == [f"60{n}#2F02200000000000" for n in ALL]
    assert planned[6:12] == [f"60{n}#2310100173617665" for n in ALL]
    assert planned[12:] == [f"000#81{n:02X}" for n in ALL]
    r = sim("set-baud", "all", "250k", "--yes")
    assert r.exit_code == 0, r.stderr
    sent = recorder.sent()
    for n in ALL:
        mine = [f for f in sent if f.startswith(f"{0x600 + n:03X}#")
                or (f.startswith("000#") and f.endswith(f"{n:02X}"))]
        assert mine == plan_frames(plan, n)
    assert sorted(sent) == sorted(planned)
    first_save = min(i for i, f in enumerate(sent) if f.endswith("2310100173617665"))
    assert all(i < first_save for i, f in enumerate(sent) if "#2F0220" in f)
    assert sent[-6:] == planned[12:]


def test_one_node(sim: Sim) -> None:
    """`set-baud 3 500k`: node 3 moves, the others stay at 1M; the hint names node 3."""
    r = sim("set-baud", "3", "500k", "--yes")
    assert r.exit_code == 0, r.stderr
    assert "node(s) 3 now talk at 500kbit/s: reach them with -b 500k" in r.stderr
    now = rates(sim)
    assert now[3] == (1, 1, 1)
    assert all(now[n] == (2, 2, 2) for n in ALL if n != 3)


def test_rate_by_index_and_already_there(sim: Sim, recorder: Recorder) -> None:
    """RATE may be the index; asking for the rate every node has writes nothing."""
    r = sim("set-baud", "all", "2", "--yes")
    assert r.exit_code == 0, r.stderr
    assert "every node is already at 1Mbit/s; nothing to do" in r.stdout
    assert recorder.sent() == []
    r = sim("set-baud", "all", "1M", "--yes", "--json")
    check_schema(r.json)
    assert r.json["changed"] is False and r.json["use_bitrate"] is None


@pytest.mark.parametrize("rate", ["125k", "3", "fast", "800k"])
def test_bad_rate_is_exit_2_and_sends_nothing(sim: Sim, recorder: Recorder, rate: str) -> None:
    r = sim("set-baud", "all", rate, "--yes")
    assert r.exit_code == 2
    assert "allowed: 250k (0), 500k (1), 1M (2)" in r.stderr
    assert recorder.tool_frames() == []


def test_needs_yes_off_a_tty(sim: Sim, recorder: Recorder) -> None:
    """Without --yes off a terminal: exit 2 naming --yes, zero frames (one node too)."""
    for nodes in ("all", "3"):
        r = sim("set-baud", nodes, "500k")
        assert r.exit_code == 2
        assert "--yes" in r.stderr
    assert recorder.tool_frames() == []


def test_backups_before_the_change(sim: Sim, isolated: Path) -> None:
    """One backup per node, each a bus file with the old baud."""
    assert sim("set-baud", "1-2", "250k", "--yes").exit_code == 0
    files = backups(isolated)
    assert len(files) == 2
    docs = [load_backup(f) for f in files]
    assert sorted(n for d in docs for n in d["nodes"]) == [1, 2]
    assert all(e["baud"] == "1M" for d in docs for e in d["nodes"].values())
    assert rates(sim)[1] == (0, 0, 0)


def test_socketcan_rate_is_set_by_the_os(sim: Sim) -> None:
    """On socketcan python-can cannot set the interface's rate: the plan ends with the
    exact ip link lines after the resets, instead of reopening and verifying.

    (No vcan here: the plan of a sim bus is given the commands a socketcan link gets.)"""
    import dataclasses

    from tkcli.ops import baud

    lines = baud.os_commands("can1", 250_000)
    assert lines == ["ip link set can1 down", "ip link set can1 type can bitrate 250000",
                     "ip link set can1 up"]
    assert "socketcan" in baud.OS_CONFIGURED
    with sim.link() as link:
        plan = dataclasses.replace(baud.plan(link, [1, 2], 0), os_commands=tuple(lines))
    kinds = [s.kind for s in plan.steps]
    assert "reopen" not in kinds and "poll" not in kinds
    assert kinds[-3:] == ["nmt", "nmt", "note"]
    assert "; ".join(lines) in plan.steps[-1].text


# -- the identity guard ------------------------------------------------------------------------


def test_all_with_a_foreign_device_is_refused(sim: Sim, recorder: Recorder,
                                              foreign: Foreign) -> None:
    """`all` would cut off a device tkcli cannot move: exit 9 naming it, nothing written."""
    r = sim("set-baud", "all", "500k", "--yes")
    assert r.exit_code == 9, r.stderr
    assert f"node {FOREIGN_ID} is not a TK actuator: vendor 0x00000001" in r.stderr
    assert "would cut it off" in r.stderr and "nothing was written" in r.stderr
    assert recorder.downloads() == []
    assert unchanged(sim)
    r = sim("set-baud", "all", "500k", "--yes", "--json")
    assert r.json["error"]["type"] == "not_tk" and r.json["error"]["foreign"] == [FOREIGN_ID]
    check_schema(r.json)


def test_a_generic_device_stops_set_baud_all(sim: Sim, recorder: Recorder) -> None:
    assert sim.sim("init", "--generic", "20").exit_code == 0
    r = sim("set-baud", "all", "500k", "--yes")
    assert r.exit_code == 9
    assert "node 20 is not a TK actuator: vendor 0x000000A5" in r.stderr
    assert recorder.downloads() == []


def test_a_named_foreign_node_is_refused(sim: Sim, recorder: Recorder,
                                         foreign: Foreign) -> None:
    before = foreign.value(0x2002)
    r = sim("set-baud", f"3,{FOREIGN_ID}", "500k", "--yes")
    assert r.exit_code == 9, r.stderr
    assert f"node {FOREIGN_ID} is not a TK actuator" in r.stderr
    assert recorder.downloads() == []
    assert foreign.value(0x2002) == before
    r = sim("set-baud", "1-6", "500k", "--yes")  # naming the TK nodes is the user's choice
    assert r.exit_code == 0, r.stderr
    assert recorder.downloads(node=FOREIGN_ID) == []


def test_shared_id_is_refused_naming_both_serials(sim: Sim, recorder: Recorder) -> None:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    for nodes in ("all", "3"):
        r = sim("set-baud", nodes, "500k", "--yes")
        assert r.exit_code == 9, r.stderr
        assert "node ID 3 is answered by 2 devices" in r.stderr
        assert all(str(s) in r.stderr for s in serials)
    assert recorder.downloads() == []


def test_enabled_drive_is_refused(sim: Sim, recorder: Recorder) -> None:
    sim.set(4, "enabled=true")
    r = sim("set-baud", "all", "500k", "--yes")
    assert r.exit_code == 9, r.stderr
    assert "the drive of node(s) 4 is enabled" in r.stderr
    assert recorder.sent() == []


# -- failures before the reset: everything rolls back ----------------------------------------


def test_muted_node_stops_the_job_before_any_write(sim: Sim, recorder: Recorder) -> None:
    """One named node does not answer: exit 7 (the others answered), nothing written."""
    sim.set(4, "mute=true")
    r = sim("set-baud", "1-6", "500k", "--yes")
    assert r.exit_code == 7, r.stderr
    assert "node 4" in r.stderr and "nothing was written" in r.stderr
    assert recorder.downloads() == []
    sim.set(4, "mute=false")
    assert unchanged(sim)


def test_refused_save_rolls_every_node_back(sim: Sim, recorder: Recorder) -> None:
    """Node 5 refuses the save while the others save the new index: every node gets the old
    index written back, saved again where the new one was stored; no reset; exit 7."""
    sim.set(5, "refuse_next_save=true")
    r = sim("set-baud", "all", "500k", "--yes")
    assert r.exit_code == 7, r.stderr
    assert "0x06060000" in r.stderr
    assert "has its old index back: nothing was changed" in r.stderr
    assert r.stdout.count("rolled back: still 1Mbit/s (index 2)") == 6
    assert recorder.nmt() == []
    for n in ALL:
        mine = [f[2] for f in recorder.downloads(node=n)]
        resave = [] if n == 5 else [SAVE_BYTES]
        assert mine == [NEW_500K, SAVE_BYTES, OLD_1M, *resave]
    assert unchanged(sim)
    sim.sim("power-cycle", "all")
    assert unchanged(sim)


def test_write_not_taken_rolls_back_without_a_save(sim: Sim, recorder: Recorder) -> None:
    """A read-back mismatch on node 2: exit 7, no save at all, old index everywhere."""
    sim.set(2, "ignore_next_write=true")
    r = sim("set-baud", "all", "500k", "--yes", "--json")
    assert r.exit_code == 7, r.stderr
    check_schema(r.json)
    check_schema(r.json["error"]["result"])
    assert "wrote 1 (500k) but read back 2 (1M)" in r.json["error"]["message"]
    assert recorder.downloads(index=0x1010) == []
    assert recorder.nmt() == []
    assert unchanged(sim)


def test_interrupt_while_saving_rolls_back(sim: Sim, recorder: Recorder,
                                          isolated: Path) -> None:
    """Ctrl-C (the job's stop event) as the saves start: no save goes out, every node gets
    its old index back, no reset; exit 130 with a per-node account."""
    from tkcli.ops import baud

    with sim.link() as link:
        plan = baud.plan(link, None, 0)
        result = baud.run(link, plan, stop_at("save", isolated / "b"))
    err = result.failure()
    assert err is not None and err.exit_code == 130
    assert "interrupted before the reset" in err.message
    assert err.message.count("rolled back: still 1Mbit/s (index 2)") == 6
    assert recorder.downloads(index=0x1010) == []
    assert recorder.nmt() == []
    assert unchanged(sim)


def test_interrupt_before_anything_is_written(sim: Sim, recorder: Recorder) -> None:
    from tkcli.ops import baud

    with sim.link() as link:
        result = baud.run(link, baud.plan(link, [1, 2], 1), stop_at("write"))
    err = result.failure()
    assert err is not None and err.exit_code == 130
    assert "unchanged: 1Mbit/s (index 2)" in err.message
    assert recorder.downloads() == []


# -- after the reset -----------------------------------------------------------------------


def test_node_silent_after_the_reset_is_exit_6_saying_where(sim: Sim) -> None:
    """A node that goes silent at the reset: exit 6 naming it and where it was last seen;
    the others are verified at the new rate."""
    sim.set(4, "mute=on-reset")
    r = sim("set-baud", "all", "500k", "--yes", "--boot-timeout", "0.5")
    assert r.exit_code == 6, r.stderr
    assert "node(s) 4 did not answer at the new rate" in r.stderr
    assert "last seen at node ID 4, 1Mbit/s before the reset" in r.stderr
    assert r.stdout.count("verified at 500kbit/s") == 5


def test_node_still_at_the_old_rate_is_found_there(sim: Sim) -> None:
    """A node whose reset was lost still runs at 1M: tkcli looks there and says so."""
    sim.set(3, "drop_next_nmt=true")
    r = sim("--json", "set-baud", "all", "500k", "--yes", "--boot-timeout", "0.5")
    assert r.exit_code == 6, r.stderr
    assert "node 3: still answers at 1Mbit/s (old rate)" in r.stderr
    err = r.json["error"]
    check_schema(r.json)
    check_schema(err["result"])
    assert err["missing"] == [3]
    assert rates(sim)[3] == (2, 1, 1)  # pending: it moves at its next reset


def test_a_real_sigint_while_saving_rolls_back(sim: Sim, recorder: Recorder,
                                               isolated: Path) -> None:
    """A real SIGINT (as Ctrl-C sends it) during the job is the job's stop: same rollback.

    The signal is sent from the job's own progress event, so it arrives at a known point;
    a handler of the test's own catches it should the job not have one in place."""
    import os
    import signal

    from tkcli.ops import baud
    from tkcli.ops.job import Event, JobContext

    escaped: list[int] = []

    def send_sigint(event: Event) -> None:
        if event.data.get("phase") == "save":
            os.kill(os.getpid(), signal.SIGINT)

    previous = signal.signal(signal.SIGINT, lambda signum, frame: escaped.append(signum))
    try:
        with sim.link() as link:
            plan = baud.plan(link, [2, 3], 1)
            result = baud.run(link, plan, JobContext(events=send_sigint,
                                                     backup_dir=isolated / "b"))
    finally:
        signal.signal(signal.SIGINT, previous)
    assert escaped == []
    err = result.failure()
    assert err is not None and err.exit_code == 130
    assert recorder.downloads(index=0x1010) == [] and recorder.nmt() == []
    assert unchanged(sim)
