"""The sim state persists between invocations, like powered actuators on a bench."""

from __future__ import annotations

import json

from conftest import Sim


def test_sim_set_then_get_in_another_invocation(sim: Sim) -> None:
    """After `sim set 3 winding_temp=70`, `get 3 winding_temp` prints 70.0."""
    assert sim.sim("set", "3", "winding_temp=70").exit_code == 0
    r = sim("get", "3", "winding_temp")
    assert r.exit_code == 0
    assert r.stdout == "70.0\n"


def test_node_id_written_and_saved_comes_back_after_power_cycle(sim: Sim) -> None:
    """0x2001 + 0x1010 save in separate calls; power-cycle; scan shows the new ID."""
    assert sim("sdo", "write", "3", "0x2001", "9").exit_code == 0
    # not active before a reset (strict reading of the reference)
    ids = [n["node_id"] for n in sim("scan", "--json").json["nodes"]]  # type: ignore[index]
    assert ids == [1, 2, 3, 4, 5, 6]
    assert sim("sdo", "write", "3", "0x1010:1", "save").exit_code == 0
    serial3 = sim("get", "3", "serial").stdout.strip()
    r = sim.sim("power-cycle", "3")
    assert r.exit_code == 0 and "now at node ID 9" in r.stdout
    doc = sim("scan", "--json").json
    assert isinstance(doc, dict)
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 4, 5, 6, 9]
    assert str(next(n for n in doc["nodes"] if n["node_id"] == 9)["serial"]) == serial3


def test_unsaved_change_is_lost_on_power_cycle(sim: Sim) -> None:
    """A RAM change survives invocations but not a power-cycle."""
    assert sim("sdo", "write", "3", "kp", "35").exit_code == 0
    assert sim("get", "3", "kp").stdout == "35.0\n"
    assert sim.sim("power-cycle", "3").exit_code == 0
    assert sim("get", "3", "kp").stdout == "20.0\n"


def test_state_file_is_json_with_a_format_marker(sim: Sim) -> None:
    """The state file is written (atomically) and says what it is."""
    assert sim("scan").exit_code == 0
    doc = json.loads(sim.state.read_text())
    assert doc["format"] == "tkcli-sim-state" and doc["version"] == 1
    assert len(doc["actuators"]) == 6
    leftovers = [p.name for p in sim.state.parent.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_sim_state_option_and_env_var(sim: Sim, tmp_path: object, monkeypatch: object) -> None:
    """--sim-state and TKCLI_SIM_STATE choose another bench."""
    from pathlib import Path

    import pytest
    from conftest import invoke

    assert isinstance(tmp_path, Path) and isinstance(monkeypatch, pytest.MonkeyPatch)
    other = tmp_path / "other.json"
    assert invoke("--sim-state", str(other), "sim", "init", "--nodes", "10").exit_code == 0
    doc = invoke("--sim-state", str(other), "-i", "sim", "scan", "--json").json
    assert [n["node_id"] for n in doc["nodes"]] == [10]  # type: ignore[index]
    monkeypatch.setenv("TKCLI_SIM_STATE", str(other))
    doc = invoke("-i", "sim", "scan", "--json").json
    assert [n["node_id"] for n in doc["nodes"]] == [10]  # type: ignore[index]


def test_factory_batch_puts_all_at_one_id(sim: Sim) -> None:
    """`sim init --factory 3`: three actuators answer on ID 1."""
    assert sim.sim("init", "--factory", "3").exit_code == 0
    doc = sim("scan", "--json").json
    assert isinstance(doc, dict)
    assert [n["node_id"] for n in doc["nodes"]] == [1]
    assert len(set(doc["nodes"][0]["serials"])) == 3


def test_sim_status_shows_pending_node_id(sim: Sim) -> None:
    """`sim status` shows hidden state, such as a written but not yet active node ID."""
    assert sim("sdo", "write", "2", "node_id", "12").exit_code == 0
    r = sim.sim("status", "--json")
    doc = r.json
    assert isinstance(doc, dict)
    a2 = next(a for a in doc["actuators"] if a["node_id"] == 2)
    assert a2["pending_node_id"] == 12 and a2["saved_node_id"] == 2
    assert "(->12)" in sim.sim("status").stdout


def test_sim_set_rejects_unknown_keys_and_bad_values(sim: Sim) -> None:
    """sim set validates: unknown key or value out of range is exit 2."""
    r = sim.sim("set", "3", "flux=1")
    assert r.exit_code == 2 and "unknown sim key 'flux'" in r.stderr
    r = sim.sim("set", "3", "winding_temp=hot")
    assert r.exit_code == 2 and "not a number" in r.stderr
    r = sim.sim("set", "9", "mute=true")
    assert r.exit_code == 2 and "no simulated actuator at node ID 9" in r.stderr


def test_sim_reset_restores_the_default_bench(sim: Sim) -> None:
    """`sim reset` brings back 6 actuators at 1-6 with factory values."""
    assert sim.sim("init", "--nodes", "20-22").exit_code == 0
    assert sim.sim("reset").exit_code == 0
    doc = sim("scan", "--json").json
    assert [n["node_id"] for n in doc["nodes"]] == [1, 2, 3, 4, 5, 6]  # type: ignore[index]


def test_concurrent_invocations_are_serialised(sim: Sim) -> None:
    """Two invocations at once on one state file both land (the lock serialises them)."""
    import threading

    results: list[int] = []

    def write(node: str, value: str) -> None:
        results.append(sim("sdo", "write", node, "kp", value).exit_code)

    threads = [threading.Thread(target=write, args=(str(n), f"{30 + n}")) for n in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == [0, 0]
    assert sim("get", "1", "kp").stdout == "31.0\n"
    assert sim("get", "2", "kp").stdout == "32.0\n"
