"""set-baud: one coordinated, verified bitrate change that rolls back before the reset."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from conftest import Recorder, Sim
from test_write import SAVE_BYTES, backups, load_backup, sim_node, writes

FAST = ("--timeout", "0.05")
ALL = [1, 2, 3, 4, 5, 6]


def serials_at(sim: Sim, rate: str) -> dict[int, int]:
    """node ID -> serial of every node a scan finds at ``rate``."""
    r = sim("-b", rate, "scan", "--json")
    assert r.exit_code in (0, 4), r.stderr
    doc = r.json
    assert isinstance(doc, dict)
    return {n["node_id"]: n["serial"] for n in doc.get("nodes", [])}


def baud_everywhere(sim: Sim) -> dict[int, tuple[int, float, float]]:
    """node ID -> (active, RAM, EEPROM) baud index, from the sim's hidden state."""
    r = sim.sim("status", "--json")
    doc = r.json
    assert isinstance(doc, dict)
    return {a["node_id"]: (a["baud"], a["ram"]["baud"], a["eeprom"]["baud"])
            for a in doc["actuators"]}


def test_set_baud_all_moves_every_node_to_the_new_rate(sim: Sim) -> None:
    """`set-baud all 500k --yes`: every node answers at 500k afterwards, none at 1M; the
    user is told which -b to use."""
    before = serials_at(sim, "1M")
    assert sorted(before) == ALL
    r = sim("set-baud", "all", "500k", "--yes")
    assert r.exit_code == 0, r.stderr
    assert r.stdout.count("verified at 500k") == 6
    assert "use -b 500k (or TKCLI_BITRATE=500k)" in r.stderr
    assert serials_at(sim, "500k") == before
    assert serials_at(sim, "1M") == {}
    assert sim("-b", "500k", "get", "2", "baud").stdout.strip() == "1"
    sim.sim("power-cycle", "all")
    assert serials_at(sim, "500k") == before  # saved, not just active


