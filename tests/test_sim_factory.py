"""Factory benches in the sim (DESIGN §8): unplugged batches, plug/unplug, --serial, --lss,
and the enable counter."""

from __future__ import annotations

import pytest
from conftest import Recorder, Sim, check_schema

FIRST, SECOND = 24110005, 24110042  # the serials of the sim's first two actuators


def test_an_unplugged_factory_batch_is_silent_until_plugged_one_by_one(
        sim: Sim, recorder: Recorder) -> None:
    r = sim.sim("init", "--factory", "3", "--unplugged", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert [a["plugged"] for a in r.json["actuators"]] == [False] * 3
    assert sim("scan").exit_code == 4
    r = sim.sim("plug", "--next", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert (r.json["serial"], r.json["node_id"], r.json["changed"]) == (FIRST, 1, True)
    r = sim("scan", "--json")
    assert r.exit_code == 0, r.stderr
    assert [(n["node_id"], n["serial"]) for n in r.json["nodes"]] == [(1, FIRST)]
    # a second one makes the factory batch: two answers on ID 1
    assert sim.sim("plug", str(SECOND)).exit_code == 0
    assert sim("scan").exit_code == 9
    r = sim.sim("unplug", str(FIRST), "--json")
    assert r.exit_code == 0 and r.json["changed"] is True
    check_schema(r.json)
    r = sim("scan", "--json")
    assert [n["serial"] for n in r.json["nodes"]] == [SECOND]
    status = {a["serial"]: a for a in sim.nodes()}
    assert status[FIRST]["plugged"] is False and status[SECOND]["plugged"] is True


def test_plugging_powers_up_from_eeprom(sim: Sim) -> None:
    """An unsaved RAM value is lost when the cable is pulled and put back."""
    assert sim.sim("init", "--factory", "1").exit_code == 0
    assert sim("set", "1", "kp=42").exit_code == 0
    assert sim.node(1)["ram"]["kp"] == 42
    assert sim.sim("unplug", str(FIRST)).exit_code == 0
    assert sim.sim("plug", str(FIRST)).exit_code == 0
    assert sim.node(1)["ram"]["kp"] == 20


def test_plug_and_unplug_say_when_nothing_changes(sim: Sim) -> None:
    r = sim.sim("plug", str(FIRST))
    assert r.exit_code == 0 and "already" in r.stdout
    assert sim.sim("plug", "--next").exit_code == 2  # every actuator is plugged in
    r = sim.sim("plug", "99")
    assert r.exit_code == 2 and "no simulated actuator has serial 99" in r.stderr
    assert sim.sim("plug").exit_code == 2


@pytest.mark.parametrize("args, message", [
    (["--factory-id", "3"], "add --factory N"),
    (["--unplugged"], "add --factory N"),
    (["--factory", "2", "--factory-id", "unconfigured"], "needs --lss"),
    (["--factory", "2", "--factory-id", "200"], "--factory-id"),
    (["--generic", "unconfigured"], "needs --lss"),
])
def test_init_refuses_what_does_not_fit(sim: Sim, args: list[str], message: str) -> None:
    r = sim.sim("init", *args)
    assert r.exit_code == 2
    assert message in r.stderr


def test_every_sim_command_selects_by_serial(sim: Sim) -> None:
    assert sim.sim("init", "--factory", "3").exit_code == 0
    r = sim.sim("set", "--serial", str(SECOND), "winding_temp=60", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    temps = {a["serial"]: a["winding_temp_c"] for a in sim.nodes()}
    assert temps[SECOND] == 60 and temps[FIRST] == 25
    r = sim.sim("inject", "--serial", str(FIRST), "over-current", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    faults = {a["serial"]: a["faulted"] for a in sim.nodes()}
    assert faults == {FIRST: True, SECOND: False, 24110079: False}
    r = sim.sim("power-cycle", "--serial", str(FIRST), "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    r = sim.sim("status", "--serial", str(SECOND), "--json")
    assert r.exit_code == 0
    check_schema(r.json)
    assert [a["serial"] for a in r.json["actuators"]] == [SECOND]
    assert sim.sim("set", "--serial", "7", "kp=3").exit_code == 2
    assert sim.sim("power-cycle").exit_code == 2  # neither NODES nor --serial


def test_an_lss_batch_arrives_unconfigured_and_silent_to_sdo(sim: Sim) -> None:
    r = sim.sim("init", "--factory", "4", "--lss", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert {(a["node_id"], a["lss"]) for a in r.json["actuators"]} == {(None, True)}
    assert sim("scan").exit_code == 4
    r = sim.sim("status")
    assert "unconfigured" in r.stdout
    # unconfigured nodes are selected by serial only
    assert sim.sim("set", "--serial", str(FIRST), "latency_ms=1").exit_code == 0


def test_a_factory_id_may_be_given_with_lss(sim: Sim) -> None:
    r = sim.sim("init", "--factory", "2", "--lss", "--factory-id", "5", "--json")
    assert r.exit_code == 0, r.stderr
    assert {a["node_id"] for a in r.json["actuators"]} == {5}


def test_the_sim_counts_enable_transitions(sim: Sim) -> None:
    assert sim.node(3)["enable_count"] == 0
    sim.set(3, "enabled=true")
    sim.set(3, "enabled=true")  # already enabled: no new transition
    sim.set(3, "enabled=false")
    assert sim.node(3)["enable_count"] == 1
    assert "enabled 1x" in sim.sim("status").stdout
    assert sim.node(2)["enable_count"] == 0
