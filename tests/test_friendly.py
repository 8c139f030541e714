"""The details a daily user notices: 'did you mean', units, unit hints, one --yes message,
the message without any CAN configuration (issue 15, DESIGN §6)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from conftest import Recorder, Sim, check_schema, invoke


@pytest.mark.parametrize("args, guess", [
    (("set", "3", "kpp=35"), "did you mean 'kp'?"),
    (("get", "3", "theta_rf"), "did you mean 'theta_ref'?"),
    (("mode", "3", "imp"), "did you mean 'impedance'?"),
    (("set", "3", "control_mode=imp"), "did you mean 'impedance'?"),
    (("set-impedance", "3", "--profile", "stif"), "did you mean 'stiff'?"),
    (("apply", "sotf", "--nodes", "3"), "did you mean 'soft'?"),
    (("scna",), "did you mean 'scan'?"),
    (("sdo", "rd", "3", "kp"), "did you mean 'read'?"),
    (("nmt", "strt", "3"), "did you mean 'start'?"),
])
def test_did_you_mean(sim: Sim, recorder: Recorder, args: tuple[str, ...],
                      guess: str) -> None:
    """A mistyped name gets the name it probably meant, not the whole list; exit 2 and
    nothing on the bus."""
    r = sim(*args)
    assert r.exit_code == 2
    assert guess in r.stderr
    assert "known:" not in r.stderr and r.stderr.count("\n") == 1
    assert recorder.tool_frames() == []


def test_did_you_mean_for_gain_names_and_faults(sim: Sim, recorder: Recorder,
                                                tmp_path: Path) -> None:
    gains = tmp_path / "g.yaml"
    gains.write_text("format: tkcli-gains\nversion: 1\nname: mine\nimpedance:\n  kpp: 30\n")
    r = sim("set-impedance", "3", "--profile", gains)
    assert r.exit_code == 2
    assert "line 5" in r.stderr and "did you mean 'kp'?" in r.stderr
    r = sim.sim("inject", "3", "over-temp")
    assert r.exit_code == 2 and "did you mean 'over-temperature'?" in r.stderr
    assert recorder.tool_frames() == []


def test_an_unknown_name_far_from_any_still_lists_them(sim: Sim) -> None:
    r = sim("get", "3", "zzz")
    assert r.exit_code == 2 and "known: " in r.stderr and "kp" in r.stderr


def test_range_error_names_radians_and_shows_degrees(sim: Sim, recorder: Recorder) -> None:
    """theta_ref=90 is out of range: the unit is radians, the range in degrees too, and
    what 90° would be."""
    r = sim("set", "3", "theta_ref=90")
    assert r.exit_code == 2
    assert "-3.14159 to 3.14159 rad (-180° to 180°)" in r.stderr
    assert "the unit is radians: 90° is 1.571 rad, written 90deg" in r.stderr
    r = sim("set-impedance", "3", "--theta-ref", "400")
    assert r.exit_code == 2 and "the unit is radians" in r.stderr
    r = sim("--timeout", "500")
    assert r.exit_code == 2 and "500 ms is 0.5 s, written 500ms" in r.stderr
    assert recorder.tool_frames() == []


@pytest.mark.parametrize("assignment, param, value", [
    ("theta_ref=90deg", "theta_ref", math.pi / 2),
    ("theta_ref=-45°", "theta_ref", -math.pi / 4),
    ("theta_ref=0.5rad", "theta_ref", 0.5),
    ("heartbeat=0.5s", "heartbeat", 500),
    ("heartbeat=250ms", "heartbeat", 250),
    ("kp=35Nm/rad", "kp", 35.0),
    ("kd=2.5Nm*s/rad", "kd", 2.5),
    ("tau_sat=30Nm", "tau_sat", 30.0),
])
def test_unit_suffixes(sim: Sim, assignment: str, param: str, value: float) -> None:
    r = sim("set", "3", assignment, "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    assert sim.node(3)["ram"][param] == pytest.approx(value, rel=1e-6)


def test_unit_suffixes_of_options(sim: Sim) -> None:
    r = sim("--timeout", "250ms", "set-impedance", "3", "--theta-ref", "30deg", "--kp",
            "40Nm/rad", "--json")
    assert r.exit_code == 0, r.stderr
    node = sim.node(3)["ram"]
    assert node["theta_ref"] == pytest.approx(math.radians(30), rel=1e-6)
    assert node["kp"] == 40.0
    assert sim("-b", "1M", "monitor", "3", "--rate", "20Hz", "--duration", "100ms",
               "--json").exit_code == 0


@pytest.mark.parametrize("args, message", [
    (("set", "3", "kp=35Nm"), "'Nm' is not a unit of this value; give Nm/rad"),
    (("set", "3", "heartbeat=0.0005s"), "not a whole number of ms"),
    (("set", "3", "theta_ref=1.5m"), "give rad or deg"),
    (("--timeout", "1min", "scan"), "give s or ms"),
])
def test_wrong_units_are_refused(sim: Sim, recorder: Recorder, args: tuple[str, ...],
                                 message: str) -> None:
    r = sim(*args)
    assert r.exit_code == 2
    assert message in r.stderr
    assert recorder.tool_frames() == []


def test_the_missing_yes_error_says_it_once(sim: Sim, recorder: Recorder) -> None:
    r = sim("set-node-id", "1", "9")
    assert r.exit_code == 2
    assert r.stderr.count("--yes") == 1
    assert r.stderr.startswith("error: this change asks for confirmation and this is not "
                               "a terminal: pass --yes to confirm it")
    assert recorder.tool_frames() == []


def test_scan_without_any_can_configuration(isolated: Path) -> None:
    """No -i, no TKCLI_INTERFACE, no python-can configuration: exit 3 saying that no
    interface was given and how to give one (not "unusable interface 'None'")."""
    r = invoke("scan")
    assert r.exit_code == 3
    msg = r.stderr
    assert msg.startswith("error: no CAN interface was given")
    for word in ("-i", "TKCLI_INTERFACE", "CAN_INTERFACE", "~/.canrc", "-i sim"):
        assert word in msg
    assert "None" not in msg
    r = invoke("scan", "--json")
    check_schema(r.json)
    assert r.json["error"]["type"] == "bus"