def test_set_baud_and_back(sim: Sim) -> None:
    """From 500k back to 1M with `-b 500k`; the tool reopens and verifies at 1M."""
    assert sim("set-baud", "all", "500k", "--yes").exit_code == 0
    r = sim("-b", "500k", "set-baud", "all", "1M", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    assert isinstance(doc, dict)
    assert doc["reopened"] is True and doc["use_bitrate"] == "1M"
    assert [n["verified"] for n in doc["nodes"]] == [True] * 6
    assert sorted(serials_at(sim, "1M")) == ALL


def test_muted_node_stops_the_job_and_nothing_is_lost(sim: Sim, recorder: Recorder) -> None:
    """One node muted: exit 7, nothing written, every node still at 1M with index 2."""
    assert sim.sim("set", "4", "mute=true").exit_code == 0
    r = sim(*FAST, "set-baud", "1-6", "500k", "--yes")
    assert r.exit_code in (6, 7)
    assert "node 4" in r.stderr and "nothing was written" in r.stderr
    assert writes(recorder) == []
    assert sim.sim("set", "4", "mute=false").exit_code == 0
    assert sorted(serials_at(sim, "1M")) == ALL
    assert all(v == (2, 2, 2) for v in baud_everywhere(sim).values())


def test_failure_before_the_reset_rolls_every_node_back(sim: Sim, recorder: Recorder,
                                                        monkeypatch: pytest.MonkeyPatch) \
        -> None:
    """Node 5 refuses the save after the others saved the new index: every node gets the old
    index written back and saved again; no reset is sent; all still at 1M, index 2."""
    from tkcli.errors import DeviceRefused
    from tkcli.ops import configure

    real = configure.save

    def save(link: Any, node_id: int) -> None:
        if node_id == 5:
            raise DeviceRefused("node 5 refused write of 0x1010:1: SDO abort 0x06060000 "
                                "(Access failed due to a hardware error)", node=5)
        real(link, node_id)

    monkeypatch.setattr(configure, "save", save)
    r = sim("set-baud", "all", "500k", "--yes")
    assert r.exit_code == 7
    assert "has its old index back: nothing was changed" in r.stderr
    assert r.stdout.count("rolled back: still 1M (index 2)") == 6
    frames = recorder.tool_frames()
    assert not [f for f in frames if f[1] == 0]  # no NMT reset was sent
    for n in ALL:
        mine = [f[2] for f in frames if f[1] == 0x600 + n]
        new = mine.index(bytes.fromhex("2f02200001000000"))
        old = mine.index(bytes.fromhex("2f02200002000000"))
        assert new < old
        resaved = [i for i, d in enumerate(mine) if d == SAVE_BYTES and i > old]
        assert len(resaved) == (0 if n == 5 else 1)
    assert all(v == (2, 2, 2) for v in baud_everywhere(sim).values())
    sim.sim("power-cycle", "all")
    assert sorted(serials_at(sim, "1M")) == ALL


def test_node_silent_after_the_reset_is_exit_6_saying_where(sim: Sim) -> None:
    """A node that goes silent at the reset: exit 6 naming it and where it was last seen;
    the others are verified at the new rate."""
    assert sim.sim("set", "4", "mute=on-reset").exit_code == 0
    r = sim(*FAST, "set-baud", "all", "500k", "--yes", "--boot-timeout", "0.05")
    assert r.exit_code == 6
    assert "node(s) 4 did not answer at the new rate" in r.stderr
    assert "last seen at node ID 4, 1Mbit/s" in r.stderr
    assert r.stdout.count("verified at 500k") == 5


def test_node_still_at_the_old_rate_is_found_there(sim: Sim,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """A node whose reset was lost still runs at 1M: tkcli looks there and says so."""
    from tkcli.link import Link

    real = Link.nmt

    def nmt(self: Link, node_id: int, command: str) -> None:
        if node_id != 3:
            real(self, node_id, command)

    monkeypatch.setattr(Link, "nmt", nmt)
    r = sim(*FAST, "--json", "set-baud", "all", "500k", "--yes", "--boot-timeout", "0.05")
    assert r.exit_code == 6
    assert "node 3: still answers at 1Mbit/s (old rate)" in r.stderr
    err = r.json["error"]  # type: ignore[index]
    assert err["missing"] == [3]


def test_one_node(sim: Sim) -> None:
    """`set-baud 3 500k`: node 3 moves, the others stay at 1M."""
    r = sim("set-baud", "3", "500k", "--yes")
    assert r.exit_code == 0, r.stderr
    assert "node(s) 3 now talk at 500kbit/s: reach them with -b 500k" in r.stderr
    assert serials_at(sim, "500k").keys() == {3}
    assert sorted(serials_at(sim, "1M")) == [1, 2, 4, 5, 6]


def test_rate_by_index_and_already_there(sim: Sim, recorder: Recorder) -> None:
    """RATE may be the index; asking for the rate every node has writes nothing."""
    r = sim("set-baud", "all", "2", "--yes")
    assert r.exit_code == 0, r.stderr
    assert "already at 1M" in r.stdout
    assert writes(recorder) == []


@pytest.mark.parametrize("rate", ["125k", "3", "fast", "800k"])
def test_bad_rate_is_exit_2_and_sends_nothing(sim: Sim, recorder: Recorder, rate: str) -> None:
    """An unsupported rate: exit 2 with the allowed rates, zero frames."""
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


def test_socketcan_dry_run_names_the_ip_link_commands() -> None:
    """On socketcan the interface's rate is the OS's: the plan prints the ip link lines."""
    from conftest import invoke

    r = invoke("-i", "socketcan", "-c", "can1", "set-baud", "1-2", "250k", "--dry-run")
    assert r.exit_code == 0, r.stderr
    assert ("ip link set can1 down; ip link set can1 type can bitrate 250000; "
            "ip link set can1 up") in r.stdout


def test_backups_before_the_change(sim: Sim, isolated: Path) -> None:
    """One backup per node, each a bus file with the old baud."""
    assert sim("set-baud", "1-2", "250k", "--yes").exit_code == 0
    files = backups(isolated)
    assert len(files) == 2
    docs = [load_backup(f) for f in files]
    assert sorted(n for d in docs for n in d["nodes"]) == [1, 2]
    assert all(e["baud"] == "1M" for d in docs for e in d["nodes"].values())
    assert all(d["format"] == "tkcli-bus" for d in docs)
    assert sim_node(sim, 1)["baud"] == 0


def test_a_non_tk_device_on_the_bus_stops_set_baud_all(sim: Sim, recorder: Recorder) -> None:
    """A generic CANopen device at 20 cannot follow: exit 2 naming it, nothing written."""
    assert sim.sim("init", "--generic", "20").exit_code == 0
    r = sim("set-baud", "all", "500k", "--yes")
    assert r.exit_code == 2
    assert "node(s) 20 (vendor 0x000000A5) are not TK actuators" in r.stderr
    assert writes(recorder) == []
    assert sorted(serials_at(sim, "1M")) == [*ALL, 20]


def test_ctrl_c_before_the_reset_rolls_back(sim: Sim, recorder: Recorder,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C while saving: exit 130 at a safe point, every node has its old index back."""
    from tkcli.ops import configure

    real = configure.save

    def save(link: Any, node_id: int) -> None:
        if node_id == 2:
            raise KeyboardInterrupt
        real(link, node_id)

    monkeypatch.setattr(configure, "save", save)
    r = sim("set-baud", "all", "250k", "--yes")
    assert r.exit_code == 130
    assert "every node that was written has its old index back" in r.stderr
    assert not [f for f in recorder.tool_frames() if f[1] == 0]
    monkeypatch.undo()
    assert all(v == (2, 2, 2) for v in baud_everywhere(sim).values())
