"""Injected faults with their physical causes (DESIGN §8): `sim inject` by name sets the
cause, so `faults --clear` behaves as the reference's recovery column says; `--latch-only`
latches the bare code; the arguments are validated like every other command's."""

from __future__ import annotations

import re

import pytest
from conftest import Recorder, Sim, check_schema

# fault, what `sim status --json` shows of its cause, what removes it in the sim
CAUSES = [
    ("over-temperature", ("winding_temp_c", 90.0), ("advance", "60")),
    ("over-voltage", ("supply_voltage_v", 62.0), ("set", "3", "supply_voltage=48")),
    ("under-voltage", ("supply_voltage_v", 30.0), ("set", "3", "supply_voltage=48")),
    ("over-current", ("overcurrent", True), ("set", "3", "overcurrent=false")),
    ("encoder", ("encoder_ok", "lost"), ("power-cycle", "3")),
    ("position-limit", ("position_rad", 3.241593), ("set", "3", "position=0")),
]


@pytest.mark.parametrize(("fault", "cause", "remedy"), CAUSES, ids=[c[0] for c in CAUSES])
def test_an_injected_fault_stays_until_its_cause_is_gone(
        sim: Sim, fault: str, cause: tuple[str, object], remedy: tuple[str, ...]) -> None:
    """The cause is set (and shown); a fault reset cannot clear the fault while it is there
    (exit 8, the node still in FAULT); once the remedy of the recovery column is applied,
    it clears."""
    r = sim.sim("inject", "3", fault, "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert r.json["cause"] is not None and r.json["latch_only"] is False
    key, value = cause
    a = sim.node(3)
    assert a[key] == pytest.approx(value, abs=0.5) if isinstance(value, float) else \
        a[key] == value
    r = sim("faults", "3", "--clear", "--reset-timeout", "0.05")
    assert r.exit_code == 8, r.stdout
    assert "NOT CLEARED" in r.stdout
    assert sim.node(3)["drive_state"] == "fault"
    assert sim.sim(*remedy).exit_code == 0
    r = sim("faults", "3", "--clear")
    assert r.exit_code == 0, r.stdout + r.stderr
    # a power-cycle is a restart: the fault does not latch again, nothing is left to clear
    done = "no fault: nothing to clear" if remedy[0] == "power-cycle" else "cleared"
    assert f"node 3: {done}" in r.stdout
    assert sim.node(3)["fault"] is None


def test_over_temperature_says_why_it_stays(sim: Sim) -> None:
    """The reference's words for an over-temperature that stays: the winding above 85 °C
    (set to 90 °C, a little cooler by the time it is read), allow a cool-down."""
    assert sim.sim("inject", "3", "over-temperature").exit_code == 0
    r = sim("faults", "3", "--clear", "--reset-timeout", "0.05")
    assert r.exit_code == 8
    shown = re.search(r"winding (\d+\.\d) °C > 85 °C: allow 5 min cool-down", r.stdout)
    assert shown is not None and 88.0 <= float(shown.group(1)) <= 90.0, r.stdout


def test_encoder_lost_needs_a_power_cycle_not_a_reset(sim: Sim) -> None:
    """An injected encoder fault survives an NMT reset node (the link stays lost) and goes
    with a power-cycle; a broken encoder (`encoder_ok=false`) stays after one."""
    assert sim.sim("inject", "3", "encoder").exit_code == 0
    assert sim("nmt", "reset", "3", "--yes").exit_code == 0
    assert sim.node(3)["fault"]["hex"] == "0x4000"
    assert sim.sim("power-cycle", "3").exit_code == 0
    a = sim.node(3)
    assert a["fault"] is None and a["encoder_ok"] is True


@pytest.mark.parametrize("fault", ["over-temperature", "under-voltage", "over-current",
                                   "encoder", "position-limit"])
def test_latch_only_latches_the_bare_code(sim: Sim, fault: str) -> None:
    """--latch-only: the code latches with no cause (nothing physical changes), and a fault
    reset clears it at once."""
    before = sim.node(3)
    r = sim.sim("inject", "3", fault, "--latch-only", "--json")
    assert r.exit_code == 0
    assert r.json["latch_only"] is True and r.json["cause"] is None
    a = sim.node(3)
    assert a["faulted"]
    for key in ("winding_temp_c", "supply_voltage_v", "overcurrent", "encoder_ok",
                "position_rad"):
        assert a[key] == before[key], key
    assert sim("faults", "3", "--clear").exit_code == 0


def test_fieldbus_timeout_and_unknown_codes_have_no_lasting_cause(sim: Sim) -> None:
    assert sim.sim("inject", "2", "fieldbus-timeout").exit_code == 0
    r = sim.sim("inject", "3", "0x7777", "--json")
    assert r.exit_code == 0 and r.json["cause"] is None
    r = sim("faults", "2,3", "--clear")
    assert r.exit_code == 0, r.stdout


def test_a_pending_injection_sets_its_cause_when_due(sim: Sim) -> None:
    """--after: nothing changes until the simulated time comes; then the cause and the
    fault, as an immediate injection would."""
    assert sim.sim("inject", "3", "under-voltage", "--after", "2").exit_code == 0
    a = sim.node(3)
    assert a["supply_voltage_v"] == 48.0 and a["pending_faults"][0]["cause"] is True
    assert sim.sim("advance", "3").exit_code == 0
    a = sim.node(3)
    assert a["supply_voltage_v"] == 30.0 and a["fault"]["hex"] == "0x2001"
    assert sim.sim("inject", "4", "under-voltage", "--after", "2",
                   "--latch-only").exit_code == 0
    assert sim.node(4)["pending_faults"][0]["cause"] is False
    assert sim.sim("advance", "3").exit_code == 0
    a = sim.node(4)
    assert a["supply_voltage_v"] == 48.0 and a["fault"]["hex"] == "0x2001"


def test_inject_human_line_names_cause_and_remedy(sim: Sim) -> None:
    r = sim.sim("inject", "2,4", "encoder")
    assert r.stdout == ("sim: 0x4000 Encoder fault latched on node(s) 2,4; cause "
                        "encoder_ok=lost (to clear it: tkcli sim power-cycle 2,4)\n")
    r = sim.sim("inject", "5", "over-current", "--latch-only")
    assert r.stdout == ("sim: 0x3000 Over-current latched on node(s) 5 (the bare code: a "
                        "fault reset clears it)\n")


@pytest.mark.parametrize(("args", "expected"), [
    (["inject", "3", "0xFFFFF"], "fault code 0xFFFFF is out of range; allowed: 0x0001 to "
                                 "0xFFFF"),
    (["inject", "3", "0x0"], "fault code 0x0 is out of range"),
    (["inject", "3", "0"], "fault code 0 is out of range"),
    (["inject", "3", "12345678901234567890"], "fault code 12345678901234567890 is out of "
                                              "range"),
    (["inject", "3", "--", "-1"], "fault code -1 is out of range"),
    (["inject", "3", "encoder", "--after", "inf"], "not a finite number"),
    (["inject", "3", "encoder", "--after", "-1"], "out of range"),
    (["init", "--duplicate", "99"], "--duplicate 99: no actuator of the bench has that ID; "
                                    "allowed: 1-6"),
    (["init", "--factory", "4", "--duplicate", "2"], "--duplicate 2: no actuator"),
    (["init", "--generic", "3"], "--generic 3: the ID is already an actuator's"),
    (["init", "--generic", "20", "--generic", "20"], "--generic names one ID twice"),
])
def test_sim_arguments_are_validated(sim: Sim, recorder: Recorder, args: list[str],
                                     expected: str) -> None:
    """Exit 2, one line naming what is allowed and the command's help, the state file
    untouched, nothing on the bus."""
    assert sim.sim("set", "3", "kp=30").exit_code == 0
    before = sim.state.read_bytes()
    r = sim.sim(*args)
    assert r.exit_code == 2, r.stdout
    assert expected in r.stderr
    assert r.stderr.count("\n") == 1
    assert f"see 'tkcli sim {args[0]} -h'" in r.stderr
    assert sim.state.read_bytes() == before
    assert recorder.frames == []


def test_duplicate_of_a_factory_batch_id_is_allowed(sim: Sim) -> None:
    assert sim.sim("init", "--factory", "2", "--duplicate", "1").exit_code == 0
    assert [a["node_id"] for a in sim.nodes()] == [1, 1, 1]
