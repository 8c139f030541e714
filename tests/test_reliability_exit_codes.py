"""Exit 0 is a promise (DESIGN §6, issue 10): every case the issue observed where a command
said 0 (or took a bitrate it should not) while something was not done.

- `all` that meets a node it cannot handle (garbled answers, too slow) lists it, exit 7;
- `faults all --clear` with a node still in FAULT is exit 8, with a node too slow exit 7;
- a scan that finds nothing is exit 4 with the hint `-b auto`; a shared ID exit 9;
- bitrates come from the CiA 301 table only (exit 2, nothing sent).
"""

from __future__ import annotations

import pytest
from conftest import Recorder, Sim, check_schema

ALL_COMMANDS = [
    ("info", "all"),
    ("status", "all", "--listen", "0.1"),
    ("faults", "all"),
    ("faults", "all", "--clear"),
    ("monitor", "all", "--duration", "0.2"),
    ("dump", "all"),
    ("mode", "all"),
    ("mode", "all", "torque", "--yes"),
    ("set-impedance", "all", "--kp", "25", "--yes"),
    ("save", "all", "--yes"),
    ("restore-defaults", "all", "--yes"),
    ("nmt", "preop", "all", "--yes"),
]


def _json_doc(text: str) -> dict[str, object]:
    import json

    lines = [ln for ln in text.splitlines() if ln.strip()]
    # a stream (monitor) ends with its last object; a document is the whole text
    try:
        doc = json.loads(text)
    except ValueError:
        doc = json.loads(lines[-1])
    assert isinstance(doc, dict)
    return doc


@pytest.mark.parametrize("args", ALL_COMMANDS, ids=lambda a: " ".join(a))
def test_all_with_a_garbled_node_lists_it_and_exits_7(sim: Sim, args: tuple[str, ...]) -> None:
    """`sim set 3 garble=true`: the five good nodes are handled, node 3 is named, exit 7
    (before: `dump all` said "5 node(s)" and exit 0)."""
    sim.set(3, "garble=true")
    j = sim(*args, "--json")
    assert j.exit_code == 7, j.stderr
    assert "node 3" in j.stderr or "node(s) 3" in j.stderr, j.stderr
    for line in j.stdout.splitlines():
        if line.startswith("{") and line.endswith("}"):
            check_schema(_json_doc(line))  # every object of a stream
    if args[0] != "monitor":
        check_schema(_json_doc(j.stdout))


def test_all_with_a_node_slower_than_the_timeout_is_not_exit_0(sim: Sim) -> None:
    """`faults all --clear` with `latency_ms=350` on node 3, over the 0.3 s SDO timeout: it
    answered the probe but not the identity in time: listed, exit 7 (was 0)."""
    sim.set(3, "latency_ms=350")
    r = sim("faults", "all", "--clear")
    assert r.exit_code == 7, r.stderr
    assert "node 3" in r.stderr


def test_faults_clear_with_a_fault_that_stays_is_exit_8(sim: Sim) -> None:
    """Over-current on all six, and only node 3's cause still there (the others' fixed):
    five cleared, node 3 still present, exit 8 (before: "five cleared", exit 0)."""
    assert sim.sim("inject", "1-6", "over-current").exit_code == 0
    sim.set("1-2,4-6", "overcurrent=false")
    r = sim("faults", "all", "--clear", "--json")
    assert r.exit_code == 8, r.stderr
    doc = r.json
    check_schema(doc)
    status = {n["node_id"]: n["status"] for n in doc["error"]["result"]["nodes"]}
    assert status == {1: "cleared", 2: "cleared", 3: "still_present", 4: "cleared",
                      5: "cleared", 6: "cleared"}
    assert sim.node(3)["drive_state"] == "fault"
    assert "node 3" in r.stderr and "still present" in r.stderr


def test_scan_that_finds_nothing_is_exit_4_with_the_auto_hint(sim: Sim) -> None:
    """`-b 500k scan` on a 1M bench, and a plain scan after `set-baud all 500k`: exit 4,
    the hint names `-b auto` (before: "0 node(s) found", exit 0)."""
    r = sim("-b", "500k", "scan")
    assert r.exit_code == 4, r.stderr
    assert "-b auto" in r.stderr
    assert sim("set-baud", "all", "500k", "--yes").exit_code == 0
    r = sim("scan", "--json")
    assert r.exit_code == 4, r.stderr
    check_schema(r.json)
    assert "-b auto" in r.stderr
    assert sim("-b", "500k", "scan").exit_code == 0  # where they went


def test_plain_scan_with_a_duplicate_id_is_exit_9(sim: Sim) -> None:
    """Two devices on ID 3 (`sim init --duplicate 3`): a plain scan is exit 9 naming both
    serials (before: exit 0)."""
    assert sim.sim("init", "--duplicate", "3").exit_code == 0
    r = sim("scan")
    assert r.exit_code == 9, r.stderr
    assert "node ID 3 is answered by 2 devices" in r.stderr


@pytest.mark.parametrize("rate", ["2M", "1.5M", "900k", "100k", "0", "-1", "nan", "1e400"])
def test_bitrate_off_the_cia_table_is_exit_2_and_nothing_sent(sim: Sim, recorder: Recorder,
                                                              rate: str) -> None:
    """`-b 2M`, `-b 1.5M`: not CiA 301 rates: exit 2 naming the table, zero frames."""
    r = sim("-b", rate, "scan")
    assert r.exit_code == 2, r.stderr
    assert "10k, 20k, 50k, 125k, 250k, 500k, 800k, 1M" in r.stderr
    assert r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


def test_bitrate_env_var_goes_through_the_same_check(sim: Sim, recorder: Recorder,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TKCLI_BITRATE", "2M")
    r = sim("scan")
    assert r.exit_code == 2, r.stderr
    assert "TKCLI_BITRATE" in r.stderr or "bitrate" in r.stderr
    assert recorder.tool_frames() == []


@pytest.mark.parametrize("args", [("set-baud", "3", "800k", "--yes"),
                                  ("set-baud", "all", "125k", "--yes")])
def test_cia_rate_the_tk_does_not_support_is_exit_2_saying_so(
        sim: Sim, recorder: Recorder, args: tuple[str, ...]) -> None:
    """800k is a CiA 301 rate, but not one the TK firmware has: exit 2 saying which it has."""
    r = sim(*args)
    assert r.exit_code == 2, r.stderr
    assert "the TK actuators support 250k, 500k and 1M" in r.stderr
    assert recorder.tool_frames() == []


def test_sim_bench_at_a_rate_the_tk_lacks_is_exit_2(sim: Sim) -> None:
    r = sim.sim("init", "--bitrate", "800k")
    assert r.exit_code == 2
    assert "250k, 500k, 1M" in r.stderr
    assert sim.sim("init", "--bitrate", "2M").exit_code == 2
