"""The first things a new user runs."""

from __future__ import annotations

from conftest import Recorder, Sim, invoke


def test_scan_lists_six_simulated_actuators(sim: Sim) -> None:
    """`tkcli -i sim scan` lists IDs 1-6 with serial, firmware, mode, fault; says simulated."""
    r = sim("scan")
    assert r.exit_code == 0, r.stderr
    lines = r.stdout.splitlines()
    assert "SIMULATED" in lines[0]
    rows = [ln.split() for ln in lines[2:8]]
    assert [int(row[0]) for row in rows] == [1, 2, 3, 4, 5, 6]
    for row in rows:
        assert row[1].startswith("TK-A")
        assert row[2].isdigit()  # serial
        assert row[3].count(".") == 2  # firmware MM.mm.pp
        assert row[4] == "position"
        assert row[5] == "none"


def test_bad_node_sends_nothing(sim: Sim, recorder: Recorder) -> None:
    """An out-of-range node is exit 2, one line, zero frames."""
    r = sim("get", "200", "kp")
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1
    assert "node ID 200 is out of range; allowed: 1-127" in r.stderr
    assert recorder.tool_frames() == []


def test_version_and_help() -> None:
    """--version prints the version; --help lists the commands."""
    r = invoke("--version")
    assert r.exit_code == 0 and r.stdout.startswith("tkcli ")
    r = invoke("--help")
    assert r.exit_code == 0 and "scan" in r.stdout
