"""nmt: per node to TK actuators (identity first), the broadcast only with --broadcast, a
reset confirmed by its boot-up (DESIGN §3.1, §5)."""

from __future__ import annotations

import pytest
from conftest import FOREIGN_ID, Foreign, Recorder, Sim, check_schema, plan_frames, stop_at

FAST = ("--timeout", "0.05")


def nmt_frames(recorder: Recorder) -> list[str]:
    return [f"000#{f[2].hex().upper()}" for f in recorder.nmt()]


def test_reset_reports_the_boot_up(sim: Sim, recorder: Recorder) -> None:
    r = sim("nmt", "reset", "3")
    assert r.exit_code == 0, r.stderr
    assert "SIMULATED" in r.stdout
    assert "node 3: NMT reset sent; boot-up heard" in r.stdout
    assert nmt_frames(recorder) == ["000#8103"]
    assert (1_000_000, 0x703, b"\x00") in recorder.frames
    r = sim("nmt", "reset-comm", "3", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.nmt/1" and doc["boot_ups"] == [3]
    n = doc["nodes"][0]
    assert n["node_id"] == 3 and n["sent"] and n["boot_up_heard"] and n["identity_checked"]
    assert n["serial"] == sim.node(3)["serial"]


def test_start_stop_preop_change_the_state(sim: Sim, recorder: Recorder) -> None:
    assert sim("nmt", "start", "2").exit_code == 0
    assert sim.node(2)["nmt_state"] == "operational"
    assert sim("nmt", "preop", "2").exit_code == 0
    assert sim.node(2)["nmt_state"] == "pre-operational"
    r = sim("nmt", "stop", "2", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["boot_ups"] is None and r.json["nodes"][0]["boot_up_heard"] is None
    assert sim.node(2)["nmt_state"] == "stopped"
    assert nmt_frames(recorder) == ["000#0102", "000#8002", "000#0202"]


@pytest.mark.parametrize("args", [
    ("reset", "all", "--yes"),
    ("stop", "1-3", "--yes"),
    ("start", "all", "--broadcast", "--yes"),
    ("reset", "all", "--broadcast", "--yes"),
])
def test_frames_sent_equal_the_plan(sim: Sim, recorder: Recorder,
                                    args: tuple[str, ...]) -> None:
    r = sim("nmt", *args, "--dry-run", "--json")
    assert r.exit_code == 0, r.stderr
    plan = r.json
    check_schema(plan)
    assert recorder.sent() == []
    r = sim("nmt", *args)
    assert r.exit_code == 0, r.stderr
    assert recorder.sent() == plan_frames(plan)
    assert plan_frames(plan)


def test_several_nodes_need_yes_off_a_tty(sim: Sim, recorder: Recorder) -> None:
    for args in (("stop", "1-3"), ("start", "all"), ("start", "all", "--broadcast")):
        r = sim("nmt", *args)
        assert r.exit_code == 2 and "--yes" in r.stderr
    assert recorder.tool_frames() == []


def test_dry_run_prints_the_frames(sim: Sim, recorder: Recorder) -> None:
    r = sim("nmt", "start", "all", "--dry-run")
    assert r.exit_code == 0, r.stderr
    assert all(f"000#01{n:02X}" in r.stdout for n in range(1, 7))
    assert "000#0100" not in r.stdout  # per node, no broadcast
    assert recorder.sent() == []


def test_bad_arguments_send_nothing(sim: Sim, recorder: Recorder) -> None:
    r = sim("nmt", "reset", "3", "--broadcast", "--yes")
    assert r.exit_code == 2 and "give NODES as 'all'" in r.stderr
    r = sim("nmt", "boot", "3")
    assert r.exit_code == 2 and "start" in r.stderr
    assert recorder.tool_frames() == []


def test_reset_of_absent_node_exits_4(sim: Sim, recorder: Recorder) -> None:
    r = sim(*FAST, "nmt", "reset", "9")
    assert r.exit_code == 4
    assert "node 9 did not answer" in r.stderr
    assert recorder.nmt() == []


def test_no_boot_up_after_a_reset_exits_4(sim: Sim) -> None:
    sim.set(3, "mute=on-reset")
    r = sim("nmt", "reset", "3", "--boot-timeout", "0.1")
    assert r.exit_code == 4
    assert "no boot-up from node 3 within 0.1 s after NMT reset" in r.stderr
    assert "node 3: NMT reset sent; NO boot-up heard" in r.stdout


def test_all_is_every_tk_actuator_one_frame_each(sim: Sim, recorder: Recorder,
                                                 foreign: Foreign) -> None:
    """`all`: per node to the TK actuators, the foreign device listed, never sent to."""
    r = sim("nmt", "reset", "all", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert all(n["boot_up_heard"] for n in doc["nodes"])
    assert [(s["node_id"], s["failed"]) for s in doc["skipped"]] == [(FOREIGN_ID, False)]
    assert nmt_frames(recorder) == [f"000#81{n:02X}" for n in range(1, 7)]
    r = sim("nmt", "stop", "all", "--yes")
    assert r.exit_code == 0, r.stderr
    assert f"node {FOREIGN_ID}: skipped: not a TK actuator" in r.stdout


def test_named_foreign_node_is_refused(sim: Sim, recorder: Recorder,
                                       foreign: Foreign) -> None:
    for command in ("reset", "stop"):
        r = sim("nmt", command, f"2,{FOREIGN_ID}", "--yes")
        assert r.exit_code == 9, r.stderr
        assert f"node {FOREIGN_ID} is not a TK actuator: vendor 0x00000001" in r.stderr
    assert recorder.nmt() == []


def test_stopped_bus_is_woken_by_the_broadcast(sim: Sim, recorder: Recorder) -> None:
    """STOPPED nodes answer no probe: `all` finds none and says how to reach them."""
    assert sim("nmt", "stop", "all", "--yes").exit_code == 0
    r = sim("nmt", "start", "all", "--yes")
    assert r.exit_code == 4
    assert "nmt start all --broadcast" in r.stderr
    r = sim("nmt", "start", "all", "--broadcast", "--yes")
    assert r.exit_code == 0, r.stderr
    assert [a["nmt_state"] for a in sim.nodes()] == ["operational"] * 6
    assert nmt_frames(recorder)[-1] == "000#0100"


def test_broadcast_reaches_every_device_in_one_frame(sim: Sim, recorder: Recorder) -> None:
    r = sim("nmt", "reset", "all", "--broadcast", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["broadcast"] and doc["broadcast_sent"]
    assert doc["boot_ups"] == [1, 2, 3, 4, 5, 6]
    assert nmt_frames(recorder) == ["000#8100"]


def test_shared_id_is_refused_naming_both_serials(sim: Sim, recorder: Recorder) -> None:
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    serials = sorted(a["serial"] for a in sim.nodes() if a["node_id"] == 3)
    for nodes in ("3", "all"):
        r = sim("nmt", "reset", nodes, "--yes")
        assert r.exit_code == 9, r.stderr
        assert "node ID 3 is answered by 2 devices" in r.stderr
        assert all(str(s) in r.stderr for s in serials)
    assert recorder.nmt() == []


def test_enabled_drive_is_not_reset_without_allow_enabled(sim: Sim,
                                                         recorder: Recorder) -> None:
    sim.set(2, "enabled=true")
    r = sim("nmt", "reset", "1-3", "--yes")
    assert r.exit_code == 9, r.stderr
    assert "the drive of node(s) 2 is enabled" in r.stderr
    assert recorder.nmt() == []
    assert sim("nmt", "preop", "2").exit_code == 0  # not a reset: allowed
    r = sim("nmt", "reset", "2", "--allow-enabled")
    assert r.exit_code == 0, r.stderr
    assert sim.node(2)["drive_state"] != "operation_enabled"


def test_a_stopped_node_can_be_woken_but_not_reset(sim: Sim, recorder: Recorder) -> None:
    """A STOPPED node answers no SDO: its heartbeat tells it is there; start is sent (its
    identity not checked, and said so), a reset is refused until it is awake."""
    sim.set(5, "heartbeat=100")
    assert sim("nmt", "stop", "5").exit_code == 0
    r = sim(*FAST, "nmt", "reset", "5")
    assert r.exit_code == 4, r.stderr
    assert "node 5 is STOPPED" in r.stderr and "nmt preop 5" in r.stderr
    r = sim(*FAST, "nmt", "start", "5", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["nodes"][0]["identity_checked"] is False
    assert sim.node(5)["nmt_state"] == "operational"
    assert nmt_frames(recorder) == ["000#0205", "000#0105"]


def test_reset_waits_for_the_pending_node_id(sim: Sim) -> None:
    """A written 0x2001 takes effect at the reset: the boot-up is awaited there."""
    sim.set(5, "drop_next_nmt=true")
    assert sim("set-node-id", "5", "12", "--yes", "--boot-timeout", "0.05") \
        .exit_code == 6
    r = sim("nmt", "reset", "5", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    n = r.json["nodes"][0]
    assert n["boots_as"] == 12 and n["boot_up_heard"] is True
    assert r.json["boot_ups"] == [12]


def test_reset_to_a_pending_bitrate_is_not_waited_for(sim: Sim) -> None:
    """A written 0x2002 takes effect at the reset: that boot-up is on another bitrate."""
    sim.set(3, "drop_next_nmt=true")
    assert sim("set-baud", "3", "500k", "--yes", "--boot-timeout", "0.5") \
        .exit_code == 6
    r = sim("nmt", "reset", "3")
    assert r.exit_code == 0, r.stderr
    assert "boots at 500kbit/s (its pending 0x2002)" in r.stdout
    assert sim.node(3)["baud"] == 1


def test_interrupt_while_waiting_for_the_boot_up(sim: Sim) -> None:
    """Ctrl-C (the job's stop event) while waiting: exit 130, the reset was sent."""
    from tkcli.ops import nmt

    sim.set(4, "mute=on-reset")
    with sim.link() as link:
        plan = nmt.plan(link, "reset", [3, 4], boot_timeout=30)
        result = nmt.run(link, plan, stop_at("wait"))
    err = result.failure()
    assert err is not None and err.exit_code == 130
    assert result.interrupted
    assert all(o.sent for o in result.outcomes)
