"""The drive side of the virtual actuator (DESIGN §8): CiA 402, faults, causes, physics."""

from __future__ import annotations

import json
import struct

from conftest import Recorder, Sim


def _state(sim: Sim, node: str = "3") -> str:
    doc = sim("status", node, "--json", "--listen", "0").json
    assert isinstance(doc, dict)
    return str(doc["nodes"][0]["drive_state"])


def _read(sim: Sim, node: str, obj: str) -> int:
    r = sim("sdo", "read", node, obj, "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    assert isinstance(doc, dict)
    return int(doc["value"])


def _cw(sim: Sim, value: int, node: str = "3") -> None:
    r = sim("sdo", "write", node, "0x6040", str(value))
    assert r.exit_code == 0, r.stderr


def test_cia402_state_machine(sim: Sim) -> None:
    """Shutdown, switch on, enable operation, disable voltage: the CiA 402 transitions."""
    assert _state(sim) == "switch_on_disabled"
    _cw(sim, 0x06)
    assert _state(sim) == "ready_to_switch_on"
    _cw(sim, 0x07)
    assert _state(sim) == "switched_on"
    _cw(sim, 0x0F)
    assert _state(sim) == "operation_enabled"
    _cw(sim, 0x00)
    assert _state(sim) == "switch_on_disabled"


def test_latch_sets_objects_and_history(sim: Sim) -> None:
    """A latched fault sets 0x2040, 0x603F, 0x1001 and pushes onto 0x1003 newest first."""
    sim.sim("inject", "3", "over-voltage")
    sim.sim("set", "3", "supply_voltage=48")
    assert _read(sim, "3", "0x2040") == 0x2000
    assert _read(sim, "3", "0x603F") == 0x2000
    assert _read(sim, "3", "0x1001") == 0x05  # generic + voltage
    assert _read(sim, "3", "0x6041") & 0x4F == 0x08  # FAULT
    _cw(sim, 0)
    _cw(sim, 0x80)
    sim.sim("inject", "3", "encoder")
    assert _read(sim, "3", "0x1003:0") == 2
    assert _read(sim, "3", "0x1003:1") == 0x4000
    assert _read(sim, "3", "0x1003:2") == 0x2000


def test_emcy_on_latch_and_on_reset(sim: Sim, recorder: Recorder) -> None:
    """A fault latched while a tool runs sends EMCY (code, error register); a reset sends
    EMCY 0x0000."""
    sim.sim("inject", "3", "over-current", "--after", "0.1")
    assert sim("faults", "3", "--watch", "--duration", "0.3", "--poll", "0").exit_code == 8
    emcy = [d for _, cob, d in recorder.frames if cob == 0x83]
    assert len(emcy) == 1 and len(emcy[0]) == 8
    assert struct.unpack_from("<HB", emcy[0]) == (0x3000, 0x03)
    recorder.clear()
    assert sim("faults", "3", "--clear").exit_code == 0
    emcy = [d for _, cob, d in recorder.frames if cob == 0x83]
    assert [struct.unpack_from("<HB", d) for d in emcy] == [(0x0000, 0x00)]


def test_fault_reset_needs_a_rising_edge(sim: Sim) -> None:
    """Bit 7 held high is not a reset; only a 0 -> 1 edge clears a fault whose cause is gone."""
    sim.sim("set", "3", "winding_temp=91")
    assert _read(sim, "3", "0x2040") == 0x1000
    _cw(sim, 0x80)  # edge, but the winding is still hot: re-latches at once
    assert _state(sim) == "fault"
    sim.sim("advance", "600")
    _cw(sim, 0x80)  # bit 7 was already high: no edge
    assert _state(sim) == "fault"
    _cw(sim, 0x00)
    _cw(sim, 0x80)
    assert _state(sim) == "switch_on_disabled"
    assert _read(sim, "3", "0x2040") == 0


def test_winding_heats_under_load_to_over_temperature(sim: Sim) -> None:
    """An enabled joint holding a 75 Nm load heats toward ~92 °C; after 10 min over 85 °C
    it latches over-temperature and, disabled by the fault, cools again."""
    sim.sim("set", "3", "kp=100", "control_mode=32", "load_torque=75")
    sim.sim("set", "3", "enabled=true")
    sim.sim("advance", "600")
    r = sim("faults", "3", "--json")
    assert r.exit_code == 8
    n = json.loads(r.stdout)["nodes"][0]
    assert n["active"]["hex"] == "0x1000"
    assert n["live"]["winding_temp_c"] > 85
    sim.sim("advance", "900")
    assert sim("faults", "3", "--clear").exit_code == 0


def test_torque_free_joint_stays_cool(sim: Sim) -> None:
    """Enabled without load: the joint settles, no torque, no heating."""
    sim.sim("set", "3", "enabled=true", "control_mode=32")
    sim.sim("advance", "600")
    assert sim("faults", "3").exit_code == 0
    assert _state(sim) == "operation_enabled"


def test_position_limit_from_physics(sim: Sim) -> None:
    """A joint driven past ±π by a load it cannot hold latches the position limit."""
    sim.sim("set", "3", "kp=0", "kd=0", "control_mode=32", "load_torque=20")
    sim.sim("set", "3", "enabled=true")
    sim.sim("advance", "3")
    r = sim("faults", "3")
    assert r.exit_code == 8 and "0x6000 Position limit" in r.stdout


def test_enable_ignored_in_fault(sim: Sim) -> None:
    """`sim set enabled=true` on a faulted drive leaves it in FAULT."""
    sim.sim("inject", "3", "encoder")
    sim.sim("set", "3", "enabled=true")
    assert _state(sim) == "fault"


def test_fieldbus_timeout_needs_enabled_and_operational(sim: Sim) -> None:
    """OPERATIONAL but disabled: no watchdog; enabled too: 0x5000 after > 500 ms."""
    assert sim("nmt", "start", "3").exit_code == 0
    sim.sim("advance", "1")
    assert sim("faults", "3").exit_code == 0
    sim.sim("set", "3", "enabled=true")
    # well within 500 ms (the session clock also runs while the next command starts up)
    sim.sim("advance", "0.1")
    assert sim("faults", "3").exit_code == 0
    sim.sim("advance", "1")
    r = sim("faults", "3")
    assert r.exit_code == 8 and "0x5000 Fieldbus timeout" in r.stdout
    # the fault reset's first write is a valid command: it clears the timeout too
    assert sim("faults", "3", "--clear").exit_code == 0
