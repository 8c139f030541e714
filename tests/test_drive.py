"""The drive side of the virtual actuator (DESIGN §8): CiA 402, faults, causes, physics.

Controlwords go to the sim through the library's link (the SDO engine of every command);
the drive state is checked in the sim's hidden state and through `faults`.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from conftest import Recorder, Result, Sim, check_schema

from tkcli.device.model import ObjectRef, load_model

MODEL = load_model(None)


@contextmanager
def _bus(sim: Sim) -> Iterator[Any]:
    """The library's link to this test's sim (as `tkcli -i sim -c CHANNEL` opens it)."""
    from tkcli import bus as connect

    config = connect.resolve("sim", sim.channel, environ={})
    with connect.open_link(config, MODEL, sim_state=sim.state) as link:
        yield link


def _state(sim: Sim, node: int = 3) -> str:
    return str(sim.node(node)["drive_state"])


def _cw(sim: Sim, *values: int, node: int = 3) -> None:
    """Write controlword(s) to the node, in order, each confirmed."""
    with _bus(sim) as link:
        for v in values:
            link.write(node, MODEL.param("controlword"), v)


def _read(sim: Sim, node: int, index: int, subindex: int = 0, dtype: str = "u16") -> int:
    with _bus(sim) as link:
        value = link.read(node, ObjectRef(index, subindex, dtype, f"0x{index:04X}", "ro",
                                          None))
    assert isinstance(value, int)
    return value


def _faults_doc(r: Result) -> dict[str, Any]:
    doc = r.json
    check_schema(doc)
    if "error" in doc:
        doc = doc["error"]["result"]
        check_schema(doc)
    assert isinstance(doc, dict)
    return doc


def test_cia402_state_machine(sim: Sim) -> None:
    """Shutdown, switch on, enable operation, disable voltage: the CiA 402 transitions."""
    assert _state(sim) == "switch_on_disabled"
    _cw(sim, 0x06)
    assert _state(sim) == "ready_to_switch_on"
    _cw(sim, 0x07)
    assert _state(sim) == "switched_on"
    _cw(sim, 0x0F)
    assert _state(sim) == "operation_enabled"
    assert _read(sim, 3, 0x6041) & 0x6F == 0x27
    _cw(sim, 0x00)
    assert _state(sim) == "switch_on_disabled"


def test_latch_sets_objects_and_history(sim: Sim) -> None:
    """A latched fault sets 0x2040, 0x603F, 0x1001 and pushes onto 0x1003 newest first."""
    sim.sim("inject", "3", "over-voltage")
    sim.set(3, "supply_voltage=48")
    assert _read(sim, 3, 0x2040) == 0x2000
    assert _read(sim, 3, 0x603F) == 0x3210  # CiA 402: DC link over-voltage (§3.2)
    assert _read(sim, 3, 0x1001, dtype="u8") == 0x05  # generic + voltage
    assert _read(sim, 3, 0x6041) & 0x4F == 0x08  # FAULT
    _cw(sim, 0, 0x80)
    sim.sim("inject", "3", "encoder")
    assert _read(sim, 3, 0x1003, 0, "u8") == 2
    # the TK code in the high half, the CiA code in the low half
    assert _read(sim, 3, 0x1003, 1, "u32") == 0x4000_7305
    assert _read(sim, 3, 0x1003, 2, "u32") == 0x2000_3210
    assert [f["code"] for f in sim.node(3)["history"]] == [0x4000, 0x2000]


def test_emcy_on_latch_and_on_reset(sim: Sim, recorder: Recorder) -> None:
    """A fault latched while a tool runs sends EMCY (code, error register); a reset sends
    EMCY 0x0000."""
    sim.sim("inject", "3", "over-current", "--after", "0.1")
    # the bench runs at least as long as the watch: the fault is due well within it
    assert sim("faults", "3", "--watch", "--duration", "0.5", "--poll", "0").exit_code == 8
    emcy = [d for _, cob, d in recorder.frames if cob == 0x83]
    assert len(emcy) == 1 and len(emcy[0]) == 8
    # the CiA 402 code (over-current, output side), the error register, the TK code
    assert struct.unpack_from("<HBH", emcy[0]) == (0x2310, 0x03, 0x3000)
    recorder.clear()
    sim.set(3, "overcurrent=false")  # the cause removed, a fault reset clears it
    assert sim("faults", "3", "--clear").exit_code == 0
    emcy = [d for _, cob, d in recorder.frames if cob == 0x83]
    assert [struct.unpack_from("<HB", d) for d in emcy] == [(0x0000, 0x00)]


def test_fault_reset_needs_a_rising_edge(sim: Sim) -> None:
    """Bit 7 held high is not a reset; only a 0 -> 1 edge clears a fault whose cause is gone."""
    sim.set(3, "winding_temp=91")
    assert _read(sim, 3, 0x2040) == 0x1000
    _cw(sim, 0x80)  # edge, but the winding is still hot: re-latches at once
    assert _state(sim) == "fault"
    sim.sim("advance", "600")
    _cw(sim, 0x80)  # bit 7 was already high: no edge
    assert _state(sim) == "fault"
    _cw(sim, 0x00, 0x80)
    assert _state(sim) == "switch_on_disabled"
    assert _read(sim, 3, 0x2040) == 0


def test_winding_heats_under_load_to_over_temperature(sim: Sim) -> None:
    """An enabled joint holding a 75 Nm load heats toward ~92 °C; after 10 min over 85 °C
    it latches over-temperature and, disabled by the fault, cools again."""
    sim.set(3, "kp=100", "control_mode=32", "load_torque=75")
    sim.set(3, "enabled=true")
    sim.sim("advance", "600")
    r = sim("faults", "3", "--json")
    assert r.exit_code == 8
    n = _faults_doc(r)["nodes"][0]
    assert n["fault"]["hex"] == "0x1000"
    assert n["winding_temp_c"] > 85
    sim.sim("advance", "900")
    assert sim("faults", "3", "--clear").exit_code == 0


def test_torque_free_joint_stays_cool(sim: Sim) -> None:
    """Enabled without load: the joint settles, no torque, no heating."""
    sim.set(3, "enabled=true", "control_mode=32")
    sim.sim("advance", "600")
    assert sim("faults", "3").exit_code == 0
    assert _state(sim) == "operation_enabled"
    assert sim.node(3)["winding_temp_c"] < 30


def test_position_limit_from_physics(sim: Sim) -> None:
    """A joint driven past ±π by a load it cannot hold latches the position limit."""
    sim.set(3, "kp=0", "kd=0", "control_mode=32", "load_torque=20")
    sim.set(3, "enabled=true")
    sim.sim("advance", "3")
    r = sim("faults", "3")
    assert r.exit_code == 8 and "0x6000 Position limit" in r.stdout


def test_enable_ignored_in_fault(sim: Sim) -> None:
    """`sim set enabled=true` on a faulted drive leaves it in FAULT."""
    sim.sim("inject", "3", "encoder")
    sim.set(3, "enabled=true")
    assert _state(sim) == "fault"


def test_fieldbus_timeout_needs_an_enabled_drive(sim: Sim) -> None:
    """Disabled: no watchdog (in OPERATIONAL too); enabled without a controller: 0x5000
    after > 500 ms, whatever the NMT state (DESIGN §8)."""
    with _bus(sim) as link:
        link.nmt(3, "start")
    assert sim.node(3)["nmt_state"] == "operational"
    sim.sim("advance", "1")
    assert sim("faults", "3").exit_code == 0
    for node in (3, 4):  # 3 in OPERATIONAL, 4 in PRE-OPERATIONAL
        sim.set(node, "enabled=true", "controller=false")
    sim.sim("advance", "1")
    for node in (3, 4):
        r = sim("faults", str(node))
        assert r.exit_code == 8 and "0x5000 Fieldbus timeout" in r.stdout
    # the fault reset's first write is a valid command: it clears the timeout too
    assert sim("faults", "3", "--clear").exit_code == 0
